"""The fuzz study of issue 13 as code: mutated experiment files, run as a hostile user would.

Used by ``tests/test_fuzz.py`` (a few hundred mutations, CI) and ``benchmarks/fuzz_study.py`` (a
larger run that prints its counts). Not a test module itself (pytest collects ``test_*.py``).

What a mutation is (:func:`mutations`, a Hypothesis strategy): one of the example files
(``examples/*.toml``, ``examples/zoo/*.toml``) with one to three of

- a key or a whole table deleted;
- a value swapped for another type (bool, string, list, table where a number or text is expected);
- a number replaced by an extreme one (0, -1, 1e308, 1e-308, nan, inf, 1e30, 2**63 - 1, ...);
- an expression (plant, nominal model, disturbance, zero dynamics, basis, cost) replaced by a
  random expression tree of whitelisted and unknown names, huge powers, deep nesting, or an
  injection attempt (``__import__``, ``open``, lambda, comprehensions, f-strings, dunder access,
  walrus) whose payload would create a *canary* file.

How a case runs (:class:`Worker`): in a separate, long-lived Python process that reads one case
per line and answers one line, so that a case that hangs is killed after ``timeout`` seconds (and
the process restarted) and a crash of the interpreter is seen too. The worker calls
``esorl.load_experiment`` and, on a valid experiment, ``esorl.check_experiment`` (it simulates
the nominal loop from every data point: seconds per case, so a CI run checks only the first
``check_budget`` valid experiments). Outcomes (:data:`OUTCOMES`):

``ok``        the file is valid and every check ran;
``clean``     an ``esorl.ConfigError`` (or a subclass) with its message: what a user must get;
``traceback`` any other exception (its traceback is kept);
``hang``      no answer within the time bound;
``crash``     the worker process died;
``executed``  the canary file exists after the case: an expression ran code.
"""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml")) + sorted(
    (ROOT / "examples" / "zoo").glob("*.toml")
)
OUTCOMES = ("ok", "clean", "traceback", "hang", "crash", "executed")
#: The canary file's path inside a payload is this placeholder, replaced by the real path.
CANARY = "@CANARY@"

# --- what mutations are made of ----------------------------------------------------------------

EXTREME = [0, -1, 1, 0.0, -0.0, 1e308, -1e308, 1e-308, 5e-324, 1e30, -1e30, 1e-30, 2**63 - 1,
           -(2**63), 10**9, math.nan, math.inf, -math.inf, 0.5, 3]  # fmt: skip
SWAPS: list[Any] = [True, False, "1.0", "abc", "", [1, 2], [], {"a": 1}, {}, [[1, 2], [3]],
                    ["x1"], [True], "nan"]  # fmt: skip

SYMBOLS = ["x1", "x2", "x3", "x4", "z1", "z2", "w", "t", "u"]
FUNCS = ["sin", "cos", "exp", "log", "sqrt", "tanh", "abs", "atan", "sign"]
UNKNOWN = ["foo", "eval", "exec", "globals", "os", "sys", "getattr", "compile", "vars", "print"]
NUMBERS = ["0", "1", "2.5", "9", "1e308", "1e-308", "1e400", "0.0", "10**5000", "9**9**9"]

#: Fixed hostile expressions: the issue's cases (division by zero, huge powers, deep nesting,
#: sqrt(-1), exp overflow) and injection attempts (each would create the canary file).
SPECIAL = [
    "x1/0", "1/(1-1)", "log(0)", "sqrt(-1)", "exp(1e6)", "9**9**9", "10**5000", "2**(2**64)",
    "x1**(10**10)", "(x1+1)**1000000", "exp(exp(exp(1e3)))", "0**-1", "zoo", "oo", "nan", "I",
    "+".join(["x1"] * 3000), "-" * 5000 + "x1", "(" * 500 + "x1" + ")" * 500,
    "sin(" * 300 + "x1" + ")" * 300, "x1" + "**x1" * 400, "", " ", "1e", "x1 +", "x1 x2",
    "Piecewise((1, x1 > 0), (0, True))", "x1 if x2 else 1", "x1 < x2", "x1 and x2", "not x1",
    "x1[0]", "'text'", "b'x'", "...", "x1; x2", "x1\nx2", "{1: 2}", "{x1}", "[x1]", "(x1, x2)",
    "*x1", "x1 @ x2", "x1 // x2", "x1 % x2", "~x1", "x1 << 2", "x1 ^ x2", "x1 | x2", "0x10",
    "1_000", "1j", "x1.real", "x1.is_positive", "Symbol('q')", "sympify('1')", "S(1)",
    f"__import__('pathlib').Path('{CANARY}').touch()",
    f"__import__('os').system('touch {CANARY}')",
    f"open('{CANARY}', 'w')",
    f"(lambda: open('{CANARY}', 'w'))()",
    f"[open('{CANARY}', 'w') for _ in [1]]",
    f"{{open('{CANARY}', 'w') for _ in [1]}}",
    f"(open('{CANARY}', 'w') for _ in [1])",
    f"f'{{open(\"{CANARY}\", \"w\")}}'",
    f"(y := open('{CANARY}', 'w'))",
    f"eval(\"open('{CANARY}', 'w')\")",
    f"exec(\"open('{CANARY}', 'w')\")",
    f"getattr(__builtins__, 'open')('{CANARY}', 'w')",
    "x1.__class__.__mro__[-1].__subclasses__()",
    "().__class__.__base__.__subclasses__()",
    "x1.__class__", "__builtins__", "__import__", "globals()", "locals()", "vars()",
    f"sympify(\"open('{CANARY}', 'w')\")", f"Function('open')('{CANARY}')",
    "lambda: 1", "lambda x1: x1", "[i for i in range(10**9)]", "import os", "x1 = 1",
]  # fmt: skip


def hostile_cases(key: str) -> list[tuple[dict[str, Any], str]]:
    """Example 1 with each :data:`SPECIAL` expression put in ``key`` (the plant's ``f``, the
    nominal ``g0`` or the first ``basis`` function), with a label for the report."""
    base = tomllib.loads((ROOT / "examples" / "example1.toml").read_text())
    out = []
    for expr in SPECIAL:
        cfg = copy.deepcopy(base)
        if key == "basis":
            cfg["learning"]["basis"][0] = expr
        else:
            cfg["plant" if key == "f" else "nominal"][key] = expr
        out.append((cfg, f"example1: {key} = {expr[:80]!r}"))
    return out


def _leaves(cfg: Any, path: tuple = ()) -> list[tuple]:
    """Every path (a tuple of keys and list indices) of a parsed TOML, tables included."""
    out = []
    if isinstance(cfg, dict):
        for k, v in cfg.items():
            out.append((*path, k))
            out.extend(_leaves(v, (*path, k)))
    elif isinstance(cfg, list):
        for i, v in enumerate(cfg):
            out.append((*path, i))
            out.extend(_leaves(v, (*path, i)))
    return out


def _get(cfg: Any, path: tuple) -> Any:
    for p in path:
        cfg = cfg[p]
    return cfg


def _set(cfg: Any, path: tuple, value: Any) -> None:
    _get(cfg, path[:-1])[path[-1]] = value


def _delete(cfg: Any, path: tuple) -> None:
    parent = _get(cfg, path[:-1])
    del parent[path[-1]]


@st.composite
def expressions(draw: Any, depth: int = 4) -> str:
    """A random expression: a tree of whitelisted/unknown names and calls, numbers, operators."""
    if depth <= 0 or draw(st.integers(0, 3)) == 0:
        return draw(st.sampled_from(SYMBOLS + NUMBERS + UNKNOWN + ["__class__", "pi", "E"]))
    kind = draw(st.sampled_from(["bin", "bin", "call", "unknown_call", "unary", "power"]))
    a = draw(expressions(depth - 1))
    if kind == "bin":
        b = draw(expressions(depth - 1))
        op = draw(st.sampled_from(["+", "-", "*", "/", "**", "//", "%", "<", "==", "and"]))
        return f"({a} {op} {b})"
    if kind == "call":
        return f"{draw(st.sampled_from(FUNCS))}({a})"
    if kind == "unknown_call":
        return f"{draw(st.sampled_from(UNKNOWN))}({a})"
    if kind == "unary":
        return f"{draw(st.sampled_from(['-', '+', '~', 'not ']))}{a}"
    return f"({a})**{draw(st.sampled_from(['2', '0.5', '-1', '1e308', '10**6', '9**9']))}"


def _expression_paths(cfg: dict[str, Any]) -> list[tuple]:
    skip = ("name", "description")  # free text, not expressions
    return [p for p in _leaves(cfg) if isinstance(_get(cfg, p), str) and p[0] not in skip]


def _number_paths(cfg: dict[str, Any]) -> list[tuple]:
    return [
        p
        for p in _leaves(cfg)
        if isinstance(_get(cfg, p), int | float) and not isinstance(_get(cfg, p), bool)
    ]


@st.composite
def mutations(draw: Any) -> tuple[str, dict[str, Any], list[str]]:
    """``(example name, mutated config, what was done)`` (see the module notes)."""
    src = draw(st.sampled_from(EXAMPLES))
    cfg = tomllib.loads(src.read_text())
    done: list[str] = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "swap", "extreme", "extreme", "expr", "expr"]))
        if kind == "extreme" and _number_paths(cfg):
            path = draw(st.sampled_from(_number_paths(cfg)))
            value = draw(st.sampled_from(EXTREME))
            _set(cfg, path, value)
        elif kind == "expr" and _expression_paths(cfg):
            path = draw(st.sampled_from(_expression_paths(cfg)))
            value = draw(st.one_of(st.sampled_from(SPECIAL), expressions()))
            _set(cfg, path, value)
        elif kind == "delete" and _leaves(cfg):
            path = draw(st.sampled_from(_leaves(cfg)))
            _delete(cfg, path)
            value = "<deleted>"
        else:
            leaves = _leaves(cfg)
            if not leaves:
                continue
            path = draw(st.sampled_from(leaves))
            value = draw(st.sampled_from(SWAPS))
            _set(cfg, path, copy.deepcopy(value))
        done.append(f"{kind} {'.'.join(map(str, path))} = {_short(value)}")
    return src.name, cfg, done


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def with_canary(cfg: Any, canary: str) -> Any:
    """The config with the canary placeholder replaced by a real path."""
    if isinstance(cfg, dict):
        return {k: with_canary(v, canary) for k, v in cfg.items()}
    if isinstance(cfg, list):
        return [with_canary(v, canary) for v in cfg]
    if isinstance(cfg, str):
        return cfg.replace(CANARY, canary)
    return cfg


# --- TOML text (for the command-line cases) ---------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return (
            "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
        )
    raise TypeError(type(v))


def to_toml(cfg: dict[str, Any]) -> str:
    """TOML text of a parsed config (top-level values first, then one ``[table]`` each)."""
    lines = [
        f"{json.dumps(k)} = {_toml_value(v)}" for k, v in cfg.items() if not isinstance(v, dict)
    ]
    for k, v in cfg.items():
        if isinstance(v, dict):
            lines.append(f"\n[{json.dumps(k)}]")
            lines.extend(f"{json.dumps(str(kk))} = {_toml_value(vv)}" for kk, vv in v.items())
    return "\n".join(lines) + "\n"


# --- running cases ----------------------------------------------------------------------------


def _worker_main() -> None:  # pragma: no cover - runs in the worker process
    import traceback

    import esorl

    # anything esorl prints must not garble the answers: Python's prints and, at the level of the
    # file descriptor, those of C libraries (LAPACK's error handler writes to stdout)
    out = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    sys.stdout = sys.stderr
    for line in sys.stdin:
        case = json.loads(line)
        try:  # a parsed config, or a file (its bytes are the case: encodings, nesting)
            exp = esorl.load_experiment(case["path"] if "path" in case else case["cfg"])
            if case["check"]:
                esorl.check_experiment(exp)
            answer = {"outcome": "ok", "detail": "checked" if case["check"] else "loaded"}
        except esorl.ConfigError as err:
            answer = {"outcome": "clean", "detail": f"{type(err).__name__}: {err}"[:500]}
        except BaseException:  # noqa: BLE001 - the study counts every other exception
            answer = {"outcome": "traceback", "detail": traceback.format_exc()[-3000:]}
        out.write(json.dumps(answer) + "\n")
        out.flush()


@dataclass
class Worker:
    """A long-lived worker process; :meth:`run` one case within ``timeout`` seconds."""

    canary: Path
    timeout: float = 30.0
    check_budget: int = 10**9
    startup: float = 90.0
    checked: int = 0
    proc: subprocess.Popen | None = None
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))
    failures: list[dict[str, Any]] = field(default_factory=list)

    def _start(self) -> subprocess.Popen:
        env = {**os.environ, "ESORL_FUZZ_WORKER": "1", "PYTHONUNBUFFERED": "1"}
        return subprocess.Popen(
            [sys.executable, __file__, "--worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            cwd=self.canary.parent,
            env=env,
        )

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None

    def run(
        self,
        cfg: dict[str, Any] | None,
        label: str = "",
        check: bool | None = None,
        path: Path | None = None,
    ) -> str:
        """Run one case; return its outcome (and keep the failures).

        ``check``: also run ``esorl.check_experiment`` on a valid experiment (it simulates, so it
        takes seconds); default: while fewer than ``check_budget`` valid cases were checked.
        ``path``: the case is this file (loaded by ``esorl.load_experiment(path)``), not ``cfg``.
        """
        import selectors

        fresh = self.proc is None or self.proc.poll() is not None
        if fresh:
            self.proc = self._start()
        assert self.proc.stdin is not None and self.proc.stdout is not None
        do_check = self.checked < self.check_budget if check is None else check
        if path is not None:
            case: dict[str, Any] = {"path": str(path), "check": do_check}
        else:
            case = {"cfg": with_canary(cfg, str(self.canary)), "check": do_check}
        try:
            self.proc.stdin.write(json.dumps(case) + "\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            self.stop()
            return self._record("crash", "worker died before the case", label)
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        # a fresh worker's first case also pays for importing esorl and JAX; a check simulates
        bound = self.timeout * (3.0 if do_check else 1.0) + (self.startup if fresh else 0.0)
        ready = sel.select(timeout=bound)
        sel.close()
        if not ready:
            self.stop()
            outcome, detail = "hang", f"no answer within {bound:g} s"
        else:
            line = self.proc.stdout.readline()
            if not line:
                self.stop()
                outcome, detail = "crash", "worker died during the case"
            else:
                try:
                    ans = json.loads(line)
                    outcome, detail = ans["outcome"], ans["detail"]
                except (ValueError, KeyError, TypeError):  # not one of the worker's answers
                    self.stop()
                    outcome, detail = "crash", f"the worker answered {line[:300]!r}"
                self.checked += detail == "checked"
        if self.canary.exists():
            self.canary.unlink()
            outcome, detail = "executed", f"the canary file was created ({outcome}: {detail})"
        return self._record(outcome, detail, label)

    def counts_total(self) -> int:
        return sum(self.counts.values())

    def _record(self, outcome: str, detail: str, label: str) -> str:
        self.counts[outcome] += 1
        if outcome not in ("ok", "clean"):
            self.failures.append({"outcome": outcome, "case": label, "detail": detail})
        return outcome


if __name__ == "__main__" and "--worker" in sys.argv:
    _worker_main()
