"""What esorl does to JAX: XLA flags (user's win), the persistent compile cache, NaN-mode checks."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from esorl import _runtime

ROOT = Path(__file__).resolve().parents[1]


def test_the_xla_tuning_adds_the_flags_and_keeps_the_users_own(monkeypatch):
    monkeypatch.setattr(_runtime, "_backend_started", lambda: False)
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (0, 10))
    user = "--xla_cpu_use_fusion_emitters=true --xla_force_host_platform_device_count=2"
    env = {"XLA_FLAGS": user}
    added = _runtime.tune_xla(env)
    assert added == ["--xla_cpu_enable_concurrency_optimized_scheduler=false"]
    assert env["XLA_FLAGS"] == user + " " + added[0]  # the user's fusion-emitter value stays
    monkeypatch.setattr(_runtime, "_backend_started", lambda: True)  # too late to take effect
    assert _runtime.tune_xla({}) == []


def test_the_xla_tuning_can_be_turned_off():
    env = {"ESORL_XLA_TUNING": "0"}
    assert _runtime.tune_xla(env) == []
    assert "XLA_FLAGS" not in env


def test_the_xla_tuning_leaves_unchecked_jaxlib_versions_alone(monkeypatch):
    monkeypatch.setattr(_runtime, "_backend_started", lambda: False)
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (99, 0))
    env: dict[str, str] = {}
    assert _runtime.tune_xla(env) == [] and env == {}
    monkeypatch.setattr(_runtime, "_jaxlib_version", lambda: (0, 10))
    assert len(_runtime.tune_xla(env)) == 2
    assert env["XLA_FLAGS"].count("--xla_cpu") == 2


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
    cmd = [sys.executable, "-m", "esorl._cli", "run", str(ROOT / "examples/example1.toml"),
           "--t-final", "2", "--no-figures"]  # fmt: skip
    for k in (1, 2):
        out = tmp_path / f"out{k}"
        subprocess.run([*cmd, "--out", str(out)], check=True, capture_output=True, env=env)
        if k == 1:
            stored = sorted(p.name for p in cache.iterdir())
            assert any("solve" in name for name in stored), stored
    s1 = json.loads((tmp_path / "out1/summary.json").read_text())
    s2 = json.loads((tmp_path / "out2/summary.json").read_text())
    assert s1["theta_c"] == s2["theta_c"] and s1["n_steps"] == s2["n_steps"]
    assert sorted(p.name for p in cache.iterdir()) == stored  # nothing recompiled


def test_checks_traced_as_nan_do_not_leave_the_block():
    import equinox as eqx
    import equinox._errors as eqx_errors

    before = eqx_errors.EQX_ON_ERROR
    with _runtime.runtime_errors_as_nan():
        assert eqx_errors.EQX_ON_ERROR == "nan"
        out = eqx.filter_jit(lambda x: eqx.error_if(x, x > 0, "positive"))(jnp.ones(()))
        assert np.isnan(float(out))
    assert eqx_errors.EQX_ON_ERROR == before
