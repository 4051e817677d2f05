"""How closely the python-control interconnection agrees with ``esorl.simulate`` (docs/sampled.md).

    python benchmarks/bench_control_agreement.py [--t-final 1.0]

Example 1: ``control.interconnect(plant_system, controller_system)`` simulated by
``control.input_output_response`` (RK45, rtol 1e-9, atol 1e-11), against ``esorl.run`` with the
literal indicator of eq. (16) (the adapter's controller evaluates it so) at esorl's default
tolerances (Tsit5, rtol 1e-6, atol 1e-8) and at tight ones (rtol 1e-10, atol 1e-12). Prints the
largest difference in x, u and Θc over the horizon, for each.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import esorl

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=1.0)
    args = ap.parse_args()
    import control as ct

    from esorl.control_adapter import closed_loop, controller_system, initial_state, plant_system

    exp = esorl.load_experiment(ROOT / "examples" / "example1.toml")
    T = np.linspace(0.0, args.t_final, int(round(args.t_final / 0.01)) + 1)
    loop = closed_loop(plant_system(exp.plant), controller_system(exp.controller))
    resp = ct.input_output_response(
        loop,
        T,
        0,
        X0=initial_state(exp.x0, exp.z0, exp.state0),
        solve_ivp_method="RK45",
        solve_ivp_kwargs={"rtol": 1e-9, "atol": 1e-11},
    )
    x_pc, u_pc, th_pc = resp.states[:2].T, resp.outputs[1], resp.states[9:12].T
    print(f"Example 1, {args.t_final:g} s; python-control RK45 rtol 1e-9, atol 1e-11, against")
    print("| esorl.run (Tsit5, gamma_switch = indicator) | max abs diff x | u | Θc |")
    print("|---|---|---|---|")
    for label, tol in (
        ("default tolerances (rtol 1e-6, atol 1e-8)", {}),
        ("rtol 1e-10, atol 1e-12", {"rtol": 1e-10, "atol": 1e-12}),
    ):
        ref = esorl.run(exp, t_final=args.t_final, gamma_switch="indicator", **tol)
        s = ref.series
        assert np.allclose(s["t"], T)
        dx = np.abs(x_pc - s["x"]).max()
        du = np.abs(u_pc - s["u"]).max()
        dth = np.abs(th_pc - s["theta_c"]).max()
        print(f"| {label} | {dx:.2g} | {du:.2g} | {dth:.2g} |")


if __name__ == "__main__":
    main()
