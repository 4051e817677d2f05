"""The compiled C step behind :meth:`esorl.Controller.step` (the fast path, about 1000x less
Python than a JAX call per sample).

:func:`library` generates the controller's C code (:mod:`esorl._loops.ccode`, the code of
``esorl export``), compiles it with the system C compiler into a shared library kept in a cache
directory, and loads it with ctypes (:mod:`esorl._loops.ctrl_loader`, the loader that the export
writes too). A later process with the same controller finds the library in the cache and only
loads it (no sympy, no compiler: milliseconds).

The key of a cached library is a SHA-256 digest of the C template, the generator's and the
loader's source, the compiler (path, size and modification time), the expression fields of the
experiment file, every number of the control law (:func:`esorl._base.checkpoint.law_fingerprint`),
the initial state and the settings (law, observer scheme, actuator, sub-steps, frozen weights).

The directory: ``c/`` in the compile cache's directory (:func:`esorl.enable_compile_cache`, next
to the export cache of :mod:`esorl._base.export_cache`) when one is on, else under
:func:`esorl._base.runtime.default_cache_dir`; where neither is writable (or
``ESORL_CACHE_DIR=off``), a temporary directory of this process. Libraries are compiled to a
temporary name and renamed (atomic), so concurrent processes leave one complete file.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from esorl._base import checkpoint as ck
from esorl._base import export_cache
from esorl._base.options import Actuator
from esorl._base.runtime import default_cache_dir
from esorl._config.experiment import _expression_fields
from esorl._core.controller import ControlLaw, ControllerState
from esorl._loops import ccode
from esorl._loops.ctrl_loader import FLAGS, EsorlController, compiler

#: The backends of :class:`esorl.Controller` (``backend=``).
BACKENDS = ("auto", "c", "jax")


class Unavailable(Exception):
    """Why the C step cannot be used (the message says it)."""


@functools.lru_cache(maxsize=1)
def _tempdir() -> Path:
    d = Path(tempfile.mkdtemp(prefix="esorl-c-"))
    atexit.register(shutil.rmtree, d, True)
    return d


def cache_directory() -> Path:
    """Where compiled controllers are kept (module notes)."""
    exp = export_cache.directory()
    if exp is not None:
        base: Path | None = exp.parent
    else:
        jc = getattr(jax.config, "jax_compilation_cache_dir", None)  # enable_compile_cache
        base = Path(jc) if jc else default_cache_dir()
    if base is not None:
        d = base / "c"
        try:
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK):
                return d
        except OSError:
            pass
    return _tempdir()


def _compiler_id(cc: str) -> str:
    st = os.stat(cc)
    return f"{os.path.realpath(cc)}:{st.st_size}:{st.st_mtime_ns}"


def key(
    law: ControlLaw, state0: ControllerState, config: dict[str, Any], settings: dict[str, Any],
    cc: str,
) -> str:  # fmt: skip
    """The cache key of a controller's library (module notes)."""
    h = hashlib.sha256(b"ESORL-C-1\n")
    for p in (ccode.TEMPLATE, Path(ccode.__file__), ccode.LOADER):
        h.update(p.read_bytes())
    h.update(_compiler_id(cc).encode())
    h.update(json.dumps(_expression_fields(config), sort_keys=True, default=str).encode())
    h.update(json.dumps(config.get("constants", {}), sort_keys=True, default=str).encode())
    h.update(ck.law_fingerprint(law).encode())
    h.update(law.learner.law_name.encode())  # the law's numbers: law_fingerprint
    for a in state0:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes() + b";")
    h.update(json.dumps(settings, sort_keys=True, default=repr).encode())
    return h.hexdigest()


def compile_library(source_dir: Path, out: Path, cc: str) -> Path:
    """Compile ``source_dir/esorl_ctrl.c`` into the shared library ``out`` (atomically)."""
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    cmd = [cc, *FLAGS, "-o", str(tmp), str(source_dir / "esorl_ctrl.c"), "-lm"]
    try:
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except subprocess.TimeoutExpired:
            raise Unavailable(f"the C compiler ({cc}) took over 300 s") from None
        if done.returncode != 0:
            raise Unavailable(f"the C compiler failed ({cc}): {done.stderr.strip()[-400:]}")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def library(
    law: ControlLaw, state0: ControllerState, config: dict[str, Any] | None, *, observer: str,
    actuator: Actuator, substeps: int | None, frozen: bool,
) -> EsorlController:  # fmt: skip
    """The compiled C step of this controller, loaded (compiled first unless cached).

    Raises :class:`Unavailable` (no C compiler, no experiment file) or
    :class:`~esorl._loops.ccode.ExportError` (an expression the generator cannot print).
    """
    cc = compiler()
    if cc is None:
        raise Unavailable("no C compiler found (set CC, or install cc, gcc or clang)")
    if config is None:
        raise Unavailable("the control law was not built from an experiment file")
    settings = {
        "observer": observer,
        "actuator": [actuator.u_max, actuator.du_max],
        "substeps": substeps,
        "frozen": bool(frozen),
    }
    d = cache_directory()
    lib = d / f"esorl_{key(law, state0, config, settings, cc)}.so"
    if not lib.is_file():
        gen = ccode.generate(
            law, state0, config, observer=observer, actuator=actuator, substeps=substeps,
            frozen=frozen,
        )  # fmt: skip
        with tempfile.TemporaryDirectory(dir=d) as src:
            ccode.write(gen, Path(src))
            compile_library(Path(src), lib, cc)
    return EsorlController(lib)


def state_vector(s: Any, t: float) -> list[float]:
    """A :class:`~esorl._loops.sampled.StepState` and t as the C state vector (set_state)."""
    c = s.ctrl
    alpha = np.ravel(np.asarray(c.alpha, dtype=float))
    parts = [np.ravel(np.asarray(a, dtype=float)) for a in c[:4]]
    vec = np.concatenate([*parts, alpha[:1] if alpha.size else np.zeros(1)])
    extra = [float(bool(s.active)), float(s.u), float(s.t_gamma), float(s.h_prev), float(t)]
    return [*vec.tolist(), *extra]


def initial_vector(state0: ControllerState, gamma_bound: float) -> list[float]:
    """The C state vector of :func:`esorl._loops.sampled.initial_step_state` at t = 0, in NumPy:
    the eq. (16) indicator on while ‖Γ(0)‖ < ς1, u = 0, no freeze time, no previous sample."""
    G = np.asarray(state0.Gamma, dtype=float)
    active = bool(np.linalg.eigvalsh(0.5 * (G + G.T))[-1] < gamma_bound)
    alpha = np.ravel(np.asarray(state0.alpha, dtype=float))
    parts = [np.ravel(np.asarray(a, dtype=float)) for a in state0[:4]]
    vec = np.concatenate([*parts, alpha[:1] if alpha.size else np.zeros(1)])
    return [*vec.tolist(), float(active), 0.0, float("inf"), 0.0, 0.0]
