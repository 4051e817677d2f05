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
        if self.allow_inf and not isinstance(value, bool):
            try:
                if math.isinf(float(value)) and float(value) > 0:
                    return math.inf
            except (TypeError, ValueError):
                pass
        return V.scalar(
            name, value, low=self.low, high=self.high, low_open=self.low_open,
            high_open=self.high_open, integer=self.integer,
        )  # fmt: skip

    def check_rows(self, name: str, values: np.ndarray) -> np.ndarray:
        """One value per member (any shape): all obey the rule, else the first bad one is named."""
        a = np.asarray(values, dtype=float)
        ok = np.isfinite(a) | (self.allow_inf & (a == np.inf))
        if self.low is not None:
            ok &= (a > self.low) if self.low_open else (a >= self.low)
        if self.high is not None:
            ok &= (a < self.high) if self.high_open else (a <= self.high)
        if self.integer:
            ok &= ~np.isfinite(a) | (a == np.round(a))
        if not ok.all():
            raise V.fail(name, float(a[~ok].reshape(-1)[0]), self.expected())
        return a


_POS = Rule(low=0.0)
_NONNEG = Rule(low=0.0, low_open=False)
_BOUND = Rule(low=0.0, allow_inf=True)
_UNIT = Rule(low=0.0, high=1.0)  # (0, 1)
_COUNT = Rule(low=1, low_open=False, integer=True)

#: The rule of every numeric field, by its TOML key ``table.key``.
RULES: dict[str, Rule] = {
    "plant.n": _COUNT,
    "plant.z_bound": _NONNEG,
    "nominal.Mf": _BOUND,
    "nominal.Mg": _BOUND,
    "nominal.sat_eps": _UNIT,
    "cost.R": _POS,
    "observer.eps": _UNIT,
    "observer.M": _BOUND,
    "observer.sat_eps": _UNIT,
    "learning.lambda_v1": _POS,
    "learning.lambda_v2": _POS,
    "learning.lambda_c1": _POS,
    "learning.lambda_c2": _NONNEG,
    "learning.gamma": _POS,
    "learning.beta": _NONNEG,
    "learning.gamma_bound": _POS,
    "learning.Gamma0": _POS,
    "learning.seed": Rule(integer=True),
    "learning.pi_rate": _POS,
    "simulation.t_final": _POS,
    "simulation.rtol": _POS,
    "simulation.atol": _POS,
    "simulation.dt": _POS,
    "simulation.max_steps": _COUNT,
    "simulation.save_dt": _POS,
    "simulation.divergence_bound": _POS,
    "loop.sample_time": _POS,
    "loop.substeps": _COUNT,
    "loop.noise_std": _NONNEG,
    "loop.noise_seed": Rule(low=0, low_open=False, integer=True),
    "loop.noise_bandwidth": _POS,
    "loop.u_max": _BOUND,
    "loop.du_max": _BOUND,
    "sweep.samples": _COUNT,
    "sweep.seed": Rule(integer=True),
    "sweep.t_final": _POS,
    "sweep.save_dt": _POS,
    "sweep.devices": _COUNT,
}

#: The learning gains of eq. (15)-(17) (``[learning]`` keys, :class:`~esorl.LearningGains`).
GAIN_KEYS = ("lambda_v1", "lambda_v2", "lambda_c1", "lambda_c2", "gamma", "beta", "gamma_bound")


def check(key: str, value: Any, name: str | None = None) -> float:
    """``value`` checked by the rule of ``key`` (``table.key``); errors name ``name`` or the key."""
    return RULES[key].check(name or key.split(".", 1)[1], value)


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


# --- [loop] ------------------------------------------------------------------------------------
#: Keys of the ``[loop]`` table (sampled-data loop).
LOOP_KEYS = (
    "sample_time", "substeps", "noise_std", "noise_seed", "noise_bandwidth", "u_max", "du_max",
)  # fmt: skip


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
    """The ``[loop]`` table: sample time, RK4 sub-steps, noise and actuator limits."""

    sample_time: float | None = None
    substeps: int | None = None
    noise: Noise = field(default_factory=Noise)
    actuator: Actuator = field(default_factory=Actuator)

    def __post_init__(self) -> None:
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
        if len(args) != 2 or (kind == "uniform" and not args[0] < args[1]):
            raise V.fail(key, text, f"{kind}(a, b) with a < b" if kind == "uniform" else
                         "normal(mean, std)")  # fmt: skip
        if kind == "normal" and args[1] <= 0:
            raise V.fail(key, text, "normal(mean, std) with std > 0")
        return Dist(kind, args[0], args[1])
    if kind == "linspace":
        if len(args) != 3 or args[2] < 1 or args[2] != int(args[2]):
            raise V.fail(key, text, "linspace(start, stop, count)")
        return [float(v) for v in np.linspace(args[0], args[1], int(args[2]))]
    if len(args) not in (1, 2) or any(a != int(a) for a in args):
        raise V.fail(key, text, "range(stop) or range(start, stop) with integers")
    vals = list(range(*[int(a) for a in args]))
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

    def checked(self, require_vary: bool = True) -> SweepSpec:
        """The spec with every value converted and checked (:data:`RULES`)."""
        if require_vary and not self.vary:
            raise V.fail("vary", {}, "at least one KEY=VALUES")
        self.samples = int(check("sweep.samples", self.samples))
        self.seed = int(check("sweep.seed", self.seed))
        self.save_dt = check("sweep.save_dt", self.save_dt)
        if self.t_final is not None:
            self.t_final = check("sweep.t_final", self.t_final)
        if self.devices is not None:
            self.devices = int(check("sweep.devices", self.devices))
        if self.backend not in ("local", "ray"):
            raise V.fail("backend", self.backend, "'local' or 'ray'")
        for key in self.vary:
            if not re.fullmatch(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)+", key):
                raise V.fail("vary", key, "a dotted TOML key like learning.lambda_v2")
            if key in ("learning.seed",) and isinstance(self.vary[key], Dist):
                raise V.fail(key, str(self.vary[key]), "a list of integer seeds")
        return self
