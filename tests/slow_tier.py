"""Choose the slow tier from measured durations: writes tests/slow_tests.txt (docs/testing.md).

    python -m pytest --durations=0 -q > durations.txt        # the whole suite, once
    python tests/slow_tier.py durations.txt [--budget 150] [--keep tests/slow_tests.txt]

Reads pytest's ``--durations=0`` report (setup, call and teardown of every test), adds the three
phases per test, and marks the longest tests slow until the others add up to at most ``--budget``
seconds (the fast tier, ``pytest -m "not slow"``, must stay within 5 minutes on two cores: the
budget leaves room for collection, imports and the compiles that a deselected test no longer
pays for its neighbours). ``--keep`` carries over the entries of an existing list for tests the
report does not name (tests added since it was measured). Writes one node id per line, with its
measured seconds as a comment; ``tests/conftest.py`` marks the listed tests ``slow``.
"""

from __future__ import annotations

import argparse
import re
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
LINE = re.compile(r"^\s*([\d.]+)s\s+(setup|call|teardown)\s+(\S.*?)\s*$")


def durations(report: str) -> dict[str, float]:
    """Seconds per test node id (setup + call + teardown) from a ``--durations=0`` report."""
    total: dict[str, float] = defaultdict(float)
    for line in report.splitlines():
        m = LINE.match(line)
        if m:
            total[m.group(3)] += float(m.group(1))
    return dict(total)


def choose(times: dict[str, float], budget: float) -> list[str]:
    """The longest tests, slow until the rest add up to at most ``budget`` seconds."""
    order = sorted(times, key=lambda k: times[k], reverse=True)
    rest = sum(times.values())
    slow = []
    for node in order:
        if rest <= budget:
            break
        slow.append(node)
        rest -= times[node]
    return slow


def read_list(path: Path) -> dict[str, str]:
    """The entries of a slow list: node id -> its comment."""
    out = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        node, _, note = line.partition("#")
        if node.strip():
            out[node.strip()] = note.strip()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path)
    ap.add_argument("--budget", type=float, default=150.0)
    ap.add_argument("--keep", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=HERE / "slow_tests.txt")
    args = ap.parse_args()
    times = durations(args.report.read_text(encoding="utf-8"))
    slow = choose(times, args.budget)
    kept = read_list(args.keep) if args.keep and args.keep.exists() else {}
    lines = [
        '# The slow tier: tests left out of `pytest -m "not slow"` (tests/conftest.py marks them).',
        f"# Written by `python tests/slow_tier.py {args.report.name} --budget {args.budget:g}` from",
        "# measured durations (seconds: setup + call + teardown, on the 2-core VM).",
    ]
    lines += [f"{node}  # {times[node]:.1f} s" for node in sorted(slow)]
    lines += [f"{node}  # {note}" for node, note in sorted(kept.items()) if node not in times]
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    fast = sum(times.values()) - sum(times[n] for n in slow)
    print(f"{len(slow)} of {len(times)} tests slow; the rest measured {fast:.0f} s in all")


if __name__ == "__main__":
    main()
