"""The discrete ESO of the sampled loop (esorl._core.discrete_observer, issue 14).

Claims tested: on the linear double integrator (f0 = 0, g0 = b0, poles of E at -1, ω_o = 1/ε) the
discrete ESO is Herbst's pyadrc discrete ESO (same gains, same estimates from the same y_k and
u_{k-1}, so the same x̂3 error); the observer's error
dynamics have the eigenvalues exp(λ_i h/ε) (SciPy's expm, numpy's characteristic polynomial); the
Controller's discrete step is the prediction/correction of the module notes (hand formulas),
``u_applied`` enters the prediction and the held scheme's redo; and inputs are validated.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import expm

import esorl
from esorl import ESO, Controller
from esorl._core import discrete_observer as dso

pyadrc = pytest.importorskip("pyadrc")

B0 = 1.0


def _plant_zoh(x: np.ndarray, u: float, t: float, h: float, d) -> np.ndarray:
    """ÿ = b0 u + d(t) over [t, t + h], u held, d integrated by Simpson's rule on the sample."""
    a0, am, a1 = d(t), d(t + h / 2), d(t + h)
    acc = B0 * u
    v = x[1] + acc * h + h / 6 * (a0 + 4 * am + a1)
    # ∫∫ d: with the quadratic interpolant of d on the sample
    p = x[0] + x[1] * h + acc * h * h / 2 + h * h / 6 * (a0 + 2 * am)
    return np.array([p, v])


def _run_pyadrc(h: float, wo: float, K: int, d):
    """pyadrc's StateSpace (order 2) in closed loop on the double integrator: the y_k, u_{k-1}
    it saw and its estimates x̂_k (public API only: __call__ and eso_states)."""
    ad = pyadrc.StateSpace(order=2, delta=h, b0=B0, w_cl=wo / 4.0, k_eso=4.0)
    x, u_prev = np.array([0.5, 0.0]), 0.0
    ys, us, xh = [], [], []
    for k in range(K):
        y = float(x[0])
        ys.append(y)
        us.append(u_prev)
        u = ad(y, u_prev, 0.0)
        xh.append(np.asarray(ad.eso_states, dtype=float).ravel().copy())
        x = _plant_zoh(x, u, k * h, h, d)
        u_prev = u
    return np.array(ys), np.array(us), np.array(xh)


@eqx.filter_jit
def _esorl_discrete(eso, h, ys, us):
    def body(c, yu):
        x, hp = c
        y, u = yu
        xp = dso.predict(eso, x, 0.0, B0, u, hp)
        xk = dso.correct(eso, xp, y, jnp.where(hp > 0, hp, h))
        return (xk, h), xk

    _, xs = jax.lax.scan(body, (jnp.zeros(3), jnp.zeros(())), (ys, us))
    return xs


@pytest.mark.parametrize("wo,h", [(50.0, 0.01), (50.0, 1e-4), (20.0, 0.05)])
def test_gain_is_pyadrcs_common_location_gain(wo, h):
    ad = pyadrc.StateSpace(order=2, delta=h, b0=B0, w_cl=wo / 4.0, k_eso=4.0)
    L = np.asarray(dso.discrete_gain(ESO([3.0, 3.0, 1.0], 1.0 / wo), jnp.asarray(h)))
    assert np.allclose(L, np.asarray(ad.L, dtype=float).ravel(), rtol=1e-10, atol=0)


@pytest.mark.parametrize("L,eps,h", [([3, 3, 1], 0.02, 0.01), ([4, 6, 4, 1], 0.01, 2e-3),
                                     ([2.0, 1.25], 0.1, 0.3), ([5, 10, 10, 5, 1], 0.05, 0.01)])  # fmt: skip
def test_error_dynamics_have_the_exactly_mapped_poles(L, eps, h):
    """eig((I - L_d C) Φ(h)) = exp(λ_i(E) h/ε) (SciPy's expm, numpy's characteristic polynomial)."""
    m = len(L)
    e = ESO(L, eps)
    Ld = np.asarray(dso.discrete_gain(e, jnp.asarray(h)))
    Phi = expm(np.diag(np.ones(m - 1), 1) * h)
    C = np.eye(m)[:1]
    # characteristic polynomials (their coefficients are well conditioned; repeated eigenvalues
    # are not): det(zI - (I - L_d C)Φ) = det(zI - exp(E h/ε))
    got = np.poly((np.eye(m) - Ld[:, None] @ C) @ Phi)
    want = np.poly(expm(esorl.observer_matrix(L) * h / eps))
    assert np.allclose(got, want, rtol=0, atol=1e-11)
    Phi_j, Gam_j = dso.transition(m, jnp.asarray(h))
    assert np.allclose(np.asarray(Phi_j), Phi, rtol=1e-13, atol=0)
    b = np.eye(m)[:, m - 2]
    N = np.diag(np.ones(m - 1), 1)  # Γ = Σ_k N^k h^{k+1}/(k+1)! b (N nilpotent)
    Gam = (
        sum(np.linalg.matrix_power(N, k) * h ** (k + 1) / math.factorial(k + 1) for k in range(m))
        @ b
    )
    assert np.allclose(np.asarray(Gam_j), Gam, rtol=1e-13, atol=0)


def test_gain_tends_to_the_continuous_gain_as_h_vanishes():
    e = ESO([4, 6, 4, 1], 0.01)
    for h in (1e-5, 1e-6):
        Ld = np.asarray(dso.discrete_gain(e, jnp.asarray(h))) / h
        Le = np.array([4, 6, 4, 1]) / 0.01 ** np.arange(1, 5)
        assert np.allclose(Ld, Le, rtol=30 * h / 0.01)


@pytest.mark.parametrize("wo,h", [(50.0, 0.01), (50.0, 1e-3)])
def test_xhat3_error_matches_pyadrc_on_the_double_integrator(wo, h):
    """Same y_k, u_{k-1}: the same estimates (to rounding), so the same x̂3 error against the
    total disturbance d(t_k)."""

    def d(t):
        return math.sin(3.0 * t) + 0.5

    K = int(round(2.0 / h))
    ys, us, xh_ad = _run_pyadrc(h, wo, K, d)
    eso = ESO([3.0, 3.0, 1.0], 1.0 / wo)
    xs = np.asarray(_esorl_discrete(eso, jnp.asarray(h), jnp.asarray(ys), jnp.asarray(us)))
    scale = np.abs(xh_ad).max(axis=0)
    assert np.abs(xs - xh_ad).max(axis=0) == pytest.approx(0.0, abs=1e-9 * scale.max())
    tk = np.arange(K) * h
    late = tk >= 1.0
    err_esorl = np.abs(xs[late, 2] - np.vectorize(d)(tk[late])).max()
    err_ad = np.abs(xh_ad[late, 2] - np.vectorize(d)(tk[late])).max()
    assert err_esorl == pytest.approx(err_ad, rel=1e-6)


# --- the Controller ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def law(example1):
    return example1.controller


def _hand_predict(law, x, u, h):
    m = law.n + 1
    Phi = expm(np.diag(np.ones(m - 1), 1) * h)
    Gam = np.array([h * h / 2, h, 0.0])
    f0 = float(law.nominal.f0(jnp.asarray(x[:-1])))
    g0 = float(law.nominal.g0(jnp.asarray(x[:-1])))
    return Phi @ x + Gam * (f0 + g0 * u)


def test_controller_discrete_step_is_prediction_then_correction(law, example1):
    """Step 1: x̂_0 = x̂(0) + L_d(dt)(y_0 - x̂_1(0)), no prediction; step 2: prediction over the
    previous dt with u_0 (or u_applied), then correction with y_1 (hand formulas)."""
    x0 = np.array([0.2, -0.1, 0.05])
    c = Controller(law, law.init_state(x0, 0.5, None, 100.0), observer="discrete")
    h = 0.01
    Ld = np.asarray(dso.discrete_gain(law.eso, jnp.asarray(h)))
    u0 = c.step(1.0, h)
    xa = x0 + Ld * (1.0 - x0[0])
    assert np.allclose(c.state.xhat, xa, rtol=1e-12, atol=1e-14)
    assert u0 == pytest.approx(float(law.control(c._s.ctrl._replace(
        theta_c=jnp.asarray(np.full(3, 0.5))))), rel=1e-12)  # fmt: skip
    c2 = Controller(law, law.init_state(x0, 0.5, None, 100.0), observer="discrete")
    c2.step(1.0, h)
    for ctl, ua in ((c, None), (c2, u0 + 0.7)):
        ctl.step(1.01, h, u_applied=ua)
        xp = _hand_predict(law, xa, u0 if ua is None else ua, h)
        assert np.allclose(ctl.state.xhat, xp + Ld * (1.01 - xp[0]), rtol=1e-11, atol=1e-12)


def test_held_u_applied_redoes_the_previous_sample(law):
    c1 = Controller(law, law.init_state([0.1, 0.0, 0.0], 0.5, None, 100.0))
    c2 = Controller(law, law.init_state([0.1, 0.0, 0.0], 0.5, None, 100.0))
    c3 = Controller(law, law.init_state([0.1, 0.0, 0.0], 0.5, None, 100.0))
    u1 = c1.step(0.5, 0.01)
    c2.step(0.5, 0.01)
    c3.step(0.5, 0.01)
    c1.step(0.49, 0.01)
    c2.step(0.49, 0.01, u_applied=u1)  # the u it returned: nothing changes
    assert np.array_equal(c1.state.xhat, c2.state.xhat)
    c3.step(0.49, 0.01, u_applied=u1 - 1.0)  # less input applied: lower velocity estimate
    assert c3.state.u_prev != c1.state.u_prev
    assert c3.state.xhat[1] < c1.state.xhat[1]


@pytest.mark.parametrize("y", ["1.0", True, float("nan"), float("inf"), None])
def test_controller_rejects_non_numbers_for_y(law, y):
    c = Controller(law)
    with pytest.raises(esorl.ConfigError, match="y"):
        c.step(y, 0.01)
    assert c.t == 0.0


@pytest.mark.parametrize("dt", [1e308, 0.0, -1e-3, True, "0.01", float("nan"), float("inf")])
def test_controller_rejects_bad_dt_and_keeps_its_state(law, dt):
    c = Controller(law)
    before = c.state.xhat.copy()
    with pytest.raises(esorl.ConfigError, match="dt"):
        c.step(0.5, dt)
    assert c.t == 0.0 and np.array_equal(c.state.xhat, before)
    assert math.isfinite(c.step(0.5, 0.01))


def test_substeps_follow_dt_unless_given(law, tmp_path, example1):
    c = Controller(law)
    eps = float(law.eso.eps)
    assert c.substeps_for(0.01) == 4 and c.substeps_for(0.1) == math.ceil(5 * 0.1 / eps)
    assert Controller(law, substeps=7).substeps_for(0.1) == 7
    p = tmp_path / "e.toml"
    p.write_text(example1.source.read_text() + '\n[loop]\nobserver = "discrete"\n')
    ct = Controller.from_toml(p)
    assert ct.substeps is None and ct.observer == "discrete"
    with pytest.raises(esorl.ConfigError, match="observer"):
        Controller(law, observer="kalman")


@pytest.mark.parametrize("observer", ["held", "discrete"])
def test_check_warns_when_h_is_too_large_for_the_observer(example1, observer):
    """`esorl check` adds a line for [loop] sample_time: ω_o·h against the observer's limit,
    a warning with the number above it (Example 1: ω_o = 1/ε = 50 rad/s)."""
    from esorl._experiments.checks import check_experiment
    from esorl._experiments.sample_time import sample_time_check

    lim = dso.sample_limit(observer, 3)
    for h, level in ((0.9 * lim * 0.02, "pass"), (1.5 * lim * 0.02, "warn")):
        cfg = dict(example1.config, loop={"sample_time": h, "observer": observer})
        chk = sample_time_check(esorl.load_experiment(cfg))
        assert chk is not None and chk.level == level
        assert chk.value == f"ω_o·h = {h / 0.02:.3g} (h = {h:g} s)"
        if level == "warn":
            assert f"too large for the {observer} observer" in chk.note
    assert sample_time_check(example1) is None  # no [loop] sample_time: no line
    cfg = dict(example1.config, loop={"sample_time": 0.05, "observer": observer})
    names = [c.name for c in check_experiment(esorl.load_experiment(cfg))]
    assert f"sample time vs the {observer} observer" in names
