"""``esorl compare`` in the sampled mode (issue 14, item 2): every controller row sampled at h.

For each example, the continuous comparison and the sampled one at h = 1, 5, 20 ms with the held
and the discrete ESO: J (of the applied u), the ultimate bound and the status of every row on the
disturbed plant (and the nominal one with ``--nominal``). Prints Markdown tables (the ones in
docs/sampled.md) and writes the rows as JSON.

    python benchmarks/bench_sampled_compare.py [--examples 1,2] [--t-final 20] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from esorl import compare, load_experiment

ROOT = Path(__file__).resolve().parents[1]
HS = (0.001, 0.005, 0.02)
ROWS = ("oracle", "esorl", "lqr_eso", "adrc", "rl_no_eso")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--examples", default="1,2")
    ap.add_argument("--t-final", type=float, default=None)
    ap.add_argument("--hs", default=",".join(str(h) for h in HS))
    ap.add_argument("--variant", default="disturbed")
    ap.add_argument("--out", default="/tmp/bench_sampled_compare.json")
    ap.add_argument("--no-continuous", action="store_true", help="Skip the continuous rows.")
    a = ap.parse_args()
    hs = [float(v) for v in a.hs.split(",")]
    blob: dict[str, list] = {}
    for ex in a.examples.split(","):
        exp = load_experiment(ROOT / "examples" / f"example{ex}.toml")
        T = a.t_final or exp.t_final
        cols: list[tuple[str, dict]] = []
        if not a.no_continuous:
            t0 = time.perf_counter()
            c = compare(exp, t_final=T, alphas=())
            runs = {r.controller: r for r in c.runs if r.variant == a.variant}
            cols.append(("continuous", runs))
            print(f"example{ex} continuous: {time.perf_counter() - t0:.0f} s", flush=True)
        for h in hs:
            for obs in ("held", "discrete"):
                t0 = time.perf_counter()
                c = compare(exp, t_final=T, alphas=(), sample_time=h, observer=obs)
                runs = {r.controller: r for r in c.runs if r.variant == a.variant}
                cols.append((f"h = {h * 1e3:g} ms, {obs}", runs))
                print(f"example{ex} h={h} {obs}: {time.perf_counter() - t0:.0f} s", flush=True)
        rows = []
        for name, runs in cols:
            for ctrl in ROWS:
                r = runs[ctrl]
                rows.append(
                    {
                        "example": ex,
                        "mode": name,
                        "controller": ctrl,
                        "status": r.status,
                        "J": r.metrics["J"],
                        "ultimate_bound": r.metrics["ultimate_bound"],
                    }
                )
        blob[f"example{ex}"] = rows
        print(f"\n### Example {ex} ({a.variant} plant, T = {T:g} s): J / ultimate bound\n")
        print("| mode | " + " | ".join(ROWS) + " |")
        print("|---|" + "---|" * len(ROWS))
        for name, runs in cols:
            cells = []
            for ctrl in ROWS:
                r = runs[ctrl]
                cell = f"{r.metrics['J']:.4g} / {r.metrics['ultimate_bound']:.3g}"
                if r.status != "ok":
                    cell += f" ({r.status.split(' (')[0]})"
                cells.append(cell)
            print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
        Path(a.out).write_text(json.dumps(blob, indent=1))


if __name__ == "__main__":
    main()
