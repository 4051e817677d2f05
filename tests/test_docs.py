"""The documentation says what the code does: defaults read from the pages equal the code's.

Each test reads a value where a reader finds it (a docs page, the README) and compares it with
the code's own value: the sub-step rule of sampled loops, the Gymnasium environment's settings,
the solver's tolerances and defaults, the generated TOML reference, the API page, the README's
walk-through.
"""

from __future__ import annotations

import importlib.util
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

import esorl
from esorl._base.options import LoopOptions, SolverOptions

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _page(name: str) -> str:
    return (DOCS / name).read_text(encoding="utf-8")


def _hook():
    spec = importlib.util.spec_from_file_location(
        "toml_reference", DOCS / "hooks" / "toml_reference.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# --- the sub-step rule: max(4, ⌈5h/ε⌉) for both observer schemes --------------------------------
def _documented_substep_rule() -> tuple[int, float]:
    """(floor, factor) of the rule as docs/sampled.md states it, max(F, ⌈c h/ε⌉)."""
    text = _page("sampled.md")
    rules = set(re.findall(r"max\((\d+), ⌈(\d+(?:\.\d+)?) ?h/ε⌉\)", text))
    assert len(rules) == 1, f"docs/sampled.md states {len(rules)} different sub-step rules: {rules}"
    floor, factor = rules.pop()
    assert "for both" in text and "10 per sample" not in text
    return int(floor), float(factor)


def test_the_documented_substep_rule_is_the_code_s_for_both_schemes(example1):
    floor, factor = _documented_substep_rule()
    eps = float(example1.controller.eso.eps)
    for observer in ("held", "discrete"):
        ctrl = esorl.Controller.from_toml(ROOT / "examples" / "example1.toml", observer=observer)
        lo = LoopOptions(observer=observer)
        for h in (1e-4, 1e-3, 4e-3, 5e-3, 0.01, 0.02, 0.05, 0.1):
            want = max(floor, math.ceil(factor * h / eps))
            assert lo.substeps_for(eps, h) == want, (observer, h)
            assert ctrl.substeps_for(h) == want, (observer, h)


def test_the_documented_count_at_50_ms_follows_the_rule():
    """docs/sampled.md: 'At h = 50 ms and ε = 0.02 that is 13' (what esorl compare reports)."""
    m = re.search(r"At h = (\d+) ms and ε = ([\d.]+) that is (\d+)", _page("sampled.md"))
    assert m is not None
    h, eps, count = float(m.group(1)) / 1000, float(m.group(2)), int(m.group(3))
    assert LoopOptions().substeps_for(eps, h) == count


# --- Gymnasium: what docs/sampled.md says PlantEnv.from_toml gives on Example 1 ------------------
def test_the_documented_gym_settings_are_the_environment_s():
    pytest.importorskip("gymnasium")
    from esorl.gym import PlantEnv

    text = _page("sampled.md")
    section = text[text.index("## Gymnasium") :]
    section = section[: section.index("\n## ", 5)]
    env = PlantEnv.from_toml(ROOT / "examples" / "example1.toml")
    u_max = float(re.search(r"\*\*([\d.]+) on Example 1\*\*", section).group(1))
    assert env.u_max == pytest.approx(u_max, abs=0.005)
    assert "a ∈ [−1, 1]" in section and env.normalize_actions
    assert env.action_space.low.tolist() == [-1.0] and env.action_space.high.tolist() == [1.0]
    dt_ms = float(re.search(r"else (\d+) ms", section).group(1))
    assert env.dt == pytest.approx(dt_ms / 1000)
    steps = int(re.search(r"\((\d+) on\s+Example 1\)", section).group(1))
    assert env.max_steps == steps
    assert "float32" in section and env.observation_space.dtype == np.float32
    assert '`observe="y"`, the default' in section and env.observe == "y"
    box = re.search(r"\[−(\d+), (\d+)\]² on Example 1", section)
    assert np.allclose(env.box, [[-float(box.group(1)), float(box.group(2))]] * 2)
    assert 'default\n  `"remaining"`' in section or 'default `"remaining"`' in section
    assert env.termination_penalty == "remaining"
    # the constructor's own defaults, as the page gives them
    m = re.search(r"`PlantEnv\(plant, cost, dt=([\d.]+), \.\.\., u_max=(\d+), bound=([\de.]+), "
                  r"max_steps=(\d+)\)`", section)  # fmt: skip
    import inspect

    params = inspect.signature(PlantEnv).parameters
    assert params["dt"].default == float(m.group(1))
    assert params["u_max"].default == float(m.group(2))
    assert params["bound"].default == float(m.group(3))
    assert params["max_steps"].default == int(m.group(4))


# --- tolerances and solver defaults: the annotated file of docs/toml.md -------------------------
def test_the_annotated_file_s_simulation_defaults_are_the_solver_s():
    text = _page("toml.md")
    block = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    sim = block[block.index("[simulation]") :]
    sim = sim[: sim.index("\n[", 1)]
    found = dict(re.findall(r"^# (\w+) = (\S+)", sim, re.M))
    assert {"rtol", "atol", "solver", "max_steps", "save_dt"} <= set(found)
    defaults = SolverOptions()
    for key, value in found.items():
        if key == "dt":  # an example of a fixed step: the default is adaptive (None)
            assert defaults.dt is None
            continue
        parsed = tomllib.loads(f"v = {value}")["v"]
        assert getattr(defaults, key) == parsed, key


def test_the_default_tolerances_named_beside_the_python_control_numbers():
    """docs/sampled.md quotes the agreement 'at esorl's default tolerances (rtol X, atol Y)'."""
    section = _page("sampled.md")
    section = section[section.index("## python-control") :]
    m = re.search(r"default tolerances \(rtol ([\de.-]+), atol ([\de.-]+)\)", section)
    assert m is not None
    assert SolverOptions().rtol == float(m.group(1)) and SolverOptions().atol == float(m.group(2))


# --- the TOML reference and the API page ---------------------------------------------------------
def test_the_toml_reference_lists_every_key_with_its_default():
    hook = _hook()
    found = hook.defaults()  # raises when a key lacks an entry or a probe no longer holds
    text = hook.render()
    from esorl._config.experiment import TABLES

    for table, keys in TABLES.items():
        assert f"### `[{table}]`" in text
        for key in keys:
            assert found[(table, key)], (table, key)
            assert re.search(rf"^\| `{key}` \| ", text, re.M), key
    assert found[("learning", "Gamma0")].startswith("100")
    assert found[("learning", "gamma_bound")] == "2000"
    assert found[("simulation", "rtol")] == "1e-06"
    assert hook.MARKER in _page("toml.md")


def test_the_toml_reference_defaults_are_what_an_omitted_key_gives():
    """Independently of the hook's probes: the blank file's built values, by hand."""
    from esorl._config.experiment import build

    hook = _hook()
    exp = build(dict(hook.BLANK))
    assert np.allclose(exp.state0.Gamma, 100.0 * np.eye(3))
    assert np.allclose(exp.state0.theta_v, 0.0)
    gains = exp.controller.learner.gains
    assert (float(gains.lambda_v1), float(gains.gamma_bound)) == (1.0, 2000.0)
    assert exp.t_final == 20.0


def test_every_public_name_is_on_the_api_page():
    text = _page("api.md")
    missing = [n for n in esorl.__all__ if f"::: esorl.{n}\n" not in text]
    assert not missing, f"docs/api.md lacks {missing}"


@pytest.mark.parametrize(
    "path, extra", [("esorl.gym", "gymnasium"), ("esorl.control_adapter", "control"),
                    ("esorl.gymnax", "gymnax")],
)  # fmt: skip
def test_every_public_name_of_an_adapter_is_on_the_api_page(path, extra):
    import importlib

    pytest.importorskip(extra)
    module = importlib.import_module(path)
    text = _page("api.md")
    missing = [
        n for n in module.__all__ if f"::: {path}.{n}\n" not in text and f"`{path}.{n}`" not in text
    ]
    assert not missing, f"docs/api.md lacks {missing} of {path}"


# --- the README's walk-through ----------------------------------------------------------------
def _walkthrough(path: Path) -> dict:
    text = path.read_text(encoding="utf-8")
    start = text.index("Five minutes")
    block = re.search(r"```toml\n(.*?)```", text[start:], re.S).group(1)
    return tomllib.loads(block)


def _care_weights() -> np.ndarray:
    """Θ* of the walk-through's nominal model by SciPy's CARE (not esorl): ẋ = Ax + Bu with
    f0 = -x1 - 0.5 x2, g0 = 1, Q = I, R = 1; V* = xᵀPx = P11 x1² + 2 P12 x1x2 + P22 x2²."""
    from scipy.linalg import solve_continuous_are

    A = np.array([[0.0, 1.0], [-1.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    P = solve_continuous_are(A, B, np.eye(2), np.eye(1))
    return np.array([P[0, 0], 2 * P[0, 1], P[1, 1]])


def test_the_walkthrough_files_load_and_agree():
    from esorl._config.experiment import build

    readme = _walkthrough(ROOT / "README.md")
    guide = _walkthrough(DOCS / "getting-started.md")
    guide.pop("name")
    assert readme == guide
    exp = build(readme)
    assert np.allclose(exp.theta_ref, _care_weights(), rtol=1e-9)


def test_the_walkthrough_run_converges_to_the_care_weights():
    """The README's claims on its own plant: ok and converged, Θc = Θ* (SciPy's CARE) to 1e-9,
    and with M and x̂(0) added, no warning and a cost two orders of magnitude lower."""
    from esorl._config.experiment import build

    cfg = _walkthrough(ROOT / "README.md")
    first = esorl.run(build(cfg))
    s1 = first.summary()
    assert first.status == "ok" and s1["converged"]
    assert np.allclose(s1["theta_c"], _care_weights(), atol=1e-9)
    assert any("peaking" in w for w in s1["warnings"])
    cfg["observer"]["M"] = [1.5, 1.5, 3]
    cfg["initial"]["xhat"] = [0.8, 0, 0]
    second = esorl.run(build(cfg))
    s2 = second.summary()
    assert second.status == "ok" and s2["converged"] and not s2["warnings"]
    assert np.allclose(s2["theta_c"], _care_weights(), atol=1e-9)
    assert s2["J"] < s1["J"] / 100
    assert max(s2["x_absmax_last_10pct"]) < 0.02


# --- the fast tier ------------------------------------------------------------------------------
def test_every_entry_of_the_slow_list_names_a_test_that_exists():
    """tests/slow_tests.txt (the slow tier) names test functions that are in their files, so a
    renamed test cannot leave the list quietly and join the fast tier unmeasured."""
    import ast

    from conftest import slow_test_ids

    defined: dict[str, set[str]] = {}
    for node in sorted(slow_test_ids()):
        path, _, name = node.partition("::")
        name = name.split("[")[0].split("::")[-1]
        if path not in defined:
            tree = ast.parse((ROOT / path).read_text(encoding="utf-8"))
            defined[path] = {
                f.name
                for f in ast.walk(tree)
                if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef)
            }
        assert name in defined[path], f"tests/slow_tests.txt: {node} is not a test of {path}"


def test_the_slow_marker_is_registered_and_documented():
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert re.search(r'markers = \[\s*"slow:', text)
    assert '-m "not slow"' in _page("testing.md") and '-m "not slow"' in (
        ROOT / "README.md"
    ).read_text(encoding="utf-8")


def test_the_command_s_help_points_at_a_readme_section_that_exists():
    """`python -m esorl_cli --help` lists the exit codes and sends the reader to the README's
    "Command line" section; the README has that section, with the same codes."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "esorl_cli", "--help"], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    text = " ".join(out.stdout.split())
    m = re.search(r'Details in the README, section "([^"]+)"', text)
    assert m is not None, text
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert f"\n## {m.group(1)}\n" in readme
    for code in (0, 1, 2, 3):
        assert f"{code} " in text and re.search(rf"^\| {code} \|", readme, re.M)
