"""Are the numbers of a change bit for bit those of another checkout? (issue 25: the law classes)

    PYTHONPATH=/path/to/other/checkout/src python benchmarks/bitwise_laws.py OTHER_ROOT before.json
    python benchmarks/bitwise_laws.py . after.json
    python benchmarks/bitwise_laws.py --compare before.json after.json

Runs Example 1 (6 s), its 7-term basis (4 s) and Example 2 (3 s) with the paper's law and with
law "pi" from the files of ROOT, and stores the final Θc, the status, J and a SHA-256 of every
saved series; ``--compare`` says, per run, "same" or which series differ.
"""

from __future__ import annotations

import copy
import hashlib
import json
import sys
import tomllib

import numpy as np

CASES = [("example1.toml", 6.0), ("example1_basis7.toml", 4.0), ("example2.toml", 3.0)]


def digest(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes()).hexdigest()


def record(root: str, out: str) -> None:
    import esorl
    from esorl._config.experiment import build

    rows = {}
    for f, T in CASES:
        cfg0 = tomllib.loads(open(f"{root}/examples/{f}").read())
        for law in ("paper", "pi"):
            cfg = copy.deepcopy(cfg0)
            cfg["learning"]["law"] = law
            cfg["simulation"]["t_final"] = T
            r = esorl.run(build(cfg))
            s = r.summary()
            rows[f"{f}:{law}"] = dict(
                theta_c=s["theta_c"], status=s["status"], J=s["J"],
                series={k: digest(v) for k, v in sorted(r.series.items())},
            )  # fmt: skip
            print(f, law, s["status"][:40], s["theta_c"][:3], flush=True)
    with open(out, "w") as fh:
        json.dump(rows, fh, indent=1)


def compare(a_path: str, b_path: str) -> None:
    with open(a_path) as fa, open(b_path) as fb:
        a, b = json.load(fa), json.load(fb)
    for k in a:
        diff = [s for s in a[k]["series"] if a[k]["series"][s] != b[k]["series"].get(s)]
        print(k, "same" if a[k] == b[k] else f"DIFF in {diff}")


if __name__ == "__main__":
    if sys.argv[1] == "--compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        record(sys.argv[1], sys.argv[2])
