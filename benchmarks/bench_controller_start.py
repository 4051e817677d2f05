"""The first ``Controller.step`` in a fresh process: cold (compiling) vs from the persistent
compile cache (issue 14 asks for <= 1 s), and a later step.

Run ``python benchmarks/bench_controller_start.py [observer]``: two fresh processes share a new
cache directory (``esorl.enable_compile_cache``); the first compiles and stores the step, the
second loads it. Also prints the wall time of ``Controller.warmup()`` and of a second step.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import esorl
esorl.enable_compile_cache(sys.argv[1])
ctrl = esorl.Controller.from_toml(sys.argv[2], observer=sys.argv[3])
t1 = time.perf_counter()
ctrl.step(1.5, 1e-3)
t2 = time.perf_counter()
ctrl.step(1.49, 2e-3)   # another dt and sub-step count: no recompilation
t3 = time.perf_counter()
ctrl.step(1.48, 1e-3, u_applied=0.0)
t4 = time.perf_counter()
print(json.dumps(dict(build=t1 - t0, first=t2 - t1, second=t3 - t2, with_u_applied=t4 - t3)))
"""


def main() -> int:
    obs = sys.argv[1] if len(sys.argv) > 1 else "held"
    with tempfile.TemporaryDirectory() as d:
        for label in ("cold (compiles)", "warm (persistent cache)"):
            out = subprocess.run(
                [sys.executable, "-c", CHILD, d, str(ROOT / "examples" / "example1.toml"), obs],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(
                f"{obs:8s} {label:24s} first step {r['first']:.3f} s, next {r['second']:.4f} s, "
                f"with u_applied {r['with_u_applied']:.4f} s (import+build {r['build']:.2f} s)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
