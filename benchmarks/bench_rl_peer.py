"""The deep-RL peer of ``esorl compare`` (rejax, model-free) on Example 1: J, bound, samples, wall.

Run from the repository root (needs ``esorl[rl]``)::

    python benchmarks/bench_rl_peer.py [--samples 100000] [--seeds 0] [--num-envs 8]
        [--epochs 2] [--buffer 20000] [--sample-time 0.02] [--algorithm td3] [--json OUT]
        [--no-esorl]

Per seed: rejax's agent trained on the plant of examples/example1.toml (gymnax environment,
x(0) uniform in X, the state x observed, episodes of t_final), then its policy run on the plant
from the experiment's x(0) over t_final (u held over h; diffrax), with the J (∫ Q + R u² of the
applied u) and ultimate bound (max |x_i| over the last 10 %) of ``esorl compare``
(:func:`esorl._studies.compare.metrics`); the training's samples, compile and wall time. In the
same process, esorl's row (ESO + RL, continuous) on the same plant for reference.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import esorl
from esorl._studies import peers_rl
from esorl._studies.compare import compare, metrics

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=2, help="updates per environment step")
    ap.add_argument("--buffer", type=int, default=20_000)
    ap.add_argument("--sample-time", type=float, default=0.02)
    ap.add_argument("--algorithm", default="td3")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--no-esorl", action="store_true", help="skip esorl's reference row")
    a = ap.parse_args()
    exp = esorl.load_experiment(ROOT / "examples" / "example1.toml")
    band = 0.02 * float(np.abs(exp.x0).max())
    ref: dict = {}
    if not a.no_esorl:
        t0 = time.perf_counter()
        ref = compare(exp, controllers=("esorl",), alphas=()).get("esorl").metrics
        wall = time.perf_counter() - t0
        print(f"esorl (ESO + RL): J = {ref['J']:.4g}, bound = {ref['ultimate_bound']:.3g}, "
              f"0 plant samples ({wall:.1f} s incl. compile)", flush=True)  # fmt: skip
    rows = []
    for seed in a.seeds:
        hyper = {"num_envs": a.num_envs, "num_epochs": a.epochs, "buffer_size": a.buffer}
        o = peers_rl.RlOptions(
            algorithm=a.algorithm, samples=a.samples, seed=seed, sample_time=a.sample_time,
            hyper=hyper,
        )  # fmt: skip
        agent = peers_rl.train(exp, o)
        row: dict = {"seed": seed, "algorithm": a.algorithm, "samples": agent.samples,
                     "train_s": agent.train_s, "compile_s": agent.compile_s, **hyper}  # fmt: skip
        for variant, kappa in (("disturbed", 1.0), ("nominal", 0.0)):
            r = peers_rl.run_policy(exp, agent, kappa=kappa)
            m = metrics(r.series, band, None, False)
            row[variant] = {"status": r.status, "J": m["J"], "ultimate_bound": m["ultimate_bound"],
                            "peak_u": m["peak_u"], "t_settle": m["t_settle"]}  # fmt: skip
        d = row["disturbed"]
        print(f"{a.algorithm} seed {seed}: {agent.samples} samples, train {agent.train_s:.0f} s "
              f"(+ compile {agent.compile_s:.0f} s): J = {d['J']:.4g}, bound = "
              f"{d['ultimate_bound']:.3g}, status {d['status']}; nominal J = "
              f"{row['nominal']['J']:.4g}", flush=True)  # fmt: skip
        rows.append(row)
    if a.json is not None:
        a.json.write_text(json.dumps({"esorl": ref, "rl": rows}, indent=2, default=float))


if __name__ == "__main__":
    main()
