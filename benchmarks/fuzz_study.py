"""The fuzz study of issue 13 at a larger size than CI's ``tests/test_fuzz.py``; prints its counts.

Every case is a mutated example file (``tests/fuzz_harness.py``: key deletion, type swaps, extreme
numbers, expression trees, injection attempts that would create a canary file) run through
``esorl.load_experiment`` and, for the first ``--checks`` valid experiments,
``esorl.check_experiment``, in a worker process with a time bound per case; then every fixed
hostile expression in Example 1's ``[plant] f``, ``[nominal] g0`` and first basis function.

    python benchmarks/fuzz_study.py                # 1000 mutations (seed fixed), ~10 min on 2 cores
    python benchmarks/fuzz_study.py --cases 5000 --seed 7
    python benchmarks/fuzz_study.py --edges        # the edges of issue 28 (tests/fuzz_edges.py)

``--edges``: the classes of ``tests/fuzz_edges.py`` (files that are not UTF-8, deep nesting, a
full disk and a read-only folder on a tmpfs where this process may mount one, concurrent writers,
tampered cache entries with a canary, blocked optional packages), each with its counts: cases
tried, clean exits, tracebacks, code executed, outputs left that claim success (the table of
docs/reliability.md).

Counts printed: tried, valid, clean errors (esorl.ConfigError), tracebacks, hangs, crashes, code
executed; the failures (if any) with their input and traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, seed, settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import fuzz_harness as fh  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1000, help="Hypothesis mutations")
    ap.add_argument("--checks", type=int, default=8, help="valid cases also checked")
    ap.add_argument("--seed", type=int, default=13, help="Hypothesis seed")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per case (hang)")
    ap.add_argument("--edges", action="store_true", help="the edge classes of issue 28")
    args = ap.parse_args()
    if args.edges:
        edges()
        return
    work = Path(tempfile.mkdtemp(prefix="esorl-fuzz-"))
    w = fh.Worker(work / "CANARY", timeout=args.timeout, check_budget=args.checks)
    t0 = time.perf_counter()

    @seed(args.seed)
    @settings(
        max_examples=args.cases,
        deadline=None,
        database=None,
        phases=(Phase.generate,),
        suppress_health_check=list(HealthCheck),
    )
    @given(fh.mutations())
    def case(m):
        name, cfg, done = m
        label = f"{name}: {'; '.join(done)}"
        outcome = w.run(cfg, label)
        if outcome not in ("ok", "clean") or w.counts_total() % 100 == 0:
            print(f"[{w.counts_total()}] {outcome}: {label[:200]}", file=sys.stderr, flush=True)

    case()
    n_mut = w.counts_total()
    for key in ("f", "g0", "basis"):
        for cfg, label in fh.hostile_cases(key):
            w.run(cfg, label, check=False)
    w.stop()
    c = w.counts
    print(f"fuzz study: seed {args.seed}, {time.perf_counter() - t0:.0f} s")
    print(f"  tried            {w.counts_total()} ({n_mut} mutations, "
          f"{w.counts_total() - n_mut} hostile expressions)")  # fmt: skip
    print(f"  valid            {c['ok']} ({w.checked} also through check_experiment)")
    print(f"  clean errors     {c['clean']}")
    print(f"  tracebacks       {c['traceback']}")
    print(f"  hangs            {c['hang']}")
    print(f"  crashes          {c['crash']}")
    print(f"  code executed    {c['executed']}")
    for f in w.failures:
        print(f"--- {f['outcome']}: {f['case']}\n{f['detail']}")
    sys.exit(1 if w.failures else 0)


def edges() -> None:
    """The edge classes of issue 28, one row of counts each."""
    import fuzz_edges as fe

    import esorl

    work = Path(tempfile.mkdtemp(prefix="esorl-edges-"))
    t0 = time.perf_counter()
    w = fh.Worker(work / "CANARY", timeout=60.0)
    tallies = fe.run_inputs(w, work)
    w.stop()
    mount = fe.can_mount()
    result = esorl.run(esorl.load_experiment(fe.EX1), t_final=0.05)
    if mount:
        tallies["full disk"] = fe.Tally(skipped=mount)
    else:
        tallies["full disk"] = fe.run_full_disk(result)
    if mount and hasattr(os, "geteuid") and os.geteuid() == 0:
        tallies["read-only"] = fe.Tally(skipped=mount)
    else:
        tallies["read-only"] = fe.run_read_only(result, work)
    tallies["concurrent"] = fe.run_concurrent(work / "concurrent")
    tallies["tampered cache"] = fe.run_tampered(work / "tamper")
    tallies["missing extra"] = fe.run_missing(work / "missing")
    print(f"edge study (issue 28): {time.perf_counter() - t0:.0f} s")
    print("| class | tried | clean | tracebacks | code executed | claiming success |")
    print("|---|---|---|---|---|---|")
    for name in fe.CLASSES:
        t = tallies[name]
        if t.skipped:
            print(f"| {name} | skipped: {t.skipped} | | | | |")
        else:
            print(
                f"| {name} | {t.tried} | {t.clean} | {t.tracebacks} | {t.executed} | {t.claims} |"
            )
    failures = [f for t in tallies.values() for f in t.failures]
    for f in failures:
        print(f"--- {f}")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
