"""The plant zoo (issue 12): every plant with every learning law, one table.

Each plant file (``examples/zoo/*.toml``, and any experiment with a ``[reference]``) is run through
the public path, :func:`esorl.load_experiment` then :func:`esorl.run`, once per learning law
(``[learning] law``) from the file's own ``theta0`` and, for the paper's law (eq. (15)-(17)), also
from ``theta0 = "lqr"``. A row records what the run's ``summary()`` says against the external
ground truth Θ* of the file's ``[reference]``: the final max|Θc - Θ*| / max|Θ*|, the time after
which it stays within 1 % (``t_converged_1pct``), the first time x left X (the grid's box,
``x_left_set_at``), the status and the wall time. :class:`Zoo` writes ``zoo.md``, ``zoo.csv`` and
``zoo.json``.
"""

from __future__ import annotations

import copy
import csv
import io
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from esorl._base import outputs
from esorl._base.errors import ConfigError
from esorl._config.load import load_experiment, read_config
from esorl._experiments.run import run
from esorl._loops.result import dumps_strict

#: Learning laws of ``[learning] law`` the zoo runs by default.
LAWS = ("paper", "pi")
#: A row "converged": its status is "ok" and its final max|Θc - Θ*| <= TOL max|Θ*| at t_final.
TOL = 0.01
#: The goal of issue 12: within 1 % before GOAL_T s of simulated time, x inside X throughout.
GOAL_T = 60.0
#: Columns of ``zoo.csv`` (and the keys of each row of ``zoo.json``).
COLUMNS = (
    "plant",
    "file",
    "n",
    "p",
    "l",
    "law",
    "start",
    "t_final",
    "t_end",
    "converged",
    "err_rel",
    "t_1pct",
    "x_left_X",
    "goal",
    "status",
    "warnings",
    "wall_s",
    "solve_s",
)

Row = dict[str, Any]


def plant_files(paths: Iterable[str | Path]) -> list[Path]:
    """The TOML files of ``paths``: files as given, directories as their ``*.toml`` (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.glob("*.toml"))
        elif p.is_file():
            out.append(p)
        else:
            raise ConfigError(f"zoo: {str(p)!r} is neither a TOML file nor a directory")
    return out


def default_files(root: str | Path = ".") -> list[Path]:
    """The zoo of issue 12 under ``root``: ``examples/zoo/*.toml``, the 7-term Example 1
    (``examples/example1_basis7.toml``) and Example 2 (``examples/example2.toml``)."""
    ex = Path(root) / "examples"
    files = [ex / "zoo", ex / "example1_basis7.toml", ex / "example2.toml"]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise ConfigError(
            f"zoo: {', '.join(missing)} not found under {str(Path(root).resolve())!r}; "
            "expected the esorl repository (or give the plant files)"
        )
    return plant_files(files)


def describe_start(theta0: Any) -> str:
    """``theta0`` of ``[learning]`` as a short label."""
    if isinstance(theta0, dict) and "uniform" in theta0:
        lo, hi = theta0["uniform"]
        return f"U({lo:g}, {hi:g}), seed {theta0.get('seed', 0)}"
    if isinstance(theta0, list):
        return "[" + ", ".join(f"{float(v):g}" for v in theta0) + "]"
    if isinstance(theta0, str):
        return theta0
    return f"{float(theta0):g}"


def variants(cfg: dict[str, Any], laws: Sequence[str]) -> list[tuple[str, str, dict[str, Any]]]:
    """(law, start label, configuration) of each row of one plant: every law from the file's
    ``theta0``, and the paper's law also from ``theta0 = "lqr"`` (when the file's is not).

    Where the file starts the ESO elsewhere than at the true state, x̂(0) = [x(0), 0] (Example 2
    and the 7-term Example 1 keep the paper's x̂(0) = 0, whose observer peaking can push x out of X
    for a moment under any law), every law other than the paper's gets one more row with the ESO
    started there, as every zoo file does ("x̂(0) = [x(0), 0]" in the start label): the learning
    law is then judged without the observer's transient, and the file's own row stays beside it.
    """
    learning = cfg.get("learning", {})
    own = learning.get("theta0", 0.0)
    out = []
    for law in laws:
        starts = [own] if law != "paper" or own == "lqr" else [own, "lqr"]
        for start in starts:
            c = copy.deepcopy(cfg)
            c["learning"]["law"] = law
            c["learning"]["theta0"] = start
            if start == "lqr":
                c["learning"].pop("theta_c0", None)
            out.append((law, describe_start(start), c))
        true_start = eso_at_true_state(cfg)
        if law != "paper" and true_start is not None:
            c = copy.deepcopy(out[-1][2])
            c["initial"]["xhat"] = true_start
            out.append((law, f"{describe_start(own)}; {ESO_TRUE_LABEL}", c))
    return out


#: The start label's suffix of a row whose ESO starts at the true state (:func:`variants`).
ESO_TRUE_LABEL = "x̂(0) = [x(0), 0]"


def eso_at_true_state(cfg: dict[str, Any]) -> list[float] | None:
    """[x(0), 0] when the file's x̂(0) (default 0) is not already that, else None."""
    init = cfg.get("initial", {})
    x0 = init.get("x")
    if not isinstance(x0, list) or not all(isinstance(v, int | float) for v in x0):
        return None
    true = [float(v) for v in x0] + [0.0]
    xh = init.get("xhat", [0.0] * len(true))
    try:
        same = [float(v) for v in xh] == true
    except (TypeError, ValueError):
        return None
    return None if same else true


def _plant_info(cfg: dict[str, Any]) -> tuple[int | None, int, int | None]:
    plant, learning = cfg.get("plant", {}), cfg.get("learning", {})
    zd = plant.get("zero_dynamics", [])
    basis = learning.get("basis")
    return (
        plant.get("n"),
        1 if isinstance(zd, str) else len(zd),
        len(basis) if isinstance(basis, list) else None,
    )


def run_row(
    file: Path, law: str, start: str, cfg: dict[str, Any], t_final: float | None = None
) -> tuple[Row, dict[str, Any] | None]:
    """One row: load ``cfg`` (the file with ``law`` and the start applied), run it, summarise.

    Returns the row and the run's ``summary()`` (None when loading or running raised).
    """
    n, p, l = _plant_info(cfg)
    row: Row = dict.fromkeys(COLUMNS)
    row.update(plant=cfg.get("name", file.stem), file=str(file), n=n, p=p, l=l, law=law)
    row.update(start=start, warnings=[])
    t0 = time.perf_counter()
    try:
        exp = load_experiment(cfg)
        if exp.theta_ref is None:
            raise ConfigError(f"zoo: {file}: no [reference]; expected Θ* from outside the code")
        res = run(exp, t_final=t_final) if t_final is not None else run(exp)
        summ = res.summary
    except ConfigError as err:
        row.update(status=f"configuration error: {err}", wall_s=time.perf_counter() - t0)
        row.update(converged=False, goal=False)
        return row, None
    except Exception as err:  # noqa: BLE001 - a broken row must not end the table
        row.update(status=f"error: {type(err).__name__}: {err}", wall_s=time.perf_counter() - t0)
        row.update(converged=False, goal=False)
        return row, None
    wall = time.perf_counter() - t0
    rel = summ.get("theta_err_rel")
    t1 = summ.get("t_converged_1pct")
    left = summ.get("x_left_set_at")
    reached = summ["t_end"] >= summ["t_final"] * (1 - 1e-9)
    # the run worked (status "ok", issue 26) and its weights are within TOL of Θ*
    converged = (
        rel is not None and math.isfinite(rel) and rel <= TOL and reached
        and summ["status"] == "ok"
    )  # fmt: skip
    row.update(
        plant=exp.name,
        t_final=summ["t_final"],
        t_end=summ["t_end"],
        converged=bool(converged),
        err_rel=rel,
        t_1pct=t1,
        x_left_X=left,
        goal=bool(converged and t1 is not None and t1 <= GOAL_T and left is None),
        status=summ["status"],
        warnings=list(summ.get("warnings") or []),
        wall_s=wall,
        solve_s=summ.get("wall_s"),
    )
    return row, summ


def short_status(status: str) -> str:
    """The status without its details: each clause up to its first colon ("left X at t =
    6.26 s", "learned policy not stabilising"); ``zoo.csv`` and ``zoo.json`` keep it whole."""
    parts = [p.split(": ")[0].strip() for p in str(status).split("; ")]
    return "; ".join(p for p in parts if p)


@dataclass
class Zoo:
    """The zoo's table: one row per (plant, law, start); :meth:`save` writes the files."""

    rows: list[Row]
    meta: dict[str, Any] = field(default_factory=dict)
    summaries: list[dict[str, Any] | None] = field(default_factory=list)

    def to_markdown(self) -> str:
        """The table as Markdown (the README quotes it)."""
        head = (
            "| plant | n | p | l | law | start | converged (final max\\|Θc-Θ*\\|/max\\|Θ*\\|) "
            "| time to 1 % | x left X at | status | wall s |"
        )
        lines = [head, "|" + "---|" * 11]
        for r in self.rows:
            err = r["err_rel"]
            conv = ("yes" if r["converged"] else "no") + (
                f" ({err:.1e})" if isinstance(err, float) and math.isfinite(err) else ""
            )
            t1 = "never" if r["t_1pct"] is None else f"{r['t_1pct']:.2f} s"
            left = "—" if r["x_left_X"] is None else f"{r['x_left_X']:.2f} s"
            status = short_status(r["status"]).replace("|", "\\|")
            if r["warnings"]:
                status += f" ({len(r['warnings'])} warning{'s' if len(r['warnings']) > 1 else ''})"
            lines.append(
                f"| {r['plant']} | {r['n']} | {r['p']} | {r['l']} | {r['law']} | {r['start']} "
                f"| {conv} | {t1} | {left} | {status} | {r['wall_s']:.1f} |"
            )
        m = self.meta
        lines += [
            "",
            f"Converged: final max|Θc - Θ*| <= {TOL:g} max|Θ*| with the solve at t_final; "
            f"time to 1 %: the time after which it stays there (`t_converged_1pct`); x left X: "
            f"the first time x left the grid's box (`x_left_set_at`); status: its first clauses "
            f"(whole in zoo.csv, zoo.json). Θ* is each file's "
            f"`[reference]` (from outside esorl). Goal met (1 % before {GOAL_T:g} s, x in X "
            f"throughout) by {sum(r['goal'] for r in self.rows)} of {len(self.rows)} rows; "
            f"wall time {m.get('wall_s', float('nan')):.0f} s in all (compilation included).",
        ]
        return "\n".join(lines) + "\n"

    def save(self, directory: str | Path) -> Path:
        """Write ``zoo.md``, ``zoo.csv``, each run's ``summary.json`` under ``runs/`` and
        ``zoo.json`` into ``directory`` (created if needed); all-or-nothing, ``zoo.json`` last
        (:func:`esorl._base.outputs.bundle`)."""
        with outputs.bundle(directory, "directory", summary="zoo.json") as d:
            outputs.write_text(d / "zoo.md", self.to_markdown())
            text = io.StringIO(newline="")
            w = csv.DictWriter(text, fieldnames=COLUMNS)
            w.writeheader()
            for r in self.rows:
                w.writerow({**r, "warnings": "; ".join(map(str, r["warnings"]))})
            outputs.write_text(d / "zoo.csv", text.getvalue())
            runs = d / "runs"
            for r, s in zip(self.rows, self.summaries, strict=True):
                if s is not None:
                    runs.mkdir(exist_ok=True)
                    label = "".join(c if c.isalnum() or c in "-_." else "_" for c in r["start"])
                    name = f"{r['plant']}__{r['law']}__{label}.json"
                    outputs.write_text(runs / name, dumps_strict(s, indent=2, default=str))
            doc = {"meta": self.meta, "columns": list(COLUMNS), "rows": self.rows}
            outputs.write_text(d / "zoo.json", dumps_strict(doc, indent=2, default=str))
        return d


def run_zoo(
    files: Sequence[str | Path],
    *,
    laws: Sequence[str] = LAWS,
    t_final: float | None = None,
    only: Sequence[str] | None = None,
    on_row: Callable[[Row], None] | None = None,
    on_start: Callable[[int], None] | None = None,
) -> Zoo:
    """Run every plant of ``files`` with every law of ``laws`` (the paper's also from LQR).

    Parameters
    ----------
    files : sequence of path
        Experiment TOML files (each with a ``[reference]``) or directories of them.
    laws : sequence of str
        Values of ``[learning] law``.
    t_final : float, optional
        Override every file's ``t_final`` (s).
    only : sequence of str, optional
        Keep the plants whose name or file name contains one of these substrings.
    on_row : callable, optional
        Called with each row as it is finished (progress).
    on_start : callable, optional
        Called with the number of rows once they are known, before the first runs.
    """
    t0 = time.perf_counter()
    rows: list[Row] = []
    summaries: list[dict[str, Any] | None] = []
    plan = []
    for file in plant_files(files):
        cfg, _ = read_config(file)  # UTF-8, bounded depth: a ConfigError naming the file
        name = str(cfg.get("name", file.stem))
        if only and not any(s in name or s in file.name for s in only):
            continue
        plan += [(file, law, start, c) for law, start, c in variants(cfg, laws)]
    if on_start is not None:
        on_start(len(plan))
    for file, law, start, c in plan:
        row, summ = run_row(file, law, start, c, t_final)
        rows.append(row)
        summaries.append(summ)
        if on_row is not None:
            on_row(row)
    meta = {
        "laws": list(laws),
        "t_final_override": t_final,
        "tol": TOL,
        "goal_t": GOAL_T,
        "wall_s": time.perf_counter() - t0,
    }
    return Zoo(rows, meta, summaries)
