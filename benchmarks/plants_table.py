"""The ten plants of issue 25 (examples/plants/*.toml), each with law "pi" (the files name no
law: esorl's default) and with the paper's law (eq. (15)-(17)) beside it: one Markdown table.

    python benchmarks/plants_table.py [--out plants_table.json] [--t-final 20] [--theta0 0.5]
        [names ...]

Each row: the final max|Θc - Θ*| relative to max|Θ*| (Θ* from examples/plants/make_plants.py:
the converse-HJB construction or SciPy's CARE, not esorl), the time after which it stays within
1 %, the status, ``hjb_residual_rel`` and the wall time of the run (a loaded machine: compare
rows of one run only).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
import tomllib
from pathlib import Path

import esorl

ROOT = Path(__file__).resolve().parents[1]
PLANTS = ROOT / "examples" / "plants"


def row(file: Path, law: str | None, t_final: float | None, theta0: float | None = None) -> dict:
    cfg = tomllib.loads(file.read_text())
    assert "law" not in cfg["learning"], file  # the files name no law: the default
    cfg = copy.deepcopy(cfg)
    if law is not None:
        cfg["learning"]["law"] = law
    if theta0 is not None:  # another start than the file's
        cfg["learning"]["theta0"] = theta0
    exp = esorl.load_experiment(cfg)
    t0 = time.perf_counter()
    res = esorl.run(exp, **({} if t_final is None else {"t_final": t_final}))
    s = res.summary()
    return {
        "plant": file.stem,
        "law": law or "default (pi)",
        "theta0": cfg["learning"].get("theta0"),
        "n": exp.plant.n,
        "l": exp.controller.learner.size,
        "N": int(exp.controller.learner.points.shape[0]),
        "status": s["status"],
        "rel_err": s["theta_err_rel"],
        "t_1pct": s["t_converged_1pct"],
        "converged": s["converged"],
        "hjb_residual_rel": s.get("hjb_residual_rel"),
        "wall_s": time.perf_counter() - t0,
    }


def fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("names", nargs="*")
    ap.add_argument("--out", default="plants_table.json")
    ap.add_argument("--t-final", type=float, default=None)
    ap.add_argument("--theta0", type=float, default=None, help="start all weights here")
    args = ap.parse_args()
    files = sorted(PLANTS.glob("*.toml"))
    if args.names:
        files = [f for f in files if f.stem in args.names]
    rows = []
    for f in files:
        for law in (None, "paper"):
            r = row(f, law, args.t_final, args.theta0)
            rows.append(r)
            print(json.dumps(r), flush=True)
            Path(args.out).write_text(json.dumps(rows, indent=1))
    cols = ["plant", "n", "l", "N", "law", "status", "rel_err", "t_1pct", "hjb_residual_rel",
            "wall_s"]  # fmt: skip
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        st = r["status"] if len(r["status"]) < 60 else r["status"][:57] + "..."
        print("| " + " | ".join(fmt(st if c == "status" else r[c]) for c in cols) + " |")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
