"""How esorl runs JAX: float64, XLA's CPU settings, equinox's check mode, the compile cache.

Everything process-wide that esorl does is in this module (called from ``esorl/__init__.py``), it
uses only public APIs of JAX and equinox, and each part has its switch:

* float64 (``jax_enable_x64``) is switched on at import: the method's gains (ε = 0.01, ς1 = 2000)
  need it. No switch: esorl does not run in float32.
* :func:`tune_xla` adds four XLA CPU settings to ``XLA_FLAGS`` at import, unless the user has set
  them: the concurrency-optimised scheduler off (its per-operation scheduling costs more than it
  gains on the small sequential loops of one closed-loop solve: 25 → 20.5 ms on Example 1), the
  fusion emitters off (about 1 s less compile: 3.6 → 2.6 s) and the byte limit of XLA's
  small-while-loop pass raised from 1 kB to 1 GB
  (``--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=...``): the Runge-Kutta
  stage loop, with the right-hand side, then runs as one compiled kernel instead of one kernel
  call per operation (Example 1 17.5 → 4.7 ms); from jaxlib 0.9 also YNNPACK's library fusions
  off (they keep a loop from being compiled whole: Example 2 47 → 26-32 ms). XLA reads
  ``XLA_FLAGS`` once, when JAX's backend starts (the first JAX operation, not ``import jax``), so
  they take effect when esorl is imported before any JAX operation runs.
  ``ESORL_XLA_TUNING=0`` leaves ``XLA_FLAGS`` alone.
* :func:`limit_blas_threads` sets ``OPENBLAS_NUM_THREADS=1`` at import, unless the user has set
  it (or ``OMP_NUM_THREADS``): the LAPACK calls inside a solve (the l×l solve of the law ``"pi"``
  at every right-hand side, ‖Γ‖'s ``eigvalsh`` for eq. (16)) go to SciPy's OpenBLAS, whose threads
  wait for each other on a busy machine: one 147×147 ``jnp.linalg.solve`` 62 ms with OpenBLAS's
  threads against 0.55 ms with one (2 cores, load 3), the l = 147 run of issue 25 2 s of it
  41.8 -> 3.3 s. OpenBLAS reads the variable when it is loaded (SciPy's when JAX's backend
  starts), so it takes effect when esorl is imported before SciPy's linear algebra.
* equinox's check mode: the ``esorl`` command (:mod:`esorl_cli`) sets ``EQX_ON_ERROR=nan`` before
  equinox is imported, unless the user set it; equinox's runtime checks (``error_if``) inside the
  compiled solves then give NaN instead of a host callback that raises, so that the executables
  can go into the persistent compile cache (JAX does not store an executable with host
  callbacks). ``import esorl`` leaves the mode alone: in equinox's default (``raise``) the solves
  give the same results (they report failures through their status, ``throw=False``), only they
  are not stored in the persistent cache (:func:`checks_mode`; :func:`enable_compile_cache` warns).
  Set ``EQX_ON_ERROR=nan`` before importing esorl to cache them from Python too.
* :func:`enable_compile_cache` turns on JAX's persistent compilation cache (the CLI does it by
  default, ``--no-cache`` or ``ESORL_CACHE_DIR=off`` to skip), so a second ``esorl run`` in a
  fresh process loads the compiled solve from disk; and, in its folder ``export``, the cache of
  traced and lowered functions (:mod:`esorl._base.export_cache`, ``jax.export``; the solve, its
  monitors and checks, the sampled controller's step), so that process does not trace them
  either (``ESORL_EXPORT_CACHE=0`` to skip only this one).
* :func:`compile_while` runs XLA's compile of a lowered function on a second thread while Python
  work (tracing the next function) goes on: XLA does not hold the GIL while it compiles.
* :func:`host_devices`: ``esorl sweep`` asks XLA for one CPU device per core before its first JAX
  operation (a study's members are split over the devices, each device solving its share one
  member after another; JAX's single default CPU device would keep the study on one core: 10⁴
  members of Example 1 31.7-32.6 → 16.7 s on 2 cores). ``import esorl`` does not: a Python user
  sets ``XLA_FLAGS=--xla_force_host_platform_device_count=K`` (or ``ESORL_HOST_DEVICES=K`` for
  the command) themselves.
"""

from __future__ import annotations

import contextlib
import os
import re
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

#: The XLA CPU flags of :func:`tune_xla` (the flags and the extra option's key are in the binaries
#: of jaxlib 0.7.0, 0.7.2, 0.8.0, 0.9.0 and 0.10.2; an unknown one aborts the process).
XLA_CPU_FLAGS = {
    "xla_cpu_enable_concurrency_optimized_scheduler": "false",
    "xla_cpu_use_fusion_emitters": "false",
    # XLA CPU runs each operation of a loop body as its own kernel call unless the loop is "small";
    # raising that limit from 1 kB lets it compile the Runge-Kutta stage loop (with the whole
    # right-hand side) as one kernel: Example 1 17.5 -> 4.7 ms, 9x9 grid 31 -> 5.9 ms.
    "xla_backend_extra_options": "xla_cpu_small_while_loop_byte_threshold=1000000000",
    # no YNNPACK library fusions: XLA made some of Example 2's grid reductions one, and a library
    # fusion keeps a loop from being compiled whole (Example 2 47 -> 26-32 ms; vmapped batch of
    # 256: 1.18 -> 0.66 s). The flag exists from jaxlib 0.9 (see _FLAG_SINCE).
    "xla_cpu_experimental_ynn_fusion_type": "",
}
#: Flags of XLA_CPU_FLAGS that older jaxlib versions do not have: the first version that has it.
_FLAG_SINCE = {"xla_cpu_experimental_ynn_fusion_type": (0, 9)}
#: jaxlib versions in which the flags were checked; outside them XLA_FLAGS is left alone, since an
#: unknown flag makes XLA abort the process.
_TUNED_JAXLIB = ((0, 7), (0, 11))


def _jaxlib_version() -> tuple[int, ...] | None:
    try:
        from importlib.metadata import version

        parts = version("jaxlib").split(".")[:2]
        return tuple(int("".join(ch for ch in p if ch.isdigit()) or 0) for p in parts)
    except Exception:  # no metadata: do not guess
        return None


def tune_xla(environ: Any = None) -> list[str]:
    """Add :data:`XLA_CPU_FLAGS` to ``XLA_FLAGS`` (flags the user set win). Returns those added.

    Nothing is added when ``ESORL_XLA_TUNING=0`` or when the installed jaxlib is outside the
    checked versions. XLA reads ``XLA_FLAGS`` when JAX's backend starts (JAX has no public way to
    ask whether it has), so the flags take effect when this runs before the first JAX operation:
    ``import esorl`` does it, before or after ``import jax``. Added later, they have no effect in
    this process and :func:`loops_compiled_whole` overestimates; the results are the same.
    """
    env = os.environ if environ is None else environ
    if env.get("ESORL_XLA_TUNING", "1") == "0":
        return []
    ver = _jaxlib_version()
    if ver is None or not (_TUNED_JAXLIB[0] <= ver < _TUNED_JAXLIB[1]):
        return []
    current = env.get("XLA_FLAGS", "")
    added = [
        f"--{k}={v}"
        for k, v in XLA_CPU_FLAGS.items()
        if f"--{k}" not in current and ver >= _FLAG_SINCE.get(k, (0,))
    ]
    if added:
        env["XLA_FLAGS"] = " ".join([current, *added]).strip()
    return added


def limit_blas_threads(environ: Any = None) -> bool:
    """Set ``OPENBLAS_NUM_THREADS=1`` unless ``OPENBLAS_NUM_THREADS`` or ``OMP_NUM_THREADS`` is
    set (the user's count wins). Returns whether it set it.

    The matrices esorl hands to LAPACK are small (l×l: l <= a few hundred), where OpenBLAS's
    threads cost more than they gain, and on a shared machine much more: they spin and wait for
    each other while the cores run other work (a 147×147 solve 62 ms against 0.55 ms, load 3 on 2
    cores; :mod:`esorl._base.runtime`). Only the OpenBLAS libraries loaded after this call read
    it."""
    env = os.environ if environ is None else environ
    if "OPENBLAS_NUM_THREADS" in env or "OMP_NUM_THREADS" in env:
        return False
    env["OPENBLAS_NUM_THREADS"] = "1"
    return True


#: The XLA flag that splits the CPU into several host devices.
_HOST_DEVICES_FLAG = "--xla_force_host_platform_device_count"


def host_devices(environ: Any = None) -> int | None:
    """Ask XLA for one CPU device per core this process may use, for a study split over devices
    (:func:`esorl.simulate_batch`, :func:`esorl.simulate_summary`: one device runs its members one
    after another, so by default JAX's single CPU device keeps a study on one core).

    Adds ``--xla_force_host_platform_device_count=K`` to ``XLA_FLAGS``: K is
    ``$ESORL_HOST_DEVICES`` if set, else the cores of ``os.sched_getaffinity`` (``os.cpu_count``
    where that is missing). Returns K, or ``None`` when nothing was added: the user's
    ``XLA_FLAGS`` names a count, or K <= 1. Like :func:`tune_xla` it takes effect only before
    JAX's backend starts (the first JAX operation); ``esorl sweep`` calls it through
    :func:`host_devices_while` around its first one (loading the experiment).
    Raises :class:`~esorl.ConfigError` for an ``ESORL_HOST_DEVICES`` that is not an integer >= 1.
    """
    env = os.environ if environ is None else environ
    current = env.get("XLA_FLAGS", "")
    if _HOST_DEVICES_FLAG in current:
        return None
    raw = env.get("ESORL_HOST_DEVICES")
    if raw is not None:
        from esorl._base import validate as V

        try:
            k = int(raw)
        except ValueError:
            k = 0
        if k < 1:
            raise V.fail("ESORL_HOST_DEVICES", raw, "an integer >= 1 (CPU devices for a study)")
    else:
        affinity = getattr(os, "sched_getaffinity", None)
        k = len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)
    if k <= 1:
        return None
    env["XLA_FLAGS"] = f"{current} {_HOST_DEVICES_FLAG}={k}".strip()
    return k


@contextlib.contextmanager
def host_devices_while() -> Iterator[int | None]:
    """:func:`host_devices` for the ``with`` block, in which JAX's backend is to start (a command's
    first JAX operation); ``XLA_FLAGS`` is restored after it, so that a process whose backend had
    already started (a test calling the command in-process) passes nothing on to its children."""
    before = os.environ.get("XLA_FLAGS")
    try:
        yield host_devices()
    finally:
        if before is None:
            os.environ.pop("XLA_FLAGS", None)
        else:
            os.environ["XLA_FLAGS"] = before


def loops_compiled_whole(environ: Any = None) -> bool:
    """Whether XLA compiles small loops into one kernel in this process (from ``XLA_FLAGS``).

    True when the small-while-loop limit is at least 1 MB (esorl's setting or the user's) and no
    YNNPACK library fusion can break the loop up (jaxlib < 0.9, or their types set to none). Then
    the data grid's products are fastest as multiply-and-sum for every basis size (Example 1 with
    7 functions: 3x faster than dots; Example 2: 23 against 26-32 ms); otherwise dots win from 5
    functions (``esorl._core.learning.GRID_DOTS_FROM_L``).
    """
    flags = (os.environ if environ is None else environ).get("XLA_FLAGS", "")
    limit = re.search(r"xla_cpu_small_while_loop_byte_threshold=(\d+)", flags)
    if limit is None or int(limit.group(1)) < 10**6:
        return False
    ver = _jaxlib_version()
    return (ver is not None and ver < (0, 9)) or bool(
        re.search(r"--xla_cpu_experimental_ynn_fusion_type=(\s|$)", flags)
    )


def default_cache_dir() -> Path | None:
    """``$ESORL_CACHE_DIR``, else ``$XDG_CACHE_HOME/esorl/jax`` or ``~/.cache/esorl/jax``.

    ``ESORL_CACHE_DIR=off`` (or empty) means no persistent cache.
    """
    env = os.environ.get("ESORL_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "esorl" / "jax"


def enable_compile_cache(path: str | Path | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`default_cache_dir`).

    Every executable is stored (at most 512 MiB, least recently used entries go first), the small
    ones of eager operations too (a ``jnp.asarray`` of a new shape compiles one: 5-25 ms each, a
    dozen in a run of Example 1, where loading one takes 2-8 ms); later processes load them
    instead of compiling. Returns the directory
    (``None``: disabled, or a folder others can write to: :mod:`esorl._base.signing`, warned).
    Warns when the user set equinox's check mode (:func:`checks_mode`, ``EQX_ON_ERROR``) to one
    that keeps the solves out of the cache; with ``EQX_ON_ERROR`` unset (equinox's default
    ``raise``) it does not: the other executables are cached, the solves with equinox's checks
    are compiled in each process (``EQX_ON_ERROR=nan``, which the ``esorl`` command sets, caches
    them too).
    """
    import jax

    from esorl._base import export_cache, signing

    d = default_cache_dir() if path is None else Path(path)
    if d is None:
        export_cache.set_directory(None)
        return None
    try:
        d.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError:  # read-only home: run without the cache rather than fail
        export_cache.set_directory(None)
        return None
    if not signing.usable_folder(d, "compile cache folder"):  # others could write executables
        export_cache.set_directory(None)
        return None
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # least recently used entries go beyond 512 MiB (one Example-1 solve is about 0.2 MB); JAX
    # needs filelock for that (a dependency of esorl), and without it fails every cache read
    import importlib.util

    if importlib.util.find_spec("filelock") is not None:
        jax.config.update("jax_compilation_cache_max_size", 512 * 2**20)
    # the traced and lowered functions next to it (esorl._base.export_cache; ESORL_EXPORT_CACHE=0
    # keeps this one off): a fresh process then skips tracing as well as compiling
    export_cache.set_directory(d / "export")
    if "EQX_ON_ERROR" in os.environ and checks_mode() not in _NO_CALLBACK_MODES:
        warnings.warn(
            f"equinox runs its checks with EQX_ON_ERROR={checks_mode()}: the compiled solves hold "
            "host callbacks, which JAX does not store in the persistent compile cache (the "
            "results are the same; set EQX_ON_ERROR=nan before importing esorl, or run the "
            "esorl command, to cache them)",
            stacklevel=2,
        )
    return d


#: equinox's check modes in which ``error_if`` puts no host callback into a compiled function.
_NO_CALLBACK_MODES = ("nan", "off")


def checks_mode() -> str:
    """equinox's check mode: ``EQX_ON_ERROR`` as set in this process (``"raise"`` if unset).

    equinox reads the variable when it is imported, so this is its mode unless the variable was
    changed afterwards. ``"nan"`` or ``"off"``: the compiled solves have no host callbacks and can
    be stored in the persistent compile cache; ``"raise"`` or ``"breakpoint"``: they cannot (same
    results).
    """
    return str(os.environ.get("EQX_ON_ERROR", "raise"))


def compile_while(lowered: Any, work: Callable[[], object]) -> Any:
    """``lowered.compile()`` on a second thread while ``work()`` runs on this one.

    The XLA compile of a solve (1.5-2 s for Example 1) does not hold Python's GIL, so tracing and
    compiling something else meanwhile (the monitors, 0.5-1 s) costs no extra wall time on a
    machine with two cores. Returns the compiled function. If ``work`` raises, the compile is
    waited for (its result stays in JAX's caches) and the exception propagates.
    """
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="esorl-compile") as pool:
        compiling = pool.submit(lowered.compile)
        work()
        return compiling.result()


def device_array(x: Any, dtype: Any = None) -> Any:
    """``x`` (a NumPy array, a nested list or a Python number) as a JAX array by a copy to the
    device (``jax.device_put``), with ``jnp.asarray``'s values, dtype and weak type.

    Outside a trace ``jnp.asarray`` and ``jnp.zeros`` compile and run a small XLA program for
    each shape and dtype (``lax.stage``, ``broadcast_in_dim``: 5-10 ms each even with the compile
    cache warm; a warm ``esorl run`` of Example 1 made 14 of them while it built its objects); a
    copy compiles nothing. A tracer (inside ``jit``/``vmap``) goes to ``jnp.asarray``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    if isinstance(x, jax.core.Tracer):
        return jnp.asarray(x, dtype=dtype)
    if dtype is None and isinstance(x, (int, float, complex)) and not isinstance(x, bool):
        return jax.device_put(x)  # a Python number: weakly typed, as jnp.asarray gives it
    if isinstance(x, jax.Array):
        return x if dtype is None else x.astype(dtype)
    return jax.device_put(np.asarray(x, dtype=dtype))
