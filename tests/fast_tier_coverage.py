"""Does the fast tier (``pytest -m "not slow"``) still touch every module of esorl?

    python -m coverage run --source=src/esorl,src/esorl_cli -m pytest -m "not slow" -q
    python tests/fast_tier_coverage.py [.coverage]

The tests that run the ``esorl`` command in a subprocess are measured only with coverage's
subprocess support (a ``.pth`` file calling ``coverage.process_startup()`` and
``COVERAGE_PROCESS_START`` naming a ``parallel = true`` configuration, then ``coverage
combine``): docs/testing.md.

Reads the coverage data of a test run and prints, for every module of ``src/esorl`` and
``src/esorl_cli``, the share of its statements that ran and whether the tier *touched* it: ran at
least one line inside a function or method body (a line run only when the module is imported,
a ``def`` or a module constant, does not count). Exits 1 when a module was not touched.
(``coverage`` is not a dependency of esorl: ``pip install coverage`` for this check.)
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def body_lines(path: Path) -> set[int]:
    """The lines inside function and method bodies, docstrings left out."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                body = body[1:]  # the docstring
            for stmt in body:
                lines.update(range(stmt.lineno, (stmt.end_lineno or stmt.lineno) + 1))
    return lines


def main() -> int:
    import coverage

    data_file = sys.argv[1] if len(sys.argv) > 1 else ".coverage"
    cov = coverage.Coverage(data_file=data_file)
    cov.load()
    data = cov.get_data()
    measured = {str(Path(f).resolve()): f for f in data.measured_files()}
    rows, untouched = [], []
    for path in sorted((ROOT / "src").rglob("*.py")):
        rel = path.relative_to(ROOT / "src")
        key = str(path.resolve())
        executed = set(data.lines(measured[key]) or []) if key in measured else set()
        analysis = cov.analysis2(str(path)) if key in measured else None
        statements = set(analysis[1]) if analysis else set()
        share = len(executed & statements) / len(statements) if statements else 1.0
        bodies = body_lines(path)
        # a module without functions (re-exports) is touched when it was imported at all
        touched = bool(executed & bodies) if bodies else bool(executed)
        if not touched:
            untouched.append(str(rel))
        rows.append((str(rel), share, touched))
    print("| module | statements run | touched |")
    print("|---|---|---|")
    for rel, share, touched in rows:
        print(f"| {rel} | {share:.0%} | {'yes' if touched else '**no**'} |")
    print(f"\n{len(rows) - len(untouched)} of {len(rows)} modules touched")
    if untouched:
        print("not touched: " + ", ".join(untouched))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
