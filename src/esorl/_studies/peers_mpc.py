"""A peer of ``esorl compare``: nonlinear MPC on the nominal model with do-mpc (issue 14, 3a).

What a user would pick instead of esorl when the nominal model (eq. (2)) is known: nonlinear model
predictive control with `do-mpc <https://www.do-mpc.com>`_ (CasADi, IPOPT), through do-mpc's
public API only (``do_mpc.model.Model``, ``do_mpc.controller.MPC``). The optional extra
``esorl[mpc]`` installs do-mpc and CasADi.

The prediction model is the experiment's nominal model, unsaturated, on the chain of
integrators of eq. (2): ẋ_i = x_{i+1} (i < n), ẋ_n = f0(x) + g0(x) u, built from the file's
expression strings (sympy → CasADi). The MPC measures the true state x (no observer, no estimate of
the disturbance or of Δf, Δg) every ``sample_time`` and applies u_k held over the sample (zero-order
hold). Its objective over the horizon N = horizon / sample_time is

    Σ_{k<N} h (Q(x_k) + R u_k²) + x_Nᵀ P x_N,

the paper's running cost of eq. (24) (the left Riemann sum of ∫ Q + R u² dt) plus, by default,
the value x_Nᵀ P x_N of the CARE of the nominal model linearised at 0 as the terminal cost
(``terminal="none"``: no terminal cost). do-mpc discretises the model by orthogonal collocation.

The closed loop is the true plant (eq. (1)) integrated by diffrax (Tsit5, adaptive) between the
samples with the comparison's three costs (:class:`~esorl._loops.baselines.BaselineLoop`:
``J`` = ∫ Q(x) + R u² dt of the applied u, ``J_nom`` with the equivalent nominal control, ISE),
so the row's metrics are those of every other row of the table. The wall time of each
``make_step`` (the IPOPT solve, warm-started from the previous one) is measured.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import sympy as sp
from jax import Array

from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._base.expressions import FUNCTIONS, parse, symbol_names
from esorl._base.options import check_ratio, check_whole
from esorl._config.experiment import Experiment
from esorl._core.reference import care
from esorl._loops.baselines import BaselineLoop
from esorl._loops.plants import PlantVariant
from esorl._loops.result import loop_series
from esorl._loops.types import LoopState

LABEL = "NMPC (do-mpc, nominal model)"


#: At most this many samples in the MPC's prediction horizon (do-mpc's NLP grows with it: a
#: horizon of 1e9 samples exhausted the memory while do-mpc built its structures).
MAX_HORIZON_STEPS = 1000
#: At most this many MPC steps in a run (one NLP solve each: 1e-6 s over 20 s never ended).
MAX_RUN_STEPS = 20_000
#: Highest degree of the collocation polynomial per step.
MAX_COLLOCATION_DEG = 9


@dataclass(frozen=True)
class MpcOptions:
    """Settings of the NMPC peer.

    Parameters
    ----------
    sample_time : float
        h: the MPC's step t_step and the hold of u (s); default 50 ms.
    horizon : float
        Prediction horizon (s); N = round(horizon / sample_time) steps.
    terminal : {"care", "none"}
        Terminal cost x_Nᵀ P x_N with P of the CARE of the linearised nominal model, or none.
    u_max : float, optional
        Input bound |u| <= u_max in the optimisation (default: unbounded, as esorl's u).
    collocation_deg : int
        Degree of do-mpc's orthogonal collocation (Radau) per step.
    rtol, atol : float
        Tolerances of the plant's integration between samples.
    """

    sample_time: float = 0.05
    horizon: float = 1.0
    terminal: str = "care"
    u_max: float | None = None
    collocation_deg: int = 2
    rtol: float = 1e-8
    atol: float = 1e-10

    def __post_init__(self) -> None:
        V.positive("mpc.sample_time", self.sample_time)
        V.positive("mpc.horizon", self.horizon)
        if self.horizon < self.sample_time:
            raise V.fail("mpc.horizon", self.horizon, f">= sample_time = {self.sample_time}")
        if self.horizon / self.sample_time > MAX_HORIZON_STEPS + 0.5:
            raise V.fail(
                "mpc.horizon",
                self.horizon,
                f"at most {MAX_HORIZON_STEPS} samples of sample_time = {self.sample_time:g} "
                f"(the NLP grows with them; this horizon is {self.horizon / self.sample_time:.3g})",
            )
        if self.terminal not in ("care", "none"):
            raise V.fail("mpc.terminal", self.terminal, "'care' or 'none'")
        if self.u_max is not None:
            V.positive("mpc.u_max", self.u_max)
        check_whole("mpc.collocation_deg", self.collocation_deg, high=MAX_COLLOCATION_DEG)

    def check_run(self, t_final: float) -> None:
        """Raise a ConfigError when a run of ``t_final`` seconds needs more than
        :data:`MAX_RUN_STEPS` MPC steps (one NLP solve each)."""
        check_ratio(
            t_final, self.sample_time, MAX_RUN_STEPS, "mpc.sample_time",
            "MPC steps, one NLP solve each",
        )  # fmt: skip

    @property
    def steps(self) -> int:
        """N, the horizon in samples."""
        return max(1, int(round(self.horizon / self.sample_time)))


@dataclass
class MpcRun:
    """One closed-loop run of the NMPC: status, series (those of the comparison's rows) and the
    wall time of each MPC step (s)."""

    status: str
    series: dict[str, np.ndarray]
    step_wall_s: np.ndarray
    solver_failures: int


class HeldLoop(BaselineLoop):
    """The plant variant under a control ``u`` held constant (one sample of a sampled peer)."""

    u: Array

    def control(self, t: Array, s: LoopState) -> Array:
        """The held u."""
        return self.u


def _import_do_mpc() -> Any:
    try:
        with warnings.catch_warnings():  # do-mpc warns about its optional features at import
            warnings.simplefilter("ignore")
            import do_mpc
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ConfigError(
            "peers: 'mpc' needs do-mpc and CasADi (pip install 'esorl[mpc]')"
        ) from err
    return do_mpc


def _casadi_functions() -> dict[str, Any]:
    import casadi as ca

    table = {
        "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "asin": ca.asin, "acos": ca.acos,
        "atan": ca.atan, "atan2": ca.atan2, "sinh": ca.sinh, "cosh": ca.cosh, "tanh": ca.tanh,
        "exp": ca.exp, "log": ca.log, "sqrt": ca.sqrt, "Abs": ca.fabs, "abs": ca.fabs,
        "sign": ca.sign, "Min": ca.fmin, "Max": ca.fmax, "min": ca.fmin, "max": ca.fmax,
    }  # fmt: skip
    assert set(FUNCTIONS) <= set(table)
    return table


def _to_casadi(expr: sp.Expr, symbols: list[str], args: list[Any]) -> Any:
    """A sympy expression over ``symbols`` evaluated on CasADi symbols ``args``."""
    syms = [sp.Symbol(s, real=True) for s in symbols]
    fn = sp.lambdify(syms, expr, modules=[_casadi_functions(), "math"])
    return fn(*args)


def nominal_expressions(exp: Experiment) -> tuple[sp.Expr, sp.Expr, sp.Expr | None]:
    """f0, g0 (and Q when it is an expression, else None) of the experiment as sympy expressions.

    Parsed again from the experiment's configuration (``[nominal]``, ``[cost]``, ``[constants]``)
    with esorl's whitelisting parser; an experiment built in Python without expression strings
    raises :class:`~esorl.ConfigError`.
    """
    from esorl._config.experiment import _constants  # the file's named numbers, parsed once

    cfg = exp.config or {}
    nom = cfg.get("nominal", {})
    if not isinstance(nom.get("f0"), str) or not isinstance(nom.get("g0"), str):
        raise V.fail("peers", "mpc", "an experiment with [nominal] f0 and g0 as expression strings")
    n = exp.plant.n
    xs = symbol_names("x", n)
    plant_syms = [*xs, *symbol_names("z", exp.plant.p), "w", "t"]
    consts = _constants(cfg.get("constants", {}), plant_syms)
    f0 = parse(nom["f0"], xs, name="f0", names=consts)
    g0 = parse(nom["g0"], xs, name="g0", names=consts)
    q = cfg.get("cost", {}).get("Q")
    qe = parse(q, xs, name="Q", names=consts) if isinstance(q, str) else None
    return f0, g0, qe


def make_mpc(exp: Experiment, opts: MpcOptions) -> Any:
    """The do-mpc controller of the nominal model (see the module notes), set up."""
    with warnings.catch_warnings():  # CasADi's notice on NumPy calls inside do-mpc's setup
        warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
        return _make_mpc(exp, opts)


def _make_mpc(exp: Experiment, opts: MpcOptions) -> Any:
    do_mpc = _import_do_mpc()
    import casadi as ca

    n = exp.plant.n
    xs = symbol_names("x", n)
    f0_e, g0_e, q_e = nominal_expressions(exp)
    model = do_mpc.model.Model("continuous", "SX")
    x = model.set_variable(var_type="_x", var_name="x", shape=(n, 1))
    u = model.set_variable(var_type="_u", var_name="u")
    xl = [x[i] for i in range(n)]
    f0 = _to_casadi(f0_e, xs, xl)
    g0 = _to_casadi(g0_e, xs, xl)
    model.set_rhs("x", ca.vertcat(*xl[1:], f0 + g0 * u))
    model.setup()

    cost = exp.controller.learner.cost
    R = float(cost.R)
    if q_e is not None:
        Qx = _to_casadi(q_e, xs, xl)
    else:
        Qm = np.asarray(cost.Q_matrix, dtype=float)
        Qx = ca.mtimes([x.T, ca.DM(Qm), x])
    h = float(opts.sample_time)
    lterm = h * (Qx + R * u * u)
    if opts.terminal == "care":
        P, _ = care(exp.controller.nominal, cost)
        mterm = ca.mtimes([x.T, ca.DM(np.asarray(P)), x])
    else:
        mterm = ca.DM(0.0)

    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = opts.steps
    mpc.settings.t_step = h
    mpc.settings.store_full_solution = False
    mpc.settings.collocation_deg = int(opts.collocation_deg)
    mpc.settings.supress_ipopt_output()
    mpc.set_objective(mterm=mterm, lterm=lterm)
    mpc.set_rterm(u=0.0)
    if opts.u_max is not None:
        mpc.bounds["lower", "_u", "u"] = -float(opts.u_max)
        mpc.bounds["upper", "_u", "u"] = float(opts.u_max)
    mpc.setup()
    return mpc


@eqx.filter_jit
def _hold(loop: HeldLoop, y: LoopState, t: Array, h: Array, rtol: float, atol: float):
    """The loop over [t, t + h] with u held: diffrax Tsit5, adaptive."""

    def rhs(tt: Any, s: Any, args: Any) -> Any:
        return loop.derivative(tt, s, False)

    sol = dfx.diffeqsolve(
        dfx.ODETerm(rhs), dfx.Tsit5(), t, t + h, h, y, saveat=dfx.SaveAt(t1=True),
        stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol), max_steps=4096, throw=False,
    )  # fmt: skip
    assert sol.ys is not None
    return jax.tree_util.tree_map(lambda a: a[-1], sol.ys), sol.result == dfx.RESULTS.successful


def run_mpc(
    exp: Experiment,
    opts: MpcOptions | None = None,
    *,
    t_final: float | None = None,
    kappa: float = 1.0,
    mpc: Any = None,
) -> MpcRun:
    """The NMPC closed loop on the experiment's plant (κ = 1) or on its nominal variant (κ = 0).

    Parameters
    ----------
    exp : Experiment
        Plant, nominal model (as expression strings), cost, x0, z0, horizon.
    opts : MpcOptions, optional
        The MPC's settings (default: h = 50 ms, 1 s horizon, CARE terminal cost).
    t_final : float, optional
        Horizon of the run (default the experiment's).
    kappa : float
        Blend of :class:`~esorl._loops.plants.PlantVariant`: 1 the true plant, 0 the nominal one.
    mpc : do_mpc.controller.MPC, optional
        A controller from :func:`make_mpc` to reuse (its state is reset here).
    """
    o = opts or MpcOptions()
    T = float(exp.t_final if t_final is None else V.positive("t_final", t_final))
    o.check_run(T)
    ctl = make_mpc(exp, o) if mpc is None else mpc
    ctrl = exp.controller
    plant = PlantVariant.blended(exp.plant, ctrl.nominal, kappa)
    h = float(o.sample_time)
    K = int(math.ceil(T / h - 1e-9))
    x0 = np.asarray(exp.x0, dtype=float)
    y = LoopState(jnp.asarray(x0), jnp.asarray(exp.z0, dtype=float), exp.state0, jnp.zeros(3))
    bound = float(exp.options.divergence_bound)
    ctl.reset_history()
    ctl.x0 = x0.reshape(-1, 1)
    ctl.u0 = np.zeros((1, 1))
    ctl.set_initial_guess()
    ys, us, walls = [y], [], []
    failures = 0
    status = "ok"
    for k in range(K):
        x = np.asarray(y.x, dtype=float)
        t0 = time.perf_counter()
        u = float(np.asarray(ctl.make_step(x.reshape(-1, 1))).reshape(-1)[0])
        walls.append(time.perf_counter() - t0)
        if not bool(ctl.solver_stats.get("success", True)):
            failures += 1
        us.append(u)
        hk = min(h, T - k * h)
        loop = HeldLoop(plant, ctrl, jnp.asarray(u), name="nmpc")
        y1, ok = _hold(loop, y, jnp.asarray(k * h), jnp.asarray(hk), o.rtol, o.atol)
        big = not np.all(np.abs(np.concatenate([np.asarray(y1.x), np.asarray(y1.z)])) < bound)
        if not bool(ok) or big or not math.isfinite(u):
            status = f"diverged at t = {k * h:.4g} s"
            break
        y = y1
        ys.append(y)
    n = len(ys)
    ts = np.minimum(np.arange(n) * h, T)
    us.append(us[-1] if us else 0.0)
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *ys)
    loop = HeldLoop(plant, ctrl, jnp.zeros(()), name="nmpc")
    series = loop_series(loop, ts, stacked, n, us=np.asarray(us[:n]))
    return MpcRun(status, series, np.asarray(walls), failures)
