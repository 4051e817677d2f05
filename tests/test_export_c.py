"""The controller as C code (issue 27): ``esorl export --target c`` and the C step of Controller.

Claims tested: the exported C99 controller, compiled by the system C compiler, reproduces the JAX
step (the pure ``step`` that ``Controller(backend="jax").step`` calls) on the y sequence of a 20 s
closed loop of Example 1 sampled at 1 ms, to |Δu| <= 1e-9, for the paper's law, the law "pi" and
frozen weights; a standalone C program and the ctypes loader without esorl (``python -S``) step it;
bad input leaves the state untouched with a status code (C) or a ConfigError (Python), never NaN
weights; an experiment the generator cannot express is refused naming the expression.
"""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

import esorl
from esorl import Actuator, Controller
from esorl._cli.app import app
from esorl._loops import ccode
from esorl._loops.ctrl_loader import EsorlController, build, compiler
from esorl._loops.sampled import initial_step_state, step

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler")

H, T = 1e-3, 20.0
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _config(example1, law="paper"):
    cfg = copy.deepcopy(example1.config)
    cfg["learning"]["law"] = law
    return cfg


def closed_loop_y(exp, observer, frozen, T=T, h=H):
    """y_k and u_k of the closed loop: the JAX step (as Controller.step) against the plant of the
    experiment integrated by RK4 (4 sub-steps a sample), in one compiled scan."""
    law, plant = exp.controller, exp.plant
    s0 = initial_step_state(exp.state0, float(law.learner.gains.gamma_bound))
    nsub = max(4, math.ceil(5.0 * h / float(law.eso.eps)))

    def f(t, v, u):
        dx, dz = plant.derivative(t, v[: plant.n], v[plant.n :], u)
        return jnp.concatenate([dx, dz])

    @jax.jit
    def run(s0, v0):
        def body(c, k):
            s, v = c
            t = k * h
            y = v[0]
            s1, u, _ = step(law, s, y, t, jnp.asarray(h), Actuator(), nsub, observer, frozen=frozen)
            hh = h / 4
            for i in range(4):
                ti = t + i * hh
                k1 = f(ti, v, u)
                k2 = f(ti + hh / 2, v + hh / 2 * k1, u)
                k3 = f(ti + hh / 2, v + hh / 2 * k2, u)
                k4 = f(ti + hh, v + hh * k3, u)
                v = v + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return (s1, v), (y, u)

        ks = jnp.arange(int(round(T / h)), dtype=float)
        return jax.lax.scan(body, (s0, v0), ks)[1]

    v0 = jnp.concatenate([jnp.asarray(exp.x0), jnp.asarray(exp.z0)])
    ys, us = run(s0, v0)
    return np.asarray(ys), np.asarray(us)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Export, compile and load a controller of a config (one library per settings)."""
    made = {}

    def make(cfg, observer="discrete", frozen=False, theta_c=None):
        key = (repr(cfg), observer, frozen, None if theta_c is None else tuple(theta_c))
        if key not in made:
            exp = esorl.load_experiment(cfg)
            gen = ccode.generate(
                exp.controller, exp.state0, exp.config, observer=observer, frozen=frozen,
                theta_c=theta_c,
            )  # fmt: skip
            d = tmp_path_factory.mktemp("export")
            ccode.write(gen, d)
            made[key] = (exp, d, build(d))
        return made[key]

    return make


@pytest.mark.parametrize(
    ("law", "frozen"), [("paper", False), ("pi", False), ("paper", True)], ids=str
)
def test_exported_c_reproduces_the_jax_step_over_20_s_of_example1(example1, exported, law, frozen):
    """20 000 samples of Example 1 (h = 1 ms, discrete ESO, the default): the C step fed the y_k
    of the JAX closed loop returns its u_k to 1e-9 (measured: 4e-13 paper, 4e-13 pi, 2e-12
    frozen). The loop is a real one: u moves (max |u| > 1); learning, the state settles
    (|y| < 0.05 at the end) and Θc(20 s) is near the ideal [1.5, 2, 1]; frozen at the paper's
    Θ(0) = 0.5 (not admissible), it does not (y stays near 0.8)."""
    exp, _, lib = exported(_config(example1, law), frozen=frozen)
    ys, us = closed_loop_y(exp, "discrete", frozen)
    c = EsorlController(lib)
    uc = np.array([c.step(float(y), H) for y in ys])
    assert np.abs(us).max() > 1.0 and (abs(ys[-1]) < 0.05) != frozen
    assert np.abs(uc - us).max() <= 1e-9
    if not frozen:  # the weights learned on the target
        tc = np.asarray(c.get_state()[6:9])
        assert np.abs(tc - np.asarray(exp.theta_ref)).max() < 0.1


@pytest.mark.parametrize(("law", "observer"), [("paper", "held"), ("pi", "discrete")], ids=str)
def test_the_c_controller_follows_the_jax_controller_step_by_step(example1, law, observer):
    """Controller(backend="c") against Controller(backend="jax"): varying dt, an external
    u_applied every third sample (the held scheme redoes its last sample with it), the eq. (16)
    switch inside a sample (t_gamma), and t."""
    ys = 1.5 + 0.01 * np.sin(np.arange(120) * 0.05)
    c = Controller.from_toml(_config(example1, law), observer=observer, backend="c")
    j = Controller.from_toml(_config(example1, law), observer=observer, backend="jax")
    assert (c.backend, j.backend) == ("c", "jax")
    d = 0.0
    for i, y in enumerate(ys):
        ua = None if i % 3 else 0.2 * math.sin(i)
        dt = H * (1 + i % 4)
        d = max(d, abs(c.step(float(y), dt, ua) - j.step(float(y), dt, ua)))
    assert d < 1e-10
    sc, sj = c.state, j.state
    assert np.abs(sc.theta_c - sj.theta_c).max() < 1e-12
    assert sc.t_gamma is not None and sc.t_gamma == pytest.approx(sj.t_gamma, abs=1e-12)
    assert c.t == j.t


def test_a_preconditioned_law_runs_in_c_as_in_jax(tmp_path):
    """``[learning] precondition``: the law's basis is φ̃_j = φ_j / s_j (Section "remedy" of
    docs/learning.md) and its weights Θ̃ = s Θ; the C step writes φ̃ (not the file's φ) and
    follows the JAX step, and the controller reports Θ in the original basis both ways; a frozen
    export given Θ in the original basis (a run's summary.json) holds Θ̃ = s Θ."""
    text = (
        (EXAMPLES / "example2.toml")
        .read_text()
        .replace("Gamma0 = 100", "Gamma0 = 100\nprecondition = true")
    )
    file = tmp_path / "ex2_pre.toml"
    file.write_text(text)
    c = Controller.from_toml(file, backend="c")
    j = Controller.from_toml(file, backend="jax")
    assert (c.backend, j.backend) == ("c", "jax") and c.weight_scale is not None
    d = 0.0
    for k in range(300):
        y = float(0.8 * math.sin(3e-3 * k))
        d = max(d, abs(c.step(y, H) - j.step(y, H)))
    assert d < 1e-9
    assert np.abs(c.state.theta_c - j.state.theta_c).max() < 1e-10
    exp = esorl.load_experiment(file)
    theta = np.arange(1.0, 7.0)  # weights in the original basis
    gen = ccode.generate(exp.controller, exp.state0, exp.config, frozen=True, theta_c=theta)
    ccode.write(gen, tmp_path / "frozen")
    frozen = build(tmp_path / "frozen")
    scale = np.asarray(exp.remedy["scale"])
    m, l = exp.controller.n + 1, exp.controller.learner.size
    held = np.asarray(EsorlController(frozen).get_state()[m + l : m + 2 * l])
    assert np.allclose(held, scale * theta, rtol=1e-15)


def _s(nu, eps):
    """s(ν) of Section III-A, written out."""
    a = abs(nu)
    mid = a + (a - 1) / eps - (a * a - 1) / (2 * eps)
    out = a if a <= 1 else (mid if a <= 1 + eps else 1 + eps / 2)
    return math.copysign(out, nu)


def test_frozen_weights_from_a_summary_and_the_cli(example1, tmp_path):
    """``esorl export FILE --frozen --weights summary.json --build``: the policy is the file's
    Θc, which does not move, and every u is eq. (27) at the stored (corrected) estimate: with the
    ideal weights, û0 = -g0(x̄)(x̄1 + x̄2) (the analytic u0* of Example 1), so
    u = -g0(x̄)(x̄1 + x̄2) - x̄3/g0(x̄), x̄ = 2 s(x̂/2) (eq. (28)), written out here."""
    summary = tmp_path / "summary.json"
    summary.write_text('{"theta_c": [1.5, 2.0, 1.0]}')
    out = tmp_path / "c"
    res = CliRunner().invoke(
        app, ["export", str(example1.source), "--out", str(out), "--frozen", "--weights",
              str(summary), "--build"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    c = EsorlController(out / "libesorl_ctrl.so")
    for k in range(200):
        u = c.step(1.5 * math.cos(0.01 * k), H)
        v = c.get_state()
        x1, x2, x3 = (2 * _s(xi / 2, 0.02) for xi in v[:3])
        g0 = math.cos(2 * x1) + 2
        assert u == pytest.approx(-g0 * (x1 + x2) - x3 / g0, abs=1e-12)
        assert v[6:9] == [1.5, 2.0, 1.0]
    assert abs(u) > 0.1


def test_a_standalone_c_program_and_the_loader_without_esorl(example1, exported, tmp_path):
    """The export is usable outside Python and outside esorl: a C99 program compiled with
    ``-std=c99 -pedantic -Wall -Wextra -Werror`` against the header steps it (and gets ESORL_BAD_Y for a
    NaN measurement, the state unchanged), and the ctypes loader runs under ``python -S`` (no
    site-packages: no esorl, no NumPy), giving the same u bit for bit."""
    exp, d, lib = exported(_config(example1))
    main = tmp_path / "main.c"
    main.write_text(
        '#include <math.h>\n#include <stdio.h>\n#include "esorl_ctrl.h"\n'
        "int main(void) {\n  esorl_ctrl_t c;\n  esorl_ctrl_init(&c);\n  double u = 0.0;\n"
        "  for (int k = 0; k < 200; ++k) u = esorl_ctrl_step(&c, 1.5 - 0.001 * k, 1e-3, NAN);\n"
        "  double x0 = c.s[0];\n  double u2 = esorl_ctrl_step(&c, NAN, 1e-3, NAN);\n"
        '  printf("%.17g %d %d %.17g\\n", u, c.status, c.s[0] == x0 && u2 == u, c.t);\n'
        "  return 0;\n}\n"
    )
    cc = compiler()
    exe = tmp_path / "main"
    subprocess.run(
        [cc, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", f"-I{d}", "-o",
         str(exe), str(main), str(d / "esorl_ctrl.c"), "-lm"],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    u, status, same, t = subprocess.run([str(exe)], capture_output=True, text=True).stdout.split()
    assert int(status) == 1 and same == "1" and float(t) == pytest.approx(0.2)
    script = (
        f"import sys; sys.path.insert(0, {str(d)!r}); import esorl_ctrl\n"
        f"c = esorl_ctrl.EsorlController({str(lib)!r}); u = 0.0\n"
        "for k in range(200): u = c.step(1.5 - 0.001 * k, 1e-3)\n"
        "print(repr(u), 'numpy' in sys.modules, 'esorl' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-S", "-c", script], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out[1:] == ["False", "False"]
    assert float(out[0]) == float(u)


@pytest.mark.parametrize("file", ["example1", "zoo/n4_flexible_fast"])
def test_every_variant_compiles_clean_as_c99(file, tmp_path):
    """Each law, observer scheme and frozen/learning variant of Example 1 and of a 4th-order plant
    with zero dynamics is C99 without a warning (-std=c99 -pedantic -Wall -Wextra -Werror)."""
    from esorl._config.load import read_config

    cfg = read_config(EXAMPLES / f"{file}.toml")[0]
    for law in ("paper", "pi"):
        cfg["learning"]["law"] = law
        exp = esorl.load_experiment(cfg)
        for observer in ("discrete", "held"):
            for frozen in (False, True):
                gen = ccode.generate(
                    exp.controller, exp.state0, cfg, observer=observer, frozen=frozen
                )
                d = tmp_path / f"{law}_{observer}_{frozen}"
                ccode.write(gen, d)
                cmd = [compiler(), "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-c",
                       "-o", str(d / "x.o"), str(d / "esorl_ctrl.c")]  # fmt: skip
                done = subprocess.run(cmd, capture_output=True, text=True)
                assert done.returncode == 0, (law, observer, frozen, done.stderr[-2000:])


def test_bad_input_leaves_the_state_untouched(example1, exported):
    """A non-finite y, a dt outside (0, dt_max], an infinite u_applied, or a y so large that the
    step would make the state non-finite: the C step sets its status (1, 2, 3, 4), returns the
    last applied u and changes nothing; Controller.step raises ConfigError naming the input, the
    state as it was, and steps on normally afterwards (no NaN weights)."""
    _, _, lib = exported(_config(example1))
    c = EsorlController(lib)
    for k in range(30):
        u = c.step(1.5 - 0.001 * k, H)
    before = c.get_state()
    for y, dt, ua, code in [
        (math.nan, H, None, 1), (math.inf, H, None, 1), (1.0, 0.0, None, 2),
        (1.0, -1e-3, None, 2), (1.0, math.nan, None, 2), (1.0, 1e6, None, 2),
        (1.0, H, math.inf, 3), (1e308, H, None, 4),
    ]:  # fmt: skip
        with pytest.raises(ValueError):
            c.step(y, dt, ua)
        assert c.status == code
        assert c.get_state() == before
        assert c._raw_step(c._ptr, y, dt, math.nan if ua is None else ua) == u
    assert np.isfinite(c.step(1.47, H))

    ctrl = Controller.from_toml(_config(example1))
    assert ctrl.backend == "c"
    for _ in range(5):
        ctrl.step(1.5, H)
    st = ctrl.state
    for kw, name in [
        (dict(y=math.nan, dt=H), "y"), (dict(y=1.0, dt=-1.0), "dt"), (dict(y=1e308, dt=H), "y, dt"),
        (dict(y=1.0, dt=H, u_applied=math.inf), "u_applied"), (dict(y="1", dt=H), "y"),
    ]:  # fmt: skip
        with pytest.raises(esorl.ConfigError, match=rf"^{name}: got"):
            ctrl.step(**kw)
        after = ctrl.state
        assert np.array_equal(after.theta_c, st.theta_c) and np.array_equal(after.xhat, st.xhat)
        assert ctrl.t == pytest.approx(5 * H)
    assert np.isfinite(ctrl.step(1.5, H)) and np.isfinite(ctrl.state.theta_c).all()


def test_what_the_generator_cannot_express_is_named(example1, tmp_path):
    """sign() in the basis: its derivative is DiracDelta, which C cannot evaluate; the export
    says which expression and why (exit code 2). A law built without an experiment file (Python
    functions) has no expressions: the Controller falls back to the JAX step and says why;
    backend="c" is refused."""
    cfg = _config(example1)
    cfg["learning"]["basis"] = ["x1**2", "x1*x2", "x2**2*sign(x1)"]
    with pytest.raises(ccode.ExportError, match=r"basis\[2\].*DiracDelta"):
        ccode.export(cfg, tmp_path / "a")
    path = tmp_path / "bad.toml"
    src = example1.source.read_text().replace('"x2**2"]', '"x2**2*sign(x1)"]')
    path.write_text(src)
    res = CliRunner().invoke(app, ["export", str(path), "--out", str(tmp_path / "b")])
    assert res.exit_code == 2 and "DiracDelta" in res.output
    ctrl = Controller(example1.controller, example1.state0)
    assert ctrl.backend == "jax" and "experiment file" in ctrl.backend_note
    with pytest.raises(esorl.ConfigError, match="backend"):
        Controller(example1.controller, example1.state0, backend="c")


def test_a_c_controller_checkpoint_continues_bit_for_bit(example1, tmp_path):
    """Controller.save/load on the C backend: saved at step 40, reloaded from the file alone and
    stepped 40 more times, it returns the same u's and state (==) as the uninterrupted one."""
    ys = [1.5 - 0.004 * k for k in range(80)]
    a = Controller.from_toml(_config(example1))
    assert a.backend == "c"
    for y in ys[:40]:
        a.step(y, H)
    a.save(tmp_path / "c.npz")
    b = Controller.load(tmp_path / "c.npz")
    assert b.backend == "c" and b.t == a.t
    ua = [a.step(y, H) for y in ys[40:]]
    ub = [b.step(y, H) for y in ys[40:]]
    assert ua == ub
    assert np.array_equal(a.state.theta_c, b.state.theta_c)
    assert np.array_equal(a.state.Gamma, b.state.Gamma)
