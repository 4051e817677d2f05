"""Parameter sweeps and Monte Carlo studies over an experiment (``esorl sweep``).

A sweep spec names keys of the experiment's TOML (``learning.lambda_v2``, ``initial.x``,
``learning.grid.points``, ...) and their values: a list (the Cartesian product of all lists is
taken) or a distribution (``uniform(lo, hi)``, ``normal(mean, std)``) drawn ``samples`` times for
every combination. Keys that only change array values (:data:`esorl._studies.batch.KEYS`) vary
inside one
vmapped batch; keys that change shapes or expressions (the grid size, the basis, the solver) define
groups, one compiled batch per group. Each group can run locally or as a Ray task.
"""

from __future__ import annotations

import copy
import itertools
import json
import re
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._base.options import Dist, SweepSpec
from esorl._config.load import load_experiment
from esorl._loops.status import status_kind
from esorl._studies.batch import KEYS as BATCH_KEYS
from esorl._studies.batch import member_sizes, simulate_batch


@dataclass
class Group:
    """Members that share array shapes: one base config and the vmapped member values."""

    values: dict[str, Any]  # the group keys' values (set in the TOML config)
    config: dict[str, Any]
    members: dict[str, np.ndarray]  # batch keys -> (B, ...) arrays
    shown: dict[str, list[Any]] = field(default_factory=dict)  # per-member varied values


def _set(cfg: dict[str, Any], key: str, value: Any) -> None:
    *path, last = key.split(".")
    node = cfg
    for p in path:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise V.fail(key, value, f"a key inside a table ('{p}' is not a table)")
        node = nxt
    node[last] = value


def _size(exp: Any, key: str) -> int | None:
    return member_sizes(exp).get(key)


def plan(base: Mapping[str, Any], spec: SweepSpec) -> list[Group]:
    """Expand the spec into groups of members (shape-changing keys define the groups)."""
    cfg0 = {k: v for k, v in copy.deepcopy(dict(base)).items() if k != "sweep"}
    group_keys = [k for k in spec.vary if k not in BATCH_KEYS]
    member_keys = [k for k in spec.vary if k in BATCH_KEYS]
    for k in group_keys:
        if isinstance(spec.vary[k], Dist):
            raise V.fail(k, str(spec.vary[k]), "a list of values (it is not vmappable, so it "
                         f"defines groups; vmappable keys: {', '.join(BATCH_KEYS)})")  # fmt: skip
    lists = [k for k in member_keys if not isinstance(spec.vary[k], Dist)]
    dists = [k for k in member_keys if isinstance(spec.vary[k], Dist)]
    rng = np.random.default_rng(spec.seed)
    groups = []
    for gvals in itertools.product(*[spec.vary[k] for k in group_keys]):  # type: ignore[arg-type]
        cfg = copy.deepcopy(cfg0)
        values = dict(zip(group_keys, gvals, strict=True))
        for k, v in values.items():
            _set(cfg, k, v)
        exp = load_experiment(cfg)
        combos = list(itertools.product(*[spec.vary[k] for k in lists]))  # type: ignore[arg-type]
        rows: dict[str, list[Any]] = {k: [] for k in member_keys}
        for combo in combos:
            for _ in range(spec.samples):
                for k, v in zip(lists, combo, strict=True):
                    rows[k].append(v)
        B = len(combos) * spec.samples
        members: dict[str, np.ndarray] = {}
        for k in lists:
            members[k] = np.asarray(rows[k], dtype=float)
        for k in dists:
            size = _size(exp, k)
            d = spec.vary[k]
            assert isinstance(d, Dist)
            members[k] = d.draw(rng, (B,) if size is None else (B, size))
        if not members:
            members["initial.x"] = np.repeat(np.asarray(exp.x0)[None], B, axis=0)
        groups.append(Group(values, cfg, members))
    return groups


def run_group(group: Group, spec: SweepSpec) -> Any:
    """Run one group as one batch; returns its table (pandas DataFrame) with the group columns."""
    exp = load_experiment(group.config)
    b = simulate_batch(
        exp, group.members, t_final=spec.t_final, save_dt=spec.save_dt, devices=spec.devices
    )
    tab = b.table()
    for i, (k, v) in enumerate(group.values.items()):
        tab.insert(i, k, [v if np.ndim(v) == 0 else json.dumps(v)] * len(tab))
    tab["wall_batch_s"] = b.wall_s
    return tab


def _ray_run(groups: list[Group], spec: SweepSpec, on_done: Callable[[int, Any], None]) -> None:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "backend: got 'ray'; expected ray to be installed (pip install ray)"
        ) from None
    if not ray.is_initialized():
        # ray.init's own resolution of a missing address: the cluster at $RAY_ADDRESS, else the
        # one last started on this machine, else a new local one with all of its cores
        ray.init(include_dashboard=False, log_to_driver=False)
    task = ray.remote(run_group)
    pending = {task.remote(g, spec): i for i, g in enumerate(groups)}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            on_done(pending.pop(ref), ray.get(ref))


def run_sweep(
    base: Mapping[str, Any],
    spec: SweepSpec,
    out: str | Path | None = None,
    progress: Callable[[int, int, int], None] | None = None,
    plots: bool = True,
):
    """Run a sweep; write ``sweep.csv`` (and ``sweep.parquet``) and plots into ``out``.

    Parameters
    ----------
    base : mapping
        The parsed experiment TOML (``Experiment.config``).
    spec : SweepSpec
        What varies.
    out : path, optional
        Output directory.
    progress : callable, optional
        ``progress(groups_done, members_done, members_total)``, called after each group.

    Returns
    -------
    pandas.DataFrame
        One row per member: the varied values, status, final Θc error, convergence time (1 %),
        cost J, max |u|, ...
    """
    import pandas as pd

    t0 = time.perf_counter()
    groups = plan(base, spec)
    total = sum(len(next(iter(g.members.values()))) for g in groups)
    tables: list[Any] = [None] * len(groups)
    count = [0, 0]

    def done(i: int, tab: Any) -> None:
        tables[i] = tab
        count[0] += 1
        count[1] += len(tab)
        if progress is not None:
            progress(count[0], count[1], total)

    if spec.backend == "ray":
        _ray_run(groups, spec, done)
    else:
        for i, g in enumerate(groups):
            done(i, run_group(g, spec))
    table = pd.concat(tables, ignore_index=True)
    table.insert(0, "member", np.arange(len(table)))
    if out is not None:
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        table.to_csv(d / "sweep.csv", index=False)
        try:
            table.to_parquet(d / "sweep.parquet", index=False)
        except ImportError:
            pass
        meta = {
            "vary": {k: (str(v) if isinstance(v, Dist) else v) for k, v in spec.vary.items()},
            "samples": spec.samples,
            "seed": spec.seed,
            "backend": spec.backend,
            "groups": len(groups),
            "members": total,
            "wall_s": time.perf_counter() - t0,
        }
        (d / "sweep.json").write_text(json.dumps(meta, indent=2))
        if plots:
            sweep_plots(table, list(spec.vary), d)
    return table


def _scalar_columns(table: Any, keys: Iterable[str]) -> list[str]:
    cols = []
    for k in keys:
        if k in table.columns and np.issubdtype(table[k].dtype, np.number):
            cols.append(k)
        elif f"{k}[0]" in table.columns:
            cols.append(f"{k}[0]")
    return cols


def sweep_plots(table: Any, keys: list[str], out: Path) -> list[Path]:
    """Convergence time and final Θc error against each varied key (PNG files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    ok = table["status"] == "ok"
    for col in _scalar_columns(table, keys):
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
        for ax, (y, label) in zip(
            axes,
            [("t_converged_1pct", "convergence time (1 %) [s]"), ("theta_err_rel", "|Θc-Θ*|/|Θ*|")],
            strict=True,
        ):
            if y not in table.columns:
                ax.set_visible(False)
                continue
            ax.scatter(table[col][ok], table[y][ok], s=8, label="ok")
            if (~ok).any():
                top = np.nanmax(table[y][ok]) if ok.any() else 0.0
                ax.scatter(
                    table[col][~ok], np.full((~ok).sum(), top), marker="x", c="r", label="not ok"
                )
            ax.set_xlabel(col)
            ax.set_ylabel(label)
            if y == "theta_err_rel":
                ax.set_yscale("log")
        axes[0].legend(loc="best")
        fig.tight_layout()
        name = re.sub(r"[^\w.]+", "_", col)
        path = out / f"sweep_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def summary(table: Any) -> dict[str, Any]:
    """Counts of each kind of status (:func:`~esorl._loops.status.status_kind`: ``"ok"``,
    ``"left X"``, ``"diverged"``, ...), of the converged members, and the spread of the final error
    and convergence time."""
    out: dict[str, Any] = {"members": int(len(table))}
    kinds = table["status"].map(status_kind)
    out["status"] = {str(k): int(v) for k, v in kinds.value_counts().items()}
    if "converged" in table.columns:
        out["converged"] = int(table["converged"].astype(bool).sum())
    for col in ("theta_err_rel", "t_converged_1pct", "J", "u_absmax"):
        if col in table.columns:
            v = table[col].to_numpy(dtype=float)
            v = v[np.isfinite(v)]
            out[col] = (
                {"min": float(v.min()), "median": float(np.median(v)), "max": float(v.max())}
                if v.size
                else None
            )
    out["never_converged"] = (
        int(table["t_converged_1pct"].isna().sum()) if "t_converged_1pct" in table else None
    )
    return out
