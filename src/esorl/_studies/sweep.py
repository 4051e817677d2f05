"""Parameter sweeps and Monte Carlo studies over an experiment (``esorl sweep``).

A sweep spec names keys of the experiment's TOML (``learning.lambda_v2``, ``initial.x``,
``learning.grid.points``, ...) and their values: a list (the Cartesian product of all lists is
taken) or a distribution (``uniform(lo, hi)``, ``normal(mean, std)``) drawn ``samples`` times for
every combination. Keys that only change array values (:data:`esorl._studies.batch.KEYS`) vary
inside one
compiled batch; keys that change shapes or expressions (the grid size, the basis, the solver) define
groups, one compiled program per group. Groups are split into member chunks; locally the chunks of
a group run one after another, with Ray every chunk is a task on the cluster's workers (a chunk
whose worker dies runs again; its rows are counted once). Only the per-member summary is kept
(:func:`esorl._studies.batch.simulate_summary`) and streamed to ``sweep.parquet`` as chunks
finish.
"""

from __future__ import annotations

import copy
import itertools
import json
import os
import re
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from esorl._base import outputs
from esorl._base import validate as V
from esorl._base.options import Dist, SweepSpec, check_whole
from esorl._config.load import load_experiment
from esorl._loops.result import dumps_strict
from esorl._loops.status import status_kind
from esorl._studies.batch import KEYS as BATCH_KEYS
from esorl._studies.batch import member_sizes, simulate_summary
from esorl._studies.cluster import ray_connect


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


def _group_size(group: Group) -> int:
    return len(next(iter(group.members.values())))


@dataclass(frozen=True)
class Chunk:
    """Members ``lo..hi-1`` of group ``group`` (one task); ``first``: their first global index."""

    group: int
    lo: int
    hi: int
    first: int

    @property
    def size(self) -> int:
        return self.hi - self.lo


def chunks(groups: list[Group], size: int) -> list[Chunk]:
    """Split every group into chunks of at most ``size`` members (the last ones padded by the
    batch to the same shape, so one compiled program serves every chunk of a group)."""
    size = check_whole("chunk_members", size)
    out, first = [], 0
    for gi, g in enumerate(groups):
        B = _group_size(g)
        for lo in range(0, B, size):
            out.append(Chunk(gi, lo, min(lo + size, B), first + lo))
        first += B
    return out


def run_group(
    group: Group,
    spec: SweepSpec,
    lo: int = 0,
    hi: int | None = None,
    block: int = 1024,
    progress: Callable[[int, int], None] | None = None,
) -> Any:
    """Run members ``lo..hi-1`` of one group (summary only, :func:`~esorl._studies.batch.
    simulate_summary`); returns their table (pandas DataFrame) with the group columns."""
    exp = load_experiment(group.config)
    hi = _group_size(group) if hi is None else hi
    members = {k: np.asarray(v)[lo:hi] for k, v in group.members.items()}
    b = simulate_summary(
        exp, members, t_final=spec.t_final, save_dt=spec.save_dt, devices=spec.devices,
        block=block, progress=progress,
    )  # fmt: skip
    tab = b.table()
    for i, (k, v) in enumerate(group.values.items()):
        tab.insert(i, k, [v if np.ndim(v) == 0 else json.dumps(v)] * len(tab))
    tab["wall_batch_s"] = b.wall_s
    return tab


def _run_chunk(group: Group, spec: SweepSpec, chunk: Chunk, cache: str | None) -> Any:
    """One Ray task: a chunk's table, with the node that ran it (``node`` column)."""
    if cache:
        from esorl._base.runtime import enable_compile_cache

        enable_compile_cache(cache)
    tab = run_group(group, spec, chunk.lo, chunk.hi, block=chunk.size)
    try:
        import ray

        tab["node"] = ray.get_runtime_context().get_node_id()
    except Exception:  # pragma: no cover - outside a Ray worker
        tab["node"] = ""
    return tab


def _lost(group: Group, chunk: Chunk, err: BaseException) -> Any:
    """Rows for a chunk whose every attempt failed: nothing is dropped silently."""
    import pandas as pd

    cols: dict[str, Any] = {k: [v if np.ndim(v) == 0 else json.dumps(v)] * chunk.size
                            for k, v in group.values.items()}  # fmt: skip
    for key, v in group.members.items():
        v = np.asarray(v)[chunk.lo : chunk.hi]
        if v.ndim == 1:
            cols[key] = v
        else:
            for j in range(v.shape[1]):
                cols[f"{key}[{j}]"] = v[:, j]
    msg = f"not run: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
    cols["status"] = [msg] * chunk.size
    cols["converged"] = [False] * chunk.size
    return pd.DataFrame(cols)


def _ray_run(
    groups: list[Group],
    spec: SweepSpec,
    parts: list[Chunk],
    on_done: Callable[[int, Any], None],
    address: str | None = None,
    retries: int = 3,
) -> dict[str, Any]:
    """Every chunk as a Ray task on the cluster at ``address`` (default: ``$RAY_ADDRESS``, else
    the cluster last started on this machine, else a new local one); a chunk whose worker died is
    run again (Ray's ``max_retries``, then up to ``retries`` resubmissions by this driver)."""
    import os

    import jax

    ray = ray_connect(address)
    cache = getattr(jax.config, "jax_compilation_cache_dir", None) or None
    env = {"EQX_ON_ERROR": os.environ.get("EQX_ON_ERROR", "nan")}
    task = ray.remote(_run_chunk).options(
        max_retries=retries, retry_exceptions=False, runtime_env={"env_vars": env}
    )
    gref = [ray.put(g) for g in groups]
    pending = {task.remote(gref[c.group], spec, c, cache): (i, 0) for i, c in enumerate(parts)}
    stats: dict[str, Any] = {"resubmitted": 0, "lost_chunks": 0}
    stats["cluster_cpus"] = ray.cluster_resources().get("CPU")
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            i, attempt = pending.pop(ref)
            try:
                tab = ray.get(ref)
            except (ray.exceptions.RayError, OSError) as err:
                if attempt < retries and not isinstance(err, ray.exceptions.RayTaskError):
                    stats["resubmitted"] += 1
                    c = parts[i]
                    pending[task.remote(gref[c.group], spec, c, cache)] = (i, attempt + 1)
                    continue
                stats["lost_chunks"] += 1
                tab = _lost(groups[parts[i].group], parts[i], err)
            on_done(i, tab)
    return stats


def run_sweep(
    base: Mapping[str, Any],
    spec: SweepSpec,
    out: str | Path | None = None,
    progress: Callable[[int, int, int], None] | None = None,
    plots: bool = True,
    address: str | None = None,
    chunk_members: int | None = None,
):
    """Run a sweep; write ``sweep.csv`` and ``sweep.parquet`` (streamed, one row group per member
    chunk as it finishes) and plots into ``out``.

    Parameters
    ----------
    base : mapping
        The parsed experiment TOML (``Experiment.config``).
    spec : SweepSpec
        What varies.
    out : path, optional
        Output directory.
    progress : callable, optional
        ``progress(chunks_done, members_done, members_total)``, called after each member chunk.
    address : str, optional
        Ray cluster to join (``backend = "ray"``; default ``$RAY_ADDRESS``, else the cluster last
        started on this machine, else a new local one).
    chunk_members : int, optional
        Members per task / per compiled call (default: local 1024; Ray: every group split into
        about 4 chunks per CPU of the cluster, at most 1024 members each).

    Returns
    -------
    pandas.DataFrame
        One row per member (``member``: its index in the plan): the varied values, status, final
        Θc error, convergence time (1 %), cost J, max |u|, ...
    """
    import pandas as pd

    if chunk_members is not None:
        chunk_members = check_whole("chunk_members", chunk_members)
    t0 = time.perf_counter()
    groups = plan(base, spec)
    total = sum(_group_size(g) for g in groups)
    d = None if out is None else Path(out)
    if d is not None:
        d.mkdir(parents=True, exist_ok=True)
    stream = _Stream(None if d is None else d / "sweep.parquet")
    tables: dict[int, Any] = {}
    count = [0, 0]

    def done(i: int, tab: Any, first: int, blocks: int = 1, report: bool = True) -> None:
        tab.insert(0, "member", np.arange(first, first + len(tab)))
        tables[i] = tab
        stream.write(tab)
        count[0] += blocks
        count[1] += len(tab)
        if report and progress is not None:
            progress(count[0], count[1], total)

    stats: dict[str, Any] = {}
    if spec.backend != "ray":  # the XLA devices a local study splits its members over
        import jax

        stats["devices"] = len(jax.devices()) if spec.devices is None else spec.devices
    try:
        if spec.backend == "ray":
            if chunk_members is None:
                cpus = _ray_cpus(address)
                largest = max(_group_size(g) for g in groups)
                chunk_members = max(1, min(1024, -(-largest // (4 * cpus))))
            parts = chunks(groups, chunk_members)
            stats = _ray_run(groups, spec, parts, lambda i, t: done(i, t, parts[i].first),
                             address=address)  # fmt: skip
        else:
            parts = chunks(groups, 1 << 62)  # one per group: its blocks report progress
            block = 1024 if chunk_members is None else int(chunk_members)
            for i, c in enumerate(parts):
                g = groups[c.group]
                blocks: list[int] = []

                def part(n: int, _B: int, c: Chunk = c, blocks: list[int] = blocks) -> None:
                    if progress is not None:
                        progress(count[0] + len(blocks) + 1, count[1] + n, total)
                    blocks.append(n)

                tab = run_group(g, spec, block=block, progress=part)
                done(i, tab, c.first, blocks=len(blocks), report=False)
    except BaseException:
        stream.close(complete=False)  # no partial sweep.parquet is left
        raise
    stream.close()
    table = pd.concat([tables[i] for i in sorted(tables)], ignore_index=True)
    table = table.sort_values("member", kind="stable", ignore_index=True)
    if d is not None:
        with outputs.replacing(d / "sweep.csv") as tmp:
            table.to_csv(tmp, index=False)
        if not stream.ok:  # the chunks' columns differed: written whole instead
            try:
                with outputs.replacing(d / "sweep.parquet") as tmp:
                    table.to_parquet(tmp, index=False)
            except ImportError:
                pass
        meta = {
            "vary": {k: (str(v) if isinstance(v, Dist) else v) for k, v in spec.vary.items()},
            "samples": spec.samples,
            "seed": spec.seed,
            "backend": spec.backend,
            "groups": len(groups),
            "chunks": len(parts),
            "members": total,
            "wall_s": time.perf_counter() - t0,
            **stats,
        }
        outputs.write_text(d / "sweep.json", dumps_strict(meta, indent=2))
        if plots:
            sweep_plots(table, list(spec.vary), d)
    return table


def _ray_cpus(address: str | None) -> int:
    ray = ray_connect(address)
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


class _Stream:
    """``sweep.parquet`` written one row group per finished chunk (pyarrow), so that the rows of
    a long sweep are on disk as they come; ``ok`` False when pyarrow is missing or a chunk's
    columns do not fit the first chunk's (the file is then written whole at the end)."""

    def __init__(self, path: Path | None) -> None:
        self.path, self.ok = path, path is not None
        self.writer: Any = None
        self.tmp: Path | None = None  # written under a temporary name, renamed when complete
        if path is not None:
            try:
                import pyarrow  # noqa: F401
            except ImportError:
                self.ok = False

    def write(self, tab: Any) -> None:
        if not self.ok or self.path is None:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            t = pa.Table.from_pandas(tab, preserve_index=False)
            if self.writer is None:
                self.tmp = outputs.temporary(self.path)
                self.writer = pq.ParquetWriter(str(self.tmp), t.schema)
            self.writer.write_table(t.select(self.writer.schema.names).cast(self.writer.schema))
        except (pa.ArrowInvalid, pa.ArrowTypeError, KeyError, ValueError):
            self.close(complete=False)
            self.ok = False

    def close(self, complete: bool = True) -> None:
        """Close the file; renamed into place when ``complete``, else removed."""
        if self.writer is not None:
            try:
                self.writer.close()
            finally:
                self.writer = None
        tmp, self.tmp = self.tmp, None
        if tmp is None or self.path is None:
            return
        if complete and self.ok:
            with outputs.replacing(self.path) as target:
                os.replace(tmp, target)  # (synced and renamed over the path by replacing)
        else:
            tmp.unlink(missing_ok=True)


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
        outputs.save_figure(fig, path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def summary(table: Any) -> dict[str, Any]:
    """Counts of each kind of status (the ``failure_kinds`` column, :class:`~esorl._loops.
    verdicts.Kind`: ``"ok"``, ``"left X"``, ``"diverged"``, ...; of a table without it, read from
    the status, :func:`~esorl._loops.status.status_kind`), of the converged members (the run
    worked), and the spread of the final error and convergence time."""
    out: dict[str, Any] = {"members": int(len(table))}
    if "failure_kinds" in table.columns:
        kinds = table["failure_kinds"]
    else:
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
