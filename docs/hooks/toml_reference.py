"""The key-by-key TOML reference of docs/toml.md, generated from the schema at build time.

An MkDocs hook (``hooks:`` in mkdocs.yml): where docs/toml.md holds the line
``<!-- toml-reference -->``, :func:`on_page_markdown` puts the tables that :func:`render` writes.
``python docs/hooks/toml_reference.py`` prints them.

Nothing here states a default by hand. The keys are those the loader accepts
(``esorl._config.experiment.TABLES`` and ``TOP_KEYS``); the accepted values of a numeric key are
its rule in ``esorl._base.options.RULES``; every default is read from what the code builds when
the key is left out: :data:`BLANK`, a file with only the required keys, is built with
``esorl._config.experiment.build``, and each key's probe reads the value off the built
experiment (a default that depends on another key, such as the smoothing width that follows the
observer's ε, is checked against it). A key of the loader without an entry here, an entry for a
key the loader no longer has, or a probe that no longer holds fails the build (``mkdocs build
--strict``) and ``tests/test_docs.py``.
"""

from __future__ import annotations

import inspect
import math
import sys
from collections.abc import Callable
from typing import Any

from esorl._base.options import LOOP_OBSERVERS, SOLVER_NAMES
from esorl._core.learning import LAWS

MARKER = "<!-- toml-reference -->"

#: The smallest experiment file the loader accepts: only the required keys. The defaults of the
#: reference are read off what :func:`esorl._config.experiment.build` makes of it.
BLANK: dict[str, Any] = {
    "plant": {"n": 2, "f": "-x1 - 0.5*x2", "g": "1"},
    "nominal": {"f0": "-x1 - 0.5*x2", "g0": "1"},
    "cost": {"Q": [[1, 0], [0, 1]], "R": 1},
    "observer": {"L": [3, 3, 1], "eps": 0.05},
    "learning": {
        "basis": ["x1**2", "x1*x2", "x2**2"],
        "grid": {"box": [[-1, 1], [-1, 1]], "points": 3},
    },
    "initial": {"x": [0.5, 0]},
}

REQUIRED = "required"

Probe = Callable[[Any], str]


def _num(v: Any) -> str:
    v = float(v)
    if math.isinf(v):
        return "inf (no bound)"
    return f"{v:g}"


def _same(value: Any, expected: Any, what: str) -> None:
    import numpy as np

    if not np.allclose(np.asarray(value, dtype=float), np.asarray(expected, dtype=float)):
        raise AssertionError(f"the TOML reference's probe for {what} no longer holds")


def _learner(e: Any) -> Any:
    return e.controller.learner


def _gain(key: str) -> Probe:
    return lambda e: _num(getattr(_learner(e).gains, key))


def _option(record: str, key: str) -> Probe:
    def probe(e: Any) -> str:
        value = getattr(getattr(e, record), key)
        if value is None:
            return "none"
        return f'`"{value}"`' if isinstance(value, str) else _num(value)

    return probe


def _sweep_default(key: str) -> Any:
    from esorl._base.options import SweepSpec

    return inspect.signature(SweepSpec).parameters[key].default


def _sweep(key: str) -> Probe:
    def probe(e: Any) -> str:
        from esorl._base.options import SweepSpec

        value = inspect.signature(SweepSpec).parameters[key].default
        return f'`"{value}"`' if isinstance(value, str) else "none" if value is None else f"{value}"

    return probe


def _gamma0(e: Any) -> str:
    import numpy as np

    G = np.asarray(e.state0.Gamma)
    g = float(G[0, 0])
    _same(G, g * np.eye(G.shape[0]), "Gamma0 (a multiple of I)")
    return f"{g:g} (Γ(0) = {g:g}·I)"


def _theta0(e: Any) -> str:
    import numpy as np

    tv = np.asarray(e.state0.theta_v)
    _same(tv, np.full(tv.shape, tv[0]), "theta0 (one value for every weight)")
    return f"{float(tv[0]):g} (every weight)"


def _theta_c0(e: Any) -> str:
    _same(e.state0.theta_c, e.state0.theta_v, "theta_c0 (= theta0)")
    return "`theta0`"


def _sat_eps_observer(e: Any) -> str:
    _same(e.controller.eso.sat_eps, e.controller.eso.eps, "observer.sat_eps (= eps)")
    return "`eps` (the observer's ε)"


def _sat_eps_nominal(e: Any) -> str:
    _same(_learner(e).nominal.sat_eps, e.controller.eso.sat_eps, "nominal.sat_eps")
    return "`[observer] sat_eps`"


def _observer_M(e: Any) -> str:
    import numpy as np

    _same(np.isinf(np.asarray(e.controller.eso.M)), True, "observer.M (no bound)")
    return "inf (no output saturation)"


def _xhat(e: Any) -> str:
    _same(e.state0.xhat, 0.0, "initial.xhat (zeros)")
    return "zeros"


def _z(e: Any) -> str:
    _same(e.z0.size, 0, "initial.z (p = 0 without zero dynamics)")
    return "zeros (one per z_i)"


def _z_bound(e: Any) -> str:
    _same(e.z_bound, 0.0, "plant.z_bound (‖z(0)‖)")
    return "‖z(0)‖"


def _disturbance(e: Any) -> str:
    _same(e.plant.disturbance(1.0), 0.0, "plant.disturbance (0)")
    return '`"0"`'


def _zero_dynamics(e: Any) -> str:
    _same(e.plant.p, 0, "plant.zero_dynamics (none)")
    return "none (p = 0)"


def _basis_names(e: Any) -> str:
    if list(_learner(e).basis.names) != BLANK["learning"]["basis"]:
        raise AssertionError("the TOML reference's probe for basis_names no longer holds")
    return "the basis expressions"


def _reference_none(e: Any) -> str:
    if e.theta_ref is not None:
        raise AssertionError("the TOML reference's probe for [reference] no longer holds")
    return "none (no error columns)"


def _name(e: Any) -> str:
    if e.name != "experiment":
        raise AssertionError("the TOML reference's probe for name no longer holds")
    return "the file's name without `.toml`"


def _substeps(e: Any) -> str:
    eps = float(e.controller.eso.eps)
    for h in (1e-3, eps / 5, eps, 2.6 * eps, 10 * eps):
        _same(e.loop.substeps_for(eps, h), max(4, math.ceil(5 * h / eps)), "loop.substeps")
    return "max(4, ⌈5h/ε⌉)"


def _law(e: Any) -> str:
    return f'`"{_learner(e).law_name}"`'


def _precondition(e: Any) -> str:
    if e.remedy:
        raise AssertionError("the TOML reference's probe for precondition no longer holds")
    return "false"


def _const(text: str) -> Probe:
    return lambda e: text


def _unbounded(attr: str) -> Probe:
    def probe(e: Any) -> str:
        _same(getattr(_learner(e).nominal, attr), math.inf, f"nominal.{attr} (no saturation)")
        return "inf (no saturation)"

    return probe


def _none(read: Callable[[Any], Any], text: str, what: str) -> Probe:
    def probe(e: Any) -> str:
        if read(e) is not None:
            raise AssertionError(f"the TOML reference's probe for {what} no longer holds")
        return text

    return probe


#: One entry per key the loader accepts: (table, key) -> (default probe or REQUIRED, description).
#: Top-level keys have the table "".
ENTRIES: dict[tuple[str, str], tuple[Probe | str, str]] = {
    ("", "name"): (_name, "The experiment's name (figures, tables, file names)."),
    ("", "description"): (_const("none"), "Free text about the experiment; not used by a run."),
    ("", "constants"): (
        _const("none"),
        "A table of named numbers usable in every expression of the file, e.g. "
        '`[constants]` `m = 1.5` then `g = "1/m"`; a name may not be a state, `w`, `t`, '
        "`f0`, `g0`, a function or `pi`/`e`.",
    ),
    ("plant", "n"): (REQUIRED, "Relative degree n: the states x1..xn of eq. (1)."),
    ("plant", "zero_dynamics"): (
        _zero_dynamics,
        "One expression per zero-dynamics state z_i (ż = f_z(x, z, ω), eq. (1)); the number "
        "of expressions is p.",
    ),
    ("plant", "f"): (
        REQUIRED,
        "The true f(x, z, ω) of eq. (1), in x1..xn, z1..zp, `w` (the disturbance) and `t`; "
        "may use `f0` and `g0`.",
    ),
    ("plant", "g"): (REQUIRED, "The true control coefficient g(x, z, ω) of eq. (1)."),
    ("plant", "disturbance"): (_disturbance, "The disturbance ω(t), an expression in `t`."),
    ("plant", "z_bound"): (
        _z_bound,
        "The radius of Z, the set of the zero-dynamics states, for the A3 check (eq. (29)).",
    ),
    ("nominal", "f0"): (REQUIRED, "The known nominal f0(x) of eq. (2), in x1..xn only."),
    ("nominal", "g0"): (REQUIRED, "The known nominal g0(x) of eq. (2), nonzero on X."),
    ("nominal", "Mf"): (
        _unbounded("Mf"),
        "Smooth saturation bound of f0 (Remark 1); choose M_f >= sup_X |f0| (Remark 8).",
    ),
    ("nominal", "Mg"): (
        _unbounded("Mg"),
        "Smooth saturation bound of g0 (Remark 1); choose M_g >= sup_X |g0| (Remark 8).",
    ),
    ("nominal", "sat_eps"): (_sat_eps_nominal, "The width of s(ν) for the saturations of f0, g0."),
    ("cost", "Q"): (
        REQUIRED,
        "The state cost Q(x) of eq. (24): an n×n matrix (xᵀQx) or an expression in x1..xn.",
    ),
    ("cost", "R"): (REQUIRED, "The control weight R > 0 of eq. (24)."),
    ("observer", "L"): (
        REQUIRED + " (or `poles`)",
        "The ESO gains l_1..l_{n+1} of eq. (eso); E must be Hurwitz. Give `L` or `poles`.",
    ),
    ("observer", "poles"): (
        REQUIRED + " (or `L`)",
        "n + 1 poles of E (real parts < 0): the gains L by pole placement.",
    ),
    ("observer", "eps"): (REQUIRED, "ε of the ESO (gains l_i/ε^i), 0 < ε < 1."),
    ("observer", "M"): (
        _observer_M,
        "Output saturation bounds M_1..M_{n+1} of eq. (28) (`inf`: none); choose them by "
        "eq. (52)-(53). Without them the ESO's peaking reaches the plant (a run warns).",
    ),
    ("observer", "sat_eps"): (_sat_eps_observer, "The width of s(ν) in eq. (28)."),
    ("learning", "basis"): (
        REQUIRED,
        "The basis φ(x) of eq. (25): l expressions in x1..xn, distinct and not constant; or a "
        'family, `{ kind = "polynomial", degrees = [2, 4], states = [1, 2], even = false }` '
        "(every monomial of those total degrees, graded lexicographic; `states` and `even` "
        "optional). At most 500 functions.",
    ),
    ("learning", "basis_names"): (_basis_names, "Labels of the basis functions (figures, tables)."),
    ("learning", "grid"): (
        REQUIRED,
        "The data points x^i of eq. (49): `{ box = [[lo, hi], ...], points = a }` (an a^n "
        "grid over the box, which is also the set X), `{ points = [[...], ...] }`, or a point "
        'set `{ kind = "sobol" | "halton" | "uniform" | "smolyak" | "random" | '
        '"history", ... }` ([Data points](points.md)).',
    ),
    ("learning", "lambda_v1"): (
        _gain("lambda_v1"),
        "λ_v1, the critic's trajectory gain, eq. (15).",
    ),
    ("learning", "lambda_v2"): (
        _gain("lambda_v2"),
        "λ_v2, the critic's data-point gain, eq. (15).",
    ),
    ("learning", "lambda_c1"): (_gain("lambda_c1"), "λ_c1, the actor's pull to Θv, eq. (17)."),
    ("learning", "lambda_c2"): (_gain("lambda_c2"), "λ_c2, the actor's leakage, eq. (17)."),
    ("learning", "gamma"): (_gain("gamma"), "γ, the normalisation ρ = 1 + γ μᵀΓμ of eq. (15)."),
    ("learning", "beta"): (_gain("beta"), "β, the forgetting factor of eq. (16)."),
    ("learning", "gamma_bound"): (_gain("gamma_bound"), "ς1, the bound of ‖Γ‖ in eq. (16)."),
    ("learning", "Gamma0"): (_gamma0, "Γ(0): a number (times I) or an l×l matrix, ‖Γ(0)‖ <= ς1."),
    ("learning", "theta0"): (
        _theta0,
        "Θv(0) = Θc(0): a number, a list of l weights, `{ uniform = [lo, hi], seed = s }`, or "
        '`"lqr"` (the CARE value of the linearised nominal model, fitted in the basis).',
    ),
    ("learning", "theta_c0"): (_theta_c0, "A different Θc(0) (the same forms as `theta0`)."),
    ("learning", "precondition"): (
        _precondition,
        "The remedy of [Reproduction](reproduction.md): scale each basis function to unit RMS "
        "over the data points and raise λ_v2 to the actor's pace (weights are reported in the "
        "original basis).",
    ),
    ("learning", "law"): (
        _law,
        "The learning law, one of " + ", ".join(f'`"{k}"`' for k in LAWS) + ': `"paper"` is '
        'eq. (15)-(17), `"pi"` policy iteration ([Learning laws](learning.md)).',
    ),
    ("learning", "pi_rate"): (
        lambda e: _num(_learner(e).law.rate),
        'The rate k of the law `"pi"`\'s actor, dΘc/dt = -k (Θc - Θv*).',
    ),
    ("initial", "x"): (REQUIRED, "x(0), n values."),
    ("initial", "z"): (_z, "z(0), p values."),
    ("initial", "xhat"): (
        _xhat,
        "x̂(0), n + 1 values (the last one estimates the total uncertainty).",
    ),
    ("simulation", "t_final"): (lambda e: f"{e.t_final:g} s", "The horizon."),
    ("simulation", "solver"): (
        _option("options", "solver"),
        "The diffrax solver: " + ", ".join(f"`{n}`" for n in SOLVER_NAMES) + ".",
    ),
    ("simulation", "rtol"): (
        _option("options", "rtol"),
        "Relative tolerance of the adaptive step.",
    ),
    ("simulation", "atol"): (
        _option("options", "atol"),
        "Absolute tolerance of the adaptive step.",
    ),
    ("simulation", "dt"): (
        _none(lambda e: e.options.dt, "none (adaptive)", "simulation.dt"),
        "A fixed step size instead of the adaptive one (required by `euler`).",
    ),
    ("simulation", "max_steps"): (_option("options", "max_steps"), "The solver's step budget."),
    ("simulation", "save_dt"): (_option("options", "save_dt"), "Spacing of the saved series (s)."),
    ("simulation", "divergence_bound"): (
        _option("options", "divergence_bound"),
        "The run stops (status `diverged`) when |x|, |z| or a weight passes it.",
    ),
    ("simulation", "gamma_switch"): (
        _option("options", "gamma_switch"),
        '`"event"`: ‖Γ‖ freezes at exactly ς1 (located as an event); `"indicator"`: the '
        "literal indicator of eq. (16) in the right-hand side.",
    ),
    ("reference", "theta"): (
        _reference_none,
        "The ideal weights Θ* (l values), for the error columns and `converged`.",
    ),
    ("reference", "care"): (
        _const("false"),
        "`true`: Θ* from SciPy's CARE of the linearised nominal model, fitted in the basis.",
    ),
    ("reference", "note"): (_const("none"), "Free text: where the reference comes from."),
    ("loop", "sample_time"): (
        _option("loop", "sample_time"),
        "h: run the controller sampled every h s against the continuous plant "
        "([Sampled loop](sampled.md)); none: one continuous ODE.",
    ),
    ("loop", "substeps"): (_substeps, "RK4 sub-steps of the controller per sample."),
    ("loop", "noise_std"): (lambda e: _num(e.loop.noise.std), "σ of the measurement noise on y."),
    ("loop", "noise_seed"): (lambda e: _num(e.loop.noise.seed), "Seed of the noise."),
    ("loop", "noise_bandwidth"): (
        lambda e: (
            "none (white)" if e.loop.noise.bandwidth is None else _num(e.loop.noise.bandwidth)
        ),
        "Corner frequency ω_b of the noise (rad/s).",
    ),
    ("loop", "u_max"): (lambda e: _num(e.loop.actuator.u_max), "Actuator magnitude limit |u|."),
    ("loop", "du_max"): (lambda e: _num(e.loop.actuator.du_max), "Actuator rate limit |du/dt|."),
    ("loop", "observer"): (
        _option("loop", "observer"),
        "One of " + ", ".join(f'`"{k}"`' for k in LOOP_OBSERVERS) + ': `"held"` integrates '
        'the continuous ESO with y held over the sample, `"discrete"` is the exact discrete ESO '
        "([Sampled loop](sampled.md)).",
    ),
    ("loop", "plant_max_steps"): (
        _option("loop", "plant_max_steps"),
        "The plant solver's step budget per sample.",
    ),
    ("sweep", "vary"): (
        _const("none"),
        "`{ key = values }`: dotted TOML keys and their values (`[1, 5, 10]`, "
        '`"linspace(a,b,k)"`, `"uniform(lo,hi)"`, ...), as `esorl sweep --vary`.',
    ),
    ("sweep", "samples"): (_sweep("samples"), "Draws per combination of the listed values."),
    ("sweep", "seed"): (_sweep("seed"), "Seed of the draws."),
    ("sweep", "t_final"): (
        _none(lambda e: _sweep_default("t_final"), "the experiment's `t_final`", "sweep.t_final"),
        "The members' horizon.",
    ),
    ("sweep", "save_dt"): (_sweep("save_dt"), "Spacing of the members' saved series."),
    ("sweep", "backend"): (_sweep("backend"), '`"local"` or `"ray"`.'),
    ("sweep", "devices"): (
        _none(lambda e: _sweep_default("devices"), "one per core", "sweep.devices"),
        "XLA host devices the members are split over.",
    ),
}


def _accepted(table: str, key: str) -> str:
    from esorl._base.options import RULES

    rule = RULES.get(f"{table}.{key}")
    return "" if rule is None else rule.expected()


def check_entries() -> None:
    """Every key of the loader has an entry, and every entry is a key of the loader."""
    from esorl._config.experiment import TABLES, TOP_KEYS

    keys = {("", k) for k in TOP_KEYS} | {(t, k) for t, ks in TABLES.items() for k in ks}
    missing = sorted(keys - set(ENTRIES))
    stale = sorted(set(ENTRIES) - keys)
    if missing or stale:
        raise AssertionError(
            f"docs/hooks/toml_reference.py: keys without an entry {missing}, entries for keys the "
            f"loader does not accept {stale}"
        )


def defaults() -> dict[tuple[str, str], str]:
    """Each key's default as the code builds it (or ``"required"``)."""
    import copy

    from esorl._config.experiment import build

    check_entries()
    exp = build(copy.deepcopy(BLANK))
    return {
        key: probe if isinstance(probe, str) else probe(exp) for key, (probe, _) in ENTRIES.items()
    }


def render() -> str:
    """The reference tables in Markdown: one table per TOML table, every key with its default."""
    from esorl._config.experiment import REQUIRED as REQUIRED_TABLES
    from esorl._config.experiment import TABLES

    found = defaults()
    out: list[str] = []
    order = [""] + list(TABLES)
    for table in order:
        title = "Top level" if table == "" else f"`[{table}]`"
        need = " (required table)" if table in REQUIRED_TABLES else ""
        out += [
            f"### {title}{need}",
            "",
            "| key | default | accepted | meaning |",
            "|---|---|---|---|",
        ]
        for (t, key), (_, text) in ENTRIES.items():
            if t == table:
                cells = (f"`{key}`", found[(t, key)], _accepted(table, key), text)
                out.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        out.append("")
    return "\n".join(out)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """MkDocs hook: the generated tables in place of :data:`MARKER` in docs/toml.md."""
    if page.file.src_uri != "toml.md":
        return markdown
    if MARKER not in markdown:
        raise RuntimeError(f"docs/toml.md has lost its {MARKER!r} line")
    return markdown.replace(MARKER, render())


if __name__ == "__main__":
    sys.stdout.write(render())
