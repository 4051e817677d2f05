"""Making an experiment: from a TOML file or dict (:func:`load_experiment`) or from Python objects
(:func:`experiment`), with the same defaults, the same remedy and so the same verdicts."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._base.options import (
    MAX_SAVED,
    LoopOptions,
    SolverOptions,
    check,
    check_horizon,
    check_memory,
)
from esorl._config import remedy
from esorl._config.experiment import (
    GAMMA0,
    T_FINAL,
    THETA0,
    Experiment,
    _reference,
    _uniform_range,
    build,
    initial_weights,
)
from esorl._core.basis import Basis, points_box
from esorl._core.controller import ControlLaw
from esorl._core.learning import LearningGains
from esorl._core.observer import ESO
from esorl._core.plant import Cost, NominalModel, Plant

#: At most this nesting depth of tables and arrays in an experiment (the schema's deepest is 3:
#: ``[learning] grid.points`` or a list of lists of numbers). Deeper data is refused before
#: anything recursive (TOML's parser, a copy, a digest) touches it.
MAX_NESTING = 32
#: At most this many bytes in an experiment file (the largest example is a few kB).
MAX_FILE_BYTES = 16 * 2**20


def read_config(source: str | Path | dict[str, Any]) -> tuple[dict[str, Any], Path | None]:
    """The parsed TOML of ``source`` (a copy when a dict is given) and its path, if any.

    The file must be UTF-8 (TOML's encoding; a byte that is not is named with its offset), at most
    :data:`MAX_FILE_BYTES` long and nested at most :data:`MAX_NESTING` deep.
    """
    if isinstance(source, dict):
        check_nesting(source, "experiment")
        return copy.deepcopy(source), None
    path = Path(source)
    if not path.is_file():
        raise ConfigError(f"experiment file: got '{path}'; expected an existing TOML file")
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(
                f"experiment file '{path}': {size} bytes; expected at most {MAX_FILE_BYTES}"
            )
        with path.open("rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ConfigError(
            f"experiment file '{path}': cannot be read ({err.strerror or err})"
        ) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise ConfigError(
            f"experiment file '{path}': byte {err.start} (line {line}) is "
            f"{data[err.start : err.start + 1]!r}, not UTF-8; expected a UTF-8 text file (TOML)"
        ) from None
    _check_brackets(text, path)
    try:
        cfg = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"experiment file '{path}': not valid TOML ({err})") from None
    except RecursionError:  # guarded by _check_brackets; this is the parser's own limit
        raise ConfigError(
            f"experiment file '{path}': nested too deep for TOML's parser; expected at most "
            f"{MAX_NESTING} levels of arrays and inline tables"
        ) from None
    check_nesting(cfg, f"experiment file '{path}'")
    return cfg, path


def _check_brackets(text: str, path: Path) -> None:
    """Refuse text whose arrays and inline tables open more than :data:`MAX_NESTING` levels deep
    (an upper bound of the TOML nesting: brackets inside strings and comments count too, which
    no valid experiment comes near), before TOML's recursive parser sees it."""
    depth = top = 0
    for i, ch in enumerate(text):
        if ch in "[{":
            depth += 1
            if depth > top:
                top = depth
                if top > MAX_NESTING + 2:  # [[table]] headers and a string's brackets: slack
                    line = text.count("\n", 0, i) + 1
                    raise ConfigError(
                        f"experiment file '{path}': line {line}, character {i}: arrays or tables "
                        f"nested more than {MAX_NESTING} deep; expected at most {MAX_NESTING}"
                    )
        elif ch in "]}":
            depth = max(0, depth - 1)


def check_nesting(cfg: Any, where: str) -> None:
    """Raise a ConfigError for data nested more than :data:`MAX_NESTING` deep (iteratively)."""
    stack: list[tuple[Any, int, str]] = [(cfg, 0, "")]
    while stack:
        value, depth, key = stack.pop()
        if depth > MAX_NESTING:
            raise ConfigError(
                f"{where}: '{key[:120]}' is nested {depth} deep; expected at most "
                f"{MAX_NESTING} levels of tables and arrays"
            )
        if isinstance(value, dict):
            stack.extend((v, depth + 1, f"{key}.{k}" if key else str(k)) for k, v in value.items())
        elif isinstance(value, list | tuple):
            stack.extend((v, depth + 1, f"{key}[{i}]") for i, v in enumerate(value))


def load_experiment(source: str | Path | dict[str, Any]) -> Experiment:
    """Read, validate and build an experiment from a TOML file (or an already-parsed dict).

    With ``[learning] precondition = true`` the remedy (:func:`esorl._config.remedy.precondition`)
    rewrites the built experiment (the basis normalised over the grid, λ_v2 from the rates); the
    record's ``remedy`` says what it did, and :func:`esorl.run` maps results back to the original
    basis. The record's ``config`` is the file as written (``precondition`` included), so a
    checkpoint or a sweep that rebuilds it gets the same experiment.

    Raises
    ------
    ConfigError
        Naming the table, the key, the value received and what was expected.
    """
    cfg, path = read_config(source)
    learning = cfg.get("learning")
    flag = learning.get("precondition", False) if isinstance(learning, dict) else False
    if not isinstance(flag, bool):
        raise V.fail("[learning] precondition", flag, "true or false")
    exp = build(cfg, path)
    return remedy.precondition(exp) if flag else exp


def experiment(
    plant: Plant,
    nominal: NominalModel,
    cost: Cost,
    observer: ESO,
    basis: Basis,
    points: ArrayLike,
    *,
    x0: ArrayLike,
    z0: ArrayLike | None = None,
    xhat0: ArrayLike | None = None,
    gains: LearningGains | None = None,
    law: str | None = None,
    pi_rate: float | None = None,
    theta0: Any = THETA0,
    theta_c0: Any = None,
    Gamma0: Any = GAMMA0,
    precondition: bool = False,
    box: ArrayLike | None = None,
    reference: ArrayLike | str | None = None,
    t_final: float = T_FINAL,
    options: SolverOptions | None = None,
    loop: LoopOptions | None = None,
    z_bound: float | None = None,
    name: str = "experiment",
) -> Experiment:
    """An experiment from Python objects: what a TOML file says, table by table, with the same
    defaults and checks, so that :func:`esorl.run` gives the same result and verdicts.

    Parameters
    ----------
    plant, nominal, cost, observer, basis
        ``[plant]``, ``[nominal]``, ``[cost]``, ``[observer]`` and ``[learning] basis``
        (:class:`~esorl.Plant`, :class:`~esorl.NominalModel`, :class:`~esorl.Cost`,
        :class:`~esorl.ESO`, :class:`~esorl.Basis`).
    points : array, shape (N, n)
        The data points x^i of eq. (49) (``[learning] grid``), e.g. :func:`esorl.grid`.
    x0, z0, xhat0
        ``[initial] x, z, xhat`` (z0 default 0, x̂(0) default 0).
    gains : LearningGains, optional
        λ_v1, λ_v2, λ_c1, λ_c2, γ, β, ς1 (default :class:`~esorl.LearningGains`'s, the TOML's).
    law, pi_rate : str, float, optional
        ``[learning] law`` and ``pi_rate`` (default :class:`~esorl.ControlLaw`'s).
    theta0, theta_c0 : number, weights, ``{"uniform": [lo, hi], "seed": s}`` or ``"lqr"``
        Θv(0) and Θc(0) (Θc(0) defaults to Θv(0)); ``"lqr"``: the CARE value of the linearised
        nominal model projected onto the basis, as in the TOML.
    Gamma0 : float or (l, l) array
        Γ(0) (a number means that times I).
    precondition : bool
        ``[learning] precondition``: the remedy of :mod:`esorl._config.remedy` (weights are
        reported in the original basis).
    box : (n, 2) array, optional
        The compact set X; default the box of the data points (what ``grid = { box = ... }``
        gives for a grid).
    reference : weights or ``"care"``, optional
        ``[reference] theta``, or ``care = true`` (Θ* from the CARE of the nominal model).
    t_final, options, loop
        ``[simulation] t_final`` (s) and the other keys (:class:`~esorl.SolverOptions`), ``[loop]``
        (:class:`~esorl.LoopOptions`).
    z_bound : float, optional
        ``[plant] z_bound`` (default ‖z0‖).
    name : str
        The experiment's name (figures, summary).

    Raises
    ------
    ConfigError
        As the TOML's checks: naming the argument, the value received and what was expected.
    """
    kw: dict[str, Any] = {k: v for k, v in (("law", law), ("pi_rate", pi_rate)) if v is not None}
    ctrl = ControlLaw(nominal, cost, observer, basis, np.asarray(points, dtype=float), gains, **kw)
    n, p, lr = plant.n, plant.p, ctrl.learner
    if n != ctrl.n:
        raise V.fail("Plant.n", n, f"the nominal model's n = {ctrl.n}")
    X = points_box(lr.points) if box is None else V.matrix("box", box, (n, 2))
    if not np.all(X[:, 0] < X[:, 1]):
        raise V.fail("box", X.tolist(), "intervals [low, high] with low < high")
    tv, tc, lqr_fit = initial_weights(ctrl, theta0, theta_c0)
    xh = None if xhat0 is None else V.vector("xhat0", xhat0, n + 1, what="x̂_1..x̂_{n+1}")
    state0 = ctrl.init_state(xh, tv, tc, Gamma0)
    x = V.vector("x0", x0, n, what="x_1..x_n")
    z = np.zeros(p) if z0 is None else V.vector("z0", z0, p, what="one value per z_i")
    T = check("simulation.t_final", t_final, "t_final")
    opts = SolverOptions() if options is None else options
    lo = LoopOptions() if loop is None else loop
    check_horizon(T, opts)
    if lo.sample_time is not None:
        check_horizon(T, opts, lo.sample_time)
    saved = min(int(T / opts.save_dt) + 1, MAX_SAVED)
    check_memory(n, p, lr.size, int(lr.points.shape[0]), saved)
    if isinstance(reference, str) and reference != "care":
        raise V.fail("reference", reference, 'weights Θ* or "care"')
    ref_table = {} if reference is None else {"care": True} if isinstance(reference, str) else {
        "theta": reference}  # fmt: skip
    exp = Experiment(
        name=V.label("name", name), plant=plant, controller=ctrl, x0=x, z0=z, state0=state0,
        t_final=T, options=opts, theta_ref=_reference(ref_table, ctrl, X, lr.size), set_box=X,
        z_bound=float(np.linalg.norm(z)) if z_bound is None
        else V.scalar("z_bound", z_bound, low=0, low_open=False),
        loop=lo, theta0_lqr_fit=lqr_fit,
        theta0_uniform=_uniform_range(theta0),
    )  # fmt: skip
    if not isinstance(precondition, bool):
        raise V.fail("precondition", precondition, "True or False")
    return remedy.precondition(exp) if precondition else exp
