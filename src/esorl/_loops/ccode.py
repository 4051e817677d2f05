"""C99 code of the whole sampled controller, generated from the experiment (``esorl export``).

What is generated and what is written once
------------------------------------------
The structure of one sample (the discretisation of :mod:`esorl._loops.sampled`: the actuator
model, RK4 sub-steps, the eq. (16) switch with its 60 bisections, the discrete ESO of
:mod:`esorl._core.discrete_observer` with its gain from Ackermann's formula, the learning laws of
eq. (15)-(17) or of the law ``"pi"``, the NaN guard) is one generic C file,
``esorl/_loops/ctrl_template.c``. What depends on the experiment is generated here:

* the plant's and the basis's functions, f0(x), g0(x), Q(x), φ(x) and its Jacobian φ_x(x), are
  printed by sympy's C99 code printer (:class:`sympy.printing.c.C99CodePrinter`, strict: an
  expression it cannot print is an :class:`ExportError` naming it), after common-subexpression
  elimination (:func:`sympy.cse`); φ_x is sympy's exact derivative;
* the numbers (ESO gains L, ε, bounds M_i, smoothing widths, nominal bounds M_f, M_g, R, the
  gains of eq. (15)-(17), k and κ of the law ``"pi"``, the data points x^i and their weights, the
  actuator limits, the sub-step count, the initial state) are printed as C constants with 17
  significant digits (``repr``: the same doubles);
* sizes and switches (n, l, N, the law by name, the observer scheme, frozen weights) are
  macros that select the template's branches.

The law is keyed by its name (:data:`LAW_SWITCH`): a law the generator does not know is an
:class:`ExportError`, not a silent fallback.

The C code allocates nothing, uses only libm, and keeps its state in one struct
(``esorl_ctrl_t``, declared in the generated header). Entry points:
``void esorl_ctrl_init(esorl_ctrl_t *c)`` and
``double esorl_ctrl_step(esorl_ctrl_t *c, double y, double dt, double u_applied)`` (``NAN``:
"the u I returned"); ``c->status`` says how the step went (:data:`STATUS`): with a non-finite y,
a dt outside (0, dt_max], an infinite ``u_applied`` or a step that would leave the state
non-finite, the state is left untouched, the status set, and the last applied u returned (a hold).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from esorl._base import outputs
from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._base.expressions import parse, symbol_names
from esorl._base.options import Actuator
from esorl._config.experiment import _constants
from esorl._config.load import load_experiment
from esorl._config.remedy import ScaledPhi
from esorl._core import discrete_observer as dso
from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.law_pi import PI_POSITIVITY_MARGIN
from esorl._core.learning import PI_LYAPUNOV_MARGIN, PiLaw, gamma_norm

TEMPLATE = Path(__file__).with_name("ctrl_template.c")
LOADER = Path(__file__).with_name("ctrl_loader.py")
#: The learning laws the generator knows, by name, and the template's switch for each.
LAW_SWITCH = {"paper": 0, "pi": 1}
#: ``c->status`` after a step: the code, its macro and what it means.
STATUS = {
    0: ("ESORL_OK", "the step was taken"),
    1: ("ESORL_BAD_Y", "y is not a finite number"),
    2: ("ESORL_BAD_DT", "dt is not in (0, dt_max]"),
    3: ("ESORL_BAD_U_APPLIED", "u_applied is infinite (NAN means: the u this controller returned)"),
    4: ("ESORL_NONFINITE", "the step would leave the controller state non-finite"),
}
#: Most RK4 sub-steps one sample may take (as :data:`esorl._loops.sampled.MAX_SUBSTEPS`).
MAX_SUBSTEPS = 100_000


class ExportError(ConfigError):
    """An experiment the C generator cannot express (names the expression and why)."""


@dataclass(frozen=True)
class Generated:
    """The generated files: ``header`` (esorl_ctrl.h), ``source`` (esorl_ctrl.c) and ``meta``
    (sizes, settings and the state layout, written as esorl_ctrl.json)."""

    header: str
    source: str
    meta: dict[str, Any]


def _c(v: float) -> str:
    """A double as a C literal that parses to the same double."""
    v = float(v)
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    if math.isnan(v):
        raise ExportError(f"a constant of the controller is NaN: got {v}; expected a number")
    r = repr(v)
    return r if ("e" in r or "." in r) else r + ".0"


def _array(name: str, values: Any) -> str:
    vals = np.ravel(np.asarray(values, dtype=float))
    body = ", ".join(_c(v) for v in vals) if vals.size else "0.0"
    return f"static const double {name}[{max(1, vals.size)}] = {{{body}}};\n"


def expressions(config: dict[str, Any] | None, n: int) -> dict[str, Any]:
    """The sympy expressions of f0, g0, Q (an expression, or ``None`` for a matrix) and the basis,
    parsed again from the experiment's TOML dict (the parser of :mod:`esorl._base.expressions`).

    Raises :class:`ExportError` when there is no TOML (a law built from Python functions)."""
    if config is None:
        raise ExportError(
            "the control law: got a law built from Python functions (no experiment file); "
            "expected one built from an experiment file (Controller.from_toml), whose f0, g0, Q "
            "and basis are expressions the C generator can print"
        )
    xs = symbol_names("x", n)
    P = config.get("plant", {})
    zs = symbol_names("z", len(P.get("zero_dynamics", []) or []))
    consts = _constants(config.get("constants", {}), [*xs, *zs, "w", "t"])
    Nm, C, Lr = config["nominal"], config["cost"], config["learning"]
    out: dict[str, Any] = {
        "f0": parse(Nm["f0"], xs, name="[nominal] f0", names=consts),
        "g0": parse(Nm["g0"], xs, name="[nominal] g0", names=consts),
        "Q": parse(C["Q"], xs, name="[cost] Q", names=consts) if isinstance(C["Q"], str) else None,
        "basis": [
            parse(e, xs, name=f"[learning] basis[{i}]", names=consts)
            for i, e in enumerate(Lr["basis"])
        ],
    }
    return out


def _printer() -> Any:
    from sympy.printing.c import C99CodePrinter

    return C99CodePrinter({"strict": True})


def _function(name: str, exprs: Sequence[Any], labels: Sequence[str], n: int, vector: bool) -> str:
    """A C function of x (``const double *x``) returning the scalar ``exprs[0]`` or filling
    ``out`` with the vector ``exprs``: sympy's cse, then its C99 printer."""
    import sympy as sp

    syms = [sp.Symbol(f"x{i + 1}", real=True) for i in range(n)]
    printer = _printer()
    for e, label in zip(exprs, labels, strict=True):
        extra = sorted(str(s) for s in e.free_symbols if s not in syms)
        if extra:
            raise ExportError(f"{label}: got {e}; expected an expression of x only ({extra})")
        try:
            printer.doprint(e)
        except Exception as err:  # the printer names what it cannot print
            why = str(err).splitlines()[0]
            raise ExportError(
                f"{label}: got {e}; the C99 code printer cannot express it ({why}); expected "
                "an expression of +, -, *, /, ** and the C99 math functions (a basis with "
                "sign(), min() or max() has no derivative in C)"
            ) from None
    reps, reduced = sp.cse(list(exprs), symbols=sp.numbered_symbols("t_"))
    lines = [f"  const double x{i + 1} = x[{i}];" for i in range(n)]
    lines += [f"  const double {s} = {printer.doprint(v)};" for s, v in reps]
    if vector:
        head = f"static void {name}(const double *x, double *out) {{"
        lines += [f"  out[{i}] = {printer.doprint(e)};" for i, e in enumerate(reduced)]
    else:
        head = f"static double {name}(const double *x) {{"
        lines.append(f"  return {printer.doprint(reduced[0])};")
    used = "\n".join(lines[n:])
    lines = [ln for i, ln in enumerate(lines) if i >= n or f"x{i + 1}" in used]
    if not any(f"x{i + 1}" in used for i in range(n)):
        lines.insert(0, "  (void)x;")
    return "\n".join([head, *lines, "}", ""])


def generate(
    law: ControlLaw,
    state0: ControllerState,
    config: dict[str, Any] | None,
    *,
    observer: str = "discrete",
    actuator: Actuator | None = None,
    substeps: int | None = None,
    frozen: bool = False,
    theta_c: Any = None,
) -> Generated:
    """The C header and source of the sampled controller (module notes).

    Parameters
    ----------
    law, state0, config
        The control law, its initial state and the experiment's TOML dict (the expressions).
    observer : {"discrete", "held"}
        The observer scheme (:mod:`esorl._loops.sampled`).
    actuator, substeps
        The actuator limits and the RK4 sub-steps per sample (``None``: from each dt).
    frozen : bool
        Fixed weights: no learning on the target, u = û0(x̄, Θc) - x̄_{n+1}/g0(x̄) with Θc fixed.
    theta_c : array, optional
        The fixed actor weights of a frozen export (default: the initial Θc), e.g. a run's
        ``summary.json`` ``theta_c``, in the original basis (with ``[learning] precondition`` the
        law's basis is φ̃_j = φ_j / s_j and they are scaled to Θ̃_j = s_j Θ_j).
    """
    import sympy as sp

    if observer not in dso.SAMPLE_LIMITS:
        raise V.fail("observer", observer, "one of " + ", ".join(map(repr, dso.SAMPLE_LIMITS)))
    lr = law.learner
    name = lr.law_name
    if name not in LAW_SWITCH:
        raise ExportError(
            f"[learning] law: got {name!r}; the C generator writes the laws "
            + ", ".join(map(repr, LAW_SWITCH))
        )
    act = actuator or Actuator()
    n, l, m = law.n, lr.size, law.n + 1
    N = int(lr.points.shape[0])
    ex = expressions(config, n)
    if isinstance(lr.basis.phi, ScaledPhi):  # [learning] precondition: the law's φ̃_j = φ_j / s_j
        ex["basis"] = [
            e / sp.Float(repr(float(sj)), 17)
            for e, sj in zip(ex["basis"], lr.basis.phi.scale, strict=False)
        ]
    if len(ex["basis"]) != l:
        raise ExportError(
            f"[learning] basis: got {len(ex['basis'])} expressions; the law has l = {l}"
        )
    syms = [sp.Symbol(f"x{i + 1}", real=True) for i in range(n)]
    jac = [sp.diff(e, s) for e in ex["basis"] for s in syms]
    jac_labels = [f"∂basis[{i}]/∂x{j + 1}" for i in range(l) for j in range(n)]
    funcs = [
        _function("esorl_f0_raw", [ex["f0"]], ["[nominal] f0"], n, False),
        _function("esorl_g0_raw", [ex["g0"]], ["[nominal] g0"], n, False),
        _function("esorl_phi", ex["basis"], [f"[learning] basis[{i}]" for i in range(l)], n, True),
        _function("esorl_phi_x", jac, jac_labels, n, True),
    ]
    cost = lr.cost
    if ex["Q"] is not None:
        funcs.append(_function("esorl_Q", [ex["Q"]], ["[cost] Q"], n, False))
    else:
        funcs.append(
            _array("K_QMAT", np.asarray(cost.Q_matrix))
            + "static double esorl_Q(const double *x) {\n  double s = 0.0;\n"
            f"  for (int i = 0; i < {n}; ++i)\n    for (int j = 0; j < {n}; ++j)"
            f" s += x[i] * K_QMAT[i * {n} + j] * x[j];\n  return s;\n}}\n"
        )
    eso, nom, k = law.eso, lr.nominal, lr.gains
    eps = float(eso.eps)
    L = np.asarray(eso.L, dtype=float)
    tc = np.asarray(state0.theta_c, dtype=float)
    if theta_c is not None:
        tc = V.vector("theta_c", theta_c, l, what="one actor weight per basis function")
        if isinstance(lr.basis.phi, ScaledPhi):  # given in the original basis: Θ̃_j = s_j Θ_j
            tc = tc * np.asarray(lr.basis.phi.scale, dtype=float)
    alpha = np.asarray(state0.alpha, dtype=float).ravel()
    s0 = np.concatenate(
        [np.asarray(state0.xhat, float), np.asarray(state0.theta_v, float), tc,
         np.asarray(state0.Gamma, float).ravel(), alpha[:1] if alpha.size else [0.0]]
    )  # fmt: skip
    pil = lr.law if isinstance(lr.law, PiLaw) else PiLaw()  # law "paper": K_PI_* unused
    weights = lr.weights
    omega = np.asarray(lr.point_weights(), dtype=float)
    r2 = np.asarray(lr.point_r2(), dtype=float)
    D, v = dso._scaled_constants(m)
    active0 = bool(float(gamma_norm(jnp.asarray(state0.Gamma))) < float(k.gamma_bound))
    nsub = 0 if substeps is None else int(substeps)
    dt_max = MAX_SUBSTEPS * eps / 5.0
    disc, pi, learn = observer == "discrete", name == "pi", not frozen
    consts = "".join(
        [  # each array only where the template's branches use it (clean under -Wall -Wextra)
            _array("K_LGAIN", L) if disc else "",
            _array("K_LEPS", L / eps ** np.arange(1, m + 1)),
            _array("K_MBOUND", np.asarray(eso.M, dtype=float)),
            _array("K_POINTS", np.asarray(lr.points, dtype=float)),
            _array("K_OMEGA", omega) if learn else "",
            _array("K_R2", r2) if pi and learn else "",
            _array("K_ACK_D", D - np.eye(m)) if disc else "",
            _array("K_ACK_V", v) if disc else "",
            _array("K_STATE0", s0),
        ]
        + [
            f"#define {key} {_c(val)}\n"
            for key, val in [
                ("K_EPS", eps),
                ("K_SAT_EPS", float(eso.sat_eps)),
                ("K_MF", float(nom.Mf)),
                ("K_MG", float(nom.Mg)),
                # a ControlLaw's nominal model has its width (the ESO's eps unless given)
                ("K_NOM_SAT_EPS", float(eps if nom.sat_eps is None else nom.sat_eps)),
                ("K_R", float(cost.R)),
                ("K_LV1", float(k.lambda_v1)),
                ("K_LV2", float(k.lambda_v2)),
                ("K_LC1", float(k.lambda_c1)),
                ("K_LC2", float(k.lambda_c2)),
                ("K_GAMMA", float(k.gamma)),
                ("K_BETA", float(k.beta)),
                ("K_GB", float(k.gamma_bound)),
                ("K_PI_RATE", float(pil.rate)),
                ("K_PI_KAPPA", float(pil.discount_rate)),
                ("K_PI_MARGIN", _pi_margin()),
                ("K_PI_ETA", float(PI_POSITIVITY_MARGIN)),
                ("K_U_MAX", act.u_max),
                ("K_DU_MAX", act.du_max),
                ("K_DT_MAX", dt_max),
            ]
        ]  # fmt: skip
        + [f"#define K_SUBSTEPS {nsub}\n#define K_ACTIVE0 {int(active0)}\n"]
    )
    ns = m + 2 * l + l * l + 1
    macros = {
        "ESORL_N": n, "ESORL_M": m, "ESORL_L": l, "ESORL_NP": N, "ESORL_NS": ns,
        "ESORL_LAW_PI": LAW_SWITCH[name], "ESORL_DISCRETE": int(observer == "discrete"),
        "ESORL_FROZEN": int(bool(frozen)), "ESORL_HAS_WEIGHTS": int(weights is not None),
    }  # fmt: skip
    header = _header(macros, config, name, observer, frozen)
    source = (
        "/* Generated by esorl (esorl export --target c): the controller of experiment "
        f"{_label(config)}. */\n"
        '#include <math.h>\n#include <string.h>\n#include "esorl_ctrl.h"\n\n'
        + consts
        + "\n"
        + "\n".join(funcs)
        + "\n"
        + TEMPLATE.read_text(encoding="utf-8")
    )
    meta = {
        "experiment": _label(config),
        "law": name,
        "observer": observer,
        "frozen": bool(frozen),
        "n": n, "l": l, "points": N, "nstate": ns,
        "state_layout": {"xhat": [0, m], "theta_v": [m, m + l], "theta_c": [m + l, m + 2 * l],
                         "Gamma": [m + 2 * l, m + 2 * l + l * l], "alpha": [ns - 1, ns]},
        "dt_max": dt_max,
        "substeps": substeps,
        "actuator": {"u_max": act.u_max, "du_max": act.du_max},
        "status": {str(c): list(v) for c, v in STATUS.items()},
    }  # fmt: skip
    return Generated(header, source, meta)


def _pi_margin() -> float:
    return float(PI_LYAPUNOV_MARGIN)


def _label(config: dict[str, Any] | None) -> str:
    return str((config or {}).get("name", "experiment")).replace("*/", "")


def _header(
    macros: dict[str, int], config: dict[str, Any] | None, law: str, observer: str, frozen: bool
) -> str:
    defs = "".join(f"#define {k} {v}\n" for k, v in macros.items())
    codes = "".join(f"  {mac} = {c}, /* {what} */\n" for c, (mac, what) in STATUS.items())
    return f"""/* esorl_ctrl.h: the sampled ESO-RL controller of experiment {_label(config)}
 * (law "{law}", {observer} observer{", frozen weights" if frozen else ", learning on"}).
 * Generated by esorl (esorl export --target c); C99, libm only, no allocation.
 *
 *   esorl_ctrl_t c;
 *   esorl_ctrl_init(&c);                      the initial state of the experiment
 *   u = esorl_ctrl_step(&c, y, dt, NAN);      every sample: y_k, the coming sample's length
 *
 * u_applied (the last argument): the input really applied over the previous sample, if it
 * differs from the u returned (an external saturation or safety layer); NAN for "the u I
 * returned". After each step c.status is ESORL_OK, or one of the codes below: then the state
 * was left untouched and the step returned the last applied u (c.u), a hold. In particular a
 * non-finite y (a lost or corrupted measurement) gives ESORL_BAD_Y and changes nothing.
 */
#ifndef ESORL_CTRL_H
#define ESORL_CTRL_H
#include <stddef.h>

{defs}
enum {{
{codes}}};

/* the data points' constants of eq. (15)-(17), computed once by esorl_ctrl_init */
typedef struct {{
  double a[ESORL_L], b[ESORL_L], g0, q, phi[ESORL_L];
}} esorl_point_t;

typedef struct {{
  int status;        /* of the last step: ESORL_OK or a code above */
  int active;        /* the indicator of eq. (16): 1 until ||Gamma|| reached the bound */
  int has_prev;      /* a previous sample is kept (for u_applied with the held observer) */
  int prev_active;
  double t;          /* time of the next sample (s) */
  double u;          /* the last applied u */
  double u_cmd;      /* the last commanded u (before the actuator model) */
  double t_gamma;    /* when Gamma froze (INFINITY before) */
  double h_prev;     /* the previous sample's length (0 before the first) */
  double s[ESORL_NS]; /* x_hat (n+1), theta_v (l), theta_c (l), Gamma (l*l, row-major), alpha */
  double prev_s[ESORL_NS];
  double prev_u, prev_t_gamma, prev_h_prev, prev_y, prev_t, prev_dt;
  double ld_h, ld[ESORL_M]; /* the discrete ESO's gain L_d(ld_h) */
  esorl_point_t grid[ESORL_NP];
}} esorl_ctrl_t;

void esorl_ctrl_init(esorl_ctrl_t *c);
double esorl_ctrl_step(esorl_ctrl_t *c, double y, double dt, double u_applied);
int esorl_ctrl_status(const esorl_ctrl_t *c);
size_t esorl_ctrl_sizeof(void);
int esorl_ctrl_nstate(void);
/* where c->t and c->s (x_hat first) lie in the struct: a caller may read them in place */
size_t esorl_ctrl_offset_t(void);
size_t esorl_ctrl_offset_s(void);
/* out/in: the state vector s, then active, u, t_gamma, h_prev, t (ESORL_NS + 5 doubles) */
void esorl_ctrl_get_state(const esorl_ctrl_t *c, double *out);
void esorl_ctrl_set_state(esorl_ctrl_t *c, const double *in);
#endif
"""


def write(gen: Generated, out: Path) -> list[Path]:
    """Write esorl_ctrl.h, esorl_ctrl.c, esorl_ctrl.json and the ctypes loader esorl_ctrl.py, each
    file all-or-nothing (:mod:`esorl._base.outputs`)."""
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "esorl_ctrl.h": gen.header,
        "esorl_ctrl.c": gen.source,
        "esorl_ctrl.json": json.dumps(gen.meta, indent=2) + "\n",
        "esorl_ctrl.py": LOADER.read_text(encoding="utf-8"),
    }
    return [outputs.write_text(out / fname, text) for fname, text in files.items()]


def read_weights(path: Path, l: int) -> np.ndarray:
    """Θc from a run's ``summary.json`` (its ``theta_c``) or any JSON object with ``theta_c``."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise V.fail("--weights", str(path), f"a readable JSON file ({err})") from None
    if not isinstance(data, dict) or "theta_c" not in data:
        raise V.fail("--weights", str(path), "a run's summary.json (a JSON object with theta_c)")
    return V.vector("--weights theta_c", data["theta_c"], l, what="one weight per basis function")


def export(
    source: str | Path | dict[str, Any],
    out: Path,
    *,
    frozen: bool = False,
    weights: Path | None = None,
    observer: str | None = None,
) -> tuple[Generated, list[Path]]:
    """``esorl export FILE --out DIR --target c``: write the controller's C code to ``out``.

    The experiment's ``[loop]`` table sets the actuator, the sub-steps and (unless ``observer``
    is given) the observer scheme; ``frozen`` exports the policy with fixed weights Θc, the
    initial ones or those of ``weights`` (a run's ``summary.json``). Returns the generated code
    and the files written (esorl_ctrl.h, .c, .json and the ctypes loader esorl_ctrl.py).
    """
    exp = load_experiment(source)
    if weights is not None and not frozen:
        raise V.fail("--weights", str(weights), "--frozen too (the weights of a fixed policy)")
    tc = None if weights is None else read_weights(weights, exp.controller.learner.size)
    lo = exp.loop
    gen = generate(
        exp.controller, exp.state0, exp.config, observer=observer or lo.observer,
        actuator=lo.actuator, substeps=lo.substeps, frozen=frozen, theta_c=tc,
    )  # fmt: skip
    return gen, write(gen, Path(out))
