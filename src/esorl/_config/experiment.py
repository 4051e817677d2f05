"""The experiment record and its TOML schema: plant, nominal model, cost, ESO, basis, grid, gains,
initial state, solver, sampled loop and sweep.

:func:`build` turns a parsed TOML dict into an :class:`Experiment` (validating every table through
the one validator and the rules of :mod:`esorl._base.options`); :func:`esorl.load_experiment`
reads the file. The record runs nothing: :func:`esorl.run`, :func:`esorl.run_sampled` and
:func:`esorl.check_experiment` (one floor up, :mod:`esorl._experiments`) do.

The expression cache: where the export cache is on (:func:`esorl._base.export_cache.directory`),
the JAX functions built from a file's expressions (f, g, the zero dynamics, w, f0, g0, Q, the
basis) are kept in ``<export cache>/expressions/<key>.json``, keyed by those fields of the file,
esorl's source and the versions (:func:`esorl._base.expressions.cache_key`). A later
:func:`build` of a file with the same fields takes them from there and neither imports sympy nor
parses (they are the very same functions: :func:`esorl._base.expressions.rebuild`); every other
table is validated as always. An entry is written only after a build succeeded, so a file with a
bad expression always goes the full way and gets its error. An entry is Python source (what
sympy's printer wrote), so it is compiled only when its HMAC, made with the user's key kept
outside the cache (:mod:`esorl._base.signing`), verifies: a damaged, edited or foreign entry is
ignored with one warning, never run, and rewritten; a folder others can write to is not used.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from esorl._base import export_cache, outputs, signing
from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._base.expressions import (
    CONSTANT_NAMES,
    FUNCTION_NAMES,
    MAX_CONSTANT,
    PlantFn,
    StateFn,
    TimeFn,
    cache_key,
    parse,
    rebuild,
    symbol_names,
    to_jax,
)
from esorl._base.options import (
    GAIN_KEYS,
    LOOP_KEYS,
    MAX_SAVED,
    RULES,
    SPEC_KEYS,
    LoopOptions,
    SolverOptions,
    SweepSpec,
    check,
    check_count,
    check_horizon,
    check_memory,
)
from esorl._core.basis import Basis, check_points, family_phi, grid
from esorl._core.basis import family as basis_family
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.learning import DEFAULT_LAW, LAWS, LearningGains, make_law
from esorl._core.observer import ESO, gains_from_poles
from esorl._core.plant import Cost, NominalModel, Plant
from esorl._core.points import (
    MOVING_KINDS,
    HistoryStack,
    PointSchedule,
    check_segments,
    initial_points,
    point_set,
    schedule,
)
from esorl._core.reference import care, lqr_weights, weights_in_basis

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
        "law",
        "pi_rate",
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
    "loop": LOOP_KEYS,  # sampled-data loop: LoopOptions
    "sweep": SPEC_KEYS,  # parameter sweeps: SweepSpec (ignored by a single run)
}
TOP_KEYS = ("name", "description", "constants")
#: Defaults of the keys a file may leave out, shared with the Python builder
#: (:func:`esorl.experiment`): Θv(0) (``[learning] theta0``), Γ(0) (``Gamma0``, times I) and the
#: horizon (``[simulation] t_final``, s).
THETA0, GAMMA0, T_FINAL = 0.0, 100.0, 20.0
REQUIRED = ("plant", "nominal", "cost", "observer", "learning", "initial")


@dataclass
class Experiment:
    """A fully built experiment (what a TOML file says): a record, run by :func:`esorl.run`.

    Attributes
    ----------
    plant : Plant
        The true plant (eq. (1)).
    controller : ControlLaw
        ESO + learning + control law (eq. (26)-(27)).
    x0, z0, state0
        Initial plant state and controller state.
    t_final : float
        Horizon (s).
    options : SolverOptions
        ``[simulation]``.
    loop : LoopOptions
        ``[loop]`` (sampled-data runs).
    sweep : SweepSpec or None
        ``[sweep]``, when the file has one (its ``vary`` may be empty: the CLI adds to it).
    theta_ref : array or None
        Ideal weights Θ* (``[reference]``).
    set_box : array
        The compact set X as (n, 2) bounds (the grid's box).
    config : dict
        The parsed TOML this record was built from (stored in checkpoints, varied by sweeps).
    remedy : dict or None
        What ``[learning] precondition`` did (:mod:`esorl._config.remedy`).
    points_schedule : RandomPoints or HistoryStack or None
        ``[learning] grid = { kind = "random" | "history", ... }``: data points that change during
        the run (:mod:`esorl._loops.segmented`); ``controller`` holds the points at t = 0.
    theta0_uniform : (float, float) or None
        The range of ``theta0 = { uniform = [lo, hi], seed = s }`` (batches redraw it per seed).
    theta0_lqr_fit : float or None
        With ``theta0 = "lqr"``: the relative residual of the least-squares fit of the CARE value
        of the linearised nominal model in the basis (:func:`esorl._core.reference.lqr_weights`).
    eps_linked : tuple of str
        The smoothing widths (``observer.sat_eps``, ``nominal.sat_eps``) not given in the file,
        which follow the ESO's ε (:func:`esorl._base.options.default_sat_eps`).
    """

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
    loop: LoopOptions = field(default_factory=LoopOptions)
    sweep: SweepSpec | None = None
    theta0_uniform: tuple[float, float] | None = None
    theta0_lqr_fit: float | None = None
    eps_linked: tuple[str, ...] = ()
    config: dict[str, Any] = field(default_factory=dict)
    source: Path | None = None
    remedy: dict[str, Any] | None = None
    points_schedule: PointSchedule | None = None


def _table(cfg: dict[str, Any], name: str) -> dict[str, Any]:
    t = cfg.get(name, {})
    if not isinstance(t, dict):
        raise ConfigError(f"[{name}]: got {t!r}; expected a table")
    V.keys(f"[{name}]", t, TABLES[name])
    return t


def build(cfg: dict[str, Any], path: Path | None = None) -> Experiment:
    """Validate a parsed experiment (TOML dict) and build its record.

    Raises
    ------
    ConfigError
        Naming the table, the key, the value received and what was expected.
    """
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
    loop = LoopOptions.from_table(_table(cfg, "loop"))
    sweep_t = _table(cfg, "sweep")
    sweep = SweepSpec.from_table(sweep_t) if sweep_t else None
    expr_key, cached = _cached_functions(cfg)
    built: dict[str, Callable[..., Any] | None] = {}  # the functions, for the expression cache

    with V.context("[plant]"):
        n = int(check("plant.n", V.required("[plant]", P, "n"), "n"))
        zd = P.get("zero_dynamics", [])
        if isinstance(zd, str):
            zd = [zd]
        if not isinstance(zd, list):
            raise V.fail("zero_dynamics", zd, "a list of expressions, one per z_i")
        p = int(check_count("plant.n", len(zd), "zero_dynamics (their number p)")) if zd else 0
        xs, zs = symbol_names("x", n), symbol_names("z", p)
        plant_syms = [*xs, *zs, "w", "t"]
        if cached is not None:  # the expression cache (module notes): no sympy
            fg, fz, wf = cached["fg"], cached["fz"], cached["w"]
        else:
            consts = _constants(cfg.get("constants", {}), plant_syms)
            with V.context("[nominal]"):
                f0_e = parse(V.required("[nominal]", Nm, "f0"), xs, name="f0", names=consts)
                g0_e = parse(V.required("[nominal]", Nm, "g0"), xs, name="g0", names=consts)
            with_nominal = {**consts, "f0": f0_e, "g0": g0_e}  # f and g may use them
            f_e = parse(V.required("[plant]", P, "f"), plant_syms, name="f", names=with_nominal)
            g_e = parse(V.required("[plant]", P, "g"), plant_syms, name="g", names=with_nominal)
            zd_e = [
                parse(e, plant_syms, name=f"zero_dynamics[{i}]", names=consts)
                for i, e in enumerate(zd)
            ]
            w_e = parse(P.get("disturbance", "0"), ["t"], name="disturbance", names=consts)
            fg = to_jax([f_e, g_e], plant_syms, ["f", "g"])
            fz = to_jax(zd_e, plant_syms, [f"zero_dynamics[{i}]" for i in range(p)]) if p else None
            wf = to_jax([w_e], ["t"], ["disturbance"])
        built.update(fg=fg, fz=fz, w=wf)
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
        nom_fn = cached["nominal"] if cached is not None else to_jax([f0_e, g0_e], xs, ["f0", "g0"])
        built["nominal"] = nom_fn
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
        built["Q"] = None
        if isinstance(Qv, str):
            if cached is not None:
                q_fn = cached["Q"]
            else:
                q_fn = to_jax([parse(Qv, xs, name="Q", names=consts)], xs, ["Q"])
            built["Q"] = q_fn
            cost = Cost(StateFn(q_fn, 0), V.required("[cost]", C, "R"))
        else:
            cost = Cost(V.matrix("Q", Qv, (n, n)), V.required("[cost]", C, "R"), n=n)

    with V.context("[learning]"):
        basis_src = V.required("[learning]", Lr, "basis")
        family_names, family_spec = None, None
        if isinstance(basis_src, dict):  # a family: every monomial of the degrees
            family_spec = basis_src
            basis_src, family_names = basis_family(basis_src, n)
        if not isinstance(basis_src, list) or not basis_src:
            raise V.fail("basis", basis_src, "a non-empty list of expressions in " + ", ".join(xs))
        check_count("learning.basis_size", len(basis_src), "basis (its size l)")
        if cached is not None:
            b_fn = cached["basis"]
        else:
            b_e = [parse(e, xs, name=f"basis[{i}]", names=consts) for i, e in enumerate(basis_src)]
            _distinct_functions(b_e, basis_src)
            b_fn = to_jax(b_e, xs, [f"basis[{i}]" for i in range(len(b_e))])
        built["basis"] = b_fn
        names = _labels(
            "basis_names", Lr.get("basis_names", family_names or [str(e) for e in basis_src])
        )
        # A family's φ is the monomials themselves, with their Jacobian written out (the same
        # functions as the expressions, far cheaper to trace: esorl._core.basis.MonomialPhi).
        phi = StateFn(b_fn) if family_spec is None else family_phi(family_spec, n)
        basis = Basis(phi, n, names)
        points, box = _grid(V.required("[learning]", Lr, "grid"), n)
        sched = schedule(Lr["grid"], n) if _moving(Lr["grid"]) else None
        gains = LearningGains(**{k: Lr[k] for k in GAIN_KEYS if k in Lr})

        law_name = Lr.get("law", DEFAULT_LAW)
        if law_name not in LAWS:
            raise V.fail("law", law_name, " or ".join(repr(k) for k in LAWS))
        pi_rate = check("learning.pi_rate", Lr.get("pi_rate", 5.0), "pi_rate")
        law = make_law(law_name, pi_rate)

    with V.context("[nominal]"):
        controller = ControlLaw(nominal, cost, eso, basis, points, gains, law=law)

    with V.context("[learning]"):
        l = basis.size
        theta0, theta_c0, lqr_fit = initial_weights(
            controller, Lr.get("theta0", THETA0), Lr.get("theta_c0")
        )
        xhat0 = I0.get("xhat")
        if xhat0 is not None:
            with V.context("[initial]"):
                xhat0 = V.vector("xhat", xhat0, n + 1, what="x̂_1..x̂_{n+1}")
        # a history stack: the empty stack certifies nothing (law "pi": α(0) is the largest
        # discount, which the gate lowers as the stored states allow, esorl._loops.segmented)
        alpha0 = law.extra_without_data() if isinstance(sched, HistoryStack) else None
        state0 = controller.init_state(xhat0, theta0, theta_c0, Lr.get("Gamma0", GAMMA0), alpha0)

    with V.context("[initial]"):
        x0 = V.vector("x", V.required("[initial]", I0, "x"), n, what="x_1..x_n")
        z0 = V.vector("z", I0.get("z", [0.0] * p), p, what="one value per zero-dynamics state")

    with V.context("[simulation]"):
        t_final = check("simulation.t_final", S.get("t_final", T_FINAL), "t_final")
        opt_keys = {k: S[k] for k in S if k != "t_final"}
        try:
            options = SolverOptions(**opt_keys)
        except TypeError as err:
            raise ConfigError(f"{err}") from err
        check_horizon(t_final, options)
    if sched is not None:
        with V.context("[learning]"):
            check_segments(t_final, sched)
    with V.context("[loop]"):
        if loop.sample_time is not None:
            check_horizon(t_final, options, loop.sample_time)
    saved = min(int(t_final / options.save_dt) + 1, MAX_SAVED)
    check_memory(n, p, l, int(np.asarray(points).shape[0]), saved)

    with V.context("[reference]"):
        theta_ref = _reference(Rf, controller, box, l)

    with V.context("[plant]"):
        zb = P.get("z_bound")
        z_bound = (
            float(np.linalg.norm(z0))
            if zb is None
            else V.scalar("z_bound", zb, low=0, low_open=False)
        )
    name = V.label("name", cfg.get("name") or (path.stem if path else "experiment"))
    if expr_key is not None and cached is None:
        _store_functions(expr_key, built)
    return Experiment(
        name=name,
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
        theta0_uniform=_uniform_range(Lr.get("theta0")),
        theta0_lqr_fit=lqr_fit,
        eps_linked=_eps_linked(O, Nm),
        loop=loop,
        sweep=sweep,
        config=cfg,
        source=path,
        points_schedule=sched,
    )


#: What the HMAC of an expression entry covers first (then its key and its functions).
_ENTRY_FORMAT = b"ESORL-EXPRESSIONS-ENTRY-2\n"
#: The expression cache keeps at most this many entries (a few kB each; the oldest go first).
MAX_EXPRESSION_ENTRIES = 2000
#: The functions :func:`build` makes from a file's expressions, as the expression cache keeps them.
_FUNCTION_KEYS = ("fg", "fz", "w", "nominal", "Q", "basis")


def _expression_fields(cfg: dict[str, Any]) -> dict[str, Any]:
    """The fields of an experiment file that its expression functions are built from."""

    def get(table: str, key: str) -> Any:
        t = cfg.get(table, {})
        return t.get(key) if isinstance(t, dict) else ["not a table", repr(t)]

    return {
        "plant": {k: get("plant", k) for k in ("n", "zero_dynamics", "f", "g", "disturbance")},
        "nominal": {k: get("nominal", k) for k in ("f0", "g0")},
        "constants": cfg.get("constants", {}),
        "Q": get("cost", "Q"),
        "basis": get("learning", "basis"),
    }


def _entry_path(key: str) -> Path | None:
    d = export_cache.directory()
    return None if d is None else d / "expressions" / f"{key}.json"


def _cached_functions(cfg: dict[str, Any]) -> tuple[str | None, dict[str, Any] | None]:
    """The expression cache's key of ``cfg`` (``None``: no cache) and its functions (``None``:
    no valid entry). A damaged entry counts as none: the build parses and rewrites it."""
    if export_cache.directory() is None:
        return None, None
    key = cache_key(_expression_fields(cfg))
    path = None if key is None else _entry_path(key)  # (its fields as JSON: no TOML date)
    if key is None or path is None:
        return None, None
    if not path.parent.is_dir() or not signing.usable_folder(
        path.parent, "expression cache folder"
    ):
        return key, None
    try:
        text = path.read_bytes()
    except OSError:  # no entry
        return key, None
    try:
        entry = json.loads(text.decode("utf-8"))
        body = json.dumps(entry["functions"], sort_keys=True)
        if entry["key"] != key:
            raise ValueError("not the entry of its key")
        if not signing.verify(entry["hmac"], _ENTRY_FORMAT, key.encode(), body.encode()):
            raise ValueError("its HMAC does not verify: damaged, edited or not written by esorl")
        records = entry["functions"]
        fields = _expression_fields(cfg)
        needed = {
            "fg": True, "w": True, "nominal": True, "basis": True,
            "fz": bool(fields["plant"]["zero_dynamics"]), "Q": isinstance(fields["Q"], str),
        }  # fmt: skip
        if set(records) != set(_FUNCTION_KEYS) or any(
            (records[k] is not None) != v for k, v in needed.items()
        ):
            raise ValueError("not the functions of a build of this file")
        return key, {k: None if r is None else rebuild(r) for k, r in records.items()}
    except Exception as err:  # noqa: BLE001 (a damaged or foreign entry: parse, rewrite it)
        signing.warn_once(
            "expression-entry",
            f"esorl's expression cache: ignoring the entry {path} ({type(err).__name__}: "
            f"{str(err)[:200]}); parsing the expressions and rewriting it",
        )
        return key, None


def _store_functions(key: str, functions: dict[str, Callable[..., Any] | None]) -> None:
    """Write the expression cache's entry (atomically; nothing if a function is not portable,
    :func:`esorl._base.expressions.portable_function`, or the folder is not writable)."""
    records = {}
    for k in _FUNCTION_KEYS:
        f = functions.get(k)
        rec = None if f is None else getattr(f, "portable", None)
        if f is not None and rec is None:
            return
        records[k] = None if rec is None else list(rec)
    path = _entry_path(key)
    if path is None:
        return
    body = json.dumps(records, sort_keys=True)
    tag = signing.sign(_ENTRY_FORMAT, key.encode(), body.encode())
    if tag is None:  # no key (warned): nothing is stored that could not be verified
        return
    text = json.dumps({"key": key, "hmac": tag, "functions": records})
    try:
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        if not signing.usable_folder(path.parent, "expression cache folder"):
            return
        outputs.write_text(path, text)
        entries = sorted(path.parent.glob("*.json"), key=_mtime)
        for old in entries[: max(0, len(entries) - MAX_EXPRESSION_ENTRIES)]:
            old.unlink(missing_ok=True)  # the least recently written go
    except OSError:  # a full or read-only disk: the run goes on without storing
        pass


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:  # removed meanwhile (another process)
        return 0.0


def _constants(table: Any, symbols: list[str]) -> dict[str, Any]:
    """The ``[constants]`` table: named numbers usable in every expression of the file."""
    if not isinstance(table, dict):
        raise V.fail("[constants]", table, "a table of named numbers, e.g. { m = 1.5, tau = 0.1 }")
    import sympy as sp

    taken = {*symbols, "f0", "g0", *FUNCTION_NAMES, *CONSTANT_NAMES}
    out = {}
    with V.context("[constants]"):
        for key, value in table.items():
            if not key.isidentifier() or key in taken:
                raise V.fail(
                    key, value, "a name that is not a state, w, t, f0, g0, a function or pi/e"
                )
            big = MAX_CONSTANT
            out[key] = sp.Float(
                V.scalar(key, value, low=-big, high=big, low_open=False, high_open=False)
            )
    return out


def _distinct_functions(exprs: list[Any], source: list[Any]) -> None:
    """Reject a constant basis function and one that repeats another: V̂ = Θᵀφ needs l distinct,
    non-constant functions (a constant has φ_x = 0, a repeat makes the weights unidentifiable)."""
    import sympy as sp

    seen: dict[Any, int] = {}
    for i, e in enumerate(exprs):
        if not e.free_symbols:
            raise V.fail(f"basis[{i}]", source[i], "a function of the state (a constant is not)")
        key = sp.expand(e) if _cheap_to_expand(e) else e
        if key in seen:
            raise V.fail(
                f"basis[{i}]",
                source[i],
                f"a function not already in the basis (basis[{seen[key]}])",
            )
        seen[key] = i


def smolyak_size(n: int, level: int) -> int:
    """The number of points of the Smolyak grid of ``level`` L in n dimensions, counted before it
    is built: the nested Clenshaw-Curtis sets add Δ = 1, 2, 2, 4, 8, ... new nodes at the 1-D
    levels 1, 2, 3, ..., so N = Σ_{s <= L} [x^s] (Σ_e Δ_{e+1} x^e)^n (2n² + 2n + 1 for L = 2)."""
    delta = [1, 2] + [2 ** (e - 1) for e in range(2, level + 1)]
    poly = [1] + [0] * level
    for _ in range(n):
        poly = [sum(poly[s - e] * delta[e] for e in range(s + 1)) for s in range(level + 1)]
    return sum(poly)


def _cheap_to_expand(e: Any) -> bool:
    """Expanding ``e`` stays small: few operations and integer powers of at most 8 (a power of a
    sum of many terms, ``(x1 + ... + x9)**40``, would expand into millions of terms)."""
    import sympy as sp

    if sp.count_ops(e) > 200:
        return False
    return all(
        not (isinstance(q.exp, sp.Integer) and abs(int(q.exp)) > 8 and q.base.is_Add)
        for q in e.atoms(sp.Pow)
    )


def _labels(key: str, value: Any) -> list[str]:
    if not isinstance(value, list):
        raise V.fail(key, value, "a list of strings, one per basis function")
    return [V.label(f"{key}[{i}]", v) for i, v in enumerate(value)]


def _grid(spec: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(spec, dict):
        raise V.fail(
            "grid",
            spec,
            "a table { box = [[lo, hi], ...], points = a } or { points = [[...], ...] }",
        )
    if _moving(spec):  # random points redrawn, a history stack: the points at t = 0
        sched = schedule(spec, n)
        return initial_points(sched), sched.box
    if spec.get("kind", "grid") != "grid":  # Sobol, Halton, uniform, Smolyak (esorl._core.points)
        if spec.get("kind") == "smolyak" and "level" in spec:
            size = smolyak_size(n, int(check("learning.grid.level", spec["level"], "grid.level")))
            check_count("learning.grid.total_points", size, "grid.level (points in all)")
        return point_set(spec, n)
    V.keys("grid", spec, ("kind", "box", "points"))
    pts = V.required("grid", spec, "points")
    if "box" in spec:
        box = np.asarray(spec["box"], dtype=float) if _is_box(spec["box"], n) else None
        if box is None:
            raise V.fail("grid.box", spec["box"], f"{n} intervals [low, high]")
        counts = V.vector("grid.points", pts, n) if isinstance(pts, list) else [pts] * n
        total = 1
        for a in counts:
            total *= int(check("learning.grid.points_per_axis", a, "grid.points"))
        check_count("learning.grid.total_points", total, "grid.points (points in all, a^n)")
        return grid(box, pts), box
    if isinstance(pts, list):
        check_count("learning.grid.total_points", len(pts), "grid.points (points in all)")
    arr = check_points(pts, n)
    return arr, np.stack([arr.min(axis=0), arr.max(axis=0)], axis=1)


def _moving(spec: Any) -> bool:
    return isinstance(spec, dict) and spec.get("kind") in MOVING_KINDS


def _is_box(value: Any, n: int) -> bool:
    try:
        b = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return b.shape == (n, 2)


def _uniform_range(spec: Any) -> tuple[float, float] | None:
    if not isinstance(spec, dict):
        return None
    lo, hi = V.vector("theta0.uniform", spec["uniform"], 2)
    return float(lo), float(hi)


def _eps_linked(observer: dict[str, Any], nominal: dict[str, Any]) -> tuple[str, ...]:
    if "sat_eps" in observer:
        return ()
    return ("observer.sat_eps",) + (() if "sat_eps" in nominal else ("nominal.sat_eps",))


def initial_weights(
    controller: ControlLaw, theta0: Any = THETA0, theta_c0: Any = None
) -> tuple[np.ndarray, np.ndarray, float | None]:
    """Θv(0) and Θc(0) from ``theta0`` and ``theta_c0`` (each a number, one weight per basis
    function, ``{uniform = [lo, hi], seed = s}`` or ``"lqr"``; Θc(0) defaults to Θv(0)), and the
    relative residual of the ``"lqr"`` fit (:func:`esorl._core.reference.lqr_weights`), or None.
    The TOML's ``[learning]`` and :func:`esorl.experiment` both read their weights here."""
    lr = controller.learner
    l = lr.size
    lqr_fit: float | None = None
    wants = [isinstance(v, str) and v == "lqr" for v in (theta0, theta_c0)]
    if any(wants):
        lqr, lqr_fit = lqr_weights(lr.nominal, lr.cost, lr.basis, np.asarray(lr.points))
    tv = lqr if wants[0] else _theta(theta0, l, "theta0")
    tc = tv if theta_c0 is None else lqr if wants[1] else _theta(theta_c0, l, "theta_c0")
    return tv, tc, lqr_fit


def _theta(spec: Any, l: int, name: str) -> np.ndarray:
    if isinstance(spec, dict):
        V.keys(name, spec, ("uniform", "seed"))
        rng = V.vector(f"{name}.uniform", V.required(name, spec, "uniform"), 2)
        lo, hi = (check("learning.theta0", v, f"{name}.uniform") for v in rng)
        if not lo < hi:
            raise V.fail(f"{name}.uniform", [lo, hi], "[lo, hi] with lo < hi")
        seed = int(check("learning.seed", V.required(name, spec, "seed"), f"{name}.seed"))
        return np.random.default_rng(seed).uniform(lo, hi, size=l)
    if isinstance(spec, str):
        raise V.fail(
            name, spec, 'a number, a list of weights, { uniform = [lo, hi], seed = s } or "lqr"'
        )
    if not isinstance(spec, list | tuple | np.ndarray):
        return np.full(l, check("learning.theta0", spec, name))
    arr = V.vector(name, spec, l, what="one weight per basis function")
    RULES["learning.theta0"].check_rows(name, arr)
    return arr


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
