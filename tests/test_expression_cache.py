"""The expression cache (esorl._config.experiment + esorl._base.expressions): a warm build takes
the JAX functions of a file's expressions from disk without importing sympy, they are the same
functions (same code, same trace, same numbers bit for bit), a bad expression is still rejected,
a damaged entry is ignored and rewritten, and another expression is another entry."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from esorl._base import export_cache as ec
from esorl._base import expressions as X
from esorl._base.errors import ConfigError
from esorl._config.experiment import build
from esorl._config.load import read_config

EXAMPLE1 = Path(__file__).resolve().parents[1] / "examples" / "example1.toml"


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An export cache (and with it the expression cache) in a temporary directory."""
    monkeypatch.delenv("ESORL_EXPORT_CACHE", raising=False)
    d = ec.set_directory(tmp_path / "export")
    yield d
    ec.set_directory(None)


def _entries(d: Path) -> list[Path]:
    folder = d / "expressions"
    return sorted(folder.glob("*.json")) if folder.exists() else []


def _f_by_hand(x1: float, x2: float, z1: float, w: float) -> float:
    """Example 1's f (eq. (55)), written out with math: the reference from outside the code."""
    return -x1 - 2.5 * x2 + w + z1**2 + 0.5 * (x1 + x2) * (math.cos(2 * x1) + 2) ** 2


_CHILD = """
import json, sys
import jax.numpy as jnp
import esorl
from esorl._base import export_cache
from esorl._config.load import load_experiment
export_cache.set_directory(sys.argv[1])
exp = load_experiment(sys.argv[2])
x, z, w, t = jnp.asarray([0.3, -1.1]), jnp.asarray([0.7]), jnp.asarray(0.2), jnp.asarray(1.5)
p, lr = exp.plant, exp.controller.learner
vals = [p.f(x, z, w, t), p.g(x, z, w, t), p.fz(x, z, w, t), p.disturbance(t),
        lr.nominal.f0_raw(x), lr.nominal.g0_raw(x), lr.basis.phi(x)]
out = [float(v) for v in jnp.concatenate([jnp.ravel(jnp.asarray(v)) for v in vals])]
print(json.dumps({"sympy": "sympy" in sys.modules, "values": [v.hex() for v in out]}))
"""


def _child(export_dir: Path) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(export_dir), str(EXAMPLE1)],
        capture_output=True, text=True, check=True, timeout=300,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_second_build_uses_no_sympy_and_gives_bitwise_the_same_functions(tmp_path):
    export_dir = tmp_path / "export"
    first = _child(export_dir)  # parses with sympy, writes the entry
    assert first["sympy"] and len(_entries(export_dir)) == 1
    second = _child(export_dir)  # from the entry
    assert not second["sympy"]
    assert second["values"] == first["values"]  # bit for bit (float.hex)
    f = float.fromhex(second["values"][0])
    assert f == pytest.approx(_f_by_hand(0.3, -1.1, 0.7, 0.2), rel=1e-14)
    assert float.fromhex(second["values"][6]) == pytest.approx(0.09, rel=1e-15)  # x1**2


def test_a_rebuilt_function_traces_to_the_same_program():
    syms = ["x1", "x2"]
    exprs = [X.parse(e, syms, name="e") for e in ("x1**2 + sin(x2)*max(x1, x2)", "abs(x1)/3")]
    fn = X.to_jax(exprs, syms)
    assert fn.portable is not None
    X._rebuild.cache_clear()  # a fresh process: nothing rebuilt yet
    again = X.rebuild(fn.portable)
    assert again is not fn
    spec = jax.ShapeDtypeStruct((), jnp.float64)
    assert str(jax.make_jaxpr(again)(spec, spec)) == str(jax.make_jaxpr(fn)(spec, spec))
    assert ec.fingerprint(again) == ec.fingerprint(fn)  # the export cache's key: the same
    a = (jnp.asarray(0.4), jnp.asarray(-2.0))
    assert again(*a).tolist() == fn(*a).tolist()


def test_the_entry_holds_the_functions_of_a_successful_build_only(cache):
    cfg, _ = read_config(EXAMPLE1)
    build(copy.deepcopy(cfg), EXAMPLE1)
    assert len(_entries(cache)) == 1
    bad = copy.deepcopy(cfg)
    bad["plant"]["f"] = "-x1 + 1/(x2 - x2)"
    with pytest.raises(ConfigError, match="f"):
        build(bad, EXAMPLE1)
    assert len(_entries(cache)) == 1  # nothing stored for the file that failed
    with pytest.raises(ConfigError, match="f"):  # and it fails the same way again
        build(copy.deepcopy(bad), EXAMPLE1)
    bad_obs = copy.deepcopy(cfg)
    bad_obs["observer"]["eps"] = -1.0  # valid expressions (a hit), another table is not
    with pytest.raises(ConfigError, match="eps"):
        build(bad_obs, EXAMPLE1)


def test_another_number_in_an_expression_is_another_entry(cache):
    cfg, _ = read_config(EXAMPLE1)
    a = build(copy.deepcopy(cfg), EXAMPLE1)
    other = copy.deepcopy(cfg)
    other["plant"]["f"] = other["plant"]["f"].replace("2.5*x2", "2.25*x2")
    b = build(other, EXAMPLE1)
    assert len(_entries(cache)) == 2
    x, z, w, t = jnp.asarray([1.0, 1.0]), jnp.asarray([0.0]), jnp.asarray(0.0), jnp.asarray(0.0)
    assert float(a.plant.f(x, z, w, t) - b.plant.f(x, z, w, t)) == pytest.approx(-0.25)


def test_a_damaged_entry_is_ignored_and_rewritten(cache):
    cfg, _ = read_config(EXAMPLE1)
    ref = build(copy.deepcopy(cfg), EXAMPLE1)
    (path,) = _entries(cache)
    good = path.read_text()
    x = jnp.asarray([0.3, -1.1])
    for damaged in (good[: len(good) // 2], good.replace('"x1', '"y1', 1), "[]"):
        path.write_text(damaged)
        exp = build(copy.deepcopy(cfg), EXAMPLE1)
        assert (
            exp.controller.learner.basis.phi(x).tolist()
            == ref.controller.learner.basis.phi(x).tolist()
        )
        assert path.read_text() == good  # rewritten


def test_the_cache_keeps_at_most_its_number_of_entries(cache, monkeypatch):
    from esorl._config import experiment

    monkeypatch.setattr(experiment, "MAX_EXPRESSION_ENTRIES", 2)
    cfg, _ = read_config(EXAMPLE1)
    for k in range(4):
        other = copy.deepcopy(cfg)
        other["plant"]["disturbance"] = f"0.{k + 1}*sin(t)"
        build(other, EXAMPLE1)
    assert len(_entries(cache)) == 2
