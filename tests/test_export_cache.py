"""The export cache (esorl._base.export_cache): a hit gives bitwise the numbers of a fresh trace,
anything the trace depends on changes the key, a bad file is ignored, writers are atomic, and the
cache can be switched off."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import esorl
from esorl._base import export_cache as ec
from esorl._config.load import load_experiment, read_config
from esorl._loops import simulate as S

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture
def cache(export_cache_dir):
    """An export cache in a temporary directory, switched off again afterwards (conftest)."""
    return export_cache_dir


class Model(eqx.Module):
    w: jax.Array
    gain: float  # a Python number: static for filter_jit, baked into the trace
    fn: object = eqx.field(static=True)


TRACES: list[int] = []


def _f(m: Model, x: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
    TRACES.append(1)  # runs only while JAX traces
    y = jnp.sin(m.w * x) * m.gain + m.fn(x)
    return y, {"sum": jnp.sum(y), "max": jnp.max(y)}


def _entries(d) -> list[str]:
    return sorted(p.name for p in d.iterdir())


def _model(k: float = 3.0, gain: float = 2.0) -> Model:
    return Model(jnp.linspace(0.1, 1.0, 5), gain, lambda x: k * x**3)


def test_a_hit_gives_bitwise_the_numbers_of_filter_jit_and_of_the_run_that_wrote_it(cache):
    m, x = _model(), jnp.linspace(-1.0, 2.0, 5)
    want = eqx.filter_jit(_f)(m, x)
    first = ec.CachedJit(_f)(m, x)  # traces, exports, writes
    assert len(_entries(cache)) == 1 and _entries(cache)[0].endswith(".esx")
    hit = ec.CachedJit(_f)  # a new wrapper: nothing in memory, so it reads the entry
    TRACES.clear()
    got = hit(_model(), x)  # built again alike (another lambda object, same code)
    assert TRACES == []  # not traced: the entry was used
    for a, b, c in zip(
        jax.tree.leaves(want), jax.tree.leaves(first), jax.tree.leaves(got), strict=True
    ):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes() == np.asarray(c).tobytes()
    assert jax.tree.structure(got) == jax.tree.structure(want)


def test_what_the_trace_depends_on_changes_the_key(cache, monkeypatch):
    def key(*args):
        leaves, treedef = jax.tree_util.tree_flatten(args)
        return ec.entry_key(_f, treedef, leaves, [eqx.is_array(a) for a in leaves])

    x = jnp.ones(5)
    base = key(_model(), x)
    assert key(_model(), x) == base  # rebuilt alike: same key
    assert key(_model(k=3.0000001), x) != base  # a constant in a closure
    assert key(_model(gain=2.5), x) != base  # a static number
    assert key(_model(), jnp.ones(6)) != base  # a shape
    assert key(_model(), jnp.ones(5, dtype=jnp.float32)) != base  # a dtype
    assert key(_model(), jnp.asarray(np.float64(1.0))) != key(_model(), jnp.asarray(1.0))  # weak
    monkeypatch.setattr(ec, "source_digest", lambda: "another esorl")
    assert key(_model(), x) != base  # changed esorl source
    monkeypatch.undo()
    monkeypatch.setattr(ec, "_versions", lambda: "jax=0.0.1")
    assert key(_model(), x) != base  # another jax version
    monkeypatch.undo()
    monkeypatch.setattr(ec, "host_cpu", lambda: "another CPU model")
    assert key(_model(), x) != base  # another CPU: the entry's executable is its machine code
    monkeypatch.undo()
    monkeypatch.setenv("EQX_ON_ERROR", "off")
    assert key(_model(), x) != base  # another equinox check mode


def test_two_experiments_that_differ_in_one_number_get_two_keys(cache):
    cfg, _ = read_config(EXAMPLES / "example1.toml")

    def key(c):
        exp = load_experiment(c)
        loop = S.ClosedLoop(exp.plant, exp.controller)
        y0 = S.initial_loop_state(exp.plant, exp.controller, exp.x0, exp.z0, exp.state0)
        args = (loop, y0, jnp.zeros(3), jnp.asarray(1.0), exp.options, 100)
        leaves, treedef = jax.tree_util.tree_flatten(args)
        return ec.entry_key(S.solve, treedef, leaves, [eqx.is_array(a) for a in leaves])

    k1 = key(cfg)
    assert key(read_config(EXAMPLES / "example1.toml")[0]) == k1  # built again: the same key
    changes = (
        ("plant", "f", cfg["plant"]["f"].replace("2.5*x2", "2.5000001*x2")),  # an expression
        ("nominal", "g0", "cos(2*x1) + 2.0000001"),
        ("learning", "basis", ["x1**2", "x1*x2", "1.0000001*x2**2"]),
        ("learning", "grid", {"box": [[-2, 2], [-2, 2]], "points": 4}),  # shapes
    )  # numbers held in arrays (gains, eps, ...) are inputs of the trace: the same key serves
    for table, name, value in changes:
        changed = copy.deepcopy(cfg)
        assert changed[table][name] != value
        changed[table][name] = value
        assert key(changed) != k1, (table, name)


def _g(m: Model, a: jax.Array, x: jax.Array) -> jax.Array:
    TRACES.append(1)
    return m.gain * a * x + m.w * x


def test_a_closure_bakes_its_constants_in_and_keys_them_by_value(cache):
    """cached_closure: the bound model and array are constants of the trace (the numbers of a
    jax.jit of the closure, bit for bit), two values of one constant two entries, and a new
    closure over equal values reads the entry without tracing."""
    m, x = _model(), jnp.linspace(-1.0, 2.0, 5)
    a = np.full(5, 1.0 / 3.0)
    want = jax.jit(lambda x: _g(m, a, x))(x)
    got = ec.cached_closure(_g, m, a)(x)
    assert np.asarray(got).tobytes() == np.asarray(want).tobytes()
    other = ec.cached_closure(_g, m, a + 1e-12)(x)
    assert len(_entries(cache)) == 2 and not np.array_equal(np.asarray(other), np.asarray(got))
    TRACES.clear()
    again = ec.cached_closure(_g, _model(), a.copy())(x)
    assert TRACES == [] and np.asarray(again).tobytes() == np.asarray(want).tobytes()


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty"])
def test_a_corrupt_or_truncated_entry_is_ignored_and_replaced(cache, damage):
    m, x = _model(), jnp.linspace(-1.0, 2.0, 5)
    want = eqx.filter_jit(_f)(m, x)
    ec.CachedJit(_f)(m, x)
    (path,) = cache.iterdir()
    good = path.read_bytes()
    bad = {
        "truncate": good[: len(good) // 2],
        "flip": good[:-10] + bytes([good[-10] ^ 0xFF]) + good[-9:],
        "garbage": b"\x00not an entry" * 50,
        "empty": b"",
    }[damage]
    path.write_bytes(bad)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = ec.CachedJit(_f)(m, x)
    assert any("ignoring the unreadable entry" in str(w.message) for w in caught) or not bad
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    assert isinstance(ec._read(cache, path.stem), tuple)  # traced again and rewritten, complete
    assert _entries(cache) == [path.name]


def test_concurrent_writers_leave_one_complete_entry(cache):
    key = "k" * 64
    payloads = [bytes([i]) * 300_000 for i in range(8)]
    threads = [
        threading.Thread(target=ec._write, args=(cache, key, p, b"tree", "f")) for p in payloads
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    got = ec._read(cache, key)
    assert isinstance(got, tuple) and got[1] == b"tree" and got[0] in payloads
    assert _entries(cache) == [f"{key}.esx"]  # no temporary file left behind


def test_the_cache_can_be_switched_off(tmp_path, monkeypatch):
    monkeypatch.setenv("ESORL_EXPORT_CACHE", "0")
    assert ec.set_directory(tmp_path / "e") is None and ec.directory() is None
    monkeypatch.delenv("ESORL_EXPORT_CACHE")
    try:
        esorl.enable_compile_cache(tmp_path / "jax")
        assert ec.directory() == tmp_path / "jax" / "export"
        monkeypatch.setenv("ESORL_EXPORT_CACHE", "0")
        assert ec.directory() is None  # read at every call
        cj = ec.CachedJit(_f)
        cj(_model(), jnp.ones(5))
        assert not (tmp_path / "jax" / "export").exists() or not _entries(
            tmp_path / "jax" / "export"
        )
        monkeypatch.setenv("ESORL_CACHE_DIR", "off")
        monkeypatch.delenv("ESORL_EXPORT_CACHE")
        assert esorl.enable_compile_cache() is None and ec.directory() is None  # --no-cache
    finally:
        ec.set_directory(None)
        jax.config.update("jax_compilation_cache_dir", None)


def _with_callback(x):
    def host(v):
        return np.asarray(v) * 2.0

    return jax.pure_callback(host, jax.ShapeDtypeStruct(x.shape, x.dtype), x) + 1.0


def test_a_function_export_cannot_express_falls_back_and_is_marked(cache):
    x = jnp.arange(3.0)
    cj = ec.CachedJit(_with_callback)
    np.testing.assert_array_equal(cj(x), np.arange(3.0) * 2 + 1)
    names = _entries(cache)
    assert len(names) == 1 and names[0].endswith(".none")  # host callback: not exportable
    assert (cache / names[0]).read_text()  # why it is not exportable
    np.testing.assert_array_equal(ec.CachedJit(_with_callback)(x), np.arange(3.0) * 2 + 1)
    assert _entries(cache) == names


def test_the_solve_and_the_controller_step_from_the_cache_match_a_fresh_trace(cache, example1):
    """Example 1 (short horizon): simulate with the cache off, writing it, reading it; and
    Controller.step: bitwise the same series and controls."""
    exp = dataclasses.replace(example1, t_final=0.5)
    runs = []
    for mode in ("off", "write", "read"):
        ec.set_directory(None if mode == "off" else cache)
        S._solve_cached._memo.clear()
        runs.append(esorl.run(exp))
    for key in ("x", "xhat", "theta_c", "theta_v", "J", "a4"):
        a, b, c = (np.asarray(r.series[key]) for r in runs)
        assert a.tobytes() == b.tobytes() == c.tobytes(), key
    assert runs[0].summary()["n_steps"] == runs[2].summary()["n_steps"]

    from esorl._loops import sampled as SM

    us = []
    for mode in ("off", "write", "read"):
        ec.set_directory(None if mode == "off" else cache)
        SM._controller_step_jit._memo.clear()
        ctrl = esorl.Controller.from_toml(EXAMPLES / "example1.toml")
        us.append([ctrl.step(1.5 - 0.01 * k, 1e-3 * (1 + k % 2)) for k in range(6)])
        us[-1].append(np.asarray(ctrl.state.theta_c).tobytes())
    assert us[0] == us[1] == us[2]
    assert any(p.name.endswith(".esx") for p in cache.iterdir())


_SUMMARY = """
import dataclasses, hashlib, sys, numpy as np, jax
from esorl import load_experiment
from esorl._base import export_cache as ec
from esorl._studies import batch
ec.set_directory(None if sys.argv[1] == "off" else sys.argv[1])
real, traced = batch._summary_impl, []
def counting(*a, **k):
    traced.append(1)
    return real(*a, **k)
batch._summary_impl = counting
import equinox as eqx
real_batch = batch._batch_impl
def counting_batch(*a, **k):
    traced.append(1)
    return real_batch(*a, **k)
batch._batch_jit.jitted = eqx.filter_jit(counting_batch)  # keyed by _batch_impl all the same
exp = dataclasses.replace(load_experiment(sys.argv[2]), t_final=0.5)
members = {"initial.x": np.array([[1.0, -1.0], [0.5, 0.2], [-1.5, 1.9], [3.0, 0.0]])}
s = batch.simulate_summary(exp, members, block=4)
frame = s.table().to_csv(float_format="%.17g")
ends = b"".join(np.asarray(a).tobytes() for a in jax.tree.leaves(s.y_end))
full = batch.simulate_batch(exp, members).table().drop(columns="wall_batch_s", errors="ignore")
frame += full.to_csv(float_format="%.17g")  # the full batch's program: kept alike
from esorl import run
from esorl._loops import simulate
solves = []
def counting_solve(*a, **k):
    solves.append(1)
    return simulate.solve(*a, **k)
simulate._solve_cached.jitted = eqx.filter_jit(counting_solve)  # keyed by solve all the same
r = run(exp)  # the single run's solve (and its monitors, checks) from the cache too
series = b"".join(np.asarray(r.series[k]).tobytes() for k in ("x", "xhat", "theta_c", "J", "a4"))
print(len(jax.devices()), len(traced), hashlib.sha256(frame.encode() + ends).hexdigest(),
      len(solves), hashlib.sha256(series).hexdigest(), r.summary()["n_steps"])
"""


def _fresh_processes(code: str, modes: list[str], *args: str) -> list[list[str]]:
    """``python -c code MODE *args`` in fresh processes on two host devices, in equinox's NaN
    check mode (as the ``esorl`` command runs; under ``raise`` equinox's checks are host
    callbacks, which an export cannot hold): each one's printed words."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "ESORL_EXPORT_CACHE": "1", "EQX_ON_ERROR": "nan"}  # fmt: skip
    runs = []
    for mode in modes:
        p = subprocess.run([sys.executable, "-c", code, mode, *args], env=env, text=True,
                           capture_output=True, timeout=600)  # fmt: skip
        assert p.returncode == 0, p.stderr[-3000:]
        runs.append(p.stdout.split())
    return runs


def test_a_summary_study_from_the_cache_matches_a_fresh_trace_and_traces_nothing(tmp_path):
    """simulate_summary's specialised program (the study's constants inside it, the members over
    two devices) is kept too: a fresh process reads its entry and traces nothing, and the table
    and final states are those of a run without the cache, bit for bit; so are the full batch's
    table (``simulate_batch``) and the single run's series and step count (``esorl.run``, its
    solve read from the cache, not traced)."""
    d = str(tmp_path / "export")
    runs = _fresh_processes(_SUMMARY, ["off", d, d], str(EXAMPLES / "example1.toml"))
    assert [r[0] for r in runs] == ["2", "2", "2"]
    assert [r[1] for r in runs] == ["2", "2", "0"]  # summary, full batch: traced; read
    assert runs[0][2] == runs[1][2] == runs[2][2]
    assert [r[3] for r in runs] == ["1", "1", "0"]  # the single run's solve: the same
    assert runs[0][4:] == runs[1][4:] == runs[2][4:]
    assert any(p.suffix == ".esx" for p in Path(d).iterdir())


_SHARDED = """
import sys, numpy as np, jax, jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
from esorl._base import export_cache as ec
ec.set_directory(None if sys.argv[1] == "off" else sys.argv[1])
traced = []
mesh = Mesh(np.asarray(jax.devices()[:2]), ("m",))
def f(x):
    traced.append(1)
    g = jax.shard_map(lambda v: jnp.sin(v) * 3.0 + v**2, mesh=mesh, in_specs=(P("m"),),
                      out_specs=P("m"), check_vma=False)
    return {"y": g(x), "s": jnp.sum(x)}
x = jnp.linspace(-1.0, 1.0, 8)
out = ec.CachedJit(f)(jax.device_put(x, NamedSharding(mesh, P("m"))))  # split: kept
again = ec.CachedJit(f)(x)  # not split: another key; JAX could not call its export: not kept
assert np.asarray(again["y"]).tobytes() == np.asarray(out["y"]).tobytes()
print(len(jax.devices()), len(traced) - 1, np.asarray(out["y"]).tobytes().hex(), float(out["s"]))
"""


def test_a_function_sharded_over_two_devices_is_read_back_in_a_fresh_process(tmp_path):
    """A trace over two host devices (``shard_map``, as a batch over devices is) on an input split
    over them: a second process reads the entry (no trace) and gives the numbers of the process
    that wrote it and of plain filter_jit. JAX calls such an export only in a two-device context,
    which the input's split gives; a call on an unsplit input is marked and runs traced."""
    d = str(tmp_path / "export")
    runs = _fresh_processes(_SHARDED, ["off", d, d])
    assert [r[0] for r in runs] == ["2", "2", "2"]
    assert [r[1] for r in runs] == ["1", "1", "0"]
    assert runs[0][2:] == runs[1][2:] == runs[2][2:]
    kept = sorted(p.suffix for p in Path(d).iterdir())
    assert kept == [".esx", ".none"]  # the unsplit call: marked, run by filter_jit


_EXECUTABLE = """
import json, sys, numpy as np, jax, jax.numpy as jnp
import esorl
from esorl._base import export_cache as ec
from pathlib import Path
esorl.enable_compile_cache(sys.argv[1])  # as the esorl command runs: the compile cache on
requests = []
jax.monitoring.register_event_listener(
    lambda e, **k: requests.append(e) if e.endswith("compile_requests_use_cache") else None)
def f(a, b):  # LAPACK (eigvalsh, solve): kernels JAX sets up when it lowers such a call
    return {"eig": jnp.linalg.eigvalsh(a @ a.T + 3.0 * jnp.eye(3)), "x": jnp.linalg.solve(a, b)}
a = jnp.asarray([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
b = jnp.asarray([1.0, -2.0, 0.5])
def heads():
    return [json.loads(p.read_bytes().split(b"\\n")[1])["n_exec"]
            for p in sorted(Path(sys.argv[1], "export").glob("*.esx"))]
requests.clear()
out = ec.CachedJit(f)(a, b)
words = [len(requests), heads()]
if sys.argv[2] == "again":  # the entry removed: traced, and compiled from the compile cache
    for p in Path(sys.argv[1], "export").glob("*.esx"):
        p.unlink()
    again = ec.CachedJit(f)(a, b)
    assert all(np.asarray(again[k]).tobytes() == np.asarray(out[k]).tobytes() for k in out)
    words.append(heads())
print(*[json.dumps(w).replace(" ", "") for w in words],
      *[np.asarray(out[k]).tobytes().hex() for k in sorted(out)])
"""


def test_an_entry_keeps_the_compiled_program_that_a_fresh_process_runs_without_compiling(
    tmp_path,
):
    """With the compile cache on (the ``esorl`` command), an entry holds the compiled executable
    (``jax.experimental.serialize_executable``, signed with the entry): a fresh process loads
    and runs it, with no compile request, LAPACK calls included, and gets bitwise the numbers
    of the process that wrote it and of filter_jit. An executable that XLA read from the compile
    cache (its machine code is not in it when serialised again, jaxlib 0.10) is not stored."""
    d = str(tmp_path / "jax")
    env = {**os.environ, "ESORL_CACHE_KEY": str(tmp_path / "key"), "EQX_ON_ERROR": "nan"}
    runs = []
    for mode in ("write", "again"):
        p = subprocess.run([sys.executable, "-c", _EXECUTABLE, d, mode], env=env, text=True,
                           capture_output=True, timeout=600)  # fmt: skip
        assert p.returncode == 0, p.stderr[-3000:]
        runs.append(p.stdout.split())
    (requests_w, heads_w, *nums_w), (requests_r, _, heads_again, *nums_r) = runs
    assert int(requests_w) >= 1 and json.loads(heads_w)[0] > 0  # compiled, executable kept
    assert int(requests_r) == 0  # the second process compiled nothing: it ran the executable
    assert json.loads(heads_again) == [0]  # compiled from the compile cache: not kept
    a = jnp.asarray([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
    want = jax.jit(lambda a, b: {"eig": jnp.linalg.eigvalsh(a @ a.T + 3.0 * jnp.eye(3)),
                                 "x": jnp.linalg.solve(a, b)})(a, jnp.asarray([1.0, -2.0, 0.5]))  # fmt: skip
    assert nums_w == nums_r == [np.asarray(want[k]).tobytes().hex() for k in sorted(want)]
