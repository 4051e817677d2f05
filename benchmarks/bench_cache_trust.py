"""What signing the caches costs the warm start (issue 28, item 3).

``python benchmarks/bench_cache_trust.py [--repeats 5] [--against SRC]``

1. The pieces, in this process, over the entries of a warm cache (one ``esorl run`` of Example 1
   wrote them): loading the per-user key (:func:`esorl._base.signing.key`, open + fstat + read),
   the folder checks (:func:`esorl._base.signing.folder_problem` of the three cache folders) and
   the verification of every entry (read + HMAC-SHA256), against reading and hashing them with
   the SHA-256 of the unsigned format (the check it replaced).
2. ``esorl run examples/example1.toml --t-final 1 --no-figures`` in fresh processes with both
   caches warm, this source and, with ``--against SRC`` (a folder holding the packages
   ``esorl`` and ``esorl_cli`` of the last commit: ``git archive 36a12fe src | tar -x -C
   /tmp/old``, then ``--against /tmp/old/src``), the source before the change, interleaved, each
   with its own cache folder: the median wall clock of each and their ratio.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOML = ROOT / "examples" / "example1.toml"
RUN = "import sys; sys.path.insert(0, sys.argv.pop(1)); sys.argv[0] = 'esorl'; import esorl_cli; esorl_cli.main()"  # noqa: E501


def command(src: Path, cache: Path, key: Path, out: Path) -> float:
    """Wall clock (s) of one ``esorl run`` of Example 1 from the source folder ``src``."""
    env = {**os.environ, "ESORL_CACHE_DIR": str(cache), "ESORL_CACHE_KEY": str(key)}
    args = ["run", str(TOML), "--t-final", "1", "--no-figures", "--out", str(out)]
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", RUN, str(src), *args], env=env,
                       capture_output=True, text=True)  # fmt: skip
    wall = time.perf_counter() - t0
    if r.returncode not in (0, 1):
        tail = r.stdout[-2000:] + r.stderr[-2000:]
        raise SystemExit(f"esorl run failed ({r.returncode}):\n{tail}")
    return wall


def pieces(cache: Path, key: Path, repeats: int = 200) -> None:
    os.environ["ESORL_CACHE_KEY"] = str(key)
    from esorl._base import signing

    def per_call(fn, n: int = repeats) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n

    def load_key() -> None:
        signing._load_key.cache_clear()
        signing.key()

    folders = [cache, cache / "export", cache / "export" / "expressions"]
    files = sorted((cache / "export").glob("*.esx")) + sorted(folders[2].glob("*.json"))
    total = sum(p.stat().st_size for p in files)
    k = per_call(load_key)
    f = per_call(lambda: [signing.folder_problem(d) for d in folders])
    h = per_call(lambda: [signing.sign(p.read_bytes()) for p in files], 20)
    s = per_call(lambda: [hashlib.sha256(p.read_bytes()).hexdigest() for p in files], 20)
    print(f"warm cache: {len(files)} entries of esorl's caches, {total / 1e6:.2f} MB")
    print(f"  key load (open, fstat, read)          {k * 1e6:8.1f} us")
    print(f"  folder checks (3 folders + parents)   {f * 1e6:8.1f} us")
    print(f"  read + HMAC-SHA256 of every entry     {h * 1e3:8.2f} ms")
    print(f"  read + SHA-256 of every entry (old)   {s * 1e3:8.2f} ms")
    print(f"  added per warm start                  {(k + f + h - s) * 1e3:8.2f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--against", type=Path, default=None, help="source folder before the change")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="esorl-trust-"))
    new_src = ROOT / "src"
    key = work / "key"
    command(new_src, work / "cache-new", key, work / "o")  # fills the caches
    pieces(work / "cache-new", key)
    if a.against is not None:
        command(a.against, work / "cache-old", key, work / "o")
    walls: dict[str, list[float]] = {"this source": [], "before": []}
    for _ in range(a.repeats):
        walls["this source"].append(command(new_src, work / "cache-new", key, work / "o"))
        if a.against is not None:
            walls["before"].append(command(a.against, work / "cache-old", key, work / "o"))
    med = {k: statistics.median(v) for k, v in walls.items() if v}
    print(f"warm `esorl run --t-final 1 --no-figures`, median of {a.repeats} (interleaved):")
    for k, v in med.items():
        print(f"  {k:12s} {v:6.2f} s   ({', '.join(f'{x:.2f}' for x in walls[k])})")
    if "before" in med:
        print(f"  ratio this/before: {med['this source'] / med['before']:.3f}")


if __name__ == "__main__":
    main()
