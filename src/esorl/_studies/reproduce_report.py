"""The report of ``esorl reproduce``: ``report.json``, ``report.md`` and the findings.

The rows come from :func:`esorl._studies.reproduce.row` (one per experiment of Section IV and
variant, ``paper``, ``remedy`` or ``pi``); this module formats them and depends on no other
esorl module.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from esorl._base import outputs
from esorl._loops.result import dumps_strict


def fmt(v: Any, digits: int = 4) -> str:
    """One table cell: ``—`` for None, yes/no, ``digits`` significant digits, lists at 4."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return str(v)


def write_report(out: Path, rows: list[dict[str, Any]], extra: dict[str, Any]) -> None:
    """``report.md`` (the table and the findings), then ``report.json`` (everything), each
    all-or-nothing (:mod:`esorl._base.outputs`)."""
    cols = [
        ("experiment", "experiment"),
        ("variant", "variant"),
        ("status", "status"),
        ("final Θc", "theta_c"),
        ("Θ*", "theta_ref"),
        ("max|Θc-Θ*|", "max_err"),
        ("t(<1 %) s", "t_1pct"),
        ("min A4", "a4_min"),
        ("grid BE RMS", "bellman_rms_final"),
        ("x left X at", "x_left_set_at"),
    ]
    lines = [
        "# esorl reproduce: Section IV of the paper",
        "",
        'Each experiment with the paper\'s settings (`paper`: `law = "paper"`, eq. (15)-(17)), '
        "with `[learning] precondition = true` (`remedy`, see docs/reproduction.md) and with "
        '`law = "pi"` (`pi`: policy iteration, esorl\'s default, see docs/learning.md). '
        "Weights in the original basis; "
        "t(<1 %) is the time after which max|Θc-Θ*| <= 1 % of max|Θ*| for the rest of the run "
        "(— = never). min A4 is in the basis the law uses (normalised for `remedy`).",
        "",
        "| " + " | ".join(c for c, _ in cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k)) for _, k in cols) + " |")
    lines += ["", "## Findings", ""]
    lines += [f"- {f}" for f in extra.get("findings", [])]
    lines += ["", "```json", dumps_strict(extra.get("evidence", {}), indent=1, default=str), "```"]
    lines += ["", f"Runtime: {extra.get('runtime_s', 0):.0f} s.", ""]
    outputs.write_text(out / "report.md", "\n".join(lines))
    report = dumps_strict({"rows": rows, **extra}, indent=2, default=str)
    outputs.write_text(out / "report.json", report)  # last: the file that says what worked


def findings(rows: list[dict[str, Any]]) -> list[str]:
    """Plain statements derived from the rows: converged (1 % of max|Θ*|) or not, min A4 (eq. (30)),
    when x left the set X."""
    by = {(r["experiment"], r["variant"]): r for r in rows}
    out = []
    for (name, variant), r in by.items():
        verdict = (
            f"converges (1 % after {r['t_1pct']:.3g} s, final error {r['max_err']:.3g})"
            if r["converged"]
            else f"does NOT converge (final max error {fmt(r['max_err'])}, grid BE RMS "
            f"{fmt(r['bellman_rms_final'])})"
        )
        left = "" if r["x_left_set_at"] is None else f"; x leaves X at {r['x_left_set_at']:.3g} s"
        out.append(f"{name} [{variant}]: {verdict}; min A4 = {fmt(r['a4_min'])}{left}.")
    return out
