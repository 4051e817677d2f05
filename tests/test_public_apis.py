"""esorl uses only the public APIs of the libraries it builds on (JAX, equinox, diffrax, Ray, ...).

A private name (a module path or attribute starting with ``_``) can change or vanish in any
release of those libraries; the check reads every module of ``src/esorl`` with ``ast``.
"""

from __future__ import annotations

import ast
import sys
import types
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "esorl"
LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "ray", "atexit")


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_uses(source: str) -> list[str]:
    """The private names of :data:`LIBRARIES` that ``source`` imports or reads."""
    tree = ast.parse(source)
    found: list[str] = []
    bound: dict[str, str] = {}  # local name -> the library path it stands for
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] in LIBRARIES:
                    if any(_private(p) for p in parts):
                        found.append(alias.name)
                    bound[alias.asname or parts[0]] = alias.name if alias.asname else parts[0]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            parts = node.module.split(".")
            if parts[0] in LIBRARIES:
                for alias in node.names:
                    path = f"{node.module}.{alias.name}"
                    if any(_private(p) for p in [*parts, alias.name]):
                        found.append(path)
                    bound[alias.asname or alias.name] = path
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            chain, base = [], node
            while isinstance(base, ast.Attribute):
                chain.append(base.attr)
                base = base.value
            if isinstance(base, ast.Name) and base.id in bound and any(map(_private, chain)):
                found.append(f"{bound[base.id]}.{'.'.join(reversed(chain))}")
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "setattr", "hasattr")
            and len(node.args) >= 2
            and isinstance(node.args[0], ast.Name)
            and node.args[0].id in bound
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
            and _private(node.args[1].value)
        ):
            found.append(f"{bound[node.args[0].id]}.{node.args[1].value}")
    return sorted(set(found))


def test_the_check_finds_private_names():
    source = (
        "import atexit\n"
        "import jax\n"
        "import equinox._errors as eqx_errors\n"
        "from jax._src import xla_bridge\n"
        "from ray import _private\n"
        "import jax.numpy as jnp\n"
        "atexit._run_exitfuncs()\n"
        "getattr(xla_bridge, '_backends')\n"
        "jax.config._read('x')\n"
        "jnp._x\n"
        "print(jax.__version__, jax.numpy.ones(2), atexit.register, self._private)\n"
    )
    assert private_uses(source) == [
        "atexit._run_exitfuncs",
        "equinox._errors",
        "jax._src.xla_bridge",
        "jax._src.xla_bridge._backends",
        "jax.config._read",
        "jax.numpy._x",
        "ray._private",
    ]


@pytest.mark.parametrize("path", sorted(SRC.rglob("*.py")), ids=lambda p: str(p.relative_to(SRC)))
def test_no_module_uses_a_private_api_of_a_library(path):
    assert private_uses(path.read_text()) == []


def test_the_ray_backend_lets_ray_choose_the_cluster(monkeypatch):
    """ray.init() without num_cpus: the cluster given by --address, else Ray's own resolution
    ($RAY_ADDRESS, else a local one with the machine's cores); passing num_cpus fails when Ray
    connects to an existing cluster."""
    from esorl._studies import cluster, sweep

    calls: list[tuple[tuple, dict]] = []
    monkeypatch.setattr(cluster, "check_listening", lambda address: None)  # no head to reach

    class Stop(Exception):
        pass

    def init(*args, **kwargs):
        calls.append((args, kwargs))
        raise Stop

    fake = types.SimpleNamespace(is_initialized=lambda: False, init=init)
    monkeypatch.setitem(sys.modules, "ray", fake)
    for address in (None, "10.0.0.1:6379"):
        with pytest.raises(Stop):
            sweep._ray_run([], None, [], lambda i, table: None, address=address)  # type: ignore[arg-type]
    assert [kw.get("address") for _, kw in calls] == [None, "10.0.0.1:6379"]
    for args, kwargs in calls:
        assert args == () and not {"num_cpus", "num_gpus", "resources"} & set(kwargs)


def test_the_version_is_written_once_in_pyproject():
    import tomllib

    import esorl
    from esorl._base import checkpoint

    pyproject = tomllib.loads((SRC.parents[1] / "pyproject.toml").read_text())
    assert esorl.__version__ == checkpoint.esorl_version() == pyproject["project"]["version"]
    tree = ast.parse((SRC / "_base" / "checkpoint.py").read_text())
    imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    imported += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
    assert "esorl" not in imported  # the checkpoint module does not import the whole package
