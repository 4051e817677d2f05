"""Checkpoints: a resumed run continues bit-for-bit; a corrupted or mismatched file is an error."""

from __future__ import annotations

import copy
import zipfile

import numpy as np
import pytest

import esorl
from esorl import Controller, simulate_sampled
from esorl._base import checkpoint as ck
from esorl._loops.sampled_checkpoint import Checkpointing

H = 1e-3


@pytest.fixture(scope="module")
def ctrl_toml(example1):
    return Controller.from_toml(example1.source)


def _drive(c: Controller, k0: int, k1: int) -> list[float]:
    """Feed a fixed output signal y(t_k) = 1.5 cos(t_k) and collect u."""
    return [c.step(1.5 * np.cos(k * H), H) for k in range(k0, k1)]


def _same_state(a: Controller, b: Controller) -> bool:
    sa, sb = a.state, b.state
    return all(
        np.array_equal(getattr(sa, k), getattr(sb, k))
        for k in ("xhat", "theta_v", "theta_c", "Gamma")
    ) and (sa.gamma_active, sa.u_prev, sa.t_gamma, a.t) == (
        sb.gamma_active,
        sb.u_prev,
        sb.t_gamma,
        b.t,
    )


def test_controller_resumes_bit_for_bit(ctrl_toml, tmp_path):
    """Save at step 40 (after Γ froze at ~0.03 s), reload from the file alone, continue 40 steps."""
    c = ctrl_toml
    c.reset()
    _drive(c, 0, 40)
    path = c.save(tmp_path / "ctrl.npz")
    u_ref = _drive(c, 40, 80)
    d = Controller.load(path)  # the control law is rebuilt from the stored TOML
    assert d.t == pytest.approx(40 * H) and not d.state.gamma_active
    assert _drive(d, 40, 80) == u_ref
    assert _same_state(c, d)
    d.reset()  # the initial state travels with the checkpoint
    c.reset()
    assert _same_state(c, d)
    assert [p.name for p in tmp_path.iterdir()] == ["ctrl.npz"]  # no temporary file left


def test_checkpoint_stores_configuration_and_version(ctrl_toml, example1, tmp_path):
    path = ctrl_toml.save(tmp_path / "c.npz")
    arrays, meta = ck.read(path, "controller")
    assert meta["config"] == example1.config
    assert meta["esorl_version"] == esorl.__version__
    assert {"xhat", "theta_v", "theta_c", "Gamma", "t"} <= set(arrays)


def test_corrupted_checkpoints_raise(ctrl_toml, tmp_path):
    path = ctrl_toml.save(tmp_path / "c.npz")
    raw = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(esorl.CheckpointError, match="cannot be read"):
        Controller.load(tmp_path / "trunc.npz")
    # not an archive at all (a text file given by mistake): said so, not as NumPy's pickle advice
    (tmp_path / "text.npz").write_text("root:x:0:0:root:/root:/bin/bash\n")
    with pytest.raises(
        esorl.CheckpointError, match=r"not an NPZ archive \(it starts with b'root'\)"
    ):
        Controller.load(tmp_path / "text.npz")
    np.savez(tmp_path / "objects.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(esorl.CheckpointError, match="pickled objects, which esorl never writes"):
        Controller.load(tmp_path / "objects.npz")
    # rewrite one array with a different value but keep the header: the digest catches it
    with np.load(path) as data:
        arrs = {k: data[k] for k in data.files}
    arrs["theta_c"] = arrs["theta_c"] + 1e-12
    np.savez(tmp_path / "edited.npz", **arrs)
    with pytest.raises(esorl.CheckpointError, match="SHA-256"):
        Controller.load(tmp_path / "edited.npz")
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    with pytest.raises(esorl.CheckpointError, match="not an esorl checkpoint"):
        Controller.load(tmp_path / "foreign.npz")
    with pytest.raises(esorl.CheckpointError, match="existing"):
        Controller.load(tmp_path / "missing.npz")
    with zipfile.ZipFile(tmp_path / "garbage.npz", "w") as z:
        z.writestr("__meta__.npy", b"not an array")
    with pytest.raises(esorl.CheckpointError):
        Controller.load(tmp_path / "garbage.npz")


def test_mismatched_checkpoints_raise(ctrl_toml, example1, tmp_path):
    path = ctrl_toml.save(tmp_path / "c.npz")
    cfg = copy.deepcopy(example1.config)
    cfg["observer"]["eps"] = 0.01
    other = Controller.from_toml(cfg)
    with pytest.raises(esorl.CheckpointError, match="different control law"):
        Controller.load(path, law=other.law)
    bare = Controller(example1.controller, example1.state0)  # not from TOML: no configuration
    p2 = bare.save(tmp_path / "bare.npz")
    with pytest.raises(esorl.CheckpointError, match="pass law="):
        Controller.load(p2)
    assert _same_state(Controller.load(p2, law=example1.controller), bare)


def test_failed_write_keeps_the_previous_checkpoint(ctrl_toml, tmp_path, monkeypatch):
    path = ctrl_toml.save(tmp_path / "c.npz")
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(ck.np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        ctrl_toml.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.npz"]


def test_sampled_loop_resumes_bit_for_bit(example1, tmp_path):
    """A loop with band-limited noise, checkpointed every 1.28 s, stopped at 1.28 s and resumed to
    2.56 s, equals the uninterrupted 2.56 s run exactly (every series, every bit)."""
    from esorl._loops.sampled_loop import CHUNK

    every = CHUNK * 0.01  # one compiled chunk per checkpoint interval (save_dt = 0.01)
    kw = dict(state0=example1.state0, loop=esorl.LoopOptions(noise=esorl.Noise(0.01, 3, 20.0)))
    args = (example1.plant, example1.controller, example1.x0, example1.z0, H)
    full = simulate_sampled(*args, 2 * every, **kw)
    ckp = tmp_path / "loop.npz"
    write = Checkpointing(ckp, every, config=example1.config)
    part = simulate_sampled(*args, every, checkpoint=write, **kw)
    assert part.ok and full.ok
    resume = Checkpointing(resume=ckp, config=example1.config)  # the experiment it was written by
    rest = simulate_sampled(*args, 2 * every, checkpoint=resume, **kw)
    assert set(rest.series) == set(full.series)
    for key, val in full.series.items():
        assert np.array_equal(val, rest.series[key]), key
    with pytest.raises(esorl.CheckpointError, match="sample_time"):
        simulate_sampled(*args[:4], 2 * H, 2 * every, checkpoint=resume, **kw)
    other = esorl.LoopOptions(noise=esorl.Noise(0.01, 4, 20.0))
    with pytest.raises(esorl.CheckpointError, match="noise"):
        simulate_sampled(*args, 2 * every, checkpoint=resume, **{**kw, "loop": other})


def test_cli_loop_checkpoint_and_resume(example1, tmp_path):
    """``esorl loop --checkpoint-every`` then ``--resume``; a mismatched resume exits with 2."""
    import json

    from typer.testing import CliRunner

    from esorl._cli.app import app
    from esorl._loops.sampled_loop import CHUNK

    every = CHUNK * 0.01
    src = str(example1.source)
    runner = CliRunner()
    common = ["--sample-time", "0.001", "--no-figures"]
    r1 = runner.invoke(
        app,
        ["loop", src, "--out", str(tmp_path / "a"), "--t-final", str(every)]
        + ["--checkpoint-every", str(every)]
        + common,
    )
    assert r1.exit_code == 0, r1.output
    ckp = tmp_path / "a" / "checkpoint.npz"
    assert ckp.is_file()
    r2 = runner.invoke(
        app,
        ["loop", src, "--out", str(tmp_path / "b"), "--t-final", str(2 * every)]
        + ["--resume", str(ckp)]
        + common,
    )
    assert r2.exit_code == 0, r2.output
    summ = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summ["t_end"] == pytest.approx(2 * every) and summ["sample_time"] == 0.001
    r3 = runner.invoke(
        app,
        ["loop", src, "--out", str(tmp_path / "c"), "--t-final", str(2 * every)]
        + ["--resume", str(ckp), "--sample-time", "0.002", "--no-figures"],
    )
    assert r3.exit_code == 2 and "sample_time" in r3.output


# --- checkpoints bound to their experiment (issue 13) --------------------------------------------


def test_config_digest_is_the_content_not_the_file(example1, tmp_path):
    """The digest of the parsed TOML: another path, comments, blank lines and key order do not
    change it; one value does, and the key that differs is named."""
    text = example1.source.read_text()
    moved = tmp_path / "elsewhere" / "renamed.toml"
    moved.parent.mkdir()
    indented = "\n".join("   " + line for line in text.splitlines())  # TOML ignores indentation
    moved.write_text("# a comment\n\n" + indented + "\n\n# end\n")
    a = ck.config_digest(example1.config)
    assert ck.config_digest(esorl.load_experiment(moved).config) == a
    reordered = dict(reversed(list(copy.deepcopy(example1.config).items())))
    assert ck.config_digest(reordered) == a
    other = copy.deepcopy(example1.config)
    other["plant"]["f"] = other["plant"]["f"] + " + 0"
    assert ck.config_digest(other) != a
    assert ck.config_differences(example1.config, other) == ["[plant] f"]
    assert ck.config_digest(None) is None
    assert len(a) == 64 and int(a, 16) >= 0  # SHA-256 hex


HS = 1e-3  # sample time of the short loop runs below (0.1 s = 100 samples)


def _loop_args(example1):
    return (example1.plant, example1.controller, example1.x0, example1.z0, HS)


def test_loop_checkpoint_past_the_horizon_is_rejected(example1, tmp_path):
    """A checkpoint at t = 0.2 s cannot give a 0.1 s run (the issue's 2 s checkpoint resumed with
    --t-final 1 ran to 1.01 s while t_end said 1.0): CheckpointError naming both horizons."""
    ckp = tmp_path / "loop.npz"
    write = Checkpointing(ckp, 0.1, config=example1.config)
    simulate_sampled(*_loop_args(example1), 0.2, state0=example1.state0, checkpoint=write)
    _, meta = ck.read(ckp, "loop")
    assert meta["t_final"] == 0.2
    assert meta["experiment"] == {"digest": ck.config_digest(example1.config), "name": "example1"}
    resume = Checkpointing(resume=ckp, config=example1.config)
    with pytest.raises(
        esorl.CheckpointError, match=r"t_final differs.*at t = 0\.2 s.*t_final = 0\.1 s"
    ):
        simulate_sampled(*_loop_args(example1), 0.1, state0=example1.state0, checkpoint=resume)


def test_loop_checkpoint_resumed_to_a_shorter_horizon_stops_exactly(
    example1, tmp_path, monkeypatch
):
    """A 0.2 s run stopped after its checkpoint at 0.1 s, resumed with t_final = 0.1 s: the result
    ends at exactly 0.1 s and equals the uninterrupted 0.1 s run bit for bit."""
    from esorl._loops import sampled_loop

    ckp = tmp_path / "loop.npz"
    real = sampled_loop.save_loop

    class Stop(Exception):
        pass

    def save_then_stop(*a, **k):
        real(*a, **k)
        raise Stop

    monkeypatch.setattr(sampled_loop, "save_loop", save_then_stop)
    write = Checkpointing(ckp, 0.1, config=example1.config)
    with pytest.raises(Stop):
        simulate_sampled(*_loop_args(example1), 0.2, state0=example1.state0, checkpoint=write)
    monkeypatch.undo()
    resume = Checkpointing(resume=ckp, config=example1.config)
    rest = simulate_sampled(*_loop_args(example1), 0.1, state0=example1.state0, checkpoint=resume)
    full = simulate_sampled(*_loop_args(example1), 0.1, state0=example1.state0)
    assert rest.t_end == 0.1 and rest.series["t"][-1] == pytest.approx(0.1, abs=1e-15)
    for key, val in full.series.items():
        assert np.array_equal(val, rest.series[key]), key


def _rewrite(path, out, kind, edit):
    """Edit the arrays of a checkpoint and write it again with a valid digest (an attacker's or
    a buggy tool's file: the SHA-256 alone cannot catch it)."""
    arrays, meta = ck.read(path, kind)
    edit(arrays)
    keep = {k: v for k, v in meta.items() if k not in ck.HEADER_KEYS}
    ck.write(out, kind, arrays, keep)
    return out


def _gamma_key(arrays):
    (key,) = [k for k, v in arrays.items() if k.startswith("carry.") and np.ndim(v) == 2]
    return key


def test_loop_checkpoint_invariants_hold_even_with_a_valid_digest(example1, tmp_path):
    ckp = tmp_path / "loop.npz"
    write = Checkpointing(ckp, 0.05, config=example1.config)
    simulate_sampled(*_loop_args(example1), 0.05, state0=example1.state0, checkpoint=write)

    def resume_bad(edit):
        _rewrite(ckp, tmp_path / "bad.npz", "loop", edit)
        resume = Checkpointing(resume=tmp_path / "bad.npz", config=example1.config)
        simulate_sampled(*_loop_args(example1), 0.1, state0=example1.state0, checkpoint=resume)

    def big_gamma(a):  # ‖Γ‖ = 1e9 > ς1 = 2000
        a[_gamma_key(a)] = 1e9 * np.eye(3)

    with pytest.raises(esorl.CheckpointError, match=r"‖Γ‖ = 1e\+09 > ς1 = 2000"):
        resume_bad(big_gamma)

    def nan_weight(a):
        g = _gamma_key(a)
        theta_c = f"carry.{int(g.split('.')[1]) - 1}"  # the leaf before Γ (x̂, Θv, Θc, Γ)
        a[theta_c] = np.array([np.nan, 1.0, 1.0])

    with pytest.raises(esorl.CheckpointError, match="non-finite"):
        resume_bad(nan_weight)

    def wrong_shape(a):
        a[_gamma_key(a)] = np.eye(4)

    with pytest.raises(esorl.CheckpointError, match=r"shape \(4, 4\); expected \(3, 3\)"):
        resume_bad(wrong_shape)

    def far_ahead(a):
        a["done"] = np.asarray(10**6)

    with pytest.raises(esorl.CheckpointError, match="done = 1000000"):
        resume_bad(far_ahead)


def test_controller_checkpoint_invariants_hold_even_with_a_valid_digest(ctrl_toml, tmp_path):
    c = ctrl_toml
    c.reset()
    _drive(c, 0, 3)
    path = c.save(tmp_path / "c.npz")

    def gamma(a):
        a["Gamma"] = 1e9 * np.eye(3)

    with pytest.raises(esorl.CheckpointError, match=r"‖Γ‖ = 1e\+09 > ς1 = 2000"):
        Controller.load(_rewrite(path, tmp_path / "g.npz", "controller", gamma))

    def nan(a):
        a["theta_c"] = np.array([0.5, np.nan, 0.5])

    with pytest.raises(esorl.CheckpointError, match="'theta_c' holds 1 non-finite"):
        Controller.load(_rewrite(path, tmp_path / "n.npz", "controller", nan))
    assert _same_state(Controller.load(_rewrite(path, tmp_path / "ok.npz", "controller", id)), c)


def test_checkpoint_path_must_be_a_file(tmp_path):
    with pytest.raises(esorl.ConfigError, match="checkpoint_path.*not a directory"):
        Checkpointing(tmp_path, 1.0)
    with pytest.raises(esorl.CheckpointError, match="existing checkpoint file"):
        Checkpointing(resume=tmp_path / "missing.npz")
    with pytest.raises(esorl.CheckpointError, match="a directory"):
        ck.write(tmp_path, "loop", {}, {})
