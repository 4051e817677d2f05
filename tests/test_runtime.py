"""What esorl does to JAX: XLA flags (user's win), the persistent compile cache, NaN-mode checks."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import esorl
from esorl._base import runtime as _runtime

ROOT = Path(__file__).resolve().parents[1]


def test_the_xla_tuning_adds_the_flags_and_keeps_the_users_own(monkeypatch):
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (0, 10))
    user = (
        "--xla_cpu_use_fusion_emitters=true --xla_force_host_platform_device_count=2 "
        "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1024"
    )
    env = {"XLA_FLAGS": user}
    added = _runtime.tune_xla(env)
    assert added == [
        "--xla_cpu_enable_concurrency_optimized_scheduler=false",
        "--xla_cpu_experimental_ynn_fusion_type=",
    ]
    assert env["XLA_FLAGS"] == " ".join([user, *added])  # the user's values stay
    assert _runtime.tune_xla(env) == []  # nothing twice


def test_the_ynn_flag_is_only_added_where_jaxlib_has_it(monkeypatch):
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (0, 8))  # no such flag: XLA aborts
    env: dict[str, str] = {}
    assert not any("ynn" in f for f in _runtime.tune_xla(env))
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (0, 10))
    env = {}
    assert "--xla_cpu_experimental_ynn_fusion_type=" in _runtime.tune_xla(env)


def test_the_grid_products_follow_whether_loops_are_compiled_whole(monkeypatch):
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (0, 10))
    limit = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold="
    no_ynn = " --xla_cpu_experimental_ynn_fusion_type="
    assert _runtime.loops_compiled_whole({"XLA_FLAGS": limit + "1000000000" + no_ynn})
    assert not _runtime.loops_compiled_whole({"XLA_FLAGS": limit + "1024" + no_ynn})  # XLA's 1 kB
    assert not _runtime.loops_compiled_whole({"XLA_FLAGS": limit + "1000000000"})  # YNN fusions
    assert not _runtime.loops_compiled_whole({})
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (0, 8))  # before YNNPACK fusions
    assert _runtime.loops_compiled_whole({"XLA_FLAGS": limit + "1000000000"})


def test_the_xla_tuning_can_be_turned_off():
    env = {"ESORL_XLA_TUNING": "0"}
    assert _runtime.tune_xla(env) == []
    assert "XLA_FLAGS" not in env


def test_the_xla_tuning_leaves_unchecked_jaxlib_versions_alone(monkeypatch):
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (99, 0))
    env: dict[str, str] = {}
    assert _runtime.tune_xla(env) == [] and env == {}
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (0, 10))
    assert len(_runtime.tune_xla(env)) == 4
    assert env["XLA_FLAGS"].count("--xla_cpu") == 3
    assert (
        "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=" in env["XLA_FLAGS"]
    )


def test_the_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("ESORL_CACHE_DIR", str(tmp_path / "c"))
    assert _runtime.default_cache_dir() == tmp_path / "c"
    for off in ("off", "", "0"):
        monkeypatch.setenv("ESORL_CACHE_DIR", off)
        assert _runtime.default_cache_dir() is None
    monkeypatch.delenv("ESORL_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert _runtime.default_cache_dir() == tmp_path / "esorl" / "jax"


def test_a_second_esorl_run_loads_the_compiled_solve_from_the_cache(tmp_path):
    """Two fresh processes with one cache directory: the first writes it, the second reads it and
    gives the same numbers (a short horizon keeps this test quick)."""
    cache = tmp_path / "cache"
    env = {**os.environ, "ESORL_CACHE_DIR": str(cache)}
    cmd = [sys.executable, "-m", "esorl_cli", "run", str(ROOT / "examples/example1.toml"),
           "--t-final", "2", "--no-figures"]  # fmt: skip
    for k in (1, 2):
        out = tmp_path / f"out{k}"
        subprocess.run([*cmd, "--out", str(out)], check=True, capture_output=True, env=env)
        if k == 1:
            stored = sorted(p.name for p in cache.iterdir())
            assert any("solve" in name for name in stored), stored
            traces = sorted(p.name for p in (cache / "export").iterdir())
            assert len([n for n in traces if n.endswith(".esx")]) >= 2, traces  # solve, monitors
    s1 = json.loads((tmp_path / "out1/summary.json").read_text())
    s2 = json.loads((tmp_path / "out2/summary.json").read_text())
    assert s1["theta_c"] == s2["theta_c"] and s1["n_steps"] == s2["n_steps"]
    # nothing the first run stored was compiled again: the second run adds no solve or monitor
    # entry (a small function whose compile took under the cache's 0.1 s threshold in the first
    # run and over it in the second, on a loaded machine, may add its entry then)
    now = sorted(p.name for p in cache.iterdir())
    assert set(stored) <= set(now), (stored, now)
    added = set(now) - set(stored)
    assert not [n for n in added if "solve" in n or "monitor" in n], added
    assert sorted(p.name for p in (cache / "export").iterdir()) == traces  # nothing traced anew


def test_the_command_skips_the_teardown_but_keeps_its_exit_code_output_and_exit_handlers(
    tmp_path,
):
    """``esorl`` ends with os._exit after the command: the exit code, everything printed (into a
    pipe, so buffered) and the exit handlers (Ray's shutdown, temporary files) must survive."""
    flag = tmp_path / "handler-ran"
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "examples/example1.toml").read_text().replace("eps = 0.02", "eps = -1"))
    script = (
        "import atexit, pathlib, sys\n"
        "import esorl._cli.app as cli\n"
        f"atexit.register(lambda: pathlib.Path({str(flag)!r}).write_text('ran'))\n"
        "sys.argv = ['esorl', *sys.argv[1:]]\n"
        "sys.stdout.write('written-before ')\n"  # buffered: a pipe is not a terminal
        "cli.main()\n"
        "raise AssertionError('main() returned')\n"
    )
    env = {**os.environ, "ESORL_CACHE_DIR": "off"}
    done = subprocess.run([sys.executable, "-c", script, "check", str(bad)], capture_output=True,
                          text=True, env=env)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert (
        done.stdout.startswith("written-before ") and "eps" in done.stdout and "-1" in done.stdout
    )
    assert flag.read_text() == "ran"
    flag.unlink()
    done = subprocess.run([sys.executable, "-c", script, "--help"], capture_output=True, text=True,
                          env=env)  # fmt: skip
    assert done.returncode == 0 and "Usage" in done.stdout and flag.read_text() == "ran"


def test_the_fast_exit_is_inert_until_the_command_ends():
    """Importing the CLI module (its exit handler) changes neither another exit's code nor the
    handlers registered before it."""
    got = _python(
        "import atexit, sys\n"
        "atexit.register(lambda: print('before'))\n"
        "import esorl._cli.app\n"
        "sys.exit(3)\n"
    )
    assert got.returncode == 3 and got.stdout == "before\n", got.stderr


def _python(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    """``python -c code`` in a fresh process, without the caller's EQX_ON_ERROR unless given."""
    full = {k: v for k, v in os.environ.items() if k != "EQX_ON_ERROR"}
    full.update(ESORL_CACHE_DIR="off", **env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=full)


CHECK_MODE = """
import os, warnings
{first}
import equinox as eqx, jax, jax.numpy as jnp
from esorl._base import runtime
try:
    out = float(eqx.filter_jit(lambda x: eqx.error_if(x, x > 0, "positive"))(jnp.ones(())))
except Exception as err:
    out = type(err).__name__
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    runtime.enable_compile_cache("{cache}")
print(runtime.checks_mode(), os.environ.get("EQX_ON_ERROR"), out, len(caught))
"""


def test_importing_esorl_leaves_equinox_checks_alone_and_the_command_asks_for_nan(tmp_path):
    """equinox's public switch is EQX_ON_ERROR, read when equinox is imported: the library does not
    touch it; the esorl command's entry point (esorl_cli) sets it to nan unless the user set it."""
    cache = tmp_path / "c"
    got = _python(CHECK_MODE.format(first="import esorl", cache=cache))
    # left unset: equinox's default, and no warning about it (issue 28)
    assert got.stdout.split() == ["raise", "None", "EquinoxRuntimeError", "0"], got.stderr
    got = _python(CHECK_MODE.format(first="import esorl", cache=cache), EQX_ON_ERROR="raise")
    # set by the user to a mode that keeps the solves out of the cache: one warning says so
    assert got.stdout.split() == ["raise", "raise", "EquinoxRuntimeError", "1"], got.stderr
    got = _python(CHECK_MODE.format(first="import esorl", cache=cache), EQX_ON_ERROR="nan")
    assert got.stdout.split() == ["nan", "nan", "nan", "0"], got.stderr  # the user's choice
    entry = (  # the command's entry point with a stand-in for the Typer app
        "import sys, types, esorl_cli\n"
        "sys.modules['esorl._cli.app'] = types.SimpleNamespace(main=lambda: None)\n"
        "esorl_cli.main()\n"
        "del sys.modules['esorl._cli.app']\n"
    )
    got = _python(entry + CHECK_MODE.format(first="", cache=cache))
    assert got.stdout.split() == ["nan", "nan", "nan", "0"], got.stderr
    got = _python(entry + CHECK_MODE.format(first="", cache=cache), EQX_ON_ERROR="raise")
    assert got.stdout.split()[:2] == ["raise", "raise"], got.stderr  # the user's value wins


def test_a_vmapped_batch_in_equinox_raise_mode_reports_statuses(tmp_path):
    """Under vmap diffrax root-finds the members without an event too; the solve's root finder
    must not raise for them when equinox raises (EQX_ON_ERROR=raise): status, not a crash."""
    code = (
        "import dataclasses, esorl\n"
        f"e = esorl.load_experiment({str(ROOT / 'examples/example1.toml')!r})\n"
        "opts = dataclasses.replace(e.options, divergence_bound=50.0)\n"
        "b = esorl.simulate_batch(e, {'initial.x': [[1.5, 1.5], [30.0, 30.0]]}, options=opts,\n"
        "                         t_final=1.0, chunk=2)\n"
        "print(*[s.split()[0] for s in b.status])\n"
    )
    got = _python(code, EQX_ON_ERROR="raise")
    assert got.stdout.split() == ["ok", "diverged"], got.stderr[-2000:]


def test_the_compile_runs_on_another_thread_while_the_work_runs_here():
    import threading

    import jax
    import pytest

    threads = {}

    class Lowered:  # a stand-in with jax's Lowered.compile, recording its thread
        def compile(self):
            threads["compile"] = threading.current_thread()
            return jax.jit(lambda x: 2.0 * x)

    def work():
        threads["work"] = threading.current_thread()

    f = _runtime.compile_while(Lowered(), work)
    assert float(f(jnp.asarray(1.5))) == 3.0
    assert threads["work"] is threading.current_thread() is not threads["compile"]

    def broken():
        raise RuntimeError("monitors failed")

    with pytest.raises(RuntimeError, match="monitors failed"):
        _runtime.compile_while(Lowered(), broken)


def test_the_result_runs_the_monitors_compiled_ahead_without_compiling_again(example1, monkeypatch):
    """simulate compiles the monitors while XLA compiles the solve; from_raw must find them."""
    import dataclasses

    from jax._src import monitoring
    from jax._src.dispatch import BACKEND_COMPILE_EVENT

    from esorl._loops import result as _result

    inside = {"from_raw": False, "compiles": 0, "compiles_in_from_raw": 0}
    original = _result.SimulationResult.from_raw.__func__

    def from_raw(cls, *args, **kwargs):
        inside["from_raw"] = True
        try:
            return original(cls, *args, **kwargs)
        finally:
            inside["from_raw"] = False

    def listener(event, duration, **kwargs):
        if event == BACKEND_COMPILE_EVENT:
            inside["compiles"] += 1
            inside["compiles_in_from_raw"] += inside["from_raw"]

    monkeypatch.setattr(_result.SimulationResult, "from_raw", classmethod(from_raw))
    monitoring.register_event_duration_secs_listener(listener)
    try:  # a horizon no other test uses: new shapes, so both the solve and the monitors compile
        res = esorl.run(dataclasses.replace(example1, t_final=0.37))
    finally:
        monitoring.unregister_event_duration_listener(listener)
    assert res.ok and res.t[-1] == 0.37
    assert inside["compiles"] >= 2 and inside["compiles_in_from_raw"] == 0


# --- one CPU device per core for a study (esorl sweep) ---------------------------------------
def test_a_study_asks_xla_for_one_cpu_device_per_core_unless_the_user_named_a_count():
    cores = len(os.sched_getaffinity(0))
    env: dict[str, str] = {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=false"}
    got = _runtime.host_devices(env)
    if cores > 1:
        assert got == cores
        assert env["XLA_FLAGS"] == (
            f"--xla_cpu_use_fusion_emitters=false --xla_force_host_platform_device_count={cores}"
        )
    else:  # one core: one device, nothing to add
        assert got is None
    user = {"XLA_FLAGS": "--xla_force_host_platform_device_count=3"}
    assert _runtime.host_devices(user) is None  # the user's count wins, ESORL_HOST_DEVICES too
    assert user["XLA_FLAGS"] == "--xla_force_host_platform_device_count=3"
    env = {"ESORL_HOST_DEVICES": "4"}
    assert _runtime.host_devices(env) == 4
    assert env["XLA_FLAGS"] == "--xla_force_host_platform_device_count=4"
    assert _runtime.host_devices({"ESORL_HOST_DEVICES": "1"}) is None  # one device: JAX's own


def test_a_bad_host_device_count_is_a_clear_error():
    for bad in ("two", "0", "-3", "1.5"):
        with pytest.raises(esorl.ConfigError, match=rf"ESORL_HOST_DEVICES: got '{bad}'; expected"):
            _runtime.host_devices({"ESORL_HOST_DEVICES": bad})


def test_the_device_flag_is_only_set_while_the_backend_starts(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--mine")
    monkeypatch.setenv("ESORL_HOST_DEVICES", "2")
    with _runtime.host_devices_while() as k:
        assert k == 2
        assert os.environ["XLA_FLAGS"] == "--mine --xla_force_host_platform_device_count=2"
    assert os.environ["XLA_FLAGS"] == "--mine"  # nothing passed on to later child processes
    monkeypatch.delenv("XLA_FLAGS")
    with _runtime.host_devices_while():
        pass
    assert "XLA_FLAGS" not in os.environ


def test_the_sweep_command_splits_its_members_over_the_cores(tmp_path):
    """A fresh ``esorl sweep`` process runs on one XLA CPU device per core (JAX's default is one
    device, which kept a study on one core); ESORL_HOST_DEVICES=1 asks for one."""
    cores = len(os.sched_getaffinity(0))
    for env_k, expected in ((None, cores), ("1", 1)):
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "ESORL_HOST_DEVICES")}
        env["ESORL_CACHE_DIR"] = "off"
        if env_k is not None:
            env["ESORL_HOST_DEVICES"] = env_k
        out = tmp_path / f"k{env_k}"
        subprocess.run(
            [sys.executable, "-m", "esorl_cli", "sweep", str(ROOT / "examples/example1.toml"),
             "--vary", "initial.x=uniform(-2,2)", "--samples", "2", "--t-final", "0.2",
             "--no-plots", "--out", str(out)],
            check=True, capture_output=True, env=env, timeout=300,
        )  # fmt: skip
        meta = json.loads((out / "sweep.json").read_text())
        assert meta["devices"] == expected, meta


def test_blas_runs_on_one_thread_unless_the_user_chose_a_count():
    """esorl's LAPACK calls are l×l, where OpenBLAS's threads only wait for each other."""
    env: dict[str, str] = {}
    assert _runtime.limit_blas_threads(env) and env == {"OPENBLAS_NUM_THREADS": "1"}
    for key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
        env = {key: "4"}
        assert not _runtime.limit_blas_threads(env) and env == {key: "4"}


def test_import_esorl_puts_openblas_on_one_thread_in_a_fresh_process():
    import os
    import subprocess
    import sys

    env = {
        k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
    }
    code = "import os, esorl; print(os.environ.get('OPENBLAS_NUM_THREADS'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "1", out.stderr


@pytest.mark.parametrize(
    "value",
    [1.5, 2, True, complex(1, 2), np.float64(1.5), np.ones(3), [1.0, 2.0], [[1, 2], [3, 4]],
     np.zeros((0,)), np.array(3.0), np.arange(6, dtype=np.int32).reshape(2, 3)],
)  # fmt: skip
def test_device_array_is_jnp_asarray_in_values_dtype_and_weak_type(value):
    got, want = _runtime.device_array(value), jnp.asarray(value)
    assert (got.shape, got.dtype, got.weak_type) == (want.shape, want.dtype, want.weak_type)
    assert np.array_equal(np.asarray(got), np.asarray(want))
    if not np.iscomplexobj(value):
        assert _runtime.device_array(value, float).dtype == jnp.asarray(value, dtype=float).dtype


def test_device_array_compiles_no_program_where_jnp_asarray_does(caplog):
    """A warm ``esorl run`` built its objects with 14 small programs compiled by ``jnp.asarray``
    and ``jnp.zeros``; the copy to the device compiles none (a shape no other test uses)."""
    import jax

    host = np.full((13, 11, 1), 0.25)
    with jax.log_compiles(True), caplog.at_level("WARNING"):
        caplog.clear()
        assert float(_runtime.device_array(host).sum()) == pytest.approx(35.75)
        copied = [r for r in caplog.records if "Compiling jit(stage)" in r.getMessage()]
        jnp.asarray(host)
        staged = [r for r in caplog.records if "Compiling jit(stage)" in r.getMessage()]
    assert not copied and staged  # jnp.asarray compiled lax.stage for this shape: the test bites
    inside = jax.jit(lambda x: _runtime.device_array(x) * 2.0)(host)  # a tracer: jnp.asarray
    assert np.array_equal(np.asarray(inside), host * 2.0)
