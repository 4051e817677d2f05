"""The plant zoo (examples/zoo, issue 12): every file loads, its reference is the external ground
truth, and law "pi" reaches it.

The references are recomputed here, independently of esorl and of examples/zoo/make_zoo.py, from
the file's own nominal model, cost and basis (sympy parses the expressions, NumPy/SciPy compute):
SciPy's CARE for the linear nominal models and for the locally known pendulum (its linearisation),
and the HJB residual of V* = Θ*ᵀφ with the file's f0, g0, Q, R on random points of the box for
the converse-HJB constructions.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import sympy as sp
from typer.testing import CliRunner

import esorl
from esorl._studies.zoo import default_files, run_zoo, variants

ROOT = Path(__file__).resolve().parents[1]
ZOO = ROOT / "examples" / "zoo"
FILES = sorted(ZOO.glob("*.toml"))
IDS = [f.stem for f in FILES]


def _parse(cfg: dict):
    n = cfg["plant"]["n"]
    x = list(sp.symbols(f"x1:{n + 1}", real=True))
    names = {str(s): s for s in x}
    names.update({k: sp.Float(v) for k, v in cfg.get("constants", {}).items()})

    def parse(e: str) -> sp.Expr:
        return sp.sympify(e, locals=names)

    nom, lr = cfg["nominal"], cfg["learning"]
    return x, parse(nom["f0"]), parse(nom["g0"]), [parse(b) for b in lr["basis"]], parse


def _q_matrix(cfg: dict, x, parse) -> np.ndarray:
    Q = cfg["cost"]["Q"]
    if not isinstance(Q, str):
        return np.asarray(Q, dtype=float)
    H = sp.hessian(parse(Q), x).subs({s: 0 for s in x})
    return 0.5 * np.array(H.tolist(), dtype=float)


def test_the_zoo_covers_what_issue_12_asks():
    cfgs = {f.stem: tomllib.loads(f.read_text()) for f in FILES}
    assert len(cfgs) >= 8
    assert {c["plant"]["n"] for c in cfgs.values()} >= {1, 2, 3, 4}
    assert any(len(c["plant"].get("zero_dynamics", [])) == 2 for c in cfgs.values())
    assert any("LOCAL" in c["reference"]["note"] for c in cfgs.values())
    assert any("sin(20*t)" in c["plant"]["disturbance"] for c in cfgs.values())
    assert any(c["plant"]["g"] == "1.4*g0" for c in cfgs.values())  # g = g0 + 40 %
    for c in cfgs.values():
        assert 0.01 <= c["observer"]["eps"] <= 0.05
        assert 10 <= c["simulation"]["t_final"] <= 30
        x0 = np.asarray(c["initial"]["x"])
        box = np.asarray(c["learning"]["grid"]["box"])
        assert np.all(np.abs(x0) < np.abs(box).max(axis=1))  # x(0) inside X
        assert c["initial"]["xhat"] == [*c["initial"]["x"], 0.0]  # the ESO starts at x(0)


@pytest.mark.parametrize("file", FILES, ids=IDS)
def test_every_zoo_file_loads_with_its_reference(file):
    exp = esorl.load_experiment(file)
    cfg = tomllib.loads(file.read_text())
    assert exp.theta_ref is not None
    np.testing.assert_array_equal(exp.theta_ref, cfg["reference"]["theta"])
    x0, box = exp.x0, exp.set_box
    assert np.all((x0 > box[:, 0]) & (x0 < box[:, 1]))


@pytest.mark.parametrize("file", FILES, ids=IDS)
def test_the_reference_is_the_external_ground_truth(file):
    cfg = tomllib.loads(file.read_text())
    x, f0, g0, basis, parse = _parse(cfg)
    n, R = len(x), float(cfg["cost"]["R"])
    theta = np.asarray(cfg["reference"]["theta"], dtype=float)
    note = cfg["reference"]["note"]
    at0 = {s: 0 for s in x}
    if "CARE" in note:  # linear nominal model (or, LOCAL, its linearisation): SciPy's CARE
        if "LOCAL" not in note:
            assert all(sp.diff(f0, a, b) == 0 for a in x for b in x), "f0 is not linear"
            assert not g0.free_symbols, "g0 is not constant"
        A = np.diag(np.ones(n - 1), 1)
        A[-1] = [float(sp.diff(f0, s).subs(at0)) for s in x]
        B = np.zeros((n, 1))
        B[-1, 0] = float(g0.subs(at0))
        P = scipy.linalg.solve_continuous_are(A, B, _q_matrix(cfg, x, parse), np.array([[R]]))
        expected = []
        for b in basis:  # x_i² -> P_ii, x_i x_j -> 2 P_ij, anything else -> 0
            deg = sp.Poly(b, *x).monoms()[0]
            idx = [i for i, k in enumerate(deg) for _ in range(k)]
            if len(idx) != 2:
                expected.append(0.0)
            else:
                i, j = idx
                expected.append(P[i, j] * (1 if i == j else 2))
        np.testing.assert_allclose(theta, expected, rtol=1e-9, atol=1e-12)
        assert np.linalg.eigvalsh(P).min() > 0
    else:  # converse HJB: 0 = V*_x (A x + B f0) + Q - ¼ R⁻¹ g0² (∂V*/∂x_n)² on the box
        assert "converse" in note
        V = sum(float(c) * b for c, b in zip(theta, basis, strict=True))
        Q = parse(cfg["cost"]["Q"])
        Vx = [sp.diff(V, s) for s in x]
        fn = sp.lambdify([x], [sp.Matrix(Vx), f0, g0, Q, V], "numpy")
        box = np.asarray(cfg["learning"]["grid"]["box"], dtype=float)
        pts = np.random.default_rng(7).uniform(box[:, 0], box[:, 1], size=(1000, n))
        res = []
        for p in pts:
            vx, f0v, g0v, qv, vv = fn(p)
            vx = np.asarray(vx, dtype=float).ravel()
            xdot = np.append(p[1:], float(f0v))
            res.append(vx @ xdot + float(qv) - float(g0v) ** 2 * vx[-1] ** 2 / (4 * R))
            assert float(qv) > 0 and float(vv) > 0  # Q and V* positive on the box
        assert np.abs(res).max() < 1e-8


def test_the_zoo_table_lists_every_plant_and_law():
    files = default_files(ROOT)
    assert len(files) == len(FILES) + 2  # + the 7-term Example 1 and Example 2
    cfg = tomllib.loads((ZOO / "n2_msd_fast.toml").read_text())
    rows = [(law, start) for law, start, _ in variants(cfg, ("paper", "pi"))]
    assert rows == [("paper", "0.5"), ("paper", "lqr"), ("pi", "0.5")]
    # Example 2 keeps the paper's x̂(0) = 0 in its own rows; law "pi" also runs with the ESO at
    # the true state, x̂(0) = [x(0), 0], as every zoo file starts it (no observer peaking)
    ex2 = tomllib.loads((ROOT / "examples" / "example2.toml").read_text())
    rows2 = variants(ex2, ("paper", "pi"))
    assert [(law, start) for law, start, _ in rows2] == [
        ("paper", "U(0, 2), seed 0"),
        ("paper", "lqr"),
        ("pi", "U(0, 2), seed 0"),
        ("pi", "U(0, 2), seed 0; x̂(0) = [x(0), 0]"),
    ]
    assert rows2[2][2]["initial"]["xhat"] == [0, 0, 0, 0]
    assert rows2[3][2]["initial"]["xhat"] == [0.5, 0.5, 4.0, 0.0]


@pytest.fixture(scope="module")
def pi_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("zoo")
    files = [ZOO / "n2_quartic_g40.toml", ZOO / "n3_unstable.toml"]
    table = run_zoo(files, laws=("pi",), t_final=2.5)
    table.save(out)
    return table, out


def test_law_pi_reaches_the_external_reference_within_1_percent(pi_rows):
    table, _ = pi_rows
    assert [r["plant"] for r in table.rows] == ["n2_quartic_g40", "n3_unstable"]
    for r in table.rows:
        assert r["status"] == "ok", r["status"]
        assert r["converged"] and r["err_rel"] <= 0.01, r
        assert r["x_left_X"] is None
        assert r["t_1pct"] is not None and r["t_1pct"] < 2.5


def test_the_zoo_files_are_written(pi_rows):
    table, out = pi_rows
    doc = json.loads((out / "zoo.json").read_text())
    assert [r["plant"] for r in doc["rows"]] == [r["plant"] for r in table.rows]
    assert (out / "zoo.csv").read_text().splitlines()[0].startswith("plant,file,n,p,l,law")
    md = (out / "zoo.md").read_text()
    assert "n2_quartic_g40" in md and "| pi |" in md
    assert len(list((out / "runs").glob("*.json"))) == 2


def test_the_zoo_command_reports_a_bad_file(tmp_path):
    from esorl._cli.app import app

    res = CliRunner().invoke(app, ["zoo", str(tmp_path / "missing.toml"), "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "neither a TOML file nor a directory" in res.output
