"""The configuration schema: typed options and one table of per-field rules.

Every numeric value a user gives (a TOML key, a constructor argument, a batch of member values) is
checked against the same :class:`Rule` in :data:`RULES`, whether it arrives as one number (the
scalar constructors: :class:`~esorl.LearningGains`, :class:`~esorl.ESO`, :class:`SolverOptions`,
...) or as one value per member of a batch (:func:`esorl.simulate_batch`). The cross-field rules
(Γ(0) <= ς1, the default smoothing width of the saturations) are functions here too, used by both.

The typed option records of the outer layer live here, below everything that uses them:
:class:`SolverOptions` (``[simulation]``), :class:`Noise` and :class:`Actuator` and
:class:`LoopOptions` (``[loop]``), :class:`SweepSpec` (``[sweep]``). The TOML is parsed once, by
:func:`esorl.load_experiment`, into these records.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from esorl._base import validate as V


@dataclass(frozen=True)
class Rule:
    """What one numeric field accepts: an interval (open ends by default), whole numbers or not,
    and whether ``inf`` (no limit) is allowed."""

    low: float | None = None
    high: float | None = None
    low_open: bool = True
    high_open: bool = True
    integer: bool = False
    allow_inf: bool = False

    def expected(self) -> str:
        """The accepted values in words (the ``expected ...`` of an error message)."""
        what = V.interval(self.low, self.high, self.low_open, self.high_open, self.integer)
        return what + (" (or inf for no limit)" if self.allow_inf else "")

    def check(self, name: str, value: Any) -> float:
        """One value: a finite number (or inf where allowed) that obeys the rule."""
        if self.allow_inf and V.number(name, value) == math.inf:
            return math.inf
        return V.scalar(
            name, value, low=self.low, high=self.high, low_open=self.low_open,
            high_open=self.high_open, integer=self.integer,
        )  # fmt: skip

    def check_rows(self, name: str, values: np.ndarray) -> np.ndarray:
        """One value per member (any shape): all obey the rule, else the first bad one is named
        (numbers only: a string or a bool among them is rejected, not converted)."""
        a = V.numeric_array(name, values, self.expected())
        inf = self.allow_inf & (a == np.inf)  # no limit: not held to the interval
        ok = np.isfinite(a) | inf
        if self.low is not None:
            ok &= inf | ((a > self.low) if self.low_open else (a >= self.low))
        if self.high is not None:
            ok &= inf | ((a < self.high) if self.high_open else (a <= self.high))
        if self.integer:
            ok &= ~np.isfinite(a) | (a == np.round(a))
        if not ok.all():
            raise V.fail(name, float(a[~ok].reshape(-1)[0]), self.expected())
        return a


_POS = Rule(low=0.0)
_NONNEG = Rule(low=0.0, low_open=False)
_BOUND = Rule(low=0.0, allow_inf=True)
#: The saturation bounds M_f, M_g, M_i (Remark 1, eq. (28)) esorl accepts: M s(v/M) divides by M,
#: and a bound beyond [MIN_SAT_BOUND, MAX_SAT_BOUND] changes the numbers (v/M underflows to 0, or
#: overflows, in float64 with denormals flushed: Mf = 1e308 zeroes f0, M = 1e308 the observer's
#: outputs). inf means no bound.
MIN_SAT_BOUND = 1e-100
MAX_SAT_BOUND = 1e100
_SAT_BOUND = Rule(
    low=MIN_SAT_BOUND, high=MAX_SAT_BOUND, low_open=False, high_open=False, allow_inf=True
)
_UNIT = Rule(low=0.0, high=1.0)  # (0, 1)
_COUNT = Rule(low=1, low_open=False, integer=True)

# --- limits that protect the machine (README, "The TOML format": bounds) -----------------------
#: The largest plant order n (symbols x1..xn, ESO of order n + 1).
MAX_N = 32
#: The most basis functions l (Γ is l × l, saved at every save point).
MAX_BASIS = 500
#: The most grid points per axis, and data points N in all (grid, point set or list).
MAX_GRID_AXIS = 1_000
MAX_POINTS = 100_000
#: The most saved samples t_final / save_dt + 1 of one run.
MAX_SAVED = 1_000_000
#: The most solver steps: ``max_steps`` and the fixed-step count t_final / dt; the most samples
#: t_final / sample_time of a sampled loop.
MAX_STEPS = 100_000_000
MAX_SAMPLES = 10_000_000
#: The most segments t_final / T_d (or t_final / T_r) of a run whose data points change
#: (``[learning] grid = { kind = "random" | "history" }``): one solve per segment.
MAX_SEGMENTS = 10_000
#: The longest horizon (s).
MAX_T_FINAL = 1e6
#: The largest sweep: samples per combination, and members in all.
MAX_SWEEP = 1_000_000
#: The learning gains λ_v1, λ_v2, λ_c1, γ lie in [MIN_GAIN, MAX_GAIN] (λ_c2, β: 0 or in that
#: range), ς1 and Γ(0) in [MIN_GAIN, MAX_GAMMA]: the rates of eq. (15)-(17) and the gain
#: conditions of eq. (47) stay representable in float64 (the paper: 0.1 to 2000).
MIN_GAIN, MAX_GAIN = 1e-6, 1e6
MAX_GAMMA = 1e9
#: R of the cost x'Qx + R u² lies in [R_MIN, R_MAX] (its inverse enters eq. (26) and the CARE).
R_MIN, R_MAX = 1e-6, 1e6
#: Seeds are whole numbers in [0, MAX_SEED].
MAX_SEED = 2**32 - 1
#: The estimated memory of one run (saved series and data-grid constants, :func:`memory_estimate`)
#: must stay below this many bytes.
MAX_MEMORY = 2 * 1024**3

_GAIN = Rule(low=MIN_GAIN, high=MAX_GAIN, low_open=False, high_open=False)
_GAIN0 = Rule(low=0.0, high=MAX_GAIN, low_open=False, high_open=False)
_SEED = Rule(low=0, high=MAX_SEED, low_open=False, high_open=False, integer=True)
_TIME = Rule(low=0.0, high=MAX_T_FINAL, high_open=False)
_TOL = Rule(low=0.0, high=1.0, high_open=False)


def _count(high: float) -> Rule:
    return Rule(low=1, high=high, low_open=False, high_open=False, integer=True)


#: The rule of every numeric field, by its TOML key ``table.key``.
RULES: dict[str, Rule] = {
    "plant.n": _count(MAX_N),
    "plant.z_bound": Rule(low=0.0, high=1e12, low_open=False, high_open=False),
    "nominal.Mf": _SAT_BOUND,
    "nominal.Mg": _SAT_BOUND,
    "nominal.sat_eps": _UNIT,
    "cost.R": Rule(low=R_MIN, high=R_MAX, low_open=False, high_open=False),
    "observer.eps": _UNIT,
    "observer.M": _SAT_BOUND,
    "observer.sat_eps": _UNIT,
    "learning.lambda_v1": _GAIN,
    "learning.lambda_v2": _GAIN,
    "learning.lambda_c1": _GAIN,
    "learning.lambda_c2": _GAIN0,
    "learning.gamma": _GAIN,
    "learning.beta": _GAIN0,
    "learning.gamma_bound": Rule(low=MIN_GAIN, high=MAX_GAMMA, low_open=False, high_open=False),
    "learning.Gamma0": Rule(low=MIN_GAIN, high=MAX_GAMMA, low_open=False, high_open=False),
    "learning.seed": _SEED,
    "learning.theta0": Rule(low=-1e12, high=1e12, low_open=False, high_open=False),
    "learning.pi_rate": _GAIN,
    "learning.basis_size": _count(MAX_BASIS),
    "learning.grid.points_per_axis": _count(MAX_GRID_AXIS),
    "learning.grid.total_points": _count(MAX_POINTS),
    # N of grid = { kind = "sobol" | "halton" | "uniform", ... }
    "learning.grid.points": _count(MAX_POINTS),
    "learning.grid.seed": _SEED,
    "learning.grid.level": Rule(low=0, high=30, low_open=False, high_open=False, integer=True),
    # T_d of grid = { kind = "random", redraw = ... }, T_r of { kind = "history", record = ... }
    "learning.grid.redraw": _TIME,
    "learning.grid.record": _TIME,
    "simulation.t_final": _TIME,
    "simulation.rtol": _TOL,
    "simulation.atol": _TOL,
    "simulation.dt": _TIME,
    "simulation.max_steps": _count(MAX_STEPS),
    "simulation.save_dt": _TIME,
    "simulation.divergence_bound": Rule(low=0.0, high=1e100, high_open=False),
    "loop.sample_time": _TIME,
    "loop.substeps": _count(100_000),
    "loop.checkpoint_every": _TIME,
    "loop.plant_max_steps": Rule(low=1, high=1e7, low_open=False, high_open=False, integer=True),
    "loop.noise_std": Rule(low=0.0, high=1e6, low_open=False, high_open=False),
    "loop.noise_seed": _SEED,
    "loop.noise_bandwidth": Rule(low=0.0, high=1e9, high_open=False),
    "loop.u_max": _BOUND,
    "loop.du_max": _BOUND,
    "sweep.samples": _count(MAX_SWEEP),
    "sweep.members": _count(MAX_SWEEP),
    "sweep.seed": _SEED,
    "sweep.t_final": _TIME,
    "sweep.save_dt": _TIME,
    "sweep.devices": _count(4096),
}

#: The learning gains of eq. (15)-(17) (``[learning]`` keys, :class:`~esorl.LearningGains`).
GAIN_KEYS = ("lambda_v1", "lambda_v2", "lambda_c1", "lambda_c2", "gamma", "beta", "gamma_bound")


def check(key: str, value: Any, name: str | None = None) -> float:
    """``value`` checked by the rule of ``key`` (``table.key``); errors name ``name`` or the key."""
    return RULES[key].check(name or key.split(".", 1)[1], value)


def check_count(key: str, count: int, name: str | None = None) -> int:
    """A size computed from the input (basis size, grid points, sweep members): a Python int
    checked by the rule of ``key`` without converting it to a float first (no overflow)."""
    rule = RULES[key]
    if rule.high is not None and count > rule.high:
        raise V.fail(name or key.split(".", 1)[1], count, rule.expected())
    return int(rule.check(name or key.split(".", 1)[1], count))


def check_ratio(
    t_final: float,
    step: float,
    limit: int,
    name: str,
    what: str = "steps",
    horizon: str = "t_final",
) -> int:
    """The count ``t_final / step`` (saved samples, fixed steps, sampled-loop samples, a peer's
    samples), at most ``limit``; computed in floats from checked finite positive numbers, so it
    cannot overflow (``step = 1e-300`` gives a count of 1e300, which is rejected, not converted to
    an int). ``horizon`` names the span in the message (``t_final``, ``episode_time``)."""
    count = t_final / step
    if not math.isfinite(count) or count > limit:
        raise V.fail(
            name, step, f"a value with {horizon} / {name} <= {limit:.3g} {what} ({horizon} = "
            f"{t_final:g} gives {count:.3g})"
        )  # fmt: skip
    return math.floor(count)


def check_whole(name: str, value: Any, high: float | None = None, low: int = 1) -> int:
    """A whole number in [low, high] (a count, a degree, a chunk size) that is not a TOML key of
    :data:`RULES`; errors name ``name``."""
    rule = Rule(low=low, high=high, low_open=False, high_open=False, integer=True)
    return int(rule.check(name, value))


def check_seed(name: str, value: Any) -> int:
    """A seed: a whole number in [0, :data:`MAX_SEED`]."""
    return int(_SEED.check(name, value))


def memory_estimate(n: int, p: int, l: int, points: int, saved: int) -> int:
    """Bytes one run holds (float64): the saved series, 3 buffers of ``saved`` rows of the loop
    state (x, z, x̂, Θv, Θc, Γ, J: n + p + (n + 1) + 2l + l² + 1), and the data-grid constants of
    the learning laws (φ, φ_x, μ terms: ``points`` × l × (n + 4))."""
    state = n + p + (n + 1) + 2 * l + l * l + 1
    return 8 * (3 * saved * state + points * l * (n + 4))


def check_memory(n: int, p: int, l: int, points: int, saved: int) -> int:
    """:func:`memory_estimate`, rejected above :data:`MAX_MEMORY` (before anything is allocated)."""
    need = memory_estimate(n, p, l, points, saved)
    if need > MAX_MEMORY:
        raise V.fail(
            "memory", f"{need / 1024**3:.3g} GiB",
            f"at most {MAX_MEMORY / 1024**3:g} GiB (n = {n}, p = {p}, l = {l} basis functions, "
            f"{points} data points, {saved} saved samples: raise save_dt, or use fewer points "
            "or basis functions)",
        )  # fmt: skip
    return need


def check_gamma0(gamma0: Any, gamma_bound: Any, name: str = "Gamma0") -> None:
    """Γ(0) must start inside the bound of eq. (16): 0 < ‖Γ(0)‖ <= ς1 (values or member rows)."""
    g0, gb = np.asarray(gamma0, dtype=float), np.asarray(gamma_bound, dtype=float)
    bad = ~((g0 > 0) & (g0 <= gb))
    if bad.any():
        raise V.fail(name, float(g0[bad].reshape(-1)[0]), f"0 < ‖Γ(0)‖ <= ς1 = {float(gb.max())}")


#: Θ(0) ~ U(lo, hi) of a batch member given only ``learning.seed`` when the file's ``theta0`` is
#: not ``{ uniform = [lo, hi], seed = ... }`` (the range of the paper's Example 2).
DEFAULT_THETA0_UNIFORM = (0.0, 2.0)


def default_sat_eps(eps: Any) -> Any:
    """Smoothing width of the saturations s(·) when none is given: the ESO's ε (Remark 1)."""
    return eps


# --- [simulation] ------------------------------------------------------------------------------
SOLVER_NAMES = ("tsit5", "dopri5", "dopri8", "bosh3", "heun", "midpoint", "ralston", "euler")


@dataclass(frozen=True)
class SolverOptions:
    """How the closed-loop ODE is solved (the ``[simulation]`` table, less ``t_final``).

    Parameters
    ----------
    solver : str
        One of :data:`SOLVER_NAMES` (``"tsit5"`` default; adaptive unless ``dt`` is given).
    rtol, atol : float
        Tolerances of the adaptive PID controller.
    dt : float, optional
        Fixed step size; when given, the solve uses a constant step.
    max_steps : int
        Step budget of the solve (adaptive).
    save_dt : float
        Spacing of the saved time series.
    divergence_bound : float
        The solve stops when a component of x, z, Θv or Θc exceeds this magnitude (or is not
        finite).
    gamma_switch : str
        ``"event"``: the indicator of eq. (16) is located as an event (exact freeze at ς1);
        ``"indicator"``: evaluated literally in the right-hand side at every stage.
    """

    solver: str = "tsit5"
    rtol: float = 1e-6
    atol: float = 1e-8
    dt: float | None = None
    max_steps: int = 200_000
    save_dt: float = 0.01
    divergence_bound: float = 1e6
    gamma_switch: str = "event"

    def __post_init__(self) -> None:
        if self.solver not in SOLVER_NAMES:
            raise V.fail("solver", self.solver, f"one of {', '.join(SOLVER_NAMES)}")
        for key in ("rtol", "atol", "save_dt", "divergence_bound"):
            object.__setattr__(self, key, check(f"simulation.{key}", getattr(self, key)))
        object.__setattr__(self, "max_steps", int(check("simulation.max_steps", self.max_steps)))
        if self.dt is not None:
            object.__setattr__(self, "dt", check("simulation.dt", self.dt))
        elif self.solver == "euler":
            raise V.fail("dt", None, "a fixed step size for the solver 'euler'")
        if self.gamma_switch not in ("event", "indicator"):
            raise V.fail("gamma_switch", self.gamma_switch, "'event' or 'indicator'")


def check_horizon(
    t_final: float, options: SolverOptions, sample_time: float | None = None, name: str = "t_final"
) -> None:
    """A horizon that fits the machine: t_final <= :data:`MAX_T_FINAL`, t_final / save_dt + 1 <=
    :data:`MAX_SAVED` saved samples, t_final / dt <= :data:`MAX_STEPS` fixed steps, and
    t_final / sample_time <= :data:`MAX_SAMPLES` samples of a sampled loop (overflow-safe)."""
    T = check("simulation.t_final", t_final, name)
    check_ratio(T, options.save_dt, MAX_SAVED - 1, "save_dt", "saved samples")
    if options.dt is not None:
        check_ratio(T, options.dt, MAX_STEPS, "dt", "fixed steps")
    if sample_time is not None:
        check_ratio(T, sample_time, MAX_SAMPLES, "sample_time", "samples")


# --- [loop] ------------------------------------------------------------------------------------
#: Keys of the ``[loop]`` table (sampled-data loop).
LOOP_KEYS = (
    "sample_time", "substeps", "noise_std", "noise_seed", "noise_bandwidth", "u_max", "du_max",
    "observer", "plant_max_steps",
)  # fmt: skip
#: The observer schemes of the sampled controller (``[loop] observer``; esorl._loops.sampled).
LOOP_OBSERVERS = ("held", "discrete")
#: The scheme a sampled loop uses when none is given: the exact discrete ESO, which holds the
#: continuous loop's cost where the held one runs away (docs/sampled.md, "Which observer").
DEFAULT_OBSERVER = "discrete"


@dataclass(frozen=True)
class Noise:
    """Measurement noise on y: std σ, seed, and corner frequency ω_b (rad/s; ``None``: white)."""

    std: float = 0.0
    seed: int = 0
    bandwidth: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", check("loop.noise_std", self.std))
        object.__setattr__(self, "seed", int(check("loop.noise_seed", self.seed)))
        if self.bandwidth is not None:
            object.__setattr__(self, "bandwidth", check("loop.noise_bandwidth", self.bandwidth))


@dataclass(frozen=True)
class Actuator:
    """Actuator limits: |u| <= ``u_max`` and |du/dt| <= ``du_max`` (``inf``: no limit)."""

    u_max: float = math.inf
    du_max: float = math.inf

    def __post_init__(self) -> None:
        for name in ("u_max", "du_max"):
            object.__setattr__(self, name, check(f"loop.{name}", getattr(self, name)))


@dataclass(frozen=True)
class LoopOptions:
    """The ``[loop]`` table: sample time, RK4 sub-steps, noise and actuator limits, the observer
    scheme (``"discrete"``, the default: the exact discrete ESO; ``"held"``: the continuous ESO
    with y held) and the plant solver's step budget per sample (``plant_max_steps``)."""

    sample_time: float | None = None
    substeps: int | None = None
    noise: Noise = field(default_factory=Noise)
    actuator: Actuator = field(default_factory=Actuator)
    observer: str = DEFAULT_OBSERVER
    plant_max_steps: int = 4096

    def __post_init__(self) -> None:
        if self.observer not in LOOP_OBSERVERS:
            what = "one of " + ", ".join(map(repr, LOOP_OBSERVERS))
            raise V.fail("observer", self.observer, what)
        object.__setattr__(
            self, "plant_max_steps", int(check("loop.plant_max_steps", self.plant_max_steps))
        )
        if self.sample_time is not None:
            object.__setattr__(self, "sample_time", check("loop.sample_time", self.sample_time))
        if self.substeps is not None:
            object.__setattr__(self, "substeps", int(check("loop.substeps", self.substeps)))

    @classmethod
    def from_table(cls, t: Mapping[str, Any]) -> LoopOptions:
        """From the ``[loop]`` table of an experiment (keys :data:`LOOP_KEYS`)."""
        V.keys("[loop]", dict(t), LOOP_KEYS)
        with V.context("[loop]"):
            return cls(
                t.get("sample_time"),
                t.get("substeps"),
                Noise(t.get("noise_std", 0.0), t.get("noise_seed", 0), t.get("noise_bandwidth")),
                Actuator(t.get("u_max", math.inf), t.get("du_max", math.inf)),
                t.get("observer", DEFAULT_OBSERVER),
                t.get("plant_max_steps", 4096),
            )

    def substeps_for(self, eps: float, h: float | None) -> int:
        """The sub-step count: as given, else enough for h/substeps <= ε/5 (at least 4)."""
        if self.substeps is not None:
            return self.substeps
        if h is None:
            return 4
        return max(4, math.ceil(5.0 * h / float(eps)))


# --- [sweep] -----------------------------------------------------------------------------------
SPEC_KEYS = ("vary", "samples", "seed", "t_final", "save_dt", "backend", "devices")
_DIST = re.compile(r"^\s*(uniform|normal|linspace|range)\s*\((.*)\)\s*$")


@dataclass(frozen=True)
class Dist:
    """A distribution drawn per sample: ``uniform(lo, hi)`` or ``normal(mean, std)``."""

    kind: str
    a: float
    b: float

    def draw(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        if self.kind == "uniform":
            return rng.uniform(self.a, self.b, size=shape)
        return rng.normal(self.a, self.b, size=shape)

    def __str__(self) -> str:
        return f"{self.kind}({self.a:g}, {self.b:g})"


def parse_values(key: str, text: Any) -> list[Any] | Dist:
    """Values of one ``--vary KEY=VALUES``: ``1,5,10``, ``[1,2];[3,4]``, ``uniform(-2,2)``,
    ``normal(0,1)``, ``linspace(1,10,4)``, ``range(0,8)`` (or a TOML list)."""
    if isinstance(text, list):
        if not text:
            raise V.fail(key, text, "a non-empty list of values")
        return list(text)
    if isinstance(text, (int, float)):
        return [text]
    if not isinstance(text, str) or not text.strip():
        raise V.fail(key, text, "values like 1,5,10 or uniform(-2,2)")
    m = _DIST.match(text)
    if m:
        return _distribution(key, text, m.group(1), m.group(2))
    items = text.split(";") if "[" in text else text.split(",")
    out = []
    for item in items:
        try:
            out.append(json.loads(item.strip()))
        except json.JSONDecodeError:
            raise V.fail(key, item, "a number or a [list] of numbers") from None
    return out


def _distribution(key: str, text: str, kind: str, inner: str) -> list[Any] | Dist:
    try:
        args = [float(a) for a in inner.split(",")]
    except ValueError:
        raise V.fail(key, text, f"{kind}(numbers)") from None
    if kind in ("uniform", "normal"):
        if not all(map(math.isfinite, args)):
            raise V.fail(key, text, f"{kind}(a, b) with finite numbers")
        if len(args) != 2 or (kind == "uniform" and not args[0] < args[1]):
            raise V.fail(key, text, f"{kind}(a, b) with a < b" if kind == "uniform" else
                         "normal(mean, std)")  # fmt: skip
        if kind == "normal" and args[1] <= 0:
            raise V.fail(key, text, "normal(mean, std) with std > 0")
        return Dist(kind, args[0], args[1])
    if kind == "linspace":
        if len(args) != 3 or not all(map(math.isfinite, args)) or args[2] != int(args[2]):
            raise V.fail(key, text, "linspace(start, stop, count) with finite numbers")
        if not 1 <= args[2] <= MAX_SWEEP:
            raise V.fail(key, text, f"linspace(start, stop, count) with 1 <= count <= {MAX_SWEEP}")
        return [float(v) for v in np.linspace(args[0], args[1], int(args[2]))]
    if (
        len(args) not in (1, 2)
        or not all(map(math.isfinite, args))
        or any(a != int(a) for a in args)
    ):
        raise V.fail(key, text, "range(stop) or range(start, stop) with integers")
    span = range(*[int(a) for a in args])
    if len(span) > MAX_SWEEP:
        raise V.fail(key, text, f"a range of at most {MAX_SWEEP} values")
    vals = list(span)
    if not vals:
        raise V.fail(key, text, "a non-empty range")
    return vals


@dataclass
class SweepSpec:
    """What to vary, how many samples, and where to run (the ``[sweep]`` table or CLI options)."""

    vary: dict[str, list[Any] | Dist]
    samples: int = 1
    seed: int = 0
    t_final: float | None = None
    save_dt: float = 0.05
    backend: str = "local"
    devices: int | None = None

    @classmethod
    def from_table(cls, table: Mapping[str, Any]) -> SweepSpec:
        """From a TOML ``[sweep]`` table (``vary = { key = values, ... }``, ``samples``, ...)."""
        V.keys("[sweep]", dict(table), SPEC_KEYS)
        vary = table.get("vary", {})
        if not isinstance(vary, dict):
            raise V.fail("[sweep] vary", vary, "a table { key = values }")
        kw = {k: table[k] for k in SPEC_KEYS if k in table and k != "vary"}
        spec = cls(vary={k: parse_values(k, v) for k, v in vary.items()}, **kw)
        return spec.checked(require_vary=False)

    def checked(self, require_vary: bool = True, t_final: float | None = None) -> SweepSpec:
        """The spec with every value converted and checked (:data:`RULES`); ``t_final``: the
        experiment's horizon, for the saved samples when the spec sets none."""
        if require_vary and not self.vary:
            raise V.fail("vary", {}, "at least one KEY=VALUES")
        self.samples = int(check("sweep.samples", self.samples))
        self.seed = int(check("sweep.seed", self.seed))
        self.save_dt = check("sweep.save_dt", self.save_dt)
        if self.t_final is not None:
            self.t_final = check("sweep.t_final", self.t_final)
        if self.devices is not None:
            self.devices = int(check("sweep.devices", self.devices))
        horizon = self.t_final if self.t_final is not None else t_final
        if horizon is not None:
            check_ratio(horizon, self.save_dt, MAX_SAVED - 1, "save_dt", "saved samples")
        members = self.samples
        for values in self.vary.values():
            members *= 1 if isinstance(values, Dist) else len(values)
        check_count("sweep.members", members, "members (samples x the sizes of the value lists)")
        if self.backend not in ("local", "ray"):
            raise V.fail("backend", self.backend, "'local' or 'ray'")
        for key in self.vary:
            if not re.fullmatch(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)+", key):
                raise V.fail("vary", key, "a dotted TOML key like learning.lambda_v2")
            if key in ("learning.seed",) and isinstance(self.vary[key], Dist):
                raise V.fail(key, str(self.vary[key]), "a list of integer seeds")
        return self
