"""A disk cache of traced and lowered functions (``jax.export``), so a fresh process skips tracing.

JAX's persistent compile cache (:func:`esorl._base.runtime.enable_compile_cache`) stores XLA's
executables, but a fresh process still traces and lowers every function before it can look one up:
for Example 1 that is most of a warm ``esorl run`` (the solve, its monitors and its checks), and
all but a few milliseconds of the first :meth:`esorl.Controller.step`. :func:`cached_jit` is
``equinox.filter_jit`` plus a second cache level: the function's lowered StableHLO, serialised
with the public ``jax.export`` API (``export``, ``Exported.serialize``, ``jax.export.deserialize``,
``Exported.call``), stored under a key of everything the trace depends on. A later process with
the same key deserialises it (milliseconds), lowers the call of it and compiles it (XLA's
compile, or the executable from the persistent compile cache).

The key (:func:`entry_key`) is a SHA-256 digest of

* the function (module and qualified name) and esorl's source code (every ``.py`` file of the
  package: a changed esorl misses);
* the versions of Python, jax, jaxlib, equinox, diffrax, optimistix, lineax, numpy and sympy,
  JAX's backend, its devices, ``XLA_FLAGS``, equinox's check mode and the JAX settings that
  change a trace (x64, matmul precision, ...);
* the arguments: the shape, dtype and weak type of each array (the traced inputs, as
  ``filter_jit`` traces them), and its split where it is split over several devices, and a
  fingerprint of everything else, which ``filter_jit`` bakes into
  the trace as constants: the pytree structure (node types and their static data), Python
  numbers and strings, NumPy values, and functions by their code: bytecode, constants, names,
  defaults and closure cells, recursively (so two experiments whose expressions differ only in a
  number get different keys). An object it cannot fingerprint makes the call uncacheable: it is
  traced as by ``filter_jit``, never guessed.

Both paths, the one that writes an entry and the one that reads it, run the very same compiled
program (the deserialised export), so a cache hit gives bitwise the results of the run that wrote
it; ``tests/test_export_cache.py`` also checks them against ``filter_jit`` itself.

The compiled program too. Lowering the call of an export and finding its executable in the
compile cache still cost 40-100 ms a program (28 of them in ``esorl check`` of Example 1: 2.6 s
at load 4). So an entry of a one-device program also keeps its compiled executable
(``jax.experimental.serialize_executable``: ``serialize``, ``deserialize_and_load``), and a later
process loads that (about 20 ms) and neither lowers nor compiles: the very executable the writer
ran, so the same numbers bit for bit. Two rules keep it sound. XLA's CPU executable that was
itself read from the compile cache serialises without its machine code (jaxlib 0.10; it fails
or crashes when run), so only a program compiled afresh is stored: JAX's ``jax.monitoring``
events tell (:func:`_compiled_afresh`; no event, nothing stored), and the program is named
after its key (``cached_<function>_<key>``), so a new entry's program is not in the compile
cache already. And JAX sets up its LAPACK kernels when it first lowers a call of one, which a
loaded executable skips: :func:`_custom_calls_ready` does it first for an executable that
makes custom calls. An executable that does not load (another CPU, a changed XLA) is compiled
from the export, as before.

Values. :func:`cached_array` and :func:`cached_json` keep arrays and JSON results computed
from their inputs in entries of the same kind (signed, keyed by the inputs, esorl's source and
the libraries' versions): ``esorl check`` reads its Sobol validation points
(:func:`esorl._core.points.sobol`) and the k_g optimisation of A3
(:func:`esorl._experiments.gain_ratio.control_gain_ratio`) from them, so a warm check imports
neither ``scipy.stats`` nor ``scipy.optimize``.

Safety. An entry is one file ``<key>.esx``: a header with the key and the HMAC of the payload
(:mod:`esorl._base.signing`: a per-user key kept outside the cache, so that whoever can write
the folder cannot forge one), then the payload (the serialised export, the output's pytree
structure, pickled, and the compiled executable, pickled, or empty). A file whose header, key
or HMAC does not match (truncated, corrupt, edited, another format, written with another key) is
ignored (one warning per process) before anything in it is unpickled or deserialised, and the
function traced as if there were no entry, then the file is replaced. A folder that others
can write to is not used (:func:`set_directory`). Files are
written to a temporary file in the same directory and renamed (atomic on POSIX,
:mod:`esorl._base.outputs`), so concurrent writers leave one complete entry.

A function that ``jax.export`` cannot express (a host callback,
e.g. equinox's checks under ``EQX_ON_ERROR=raise``; a custom call JAX does not guarantee stable)
is traced as by ``filter_jit`` (the one process that finds out traces it twice), and a marker
``<key>.none`` keeps later processes from trying again. equinox's check mode is part of the key: in
its default mode (``raise``) a function with a check holds a host callback and is not exportable
(the solves; the ``esorl`` command runs them with ``EQX_ON_ERROR=nan``, :mod:`esorl_cli`), one
without any (the sampled controller's step) is exported in every mode.

Several devices. A function traced over K devices (a batch split over them by ``shard_map``,
:func:`esorl._studies.batch.simulate_summary`) is exported with its inputs' split (arrays
committed to a ``NamedSharding``; the split is part of the key) and called with it: JAX calls
such an export only in a K-device context. One whose inputs are not split over the devices is
marked and traced.

Switches: the cache is on where the persistent compile cache is (:func:`enable_compile_cache`
calls :func:`set_directory` with ``<compile cache>/export``; the ``esorl`` command does it by
default), so ``--no-cache`` and ``ESORL_CACHE_DIR=off`` switch both off; ``ESORL_EXPORT_CACHE=0``
switches off only this one. At most :data:`MAX_BYTES` are kept (the oldest entries go first).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import hashlib
import importlib.metadata
import io
import json
import os
import pickle
import sys
import threading
import types
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from esorl._base import outputs, signing

#: The format of an entry file; part of every key.
FORMAT = b"ESORL-EXPORT-3\n"  # 2: entries carry an HMAC (esorl._base.signing); 3: the executable
#: The entries kept in the cache directory (bytes); beyond it the least recently written go.
MAX_BYTES = 256 * 2**20
#: The libraries whose versions are in every key (SciPy: JAX's CPU LAPACK kernels are SciPy's, and
#: the cached values of :func:`cached_array` and :func:`cached_json` are computed by it).
_PACKAGES = (
    "jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "numpy", "scipy", "sympy",
)  # fmt: skip

_state: dict[str, Any] = {"dir": None, "warned": False}
_lock = threading.Lock()


def set_directory(path: str | Path | None) -> Path | None:
    """Use ``path`` for the export cache (``None``: off). Returns the directory in use.

    Called by :func:`esorl._base.runtime.enable_compile_cache` with ``<compile cache>/export``.
    ``ESORL_EXPORT_CACHE=0`` keeps it off whatever the path.
    """
    if path is None or os.environ.get("ESORL_EXPORT_CACHE", "1") == "0":
        _state["dir"] = None
        return None
    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError:  # read-only: run without the cache rather than fail
        _state["dir"] = None
        return None
    if signing.key() is None or not signing.usable_folder(d, "export cache folder"):
        _state["dir"] = None  # no key to sign with (warned), or others can write the folder
        return None
    _state["dir"] = d
    return d


def directory() -> Path | None:
    """The export cache's directory, ``None`` when it is off (now, for this process)."""
    d = _state["dir"]
    if d is None or os.environ.get("ESORL_EXPORT_CACHE", "1") == "0":
        return None
    return d


# ---------------------------------------------------------------------------------------------
# the key


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 of esorl's source: every ``.py`` file of the package, by relative path."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def _versions() -> str:
    out = [sys.version]
    for name in _PACKAGES:
        try:
            out.append(f"{name}={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            out.append(f"{name}=?")
    return ";".join(out)


@functools.lru_cache(maxsize=1)
def host_cpu() -> str:
    """The host's CPU as XLA compiles for it: the architecture and, on Linux, the model name and
    the instruction-set flags of ``/proc/cpuinfo`` (hashed). Part of every entry's key, because
    an entry keeps its compiled executable, machine code for this CPU: a cache folder shared by
    machines of different CPUs (a home folder on a cluster, Ray's nodes) keeps one entry per CPU
    model instead of handing one machine another's code (which need not fail cleanly)."""
    import platform

    parts = [platform.machine(), platform.processor()]
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            seen: set[str] = set()
            for line in fh:
                name, _, value = line.partition(":")
                name = name.strip()
                if name in ("model name", "flags", "Features", "CPU part") and name not in seen:
                    seen.add(name)
                    parts.append(f"{name}={value.strip()}")
    except OSError:  # not Linux: the architecture and processor name above
        pass
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def _environment() -> str:
    """The process's settings that change a trace or its compile: backend, devices, flags, and
    the host's CPU (:func:`host_cpu`)."""
    import jax

    devs = jax.devices()
    cfg = [
        f"{name}={getattr(jax.config, name, None)!r}"
        for name in (
            "jax_enable_x64",
            "jax_default_matmul_precision",
            "jax_numpy_rank_promotion",
            "jax_numpy_dtype_promotion",
            "jax_default_prng_impl",
            "jax_threefry_partitionable",
            "jax_enable_checks",
            "jax_debug_nans",
            "jax_disable_jit",
        )
    ]
    return ";".join(
        [
            _versions(),
            jax.default_backend(),
            f"{len(devs)}x{devs[0].device_kind}",
            host_cpu(),
            os.environ.get("XLA_FLAGS", ""),
            os.environ.get("EQX_ON_ERROR", "raise"),
            *cfg,
        ]
    )


class Unkeyable(Exception):
    """An object whose effect on a trace :func:`fingerprint` cannot capture."""


_SIMPLE = (type(None), bool, int, float, complex, str, bytes, type(Ellipsis))


def fingerprint(obj: Any) -> str:
    """A digest of ``obj`` as far as it can change a trace (raises :class:`Unkeyable`)."""
    h = hashlib.sha256()
    _fp(obj, h, {})
    return h.hexdigest()


def _name(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(type(obj)))}"


def _fp(obj: Any, h: Any, seen: dict[int, int]) -> None:  # noqa: C901 (one case per kind)
    t = type(obj)
    if t in _SIMPLE:
        h.update(f"{t.__name__}:{obj!r};".encode())
        return
    if id(obj) in seen:  # a cycle or a shared object: its first position
        h.update(f"ref{seen[id(obj)]};".encode())
        return
    seen[id(obj)] = len(seen)
    if isinstance(obj, enum.Enum):
        h.update(f"enum:{_name(t)}.{obj.name};".encode())
    elif t in (tuple, list, set, frozenset) or (isinstance(obj, tuple) and hasattr(t, "_fields")):
        h.update(f"{_name(t)}[{len(obj)}".encode())
        items = sorted(obj, key=repr) if isinstance(obj, (set, frozenset)) else obj
        for v in items:
            _fp(v, h, seen)
        h.update(b"]")
    elif t is dict or isinstance(obj, dict):
        h.update(f"{_name(t)}{{{len(obj)}".encode())
        for k in sorted(obj, key=repr):
            _fp(k, h, seen)
            _fp(obj[k], h, seen)
        h.update(b"}")
    elif isinstance(obj, (np.ndarray, np.generic)):
        a = np.asarray(obj)
        h.update(f"np:{a.dtype.str}:{a.shape};".encode())
        h.update(np.ascontiguousarray(a).tobytes() if a.dtype != object else b"object")
        if a.dtype == object:
            raise Unkeyable("an object array")
    elif isinstance(obj, np.dtype):
        h.update(f"dtype:{obj.str};".encode())
    elif isinstance(obj, types.FunctionType):
        h.update(f"fn:{_name(obj)};".encode())
        _fp_code(obj.__code__, h, seen)
        _fp(obj.__defaults__, h, seen)
        _fp(obj.__kwdefaults__, h, seen)
        for cell in obj.__closure__ or ():
            try:
                value = cell.cell_contents
            except ValueError:  # an empty cell
                h.update(b"empty;")
                continue
            _fp(value, h, seen)
        g = obj.__globals__
        for name in obj.__code__.co_names:  # the globals it reads: by name, simple ones by value
            if name in g:
                v = g[name]
                h.update(f"g:{name}=".encode())
                if type(v) in _SIMPLE:
                    _fp(v, h, seen)
                else:
                    h.update(f"{_name(v) if callable(v) else _name(type(v))};".encode())
    elif isinstance(obj, functools.partial):
        h.update(b"partial;")
        _fp(obj.func, h, seen)
        _fp(obj.args, h, seen)
        _fp(obj.keywords, h, seen)
    elif isinstance(obj, types.MethodType):
        h.update(b"method;")
        _fp(obj.__func__, h, seen)
        _fp(obj.__self__, h, seen)
    elif isinstance(obj, (type, types.ModuleType, types.BuiltinFunctionType, np.ufunc)):
        h.update(f"named:{_name(obj) if not isinstance(obj, np.ufunc) else obj.__name__};".encode())
    elif dataclasses.is_dataclass(obj):  # equinox modules and esorl's records
        h.update(f"dc:{_name(t)};".encode())
        for f in dataclasses.fields(obj):
            h.update(f"{f.name}=".encode())
            _fp(getattr(obj, f.name, None), h, seen)
    elif hasattr(obj, "__wrapped__") and callable(obj):  # jitted functions and other wrappers
        h.update(f"wrapped:{_name(t)};".encode())
        _fp(obj.__wrapped__, h, seen)
    elif hasattr(obj, "shape") and hasattr(obj, "dtype"):  # a JAX array held as a constant
        a = np.asarray(obj)
        h.update(f"arr:{a.dtype.str}:{a.shape};".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    elif not getattr(obj, "__dict__", None) and not getattr(t, "__slots__", None):
        h.update(f"stateless:{_name(t)};".encode())  # a sentinel (equinox's MISSING, ...)
    elif hasattr(obj, "__dict__") and not callable(obj):
        h.update(f"obj:{_name(t)};".encode())
        _fp(vars(obj), h, seen)
    else:
        raise Unkeyable(f"{_name(t)}")


def _fp_code(code: types.CodeType, h: Any, seen: dict[int, int]) -> None:
    h.update(code.co_code)
    h.update(repr((code.co_names, code.co_varnames, code.co_freevars, code.co_cellvars)).encode())
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            _fp_code(c, h, seen)
        else:
            _fp(c, h, seen)


def _fp_tree(treedef: Any, h: Any, seen: dict[int, int]) -> None:
    """The pytree structure: node types and their static data, by :func:`_fp`."""
    if treedef.num_nodes == 1 and treedef.num_leaves == 1:
        h.update(b"*")
        return
    node = treedef.node_data()
    if node is None:  # a leaf
        h.update(b"*")
        return
    kind, aux = node
    h.update(f"({_name(kind)}:".encode())
    _fp(aux, h, seen)
    for child in treedef.children():
        _fp_tree(child, h, seen)
    h.update(b")")


def _aval(x: Any) -> tuple[tuple[int, ...], str, bool]:
    weak = bool(getattr(getattr(x, "aval", None), "weak_type", False))
    return tuple(np.shape(x)), np.dtype(x.dtype).str, weak


def _traced_as(x: Any) -> tuple[Any, ...]:
    """What a traced input's entry depends on: :func:`_aval`, and the split of an array over
    several devices (the export records it and is called with it: :func:`_shardings`)."""
    return (*_aval(x), repr(x.sharding) if _many(x) else None)


def entry_key(fn: Callable[..., Any], treedef: Any, leaves: list[Any], dyn: list[bool]) -> str:
    """The digest an entry of ``fn`` on these arguments is stored under (see the module notes).

    Raises :class:`Unkeyable` for arguments it cannot fingerprint."""
    h = hashlib.sha256(FORMAT)
    h.update(f"{_name(fn)};{source_digest()};{_environment()};".encode())
    seen: dict[int, int] = {}
    _fp(fn, h, seen)  # its code too (a function outside esorl's source)
    _fp_tree(treedef, h, seen)
    for leaf, is_dyn in zip(leaves, dyn, strict=True):
        if is_dyn:
            h.update(repr(_traced_as(leaf)).encode())
        else:
            h.update(b"static:")
            _fp(leaf, h, seen)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# entries on disk


def _warn_once(message: str) -> None:
    if not _state["warned"]:
        _state["warned"] = True
        warnings.warn(message, stacklevel=3)


def _read(d: Path, key: str) -> tuple[bytes, bytes, bytes] | str | None:
    """The entry ``key``: ``(serialised export, pickled output structure, compiled executable)``
    (the last ``b""`` when the entry has none), ``"none"`` for a function marked not exportable,
    ``None`` when there is no valid entry."""
    if (d / f"{key}.none").exists():
        return "none"
    path = d / f"{key}.esx"
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    try:
        if not blob.startswith(FORMAT):
            raise ValueError("not an esorl export entry")
        rest = blob[len(FORMAT) :]
        line, _, payload = rest.partition(b"\n")
        head = json.loads(line)
        n, m = int(head["n_export"]), int(head["n_tree"])
        if head["key"] != key or len(payload) != n + m + int(head["n_exec"]):
            raise ValueError("not the entry of its key, or truncated")
        if not signing.verify(head["hmac"], FORMAT, key.encode(), payload):
            raise ValueError("its HMAC does not verify: damaged, edited or not written by esorl")
        return payload[:n], payload[n : n + m], payload[n + m :]
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as err:
        _warn_once(f"esorl's export cache: ignoring the unreadable entry {path} ({err}); tracing")
        return None


def _write_atomic(path: Path, data: bytes) -> None:
    outputs.write_bytes(path, data)  # temporary name, fsync, rename (an OSError on failure)


def _write(
    d: Path, key: str, exported: bytes, tree: bytes, name: str, executable: bytes = b""
) -> None:
    payload = exported + tree + executable
    tag = signing.sign(FORMAT, key.encode(), payload)
    if tag is None:  # no key: nothing is stored that could not be verified
        return
    head = {
        "key": key,
        "function": name,
        "hmac": tag,
        "n_export": len(exported),
        "n_tree": len(tree),
        "n_exec": len(executable),
    }
    try:
        _write_atomic(d / f"{key}.esx", FORMAT + json.dumps(head).encode() + b"\n" + payload)
        _evict(d)
    except OSError:  # a full or read-only disk: the run goes on without storing
        pass


def _mark_not_exportable(d: Path, key: str, reason: str) -> None:
    try:
        _write_atomic(d / f"{key}.none", reason.encode("utf-8", "replace")[:2000])
    except OSError:
        pass


def _evict(d: Path) -> None:
    files = []
    for p in d.glob("*.esx"):
        try:
            st = p.stat()
        except OSError:
            continue
        files.append((st.st_mtime, st.st_size, p))
    total = sum(f[1] for f in files)
    for _, size, p in sorted(files):
        if total <= MAX_BYTES:
            break
        try:
            p.unlink()
            total -= size
        except OSError:
            pass


# ---------------------------------------------------------------------------------------------
# the wrapper


class _Compiled:
    """A compiled export, called on the full arguments of the wrapped function."""

    def __init__(self, run: Callable[..., Any], dyn: list[bool], out_tree: Any) -> None:
        self._run, self._dyn, self._out_tree = run, dyn, out_tree

    def __call__(self, *args: Any) -> Any:
        import jax

        leaves = jax.tree_util.tree_leaves(args)
        out = self._run(*[x for x, d in zip(leaves, self._dyn, strict=True) if d])
        return jax.tree_util.tree_unflatten(self._out_tree, out)


class _Lowered:
    """What :meth:`CachedJit.lower` returns: ``compile()`` gives the callable."""

    def __init__(self, compile_fn: Callable[[], Any]) -> None:
        self._compile = compile_fn

    def compile(self) -> Any:
        return self._compile()


class CachedJit:
    """``equinox.filter_jit(fn)`` whose trace is kept on disk by ``jax.export`` (module notes).

    Called (or lowered and compiled) as the ``filter_jit`` function. While the cache is off
    (:func:`directory` is ``None``), or for arguments it cannot key or export, it is exactly
    ``filter_jit(fn)``.
    """

    def __init__(self, fn: Callable[..., Any]) -> None:
        import equinox as eqx

        self.fn = fn
        self.jitted = eqx.filter_jit(fn)
        self._memo: dict[Any, Any] = {}
        functools.update_wrapper(self, fn)

    def __call__(self, *args: Any) -> Any:
        compiled = self._resolve(args, compile_now=True)
        if compiled is None:
            return self.jitted(*args)
        return compiled(*args)

    def lower(self, *args: Any) -> Any:
        """Like ``filter_jit``'s ``lower``: an object whose ``compile()`` gives the callable."""
        got = self._resolve(args, compile_now=False)
        if got is None:
            return self.jitted.lower(*args)  # type: ignore[attr-defined]
        return got

    def _resolve(self, args: tuple[Any, ...], compile_now: bool) -> Any:
        """The compiled function for ``args`` (memo, disk or a new export); ``None``: not cached.
        With ``compile_now=False`` the export is prepared and a :class:`_Lowered` returned."""
        d = directory()
        if d is None:
            return None
        import equinox as eqx
        import jax

        leaves, treedef = jax.tree_util.tree_flatten(args)
        dyn = [bool(eqx.is_array(x)) for x in leaves]
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            return None  # called inside another trace (vmap, jit): filter_jit nests there
        try:
            memo_key = (
                treedef,
                tuple(_traced_as(x) if is_d else x for x, is_d in zip(leaves, dyn, strict=True)),
            )
            hash(memo_key)
        except TypeError:  # unhashable static data: filter_jit would refuse it too
            return None
        got = self._memo.get(memo_key)
        if got is not None:
            return got if compile_now else _Lowered(lambda: got)
        try:
            key = entry_key(self.fn, treedef, leaves, dyn)
        except Unkeyable:
            return None
        prepared = self._prepare(d, key, treedef, leaves, dyn)
        if prepared is None:
            return None
        exported, out_tree, blobs, loaded, new = prepared
        if loaded is not None:  # the executable of the entry: nothing to lower or compile
            compiled = _Compiled(loaded, dyn, out_tree)
            with _lock:
                self._memo[memo_key] = compiled
            return compiled if compile_now else _Lowered(lambda: compiled)

        def build() -> _Compiled:
            dyn_args = [x for x, is_d in zip(leaves, dyn, strict=True) if is_d]

            def call(*a: Any) -> Any:
                return exported.call(*a)

            keep = exported.nr_devices <= 1 and _one_device()  # its executable is stored
            name = f"cached_{getattr(self.fn, '__name__', 'fn')}" + (f"_{key[:16]}" if keep else "")
            call.__name__ = call.__qualname__ = name  # the program's name in the compile cache
            shard = _shardings(exported, dyn_args)
            with _compile_events() as seen:
                run = jax.jit(call, **shard).lower(*dyn_args).compile()
            compiled = _Compiled(run, dyn, out_tree)
            with _lock:
                self._memo[memo_key] = compiled
            fresh = keep and _compiled_afresh(seen)
            executable = _serialize_executable(run, exported) if fresh else b""
            if new or executable:  # a new entry, or one read without a usable executable
                _write(d, key, *blobs, _name(self.fn), executable)
            return compiled

        return build() if compile_now else _Lowered(build)

    def _prepare(
        self, d: Path, key: str, treedef: Any, leaves: list[Any], dyn: list[bool]
    ) -> tuple[Any, Any, tuple[bytes, bytes], Any, bool] | None:
        """``(export, output structure, blobs, executable, new)``: read from the entry
        (``executable`` the loaded program when the entry has one that loads here, else
        ``None``; ``new`` false) or traced (``new`` true); ``blobs`` the serialised export and
        output structure, for :func:`_write` once the program is compiled. ``None``: not
        exportable."""
        import jax
        from jax import export as jex

        entry = _read(d, key)
        if entry == "none":
            return None
        if isinstance(entry, tuple):
            try:
                out_tree = pickle.loads(entry[1])
                blobs = (entry[0], entry[1])
                loaded = _load_executable(entry[2])
                if loaded is not None:
                    return None, out_tree, blobs, loaded, False
                return jex.deserialize(bytearray(entry[0])), out_tree, blobs, None, False
            except Exception as err:  # a payload that passed the digest but does not load
                _warn_once(f"esorl's export cache: ignoring the entry {key} ({err}); tracing")
        out_box: list[Any] = []

        def flat(*dyn_args: Any) -> list[Any]:
            it = iter(dyn_args)
            full = [next(it) if is_d else x for x, is_d in zip(leaves, dyn, strict=True)]
            out = self.jitted(*jax.tree_util.tree_unflatten(treedef, full))
            out_leaves, out_tree = jax.tree_util.tree_flatten(out)
            out_box.append(out_tree)
            return out_leaves

        specs = [_spec(x) for x, is_d in zip(leaves, dyn, strict=True) if is_d]
        try:
            exported = jex.export(jax.jit(flat))(*specs)
            _shardings(exported, specs)  # callable later (Unkeyable: marked, filter_jit used)
            blob = bytes(exported.serialize())
            out_tree = out_box[-1]
            tree_blob = pickle.dumps(out_tree)
            if pickle.loads(tree_blob) != out_tree:
                raise Unkeyable("an output structure that does not survive pickling")
            exported = jex.deserialize(bytearray(blob))  # what a later process will run
        except ImportError as err:  # jax.export's serialisation needs flatbuffers: not marked
            _warn_once(f"esorl's export cache is off in this process ({err}); tracing")
            _state["dir"] = None
            return None
        except Exception as err:  # host callbacks, unstable custom calls, non-array outputs
            _mark_not_exportable(d, key, f"{type(err).__name__}: {err}")
            return None
        return exported, out_tree, (blob, tree_blob), None, True


def _one_device() -> bool:
    import jax

    return jax.device_count() == 1


#: JAX's events (``jax.monitoring``) of a compile that read the persistent compile cache, and of
#: one that compiled and wrote it.
_HIT, _MISS = "/jax/compilation_cache/cache_hits", "/jax/compilation_cache/cache_misses"
_events = threading.local()
_listening: list[bool] = []


def _on_event(event: str, **kwargs: Any) -> None:
    seen = getattr(_events, "seen", None)
    if seen is not None:
        seen.append(event)


@contextlib.contextmanager
def _compile_events() -> Iterator[list[str]]:
    """The ``jax.monitoring`` events recorded in this thread during the ``with`` block."""
    import jax

    with _lock:
        if not _listening:
            jax.monitoring.register_event_listener(_on_event)
            _listening.append(True)
    seen: list[str] = []
    _events.seen = seen
    try:
        yield seen
    finally:
        _events.seen = None


def _compiled_afresh(seen: list[str]) -> bool:
    """Whether a compile during which ``seen`` were recorded compiled the program (XLA's CPU
    executable loaded from the persistent compile cache serialises without its machine code, in
    jaxlib 0.10: such an executable must not be stored). True when JAX wrote the compile
    cache's entry, or when there is no compile cache; false when it read one, and when it
    cannot be told (no event: the executable is then not stored)."""
    import jax

    if _HIT in seen:
        return False
    return _MISS in seen or getattr(jax.config, "jax_compilation_cache_dir", None) is None


def _serialize_executable(run: Any, exported: Any) -> bytes:
    """The compiled program ``run`` as bytes (``jax.experimental.serialize_executable``), with
    its input and output structures and whether it makes custom calls (LAPACK:
    :func:`_custom_calls_ready`); ``b""`` for a program JAX does not serialise."""
    from jax.experimental import serialize_executable as se

    try:
        custom = "custom_call" in exported.mlir_module()
        return pickle.dumps((*se.serialize(run), custom))
    except Exception:  # not serialisable (JAX raises ValueError, NotImplementedError): compiled
        return b""  # from the export in each process, as before


def _load_executable(blob: bytes) -> Any:
    """The compiled program of an entry's executable (verified by its HMAC before this runs),
    ``None`` when it has none or it does not load here (then compiled from the export)."""
    if not blob or not _one_device():
        return None
    from jax.experimental import serialize_executable as se

    try:
        data, in_tree, out_tree, custom = pickle.loads(blob)
        if custom:
            _custom_calls_ready()
        return se.deserialize_and_load(data, in_tree, out_tree)
    except Exception:  # another CPU, a changed XLA: the export is compiled instead
        return None


@functools.lru_cache(maxsize=1)
def _custom_calls_ready() -> None:
    """Set up what the custom calls of a loaded executable need before it runs (once).

    JAX fills in its CPU kernels of LAPACK (``eigvalsh``, ``solve``, ...) when it first lowers a
    program that calls one, or calls an export (``jax.export``: the program of the entry, on the
    path that compiles it); an executable loaded as it is skips both, and runs into the empty
    kernels. Lowering the call of a small export here does it as that path does."""
    import jax
    import jax.numpy as jnp
    from jax import export as jex

    spec = jax.ShapeDtypeStruct((1,), np.float64)
    jax.jit(jex.export(jax.jit(jnp.negative))(spec).call).lower(spec)


def _many(x: Any) -> bool:
    """Whether ``x`` (an array or its ``ShapeDtypeStruct``) is split over several devices (a batch
    over devices)."""
    sharding = getattr(x, "sharding", None)
    return len(getattr(sharding, "device_set", ())) > 1


def _shardings(exported: Any, args: list[Any]) -> dict[str, Any]:
    """``jax.jit``'s input shardings for calling ``exported`` on ``args``: none for a one-device
    export; for one traced over K devices, those of the arguments split over them (JAX calls
    such an export only in a K-device context, which they give; the outputs' are left to XLA,
    as for the ``jax.jit`` that :meth:`CachedJit._prepare` exported).

    Raises :class:`Unkeyable` for a K-device export none of whose arguments is split."""
    if exported.nr_devices <= 1:
        return {}
    ins = tuple(x.sharding if _many(x) else None for x in args)
    if all(sh is None for sh in ins):
        raise Unkeyable(f"a function traced over {exported.nr_devices} devices, no input split")
    return {"in_shardings": ins}


def _spec(x: Any) -> Any:
    """The abstract argument ``jax.export`` traces ``x`` as: its shape, dtype and weak type, and
    the sharding of an array committed to several devices (a batch split over devices), so
    that the export records it (:func:`_shardings`)."""
    import jax

    return jax.ShapeDtypeStruct(
        np.shape(x), x.dtype, weak_type=_aval(x)[2], sharding=x.sharding if _many(x) else None
    )


def _value_key(kind: str, name: str, parts: str) -> str:
    text = f"{kind};{name};{parts};{source_digest()};{_versions()}"
    return hashlib.sha256(FORMAT + text.encode()).hexdigest()


def _stored(d: Path, key: str) -> bytes | None:
    entry = _read(d, key)
    return entry[0] if isinstance(entry, tuple) else None


def cached_array(name: str, parts: str, compute: Callable[[], Any]) -> np.ndarray:
    """``compute()`` (an array that depends only on ``parts`` and esorl's source), kept in the
    cache directory: a later process reads it instead of computing it. The key is a digest of
    ``name``, ``parts`` (everything else the array depends on, e.g. the version of the library
    that computes it), esorl's source and the versions of :data:`_PACKAGES`; the entry an
    ``.esx`` file signed as the exports are (:func:`_write`), its payload the array in NumPy's
    format (read without pickle). With the cache off it is ``compute()``."""
    d = directory()
    if d is None:
        return np.asarray(compute())
    key = _value_key("array", name, parts)
    blob = _stored(d, key)
    if blob is not None:
        try:
            return np.load(io.BytesIO(blob), allow_pickle=False)
        except (ValueError, OSError, EOFError) as err:
            _warn_once(f"esorl's export cache: ignoring the array {key} ({err}); computing it")
    value = np.asarray(compute())
    buf = io.BytesIO()
    np.save(buf, value, allow_pickle=False)
    _write(d, key, buf.getvalue(), b"", f"array {name}")
    return value


def cached_json(name: str, inputs: Any, parts: str, compute: Callable[[], Any]) -> Any:
    """``compute()`` (numbers, strings, lists and dicts: JSON), kept in the cache directory.

    For a result computed from compiled programs on ``inputs`` (models, arrays, numbers) and
    nothing else: the key is that of :func:`cached_array` with :func:`fingerprint` ``(inputs)``
    and the settings a compiled program depends on (backend, devices, ``XLA_FLAGS``, JAX's
    settings) added, so a changed model, esorl or library computes it again. A result that
    JSON does not give back equal (NumPy numbers, tuples), or inputs that cannot be
    fingerprinted, are computed each time. Floats go through JSON exactly (shortest repr)."""
    d = directory()
    if d is None:
        return compute()
    try:
        key = _value_key("json", name, f"{parts};{_environment()};{fingerprint(inputs)}")
    except Unkeyable:
        return compute()
    blob = _stored(d, key)
    if blob is not None:
        try:
            return json.loads(blob)
        except ValueError as err:
            _warn_once(f"esorl's export cache: ignoring the value {key} ({err}); computing it")
    value = compute()
    try:
        text = json.dumps(value, allow_nan=True)
    except (TypeError, ValueError):
        return value
    if json.loads(text) == value:  # NaN != NaN: a result holding one is not kept
        _write(d, key, text.encode(), b"", f"value {name}")
    return value


def cached_jit(fn: Callable[..., Any]) -> Any:
    """Decorator: :class:`CachedJit` ``(fn)`` (typed as ``fn`` for the callers)."""
    return CachedJit(fn)


def cached_closure(fn: Callable[..., Any], *consts: Any) -> Any:
    """:func:`cached_jit` of ``functools.partial(fn, *consts)``: the ``consts`` (models, arrays)
    are constants of the trace, as a closure's are in ``jax.jit`` (XLA folds them, and the
    numbers are those of a ``jax.jit`` of the closure), and part of the key, by value; the
    remaining arguments are traced. One object per set of constants: its compiled programs are
    kept in it for later calls."""
    return CachedJit(functools.partial(fn, *consts))
