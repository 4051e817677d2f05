"""Experiments as TOML files: plant, nominal model, cost, ESO, basis, grid, gains, initial state.

:func:`load_experiment` reads and validates a file (unknown keys, wrong lengths and unsafe
expressions are :class:`~esorl.ConfigError`) and builds the Python objects; :class:`Experiment`
runs or checks it.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._base.expressions import PlantFn, StateFn, TimeFn, parse, symbol_names, to_jax
from esorl._core.basis import Basis, check_points, grid
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.learning import LearningGains
from esorl._core.observer import ESO, gains_from_poles
from esorl._core.plant import Cost, NominalModel, Plant
from esorl._core.reference import care, weights_in_basis
from esorl._loops.simulate import SolverOptions, simulate

LOOP_KEYS = (
    "sample_time", "substeps", "noise_std", "noise_seed", "noise_bandwidth", "u_max", "du_max",
)  # fmt: skip
GAIN_KEYS = ("lambda_v1", "lambda_v2", "lambda_c1", "lambda_c2", "gamma", "beta", "gamma_bound")
TABLES: dict[str, tuple[str, ...]] = {
    "plant": ("n", "zero_dynamics", "f", "g", "disturbance", "z_bound"),
    "nominal": ("f0", "g0", "Mf", "Mg", "sat_eps"),
    "cost": ("Q", "R"),
    "observer": ("L", "poles", "eps", "M", "sat_eps"),
    "learning": (
        "basis",
        "basis_names",
        "grid",
        *GAIN_KEYS,
        "Gamma0",
        "theta0",
        "theta_c0",
        "precondition",
    ),  # fmt: skip
    "initial": ("x", "z", "xhat"),
    "simulation": (
        "t_final",
        "solver",
        "rtol",
        "atol",
        "dt",
        "max_steps",
        "save_dt",
        "divergence_bound",
        "gamma_switch",
    ),
    "reference": ("theta", "care", "note"),
    "loop": LOOP_KEYS,  # sampled-data loop (esorl._loops.mixed.LoopOptions validates the values)
    # parameter sweeps (esorl._studies.sweep.SweepSpec validates the values; ignored by a single
    # run)
    "sweep": ("vary", "samples", "seed", "t_final", "save_dt", "backend", "devices"),
}
TOP_KEYS = ("name", "description")
REQUIRED = ("plant", "nominal", "cost", "observer", "learning", "initial")


@dataclass
class Experiment:
    """A fully built experiment (what a TOML file says), ready to :meth:`run` or :meth:`check`."""

    name: str
    plant: Plant
    controller: ControlLaw
    x0: np.ndarray
    z0: np.ndarray
    state0: ControllerState
    t_final: float
    options: SolverOptions
    theta_ref: np.ndarray | None
    set_box: np.ndarray
    z_bound: float
    config: dict[str, Any] = field(default_factory=dict)
    source: Path | None = None
    remedy: dict[str, Any] | None = (
        None  # what ``[learning] precondition`` did (esorl._experiments.remedy)
    )

    def run(self, **overrides: Any):
        """Simulate the closed loop; ``overrides`` may set ``t_final`` or solver options."""
        t_final = overrides.pop("t_final", self.t_final)
        opts = replace(self.options, **overrides) if overrides else self.options
        result = simulate(
            self.plant,
            self.controller,
            self.x0,
            self.z0,
            self.state0,
            t_final,
            opts,
            theta_ref=self.theta_ref,
            set_box=self.set_box,
            name=self.name,
        )
        if self.remedy is not None:
            from esorl._experiments.remedy import to_original

            result = to_original(result, self.remedy["scale"])
        return result

    def check(self):
        """Assumption checks without simulating (see :func:`esorl.check_experiment`)."""
        from esorl._experiments.checks import check_experiment

        return check_experiment(self)


def load_experiment(source: str | Path | dict[str, Any]) -> Experiment:
    """Read, validate and build an experiment from a TOML file (or an already-parsed dict).

    Raises
    ------
    ConfigError
        Naming the table, the key, the value received and what was expected.
    """
    path: Path | None = None
    if isinstance(source, dict):
        cfg = copy.deepcopy(source)
    else:
        path = Path(source)
        if not path.is_file():
            raise ConfigError(f"experiment file: got '{path}'; expected an existing TOML file")
        try:
            cfg = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"experiment file '{path}': not valid TOML ({err})") from err
    learning = cfg.get("learning")
    if isinstance(learning, dict) and "precondition" in learning:
        flag = learning.pop("precondition")
        if not isinstance(flag, bool):
            raise V.fail("[learning] precondition", flag, "true or false")
        if flag:
            from esorl._experiments.remedy import preconditioned_config

            cfg, info = preconditioned_config(cfg, lambda c: _build(c, path))
            exp = _build(cfg, path)
            exp.remedy = info
            return exp
    return _build(cfg, path)


def _table(cfg: dict[str, Any], name: str) -> dict[str, Any]:
    t = cfg.get(name, {})
    if not isinstance(t, dict):
        raise ConfigError(f"[{name}]: got {t!r}; expected a table")
    V.keys(f"[{name}]", t, TABLES[name])
    return t


def _build(cfg: dict[str, Any], path: Path | None) -> Experiment:
    for key, val in cfg.items():
        if key not in TABLES and key not in TOP_KEYS:
            V.keys("experiment file", {key: val}, list(TABLES) + list(TOP_KEYS))
    for name in REQUIRED:
        if name not in cfg:
            raise ConfigError(f"experiment file: missing table [{name}]")
    P = _table(cfg, "plant")
    Nm = _table(cfg, "nominal")
    C = _table(cfg, "cost")
    O = _table(cfg, "observer")
    Lr = _table(cfg, "learning")
    I0 = _table(cfg, "initial")
    S = _table(cfg, "simulation")
    Rf = _table(cfg, "reference")
    _table(cfg, "loop")
    _table(cfg, "sweep")

    with V.context("[plant]"):
        n = int(V.scalar("n", V.required("[plant]", P, "n"), low=1, low_open=False, integer=True))
        zd = P.get("zero_dynamics", [])
        if isinstance(zd, str):
            zd = [zd]
        if not isinstance(zd, list):
            raise V.fail("zero_dynamics", zd, "a list of expressions, one per z_i")
        p = len(zd)
        xs, zs = symbol_names("x", n), symbol_names("z", p)
        plant_syms = [*xs, *zs, "w", "t"]
        f_e = parse(V.required("[plant]", P, "f"), plant_syms, name="f")
        g_e = parse(V.required("[plant]", P, "g"), plant_syms, name="g")
        zd_e = [parse(e, plant_syms, name=f"zero_dynamics[{i}]") for i, e in enumerate(zd)]
        w_e = parse(P.get("disturbance", "0"), ["t"], name="disturbance")
        fg = to_jax([f_e, g_e], plant_syms)
        fz = to_jax(zd_e, plant_syms) if p else None
        wf = to_jax([w_e], ["t"])
        plant = Plant(
            n=n,
            f=PlantFn(fg, 0),
            g=PlantFn(fg, 1),
            zero_dynamics=PlantFn(fz) if fz is not None else None,
            p=p,
            disturbance=TimeFn(wf),
        )

    with V.context("[observer]"):
        eps = V.scalar("eps", V.required("[observer]", O, "eps"), low=0.0, high=1.0)
        if ("L" in O) == ("poles" in O):
            raise ConfigError("L: give exactly one of 'L' (gains) or 'poles' (pole placement)")
        L = (
            V.vector("L", O["L"], n + 1)
            if "L" in O
            else gains_from_poles(V.vector("poles", O["poles"], n + 1))
        )
        sat_eps = O.get("sat_eps")
        eso = ESO(L, eps, O.get("M"), sat_eps)

    with V.context("[nominal]"):
        f0_e = parse(V.required("[nominal]", Nm, "f0"), xs, name="f0")
        g0_e = parse(V.required("[nominal]", Nm, "g0"), xs, name="g0")
        nom_fn = to_jax([f0_e, g0_e], xs)
        nominal = NominalModel(
            n,
            f0=StateFn(nom_fn, 0),
            g0=StateFn(nom_fn, 1),
            Mf=Nm.get("Mf"),
            Mg=Nm.get("Mg"),
            sat_eps=Nm.get("sat_eps", float(eso.sat_eps)),
        )

    with V.context("[cost]"):
        Qv = V.required("[cost]", C, "Q")
        if isinstance(Qv, str):
            q_fn = to_jax([parse(Qv, xs, name="Q")], xs)
            cost = Cost(StateFn(q_fn, 0), V.required("[cost]", C, "R"))
        else:
            cost = Cost(V.matrix("Q", Qv, (n, n)), V.required("[cost]", C, "R"), n=n)

    with V.context("[learning]"):
        basis_src = V.required("[learning]", Lr, "basis")
        if not isinstance(basis_src, list) or not basis_src:
            raise V.fail("basis", basis_src, "a non-empty list of expressions in " + ", ".join(xs))
        b_e = [parse(e, xs, name=f"basis[{i}]") for i, e in enumerate(basis_src)]
        b_fn = to_jax(b_e, xs)
        names = Lr.get("basis_names", [str(e) for e in basis_src])
        basis = Basis(StateFn(b_fn), n, names)
        points, box = _grid(V.required("[learning]", Lr, "grid"), n)
        gains = LearningGains(**{k: Lr[k] for k in GAIN_KEYS if k in Lr})

    with V.context("[nominal]"):
        controller = ControlLaw(nominal, cost, eso, basis, points, gains)

    with V.context("[learning]"):
        l = basis.size
        theta0 = _theta(Lr.get("theta0", 0.0), l, "theta0")
        theta_c0 = _theta(Lr["theta_c0"], l, "theta_c0") if "theta_c0" in Lr else theta0
        xhat0 = I0.get("xhat")
        if xhat0 is not None:
            with V.context("[initial]"):
                xhat0 = V.vector("xhat", xhat0, n + 1, what="x̂_1..x̂_{n+1}")
        state0 = controller.init_state(xhat0, theta0, theta_c0, Lr.get("Gamma0", 100.0))

    with V.context("[initial]"):
        x0 = V.vector("x", V.required("[initial]", I0, "x"), n, what="x_1..x_n")
        z0 = V.vector("z", I0.get("z", [0.0] * p), p, what="one value per zero-dynamics state")

    with V.context("[simulation]"):
        t_final = V.positive("t_final", S.get("t_final", 20.0))
        opt_keys = {k: S[k] for k in S if k != "t_final"}
        try:
            options = SolverOptions(**opt_keys)
        except TypeError as err:
            raise ConfigError(f"{err}") from err

    with V.context("[reference]"):
        theta_ref = _reference(Rf, controller, box, l)

    with V.context("[plant]"):
        zb = P.get("z_bound")
        z_bound = (
            float(np.linalg.norm(z0))
            if zb is None
            else V.scalar("z_bound", zb, low=0, low_open=False)
        )
    name = cfg.get("name") or (path.stem if path else "experiment")
    return Experiment(
        name=str(name),
        plant=plant,
        controller=controller,
        x0=x0,
        z0=z0,
        state0=state0,
        t_final=t_final,
        options=options,
        theta_ref=theta_ref,
        set_box=box,
        z_bound=z_bound,
        config=cfg,
        source=path,
    )


def _grid(spec: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(spec, dict):
        raise V.fail(
            "grid",
            spec,
            "a table { box = [[lo, hi], ...], points = a } or { points = [[...], ...] }",
        )
    V.keys("grid", spec, ("box", "points"))
    pts = V.required("grid", spec, "points")
    if "box" in spec:
        box = np.asarray(spec["box"], dtype=float) if _is_box(spec["box"], n) else None
        if box is None:
            raise V.fail("grid.box", spec["box"], f"{n} intervals [low, high]")
        return grid(box, pts), box
    arr = check_points(pts, n)
    return arr, np.stack([arr.min(axis=0), arr.max(axis=0)], axis=1)


def _is_box(value: Any, n: int) -> bool:
    try:
        b = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return b.shape == (n, 2)


def _theta(spec: Any, l: int, name: str) -> np.ndarray:
    if isinstance(spec, dict):
        V.keys(name, spec, ("uniform", "seed"))
        lo, hi = V.vector(f"{name}.uniform", V.required(name, spec, "uniform"), 2)
        seed = int(V.scalar(f"{name}.seed", V.required(name, spec, "seed"), integer=True))
        return np.random.default_rng(seed).uniform(lo, hi, size=l)
    if np.ndim(spec) == 0:
        return np.full(l, V.scalar(name, spec))
    return V.vector(name, spec, l, what="one weight per basis function")


def _reference(Rf: dict[str, Any], controller: ControlLaw, box: np.ndarray, l: int):
    if "theta" in Rf and Rf.get("care"):
        raise ConfigError("theta: give either 'theta' or 'care = true', not both")
    if "theta" in Rf:
        return V.vector("theta", Rf["theta"], l, what="one ideal weight per basis function")
    if Rf.get("care"):
        lr = controller.learner
        P, _ = care(lr.nominal, lr.cost)
        pts = np.asarray(grid(box, 4))
        return weights_in_basis(P, lr.basis, pts)
    return None
