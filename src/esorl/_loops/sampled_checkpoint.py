"""Checkpoints of a sampled loop (:mod:`esorl._loops.sampled_loop`): what to write, the file I/O.

A loop checkpoint holds the loop's carry (plant state, controller state, noise state, ...), the
series recorded so far and the count of save intervals done, with the settings of the run (sample
time, noise, actuator, tolerances, the control law's fingerprint) and the experiment's TOML. A
resume checks every setting against the stored one, so that the resumed run is bit-for-bit the
uninterrupted one. The file format (atomic, self-checking NPZ) is :mod:`esorl._base.checkpoint`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from esorl._base import checkpoint as ck
from esorl._base import validate as V
from esorl._base.errors import CheckpointError


@dataclass(frozen=True)
class Checkpointing:
    """When and where a sampled loop writes checkpoints, and where it resumes from.

    Parameters
    ----------
    path : path, optional
        The checkpoint file, written atomically (needed with ``every``).
    every : float, optional
        Write a checkpoint every ``every`` seconds of simulated time (rounded to whole save
        intervals; each interval of that length is one compiled call).
    resume : path, optional
        Continue from this checkpoint; the result is bit-for-bit the uninterrupted run.
    config : dict, optional
        The experiment's TOML dict, stored in the checkpoints.
    """

    path: str | Path | None = None
    every: float | None = None
    resume: str | Path | None = None
    config: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.every is not None:
            object.__setattr__(self, "every", V.positive("checkpoint_every", self.every))
            if self.path is None:
                raise V.fail("checkpoint_path", None, "a file path when checkpoint_every is given")


def _flatten(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    leaves = jax.tree_util.tree_leaves(tree)
    return {f"{prefix}{i}": np.asarray(v) for i, v in enumerate(leaves)}


def save_loop(
    path: str | Path,
    carry: Any,
    done: int,
    records: Any,
    settings: dict[str, Any],
    config: dict[str, Any] | None,
) -> None:
    """Write the loop's ``carry``, the ``records`` so far (leading axis: ``done`` save intervals),
    ``done`` and the run's ``settings`` and ``config`` to ``path`` (atomically)."""
    arrays = {**_flatten("carry.", carry), **_flatten("rec.", records), "done": np.asarray(done)}
    ck.write(path, "loop", arrays, {"settings": settings, "config": config})


def load_loop(
    path: str | Path, carry_like: Any, record_like: Any, settings: dict[str, Any]
) -> tuple[Any, int, Any]:
    """Read a checkpoint written by :func:`save_loop`: ``(carry, done, records)``.

    ``carry_like`` and ``record_like`` give the structures (and the carry's shapes and dtypes);
    raises :class:`~esorl.CheckpointError` when a setting differs from ``settings`` or the file
    is incomplete.
    """
    arrays, meta = ck.read(path, "loop")
    stored = meta.get("settings", {})
    for key, val in settings.items():
        if stored.get(key) != (list(val) if isinstance(val, tuple) else val):
            raise CheckpointError(
                f"checkpoint '{path}': {key} = {stored.get(key)!r} in the checkpoint, "
                f"{val!r} in this run; resume with the settings it was written with"
            )
    leaves, tdef = jax.tree_util.tree_flatten(carry_like)
    new = []
    for i, leaf in enumerate(leaves):
        a = ck.need(arrays, path, f"carry.{i}", np.shape(leaf))
        new.append(jnp.asarray(a, dtype=jnp.asarray(leaf).dtype))
    carry = jax.tree_util.tree_unflatten(tdef, new)
    done = int(ck.need(arrays, path, "done", ()))
    n_rec = len([k for k in arrays if k.startswith("rec.")])
    rec_tdef = jax.tree_util.tree_structure(record_like)
    if n_rec != rec_tdef.num_leaves:  # type: ignore[attr-defined]
        raise CheckpointError(f"checkpoint '{path}': series records are incomplete")
    rec_leaves = [arrays[f"rec.{i}"] for i in range(n_rec)]
    lengths = {np.shape(a)[0] if np.ndim(a) else 0 for a in rec_leaves}
    if lengths != {done}:
        raise CheckpointError(f"checkpoint '{path}': {min(lengths)} records for {done}")
    return carry, done, jax.tree_util.tree_unflatten(rec_tdef, rec_leaves)
