"""Checkpoint files: atomic, self-checking NPZ archives of a controller (or a whole sampled loop).

A checkpoint is one ``.npz`` file holding named float/int/bool arrays plus a JSON header
(``__meta__``) with the format version, the esorl version, what was saved (``kind``), the
configuration (the experiment's TOML dict when there is one) and its content digest
(:func:`config_digest`), a fingerprint of the control law and a SHA-256 digest of every array. It
is written to a temporary file in the same directory, flushed to disk and renamed over the target,
so a crash never leaves a half-written checkpoint behind. Anything that does not read back exactly
— a truncated or edited file, a wrong digest, another format, a different control law — raises
:class:`~esorl.CheckpointError`. A file whose digest is valid is still checked for what no
legitimate run writes (:func:`check_controller_state`: a non-finite weight or state, ‖Γ‖ above ς1
of eq. (16), a wrong shape).
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.metadata
import json
import math
import warnings
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import numpy as np

from esorl._base import outputs
from esorl._base.errors import CheckpointError

FORMAT = "esorl-checkpoint"
FORMAT_VERSION = 1

#: The largest checkpoint file :func:`read` opens (bytes): far above any run's (a 20 s sampled loop
#: of Example 1 with every record is a few MB), far below what would exhaust memory.
MAX_BYTES = 2**32


#: The keys :func:`write` puts in every header itself (the rest is the caller's ``meta``).
HEADER_KEYS = ("format", "format_version", "esorl_version", "kind", "sha256")


def esorl_version() -> str:
    """The installed esorl's version (from its metadata: written once, in pyproject.toml)."""
    try:
        return importlib.metadata.version("esorl")
    except importlib.metadata.PackageNotFoundError:  # a source tree that is not installed
        return "0+unknown"


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _canonical(value: Any) -> Any:
    """A JSON-able image of a parsed TOML value (dates as ISO text, tuples as lists)."""
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if isinstance(value, datetime.date | datetime.time):
        return value.isoformat()
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else repr(f)  # 'nan', 'inf', '-inf': no bare JSON tokens
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return _canonical(value.tolist())
    return repr(value)


def config_digest(config: dict[str, Any] | None) -> str | None:
    """SHA-256 of an experiment's parsed configuration: its content, not its file.

    The digest is taken over canonical JSON (sorted keys, no whitespace), so the file's path, its
    layout, comments, key order and whitespace do not change it; any value, key or expression
    does. ``None`` (no configuration: a run built in Python) gives ``None``.
    """
    if config is None:
        return None
    text = json.dumps(_canonical(config), sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode()).hexdigest()


def config_differences(stored: Any, current: Any, prefix: str = "", limit: int = 5) -> list[str]:
    """The keys (``[plant] f``, ``t_final``) whose values differ between two configurations."""
    out: list[str] = []

    def walk(a: Any, b: Any, where: str) -> None:
        if len(out) >= limit:
            return
        if isinstance(a, dict) and isinstance(b, dict):
            for key in sorted(set(a) | set(b), key=str):
                if key not in a or key not in b:
                    side = "this run" if key not in a else "the checkpoint"
                    out.append(f"{_key(where, key)} (only in {side})")
                else:
                    walk(a[key], b[key], f"{where}.{key}" if where else str(key))
                if len(out) >= limit:
                    return
        elif _canonical(a) != _canonical(b):
            out.append(_key(*where.rsplit(".", 1)) if "." in where else where)

    walk(stored, current, prefix)
    return out


def _key(table: str, key: Any) -> str:
    return f"[{table}] {key}" if table else str(key)


def check_controller_state(
    path: str | Path,
    state: dict[str, np.ndarray],
    shapes: dict[str, tuple[int, ...]],
    gamma_bound: float,
    gamma_start: float = 0.0,
) -> None:
    """Invariants of a stored controller state, checked even when the file's digest is valid.

    Parameters
    ----------
    path : path
        The checkpoint (for the message).
    state : dict
        ``xhat``, ``theta_v``, ``theta_c``, ``Gamma`` (and any other array that must be finite).
    shapes : dict
        The expected shape of each array named in it.
    gamma_bound : float
        ς1 of eq. (16): the Γ law stops when ‖Γ‖ reaches it, so no run stores a larger ‖Γ‖.
    gamma_start : float
        ‖Γ(0)‖ of the run (a Γ that starts above ς1 is frozen there from t = 0).

    Raises
    ------
    CheckpointError
        Naming the array and what is wrong (shape, non-finite entries, ‖Γ‖ > ς1).
    """
    for name, want in shapes.items():
        a = state.get(name)
        if a is None:
            raise CheckpointError(f"checkpoint '{path}': missing array '{name}'")
        if tuple(np.shape(a)) != tuple(want):
            raise CheckpointError(
                f"checkpoint '{path}': '{name}' has shape {tuple(np.shape(a))}; "
                f"expected {tuple(want)}"
            )
    for name, a in state.items():
        arr = np.asarray(a)
        if arr.dtype.kind not in "biuf":
            raise CheckpointError(
                f"checkpoint '{path}': '{name}' holds {arr.dtype}; expected numbers"
            )
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise CheckpointError(
                f"checkpoint '{path}': '{name}' holds {int(np.sum(~np.isfinite(arr)))} non-finite "
                "value(s); a run never stores NaN or infinity in its state"
            )
    if "Gamma" in state:
        G = np.asarray(state["Gamma"], dtype=float)
        norm = float(np.linalg.eigvalsh(0.5 * (G + G.T))[-1]) if G.size else 0.0
        limit = max(float(gamma_bound), float(gamma_start)) * (1.0 + 1e-9)
        if norm > limit:
            raise CheckpointError(
                f"checkpoint '{path}': ‖Γ‖ = {norm:.6g} > ς1 = {float(gamma_bound):.6g} "
                "(eq. (16) freezes Γ at ‖Γ‖ = ς1, so no run stores a larger one)"
            )


def law_fingerprint(law: Any) -> str:
    """SHA-256 of everything numeric in a control law (gains, ε, M, grid, R, Q̄) and its shape.

    Functions (f0, g0, φ) cannot be hashed; a checkpoint built from TOML also stores the TOML text,
    which names them.
    """
    leaves = jax.tree_util.tree_leaves(eqx.filter(law, eqx.is_array))
    h = hashlib.sha256()
    lr = law.learner
    h.update(repr((law.n, lr.size, lr.basis.names)).encode())
    for leaf in leaves:
        a = np.ascontiguousarray(np.asarray(leaf, dtype=float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write(path: str | Path, kind: str, arrays: dict[str, Any], meta: dict[str, Any]) -> Path:
    """Write a checkpoint atomically (:func:`esorl._base.outputs.save_npz`: a temporary file in
    the same directory, fsync, rename; the temporary files of killed writers removed)."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint: got '{path}', a directory; expected a file path")
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = {k: np.asarray(v) for k, v in arrays.items()}
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "esorl_version": esorl_version(),
        "kind": kind,
        "sha256": _digest(arr),
        **meta,
    }
    try:
        # NaN/inf tokens allowed: the header must give the configuration back exactly (u_max = inf)
        text = json.dumps(header, allow_nan=True)
    except (TypeError, ValueError) as err:
        msg = f"checkpoint '{path}': metadata is not JSON-serialisable ({err})"
        raise CheckpointError(msg) from None
    arr["__meta__"] = np.frombuffer(text.encode(), dtype=np.uint8)
    return outputs.save_npz(path, arr, compressed=False)


def read(path: str | Path, kind: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read and verify a checkpoint of the given ``kind``; return ``(arrays, header)``."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint: got '{path}'; expected an existing checkpoint file")
    if path.stat().st_size > MAX_BYTES:
        raise CheckpointError(
            f"checkpoint '{path}': {path.stat().st_size} bytes; expected at most {MAX_BYTES} "
            "(not a checkpoint esorl wrote)"
        )
    with path.open("rb") as fh:
        head = fh.read(4)
    if head not in (b"PK\x03\x04", b"PK\x05\x06"):  # the two starts of a zip archive (NPZ)
        raise CheckpointError(
            f"checkpoint '{path}': not an NPZ archive (it starts with {head!r}); expected a file "
            "written by esorl's save()"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as err:  # zip/npy errors of a truncated or edited file
        why = (  # NumPy's own text advises loading the file unsafely: not esorl's advice
            "it holds pickled objects, which esorl never writes: not loaded"
            if "pickle" in str(err)
            else f"{type(err).__name__}: {err}"
        )
        raise CheckpointError(
            f"checkpoint '{path}': cannot be read ({why}); expected a file written by "
            "esorl's save()"
        ) from None
    raw = arrays.pop("__meta__", None)
    if raw is None:
        raise CheckpointError(f"checkpoint '{path}': no esorl header; not an esorl checkpoint")
    try:
        if not (isinstance(raw, np.ndarray) and raw.dtype == np.uint8):
            raise ValueError("the header is not a byte array")
        header = json.loads(raw.tobytes().decode())
        if not isinstance(header, dict):
            raise ValueError("the header is not a JSON object")
    except (ValueError, UnicodeDecodeError) as err:
        raise CheckpointError(f"checkpoint '{path}': corrupted header ({err})") from None
    if any(not isinstance(v, np.ndarray) for v in arrays.values()):
        raise CheckpointError(f"checkpoint '{path}': holds entries that are not arrays")
    if header.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint '{path}': not an esorl checkpoint")
    if header.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint '{path}': format version {header.get('format_version')!r}; "
            f"this esorl reads version {FORMAT_VERSION}"
        )
    if header.get("kind") != kind:
        raise CheckpointError(
            f"checkpoint '{path}': holds a {header.get('kind')!r}; expected a {kind!r} checkpoint"
        )
    if _digest(arrays) != header.get("sha256"):
        raise CheckpointError(
            f"checkpoint '{path}': SHA-256 of the stored arrays does not match its header "
            "(the file was corrupted or edited)"
        )
    if header.get("esorl_version") != esorl_version():
        warnings.warn(
            f"checkpoint '{path}' was written by esorl {header.get('esorl_version')}; "
            f"this is esorl {esorl_version()}",
            stacklevel=3,
        )
    return arrays, header


def check_law(path: str | Path, header: dict[str, Any], law: Any) -> None:
    """Raise :class:`CheckpointError` unless ``law`` is the law the checkpoint was made with."""
    fp = law_fingerprint(law)
    if header.get("law_fingerprint") != fp:
        raise CheckpointError(
            f"checkpoint '{path}': was written for a different control law "
            "(gains, ε, M, grid, cost or basis differ); load it with the law it was saved from"
        )


def need(arrays: dict[str, np.ndarray], path: str | Path, name: str, shape: tuple[int, ...]):
    """Array ``name`` of the checkpoint, checked to have ``shape``."""
    if name not in arrays:
        raise CheckpointError(f"checkpoint '{path}': missing array '{name}'")
    a = arrays[name]
    if tuple(a.shape) != tuple(shape):
        raise CheckpointError(
            f"checkpoint '{path}': '{name}' has shape {tuple(a.shape)}; expected {tuple(shape)}"
        )
    return a
