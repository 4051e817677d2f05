"""How far a Ray sweep's table is from the local backend's, column by column (docs/performance.md).

    python benchmarks/bench_ray_agreement.py [--members 64] [--t-final 20]

Runs the same ``esorl sweep`` study of Example 1 (x(0) uniform on [-2, 2]², seed 0) with the
local backend and with Ray (a local Ray instance of 2 CPUs, member chunks as ``esorl sweep
--backend ray`` splits them), and prints, for each numeric column, the largest absolute and
relative difference between the two tables, member by member. The two backends compile the
study's specialised program for blocks of different sizes (a Ray chunk against the local block),
which round differently: this measures by how much.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import esorl
from esorl._base.options import Dist, SweepSpec

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=64)
    ap.add_argument("--t-final", type=float, default=20.0)
    args = ap.parse_args()
    exp = esorl.load_experiment(ROOT / "examples" / "example1.toml")

    def spec(backend: str) -> SweepSpec:
        return SweepSpec(
            vary={"initial.x": Dist("uniform", -2.0, 2.0)},
            samples=args.members,
            seed=0,
            t_final=args.t_final,
            save_dt=0.05,
            backend=backend,
        ).checked()

    t0 = time.perf_counter()
    local = esorl.run_sweep(exp.config, spec("local"), out=None, plots=False)
    t_local = time.perf_counter() - t0
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        t0 = time.perf_counter()
        remote = esorl.run_sweep(exp.config, spec("ray"), out=None, plots=False)
        t_ray = time.perf_counter() - t0
    finally:
        ray.shutdown()
    local = local.sort_values("member").reset_index(drop=True)
    remote = remote.sort_values("member").reset_index(drop=True)
    print(
        f"Example 1, {args.members} members, {args.t_final:g} s: local {t_local:.1f} s, "
        f"Ray {t_ray:.1f} s (compiles included); status equal: "
        f"{bool((local['status'] == remote['status']).all())}"
    )
    print("| column | max abs diff | max rel diff |")
    print("|---|---|---|")
    for col in local.columns:
        if col in ("member", "node", "wall_batch_s") or col not in remote.columns:
            continue
        a = local[col].to_numpy()
        b = remote[col].to_numpy()
        if a.dtype.kind not in "fi" or b.dtype.kind not in "fi":
            continue
        a, b = a.astype(float), b.astype(float)
        ok = np.isfinite(a) & np.isfinite(b)
        if not ok.any():
            continue
        d = np.abs(a[ok] - b[ok])
        scale = np.maximum(np.abs(a[ok]), np.abs(b[ok]))
        rel = np.where(scale > 0, d / np.where(scale > 0, scale, 1.0), 0.0)
        print(f"| {col} | {d.max():.3g} | {rel.max():.3g} |")


if __name__ == "__main__":
    main()
