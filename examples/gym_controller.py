"""esorl's sampled-data Controller against the Gymnasium environment of the same plant.

Run from the repository root::

    python examples/gym_controller.py [--t-final 20] [--dt 0.001] [--seed 0]

The environment (``esorl.gym.PlantEnv``) only shows the output y = x1; the controller
(``esorl.Controller``) estimates the state and the total uncertainty with its ESO, learns the
optimal policy online and returns u for each sample (Example 1 of the paper by default).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from esorl._loops.sampled import Controller
from esorl.gym import PlantEnv

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--toml", default=str(HERE / "example1.toml"))
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    steps = int(round(args.t_final / args.dt))
    # the Controller returns u itself (not an action in [-1, 1]) and reads y in float64
    env = PlantEnv.from_toml(
        args.toml, dt=args.dt, max_steps=steps, observe="y", normalize_actions=False,
        dtype=np.float64,
    )  # fmt: skip
    ctrl = Controller.from_toml(args.toml)
    obs, info = env.reset(seed=args.seed)
    ret, xs = 0.0, [info["x"]]
    for _ in range(steps):
        u = ctrl.step(float(obs[0]), args.dt)
        obs, reward, terminated, truncated, info = env.step(np.array([u]))
        ret += reward
        xs.append(info["x"])
        if terminated or truncated:
            break
    xs = np.asarray(xs)
    st = ctrl.state
    tail = xs[int(0.9 * len(xs)) :]
    print(f"t = {env.t:.3f} s, terminated = {terminated}; {ctrl.observer} ESO, {ctrl.backend} step")
    print(f"return (= -J with the applied u) = {ret:.6f}")
    print(f"x(t_final) = {xs[-1]}, max|x| over the last 10% = {np.abs(tail).max(axis=0)}")
    print(f"theta_c = {st.theta_c}  (ideal [1.5, 2, 1])")
    print(
        f"||Gamma|| = {st.gamma_norm:.1f} (froze at t = {st.t_gamma}), A4 = {st.a4:.4g}, "
        f"grid Bellman RMS = {st.bellman_rms:.3g}"
    )


if __name__ == "__main__":
    main()
