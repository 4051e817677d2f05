"""The architecture: no import cycle, every module imports on its own, imports go down the floors.

The import graph is read from the source by ``docs/architecture.py`` (every import counts:
top-level, inside functions, under ``if TYPE_CHECKING:``); ``docs/architecture.md`` is its output.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "esorl"

# The architecture's intent: the folders' floors, bottom to top. The package root
# (esorl/__init__.py) and the public modules beside it (esorl.gym, esorl.control_adapter) sit
# above them all: they may import anything, and nothing inside a folder may import them.
FLOORS = ("_base", "_core", "_config", "_loops", "_experiments", "_studies", "_adapters", "_cli")

# Each module is imported in a fresh process, forked from a server that has loaded only the
# third-party libraries esorl imports at top level (JAX alone costs ~1 s a process). The package
# root is found but not run, so that its own import order cannot hide a cycle: the target's
# imports alone decide which esorl modules load, and in what order.
IMPORT_ALONE = """
import importlib, importlib.util, json, multiprocessing, sys, traceback
job = json.load(sys.stdin)
for name in job["preload"]:
    try:
        importlib.import_module(name)
    except Exception:
        pass  # the target's own import reports it

def import_alone(name):
    try:
        if name != "esorl":
            spec = importlib.util.find_spec("esorl")
            sys.modules["esorl"] = importlib.util.module_from_spec(spec)
        importlib.import_module(name)
    except BaseException:
        lines = traceback.format_exc(limit=-6).splitlines()
        return "\\n".join(line for line in lines if "<frozen importlib" not in line)
    return None

with multiprocessing.get_context("fork").Pool(job["workers"], maxtasksperchild=1) as pool:
    json.dump(dict(zip(job["modules"], pool.map(import_alone, job["modules"], 1))), sys.stdout)
"""


def _third_party(package: Path) -> list[str]:
    """The libraries the package imports at the top level of its modules."""
    found = set()
    for path in package.rglob("*.py"):
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.Import):
                found |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                found.add(node.module)
    roots = {"esorl", "__future__", *sys.stdlib_module_names}
    return sorted(name for name in found if name.split(".")[0] not in roots)


def _load_script():
    spec = importlib.util.spec_from_file_location("architecture", ROOT / "docs" / "architecture.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


arch = _load_script()


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return arch.import_graph(PACKAGE)


def _floor(module: str, graph: dict[str, set[str]]) -> int:
    folder = arch.folder_of(module, graph)
    if folder == "esorl":
        return len(FLOORS)
    assert folder in FLOORS, f"folder {folder} (of {module}) is not in FLOORS: give it a floor"
    return FLOORS.index(folder)


def _climbing(imports, graph) -> list[str]:
    """The imports that point up a floor, as 'source -> target (where)' lines."""
    lines = set()
    for imp in imports:
        if _floor(imp.target, graph) > _floor(imp.source, graph):
            where = f"in {imp.function}" if imp.function else "top level"
            where += ", TYPE_CHECKING" if imp.type_checking else ""
            lines.add(f"{imp.source} -> {imp.target} ({where})")
    return sorted(lines)


def test_the_import_reader_counts_every_kind_of_import(tmp_path):
    files = {
        "__init__.py": "",
        "_a/__init__.py": "",
        "_a/y.py": "",
        "_a/z.py": "",
        "_b/__init__.py": "",
        "_b/w.py": "",
        "_b/v.py": "",
        "_a/x.py": (
            "from typing import TYPE_CHECKING\n"
            "import esorl._b.w\n"
            "from esorl._a import y as Y\n"
            "from . import z\n"
            "if TYPE_CHECKING:\n"
            "    from .._b import v\n"
            "class C:\n"
            "    def f(self):\n"
            "        from esorl import __version__\n"
        ),
    }
    for name, text in files.items():
        (tmp_path / "esorl" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "esorl" / name).write_text(text)
    package = tmp_path / "esorl"
    graph = arch.import_graph(package)
    assert graph["esorl._a.x"] == {"esorl._a.y", "esorl._a.z", "esorl._b.w", "esorl._b.v", "esorl"}
    local = [(i.source, i.target, i.function) for i in arch.function_local_imports(package)]
    assert local == [("esorl._a.x", "esorl", "C.f")]
    assert [i.target for i in arch.imports(package) if i.type_checking] == ["esorl._b.v"]
    assert arch.folder_of("esorl._a.x", graph) == "_a" and arch.folder_of("esorl", graph) == "esorl"
    assert arch.cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_import_graph_has_no_cycle(graph):
    found = arch.cycles(graph)
    lines = [
        ", ".join(c)
        + ": "
        + "; ".join(f"{s} -> {t}" for s in c for t in sorted(graph[s]) if t in c)
        for c in found
    ]
    assert found == [], "import cycles (every import counted):\n" + "\n".join(lines)


def test_every_module_imports_on_its_own():
    names = sorted(arch.modules(PACKAGE))
    job = {"modules": names, "preload": _third_party(PACKAGE), "workers": 3}
    run = subprocess.run(
        [sys.executable, "-c", IMPORT_ALONE],
        input=json.dumps(job),
        capture_output=True,
        text=True,
        env={**os.environ, "ESORL_CACHE_DIR": "off"},
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    failed = {name: error for name, error in json.loads(run.stdout).items() if error}
    report = "\n\n".join(f"{name}:\n{error}" for name, error in failed.items())
    assert failed == {}, f"modules that do not import on their own:\n\n{report}"


def test_function_local_imports_of_esorl_only_point_down(graph):
    local = arch.function_local_imports(PACKAGE)
    climbing = _climbing(local, graph)
    assert climbing == [], (
        f"{len(local)} function-local imports of esorl modules; these point up a floor "
        f"(floors, bottom to top: {', '.join(FLOORS)}, then the package root):\n"
        + "\n".join(climbing)
    )


def test_every_import_goes_to_the_same_or_a_lower_floor(graph):
    climbing = _climbing(arch.imports(PACKAGE), graph)
    assert climbing == [], (
        f"imports that point up a floor (floors, bottom to top: {', '.join(FLOORS)}, then the "
        "package root esorl and its public modules, which nothing inside a folder may import):\n"
        + "\n".join(climbing)
    )


def test_docs_architecture_md_is_generated_from_the_code():
    message = arch.check()
    assert message is None, message
