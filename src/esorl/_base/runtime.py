"""How esorl runs JAX: float64, XLA's CPU settings, the persistent compile cache, runtime checks.

Everything process-wide that esorl does to JAX is in this module, and each part can be turned off:

* float64 (``jax_enable_x64``) is switched on at import: the method's gains (ε = 0.01, ς1 = 2000)
  need it.
* :func:`tune_xla` adds four XLA CPU settings to ``XLA_FLAGS`` at import, when JAX's backend has
  not started yet and the user has not set them: the concurrency-optimised scheduler off (its
  per-operation scheduling costs more than it gains on the small sequential loops of one
  closed-loop solve: 25 → 20.5 ms on Example 1), the fusion emitters off (about 1 s less
  compile: 3.6 → 2.6 s) and the byte limit of XLA's small-while-loop pass raised from 1 kB to
  1 GB (``--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=...``): the
  Runge-Kutta stage loop, with the right-hand side, then runs as one compiled kernel instead of
  one kernel call per operation (Example 1 17.5 → 4.7 ms); from jaxlib 0.9 also YNNPACK's library
  fusions off (they keep a loop from being compiled whole: Example 2 47 → 26-32 ms).
  ``ESORL_XLA_TUNING=0`` leaves ``XLA_FLAGS`` alone.
* :func:`enable_compile_cache` turns on JAX's persistent compilation cache (the CLI does it by
  default), so a second ``esorl run`` in a fresh process loads the compiled solve from disk.
* :func:`runtime_errors_as_nan` traces the compiled solves with equinox's runtime checks as NaN
  instead of host callbacks: the solves report failures through their status anyway
  (``throw=False``), and an executable with host callbacks cannot go into the persistent cache.
* :func:`compile_while` runs XLA's compile of a lowered function on a second thread while Python
  work (tracing the next function) goes on: XLA does not hold the GIL while it compiles.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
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


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:
        return False


def tune_xla(environ: Any = None) -> list[str]:
    """Add :data:`XLA_CPU_FLAGS` to ``XLA_FLAGS`` (flags the user set win). Returns those added.

    Nothing is added when ``ESORL_XLA_TUNING=0``, when JAX's backend has already started (the
    flags would have no effect), or when the installed jaxlib is outside the checked versions.
    """
    env = os.environ if environ is None else environ
    if env.get("ESORL_XLA_TUNING", "1") == "0" or _backend_started():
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

    Executables that took at least 0.1 s to compile are stored (at most 512 MiB, least recently
    used entries go first); later processes load them instead of compiling. Returns the directory
    (``None``: disabled).
    """
    import jax

    d = default_cache_dir() if path is None else Path(path)
    if d is None:
        return None
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:  # read-only home: run without the cache rather than fail
        return None
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # least recently used entries go beyond 512 MiB (one Example-1 solve is about 0.2 MB); JAX
    # needs filelock for that (a dependency of esorl), and without it fails every cache read
    import importlib.util

    if importlib.util.find_spec("filelock") is not None:
        jax.config.update("jax_compilation_cache_max_size", 512 * 2**20)
    return d


@contextmanager
def runtime_errors_as_nan() -> Iterator[None]:
    """Trace with equinox's runtime checks turning into NaN instead of raising.

    This is ``EQX_ON_ERROR=nan`` for the traces made inside the block. The solves need it for two
    reasons: an executable with host callbacks (how equinox raises) cannot be stored in the
    persistent compile cache; and under ``vmap``, when some members have an event in a solve and
    others do not, diffrax's final root find hands optimistix's bisection brackets that it rejects
    (the non-event members' value is 0 at the upper end), and the ``error_if`` would raise for the
    whole batch, whereas with NaN only those members' root find is marked failed, which diffrax
    tolerates (``throw=False``). The mode is read when ``error_if`` is traced, and equinox caches
    those traces in one jitted function, so a fresh copy of that function is used inside the
    block and the original (with the traces of other callers, in the default mode) is put back
    afterwards. This uses equinox's private ``_errors`` module; with another layout the block
    traces in the default mode.
    """
    try:
        import equinox as eqx
        import equinox._errors as eqx_errors

        old_mode, old_jit = eqx_errors.EQX_ON_ERROR, eqx_errors.branched_error_if_impl_jit
        impl = eqx_errors.branched_error_if_impl
    except (ImportError, AttributeError):
        yield
        return
    if old_mode == "nan":
        yield
        return
    eqx_errors.EQX_ON_ERROR = "nan"

    def fresh(*args: Any, **kwargs: Any) -> Any:  # a new function: its own trace cache
        return impl(*args, **kwargs)

    eqx_errors.branched_error_if_impl_jit = eqx.filter_jit(fresh)
    try:
        yield
    finally:
        eqx_errors.EQX_ON_ERROR = old_mode
        eqx_errors.branched_error_if_impl_jit = old_jit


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
