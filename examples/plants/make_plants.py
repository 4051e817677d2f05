"""Build the ten plants of issue 25 (examples/plants/*.toml), ground truth computed outside esorl.

Run ``python examples/plants/make_plants.py`` (NumPy, SciPy, sympy; esorl is not imported). The
construction and the checks are those of the plant zoo (``examples/zoo/make_zoo.py``, imported:
the converse-HJB construction with its exact division and HJB residual on 1000 random points,
SciPy's CARE for the linear chains); this script only chooses other plants and writes them as a
new user would: **no ``law`` line** (esorl's default, law ``"pi"``) and the basis as a **family**
(``basis = { kind = "polynomial", degrees = [...] }``), whose order (graded lexicographic:
x1², x1x2, ..., then the quartic terms) the reference Θ* below is written in.

The plants: converse-HJB ones (n = 2 to 5) whose V* has quartic terms (x1⁴) or mixed quartic terms
(x1²x2², x1x2³), with state-dependent g0, g = 0.6-2.5 g0 and fast disturbances, and two linear
chains (n = 5, 6; CARE). Data points: a 5x5 grid for n = 2, Sobol sets of about 3 l points for
n >= 3 (a 3-point grid cannot tell x1⁴ from x1²).
"""

from __future__ import annotations

import importlib.util
import itertools
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("make_zoo", HERE.parent / "zoo" / "make_zoo.py")
assert _spec is not None and _spec.loader is not None
zoo = importlib.util.module_from_spec(_spec)
sys.modules["make_zoo"] = zoo
_spec.loader.exec_module(zoo)


def family(n: int, degrees: list[int]) -> list[str]:
    """Every monomial of x1..xn of the total degrees, in esorl's documented order (by degree,
    then graded lexicographic: itertools.combinations_with_replacement of the states)."""
    out = []
    for d in degrees:
        for combo in itertools.combinations_with_replacement(range(n), d):
            e = [combo.count(i) for i in range(n)]
            out.append(
                "*".join(f"x{i + 1}" + (f"**{k}" if k > 1 else "") for i, k in enumerate(e) if k)
            )
    return out


#: name -> (degrees, Sobol points or None for the spec's grid); the Spec follows.
FAMILY: dict[str, tuple[list[int], int | None]] = {}


def plants() -> list:
    S = zoo.Spec
    P2 = zoo.lyapunov_P([-2.0, -3.0], np.eye(2))  # A_c poles -1, -2
    P3 = zoo.lyapunov_P([-6.0, -11.0, -6.0], 2 * np.eye(3))  # -1, -2, -3
    P4 = zoo.lyapunov_P([-24.0, -50.0, -35.0, -10.0], 10 * np.eye(4))  # -1, -2, -3, -4
    P5 = zoo.lyapunov_P([-1.0, -5.0, -10.0, -10.0, -5.0], np.eye(5))  # (s + 1)^5
    q = zoo.quad_str
    common = dict(kind="converse", t_final=20.0, eps=0.01)
    specs = [
        (S(name="p2_quartic", title="n = 2: V* with x1^4 (converse HJB), g = 1.5 g0, fast ω",
           n=2, box=[[-1.5, 1.5], [-1.5, 1.5]], points=5, basis=family(2, [2, 4]),
           V=q(P2) + " + 0.25*x1**4", psi="-2*x1 - 3*x2 - x1**3", g0="1.5 + 0.5*cos(x1)", R=1.0,
           f="f0 + 0.3*sin(x1) + w", g="1.5*g0", disturbance="0.3*sin(8*t)", x0=[1.0, -0.5],
           theta0=0.5, comment="quartic V*, uncertain f and g (g = 1.5 g0), ω = 0.3 sin 8t",
           **common), [2, 4], None),
        (S(name="p2_mixed", title="n = 2: V* with x1^2 x2^2 (converse HJB), g = 0.6 g0",
           n=2, box=[[-1.0, 1.0], [-1.0, 1.0]], points=5, basis=family(2, [2, 4]),
           V=q(P2) + " + 0.1*x1**2*x2**2", psi="-2*x1 - 3*x2", g0="2 + sin(x2)", R=0.5,
           f="f0 - 0.4*x2 + 0.2*x1**2 + w", g="0.6*g0", disturbance="0.5*sin(3*t)",
           x0=[0.8, 0.0], theta0=0.1, comment="mixed quartic term, g = 0.6 g0", **common),
         [2, 4], None),
        (S(name="p2_mixed3", title="n = 2: V* with x1 x2^3 (converse HJB), g = 2.5 g0",
           n=2, box=[[-1.0, 1.0], [-1.0, 1.0]], points=5, basis=family(2, [2, 4]),
           V=q(P2) + " + 0.05*x1*x2**3 + 0.1*x2**4", psi="-2*x1 - 3*x2", g0="1 + 0.5*x1**2",
           R=1.0, f="f0 + 0.5*sin(x1) + w", g="2.5*g0", disturbance="0.2*sin(t) + 0.1*sin(10*t)",
           x0=[0.7, 0.3], theta0=0.5, comment="odd mixed quartic term, g = 2.5 g0", **common),
         [2, 4], None),
        (S(name="p3_quartic", title="n = 3: V* with x1^4 (converse HJB), state-dependent g0",
           n=3, box=[[-1.0, 1.0]] * 3, points=3, basis=family(3, [2, 4]),
           V=q(P3) + " + 0.2*x1**4", psi="-6*x1 - 11*x2 - 6*x3", g0="2 + tanh(x1)", R=1.0,
           f="f0 + 0.2*sin(x2) + w", g="1.3*g0", disturbance="0.3*sin(5*t)", x0=[0.5, 0.0, 0.0],
           theta0=0.5, comment="quartic V*, g = 1.3 g0", **common), [2, 4], 64),
        (S(name="p3_mixed", title="n = 3: V* with x1^2 x2^2 (converse HJB)",
           n=3, box=[[-1.0, 1.0]] * 3, points=3, basis=family(3, [2, 4]),
           V=q(P3) + " + 0.1*x1**2*x2**2", psi="-6*x1 - 11*x2 - 6*x3", R=1.0,
           g0="1.5 + 0.5*cos(x3)",
           f="f0 + 0.3*x1*x3 + w", g="2*g0", disturbance="0.2*sin(7*t)", x0=[0.4, 0.2, 0.0],
           theta0="lqr", comment="mixed quartic term, g = 2 g0", **common), [2, 4], 64),
        (S(name="p4_quartic", title="n = 4: V* with x1^4 (converse HJB)",
           n=4, box=[[-1.0, 1.0]] * 4, points=3, basis=family(4, [2, 4]),
           V=q(P4) + " + 0.5*x1**4", psi="-24*x1 - 50*x2 - 35*x3 - 10*x4", g0="2 + 0.5*sin(x1)",
           R=1.0, f="f0 + 0.3*sin(x2) + w", g="1.2*g0", disturbance="0.3*sin(4*t)",
           x0=[0.4, 0.0, 0.0, 0.0], theta0="lqr", comment="quartic V*, g = 1.2 g0", **common),
         [2, 4], 160),
        (S(name="p4_mixed", title="n = 4: V* with x1^2 x2^2 (converse HJB)",
           n=4, box=[[-1.0, 1.0]] * 4, points=3, basis=family(4, [2, 4]),
           V=q(P4) + " + 0.3*x1**2*x2**2", psi="-24*x1 - 50*x2 - 35*x3 - 10*x4",
           g0="2 + 0.5*tanh(x2)",
           R=1.0, f="f0 + 0.2*x1**2 + w", g="0.8*g0", disturbance="0.2*sin(6*t)",
           x0=[0.3, 0.2, 0.0, 0.0], theta0="lqr", comment="mixed quartic term, g = 0.8 g0",
           **common), [2, 4], 160),
        (S(name="p5_quartic", title="n = 5: V* with x1^4 (converse HJB)",
           n=5, box=[[-1.0, 1.0]] * 5, points=3, basis=family(5, [2, 4]),
           V=q(P5) + " + 0.2*x1**4", psi="-x1 - 5*x2 - 10*x3 - 10*x4 - 5*x5", R=1.0,
           g0="2 + 0.3*sin(x1)",
           f="f0 + 0.2*sin(x1) + w", g="1.2*g0", disturbance="0.2*sin(3*t)",
           x0=[0.4, 0.0, 0.0, 0.0, 0.0], theta0="lqr", comment="quartic V*, n = 5", **common),
         [2, 4], 256),
        (S(name="chain5", title="n = 5: linear chain (s + 1)^5, quadratic V* (CARE)",
           n=5, box=[[-1.0, 1.0]] * 5, points=3, basis=family(5, [2]),
           f0="-(x1 + 5*x2 + 10*x3 + 10*x4 + 5*x5)", g0="2", Q=np.eye(5).tolist(), R=1.0,
           f="f0 + 0.2*sin(x1) + w", g="2.4", disturbance="0.3*sin(2*t)",
           x0=[0.5, 0.0, 0.0, 0.0, 0.0], theta0=0.5, t_final=20.0, eps=0.02, kind="care",
           comment="linear chain, g = 1.2 g0"), [2], 48),
        (S(name="chain6", title="n = 6: unstable linear chain, quadratic V* (CARE)",
           n=6, box=[[-1.0, 1.0]] * 6, points=3, basis=family(6, [2]),
           f0="0.2*x1 - x6", g0="1", Q=np.eye(6).tolist(), R=1.0,
           f="f0 + 0.1*sin(x1) + w", g="1.3", disturbance="0.2*sin(5*t)",
           x0=[0.3, 0.0, 0.0, 0.0, 0.0, 0.0], theta0="lqr", t_final=20.0, eps=0.02, kind="care",
           comment="open-loop unstable chain (x6' = 0.2 x1 - x6 + u), g = 1.3 g0"), [2], 64),
    ]  # fmt: skip
    for spec, degrees, sobol in specs:
        FAMILY[spec.name] = (degrees, sobol)
    return [s for s, _, _ in specs]


def rewrite(path: Path, spec) -> None:
    """The zoo's file as a new user writes it: the family instead of the list, Sobol points for
    n >= 3, this script named as its source."""
    degrees, sobol = FAMILY[spec.name]
    text = path.read_text()
    text = text.replace("# Plant zoo: ", "# Plant set of issue 25: ")
    text = text.replace(
        "examples/zoo/make_zoo.py", "examples/plants/make_plants.py (the zoo's construction)"
    )
    lines = []
    for line in text.splitlines():
        if line.startswith("basis = ["):
            line = (
                f'basis = {{ kind = "polynomial", degrees = {degrees} }}   # '
                f"{len(spec.basis)} monomials"
            )
        elif line.startswith("grid = {") and sobol is not None:
            line = (
                f'grid = {{ kind = "sobol", box = {zoo._matrix(spec.box)}, points = {sobol}, '
                "seed = 0 }"
            )
        lines.append(line)
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    zoo.HERE = HERE  # write() puts the files next to this script
    for spec in plants():
        out = zoo.build(spec)
        path = zoo.write(spec, out)
        rewrite(path, spec)
        print(f"{path.name}: l = {len(spec.basis)}, Θ* = {np.round(out['theta'], 4).tolist()}")
        for s in out["info"]:
            print(f"    {s}")


if __name__ == "__main__":
    main()
