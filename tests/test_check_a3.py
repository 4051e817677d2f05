"""A3 (eq. (29)) over the disturbance and over t: a g written with an explicit t is the same plant as
one written through w = ω(t), and k_g must not depend on the writing.

Hand derivation (Example 1, X = [-2, 2]², ω = 0.5 sin t): with g = cos 2x1 + 2 + a sin(x1) ω,
max |g - g0| = |a| · max|sin x1| · max|ω| = 0.5 |a| (x1 = ±π/2 is in X), min |g0| = 1 (the same
x1), so k_g = 0.5 |a|.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from esorl import check_experiment, load_experiment
from esorl._experiments.gain_ratio import control_gain_ratio

BASE = tomllib.loads(
    (Path(__file__).resolve().parents[1] / "examples" / "example1.toml").read_text()
)


def _with_g(g: str):
    cfg = copy.deepcopy(BASE)
    cfg["plant"]["g"] = g
    return load_experiment(cfg)


@pytest.mark.parametrize("a", [1.0, 3.0])
def test_a3_is_the_same_whether_g_is_written_through_t_or_through_w(a):
    through_w = _with_g(f"cos(2*x1) + 2 + {a}*sin(x1)*w")
    through_t = _with_g(f"cos(2*x1) + 2 + {a}*sin(x1)*0.5*sin(t)")
    kw, info_w = control_gain_ratio(through_w)
    kt, info_t = control_gain_ratio(through_t)
    assert kw == pytest.approx(0.5 * a, rel=1e-6)
    assert kt == pytest.approx(0.5 * a, rel=1e-6)
    assert abs(info_t["at"]["w"]) == pytest.approx(0.5, rel=1e-6)  # found at the peak of ω(t)


def test_a3_fails_for_a_g_that_varies_too_much_in_time():
    """a = 3: k_g = 1.5 > 1 even though g(x, z, w, t = 0) = g0(x) (which is all A3 saw before)."""
    exp = _with_g("cos(2*x1) + 2 + 3*sin(x1)*0.5*sin(t)")
    row = next(c for c in check_experiment(exp) if c.name == "A3: k_g (eq. (29))")
    assert float(row.value) == pytest.approx(1.5, rel=1e-6)
    assert not row.ok and row.level == "fail"
    assert "t in [0, 20]" in row.note
