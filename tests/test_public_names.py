"""The public names of ``esorl/__init__.py`` agree: the lazy table ``_LAZY`` (name -> module), the
imports for type checkers under ``if TYPE_CHECKING:`` and ``__all__`` (issue 29, item 7).

Read from the file's syntax tree, so that the test sees what a type checker sees; every name is
then imported for real, from the module ``_LAZY`` names.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import esorl

INIT = Path(esorl.__file__)


def _tree() -> ast.Module:
    return ast.parse(INIT.read_text(encoding="utf-8"))


def _type_checking_imports(tree: ast.Module) -> dict[str, str]:
    """name -> module of every ``from M import N as N`` under ``if TYPE_CHECKING:``."""
    out: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            for imp in node.body:
                assert isinstance(imp, ast.ImportFrom) and imp.module is not None
                for alias in imp.names:
                    assert alias.asname == alias.name, f"{alias.name}: import it 'as' itself"
                    assert alias.name not in out, f"{alias.name} imported twice"
                    out[alias.name] = imp.module
    return out


def _eager_imports(tree: ast.Module) -> set[str]:
    """The public names imported at the top level (``from esorl._base... import X as X``)."""
    return {
        alias.name
        for node in tree.body
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("esorl.")
        for alias in node.names
        if alias.asname == alias.name
    }


def test_the_type_checking_imports_are_the_lazy_table():
    lazy = esorl._LAZY
    checked = _type_checking_imports(_tree())
    assert set(checked) == set(lazy), (
        f"only in _LAZY: {sorted(set(lazy) - set(checked))}; "
        f"only under TYPE_CHECKING: {sorted(set(checked) - set(lazy))}"
    )
    wrong = {k: (lazy[k], checked[k]) for k in lazy if lazy[k] != checked[k]}
    assert not wrong, f"a name's module differs (_LAZY, TYPE_CHECKING): {wrong}"


def test_all_holds_every_public_name_once_and_each_one_imports():
    tree = _tree()
    names = list(esorl.__all__)
    assert len(names) == len(set(names)), "a name twice in __all__"
    assert set(names) == _eager_imports(tree) | set(esorl._LAZY)
    for name in names:
        value = getattr(esorl, name)
        module = esorl._LAZY.get(name)
        if module is not None:
            assert value is getattr(importlib.import_module(module), name)
    assert sorted(dir(esorl)) == dir(esorl) and set(names) <= set(dir(esorl))
