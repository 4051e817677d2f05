"""Checkpoints of a sampled loop (:mod:`esorl._loops.sampled_loop`): what to write, the file I/O.

A loop checkpoint holds the loop's carry (plant state, controller state, noise state, ...), the
series recorded so far and the count of save intervals done, with the settings of the run (sample
time, noise, actuator, tolerances, the control law's fingerprint), the experiment's TOML, its
content digest (:func:`esorl._base.checkpoint.config_digest`) and the horizon ``t_final``. A resume
checks, in this order, and raises :class:`~esorl.CheckpointError` saying what differs:

1. the experiment: the stored digest against this run's (a checkpoint of another plant, cost or
   initial state never continues under a different name), naming the keys that differ;
2. the horizon: the checkpoint's time ``done · m · h`` must not pass this run's ``t_final`` (a 2 s
   checkpoint cannot give a 1 s run); a longer horizon continues the run;
3. every setting (sample time, save interval, sub-steps, noise, actuator, tolerances, law);
4. shapes of the carry and the records, and the invariants of the state, checked even when the
   file's SHA-256 is valid: finite plant and controller state, ‖Γ‖ <= ς1 (eq. (16)), 0 <= done <=
   the run's save intervals, t_end and t_Γ inside the time done.

so that the resumed run is bit-for-bit the uninterrupted one. The file format (atomic,
self-checking NPZ) is :mod:`esorl._base.checkpoint`'s.
"""

from __future__ import annotations

import math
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
        The checkpoint file, written atomically (needed with ``every``; not a directory).
    every : float, optional
        Write a checkpoint every ``every`` seconds of simulated time (rounded to whole save
        intervals, at most the run's horizon; each interval of that length is one compiled call).
    resume : path, optional
        Continue from this checkpoint (an existing file); the result is bit-for-bit the
        uninterrupted run.
    config : dict, optional
        The experiment's TOML dict, stored in the checkpoints; its digest binds them to it.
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
        if self.path is not None:
            p = Path(self.path)
            if p.is_dir():
                raise V.fail("checkpoint_path", str(p), "a file path, not a directory")
            if p.parent.exists() and not p.parent.is_dir():
                raise V.fail("checkpoint_path", str(p), "a path inside a directory")
        if self.resume is not None and not Path(self.resume).is_file():
            raise CheckpointError(
                f"resume: got '{self.resume}'; expected an existing checkpoint file"
            )
        if self.config is not None and not isinstance(self.config, dict):
            raise V.fail("checkpoint config", type(self.config).__name__, "a TOML dict or None")

    @property
    def digest(self) -> str | None:
        """The content digest of ``config`` (:func:`esorl._base.checkpoint.config_digest`)."""
        return ck.config_digest(self.config)


def _flatten(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    leaves = jax.tree_util.tree_leaves(tree)
    return {f"{prefix}{i}": np.asarray(v) for i, v in enumerate(leaves)}


def _name(config: dict[str, Any] | None) -> str | None:
    name = config.get("name") if isinstance(config, dict) else None
    return name if isinstance(name, str) else None


def save_loop(
    path: str | Path,
    carry: Any,
    done: int,
    records: Any,
    settings: dict[str, Any],
    config: dict[str, Any] | None,
    *,
    t_final: float,
) -> None:
    """Write the loop's ``carry``, the ``records`` so far (leading axis: ``done`` save intervals),
    ``done``, the run's ``settings``, ``config`` (with its digest and name) and horizon ``t_final``
    to ``path`` (atomically)."""
    arrays = {**_flatten("carry.", carry), **_flatten("rec.", records), "done": np.asarray(done)}
    meta = {
        "settings": settings,
        "config": config,
        "experiment": {"digest": ck.config_digest(config), "name": _name(config)},
        "t_final": float(t_final),
    }
    ck.write(path, "loop", arrays, meta)


def _same(a: Any, b: Any) -> bool:
    """Equality of a stored (JSON) setting and this run's (tuples as lists, NaN equal to NaN)."""
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def _check_experiment(path: str | Path, meta: dict[str, Any], config: dict[str, Any] | None):
    info = meta.get("experiment")
    if not isinstance(info, dict) or "digest" not in info:
        raise CheckpointError(
            f"checkpoint '{path}': records no experiment digest (written by an older esorl); "
            "rerun the experiment to write a new checkpoint"
        )
    stored, current = info.get("digest"), ck.config_digest(config)
    if stored == current:
        return
    s_name = info.get("name") or "unnamed"
    c_name = _name(config) or "unnamed"
    if stored is None or current is None:
        which = (
            "this run has no experiment configuration"
            if current is None
            else ("the checkpoint was written by a run with no experiment configuration")
        )
        raise CheckpointError(
            f"checkpoint '{path}': experiment digest differs ({which}); resume with the "
            f"experiment it was written by (checkpoint: '{s_name}')"
        )
    diff = ck.config_differences(meta.get("config"), config)
    keys = f"; differing keys: {', '.join(diff)}" if diff else ""
    raise CheckpointError(
        f"checkpoint '{path}': experiment digest differs: the checkpoint is of experiment "
        f"'{s_name}' ({str(stored)[:12]}), this run is '{c_name}' ({current[:12]}){keys}; "
        "resume with the experiment file it was written by"
    )


def load_loop(
    path: str | Path,
    carry_like: Any,
    record_like: Any,
    settings: dict[str, Any],
    *,
    t_final: float,
    config: dict[str, Any] | None,
    gamma_bound: float,
) -> tuple[Any, int, Any]:
    """Read a checkpoint written by :func:`save_loop`: ``(carry, done, records)``.

    ``carry_like`` (this run's initial carry) and ``record_like`` give the structures, shapes and
    dtypes; ``t_final``, ``config`` and ``gamma_bound`` (ς1 of eq. (16)) are this run's. Raises
    :class:`~esorl.CheckpointError` when the experiment, the horizon or a setting differs, a
    shape is wrong, an invariant of the state fails or the file is incomplete (see the module
    notes).
    """
    arrays, meta = ck.read(path, "loop")
    _check_experiment(path, meta, config)
    stored = meta.get("settings", {})
    if not isinstance(stored, dict):
        raise CheckpointError(f"checkpoint '{path}': its settings are not a table")
    for key, val in settings.items():
        if not _same(stored.get(key), val):
            raise CheckpointError(
                f"checkpoint '{path}': {key} = {stored.get(key)!r} in the checkpoint, "
                f"{val!r} in this run; resume with the settings it was written with"
            )
    h, m = float(settings["sample_time"]), int(settings["m"])
    n_save = int(round(t_final / h)) // m
    done_a = ck.need(arrays, path, "done", ())
    if done_a.dtype.kind not in "iu":
        raise CheckpointError(f"checkpoint '{path}': 'done' holds {done_a.dtype}; expected an int")
    done = int(done_a)
    t_ck = done * m * h
    stored_T = meta.get("t_final")
    if not isinstance(stored_T, int | float) or isinstance(stored_T, bool):
        raise CheckpointError(f"checkpoint '{path}': records no horizon t_final")
    if done < 0 or done > int(round(float(stored_T) / h)) // m:
        raise CheckpointError(
            f"checkpoint '{path}': done = {done} save intervals; expected 0 to the "
            f"{int(round(float(stored_T) / h)) // m} of its t_final = {stored_T:g} s"
        )
    if done > n_save:
        raise CheckpointError(
            f"checkpoint '{path}': t_final differs: the checkpoint is at t = {t_ck:g} s "
            f"(written for t_final = {stored_T:g} s), past this run's t_final = {t_final:g} s; "
            f"resume with t_final >= {t_ck:g} s"
        )
    leaves, tdef = jax.tree_util.tree_flatten(carry_like)
    new = []
    for i, leaf in enumerate(leaves):
        a = ck.need(arrays, path, f"carry.{i}", np.shape(leaf))
        want = np.asarray(leaf).dtype
        if np.asarray(a).dtype.kind != want.kind:
            raise CheckpointError(
                f"checkpoint '{path}': 'carry.{i}' holds {a.dtype}; expected {want}"
            )
        new.append(jnp.asarray(a, dtype=want))
    carry = jax.tree_util.tree_unflatten(tdef, new)
    _check_carry(path, carry, carry_like, gamma_bound, t_ck)
    n_rec = len([k for k in arrays if k.startswith("rec.")])
    rec_leaves_like, rec_tdef = jax.tree_util.tree_flatten(record_like)
    if n_rec != rec_tdef.num_leaves:  # type: ignore[attr-defined]
        raise CheckpointError(f"checkpoint '{path}': series records are incomplete")
    rec_leaves = [arrays[f"rec.{i}"] for i in range(n_rec)]
    for i, (a, like) in enumerate(zip(rec_leaves, rec_leaves_like, strict=True)):
        if np.ndim(a) < 1 or tuple(np.shape(a)[1:]) != tuple(np.shape(like)[1:]):
            raise CheckpointError(
                f"checkpoint '{path}': 'rec.{i}' has shape {tuple(np.shape(a))}; expected "
                f"({done}, {', '.join(map(str, np.shape(like)[1:]))})".replace(", )", ")")
            )
    lengths = {np.shape(a)[0] for a in rec_leaves}
    if lengths != {done}:
        raise CheckpointError(f"checkpoint '{path}': {min(lengths)} records for {done}")
    return carry, done, jax.tree_util.tree_unflatten(rec_tdef, rec_leaves)


def _check_carry(path: str | Path, c: Any, like: Any, gamma_bound: float, t_ck: float) -> None:
    """The invariants of a loop carry (see the module notes)."""
    ctrl = {k: np.asarray(v) for k, v in c.cs.ctrl._asdict().items()}
    state = {
        **ctrl,
        "x": np.asarray(c.x),
        "z": np.asarray(c.z),
        "J": np.asarray(c.J),
        "u_prev": np.asarray(c.cs.u),
        "noise": np.asarray(c.noise),
        "t_end": np.asarray(c.t_end),
    }
    shapes = {k: np.shape(v) for k, v in like.cs.ctrl._asdict().items()}
    G0 = np.asarray(like.cs.ctrl.Gamma, dtype=float)
    g0 = float(np.linalg.eigvalsh(0.5 * (G0 + G0.T))[-1]) if G0.size else 0.0
    ck.check_controller_state(path, state, shapes, gamma_bound, g0)
    t_end, t_gamma = float(c.t_end), float(c.cs.t_gamma)
    tol = 1e-9 * max(1.0, t_ck)
    if not -tol <= t_end <= t_ck + tol:
        raise CheckpointError(
            f"checkpoint '{path}': t_end = {t_end:g} s; expected a time in [0, {t_ck:g}] s"
        )
    if math.isnan(t_gamma) or (math.isfinite(t_gamma) and not -tol <= t_gamma <= t_ck + tol):
        raise CheckpointError(
            f"checkpoint '{path}': t_gamma = {t_gamma:g} s; expected a time in [0, {t_ck:g}] s "
            "or inf (Γ not frozen)"
        )
    if bool(c.alive) and abs(t_end - t_ck) > tol:
        raise CheckpointError(
            f"checkpoint '{path}': the run is alive at t_end = {t_end:g} s but {t_ck:g} s are done"
        )
