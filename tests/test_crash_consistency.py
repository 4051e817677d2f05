"""Crash consistency of checkpointed runs (issue 13, "What must work" 5 and 6).

- kill -9 at a random moment of a checkpointed ``esorl loop`` run, then ``--resume`` from its
  checkpoint: the series are bit-for-bit those of the uninterrupted run, and no temporary file is
  left next to the checkpoint;
- the swapped checkpoint: a checkpoint of experiment A (Example 1) resumed by experiment B (the
  same control law, so the same law fingerprint and shapes, but another plant) is refused with a
  ``CheckpointError`` (exit code 2) naming the experiment digest and the key that differs.

Every run is a fresh ``esorl`` process, as a user would start them.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from esorl._base import checkpoint as ck

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "example1.toml"
T_FINAL, EVERY, H = 0.5, 0.01, 0.001  # 50 checkpoints of 10 samples each
#: The seed of the kill moment (fixed for CI; ESORL_CRASH_SEED=random draws a new one).
SEED = os.environ.get("ESORL_CRASH_SEED", "13")


def _loop(*args: str, timeout: float = 600.0, wait: bool = True):
    exe = Path(sys.executable).with_name("esorl")
    cmd = [str(exe), "loop", *args, "--sample-time", str(H), "--no-figures"]
    if not wait:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def _series(out: Path) -> dict[str, np.ndarray]:
    with np.load(out / "series.npz") as data:
        return {k: data[k] for k in data.files}


def _wait_and_kill(proc: subprocess.Popen, ckp: Path, writes: int, jitter: float) -> int:
    """Kill -9 ``proc`` ``jitter`` seconds after its ``writes``-th checkpoint write was seen
    (each atomic write is a new inode); returns the writes seen."""
    seen, inode = 0, None
    deadline = time.monotonic() + 600
    while seen < writes and time.monotonic() < deadline and proc.poll() is None:
        try:
            ino = ckp.stat().st_ino
        except FileNotFoundError:
            ino = None
        if ino is not None and ino != inode:
            seen, inode = seen + 1, ino
        time.sleep(0.0005)
    time.sleep(jitter)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return seen


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The uninterrupted run, the killed run and its resumption."""
    base = tmp_path_factory.mktemp("crash")
    common = [str(EXAMPLE), "--t-final", str(T_FINAL), "--checkpoint-every", str(EVERY)]
    full = _loop(*common, "--out", str(base / "full"))
    assert full.returncode == 0, full.stdout + full.stderr
    rng = random.Random(None if SEED == "random" else int(SEED))
    writes, jitter = rng.randint(2, 20), rng.uniform(0.0, 0.05)
    ckp = base / "crash" / "checkpoint.npz"
    proc = _loop(*common, "--out", str(base / "crash"), wait=False)
    seen = _wait_and_kill(proc, ckp, writes, jitter)
    killed = proc.returncode
    _, meta = ck.read(ckp, "loop")  # the checkpoint the killed run left is readable
    with np.load(ckp) as data:
        done = int(data["done"])
    # continue from it, checkpointing to the same file (what a user does after a crash)
    rest = _loop(
        *common, "--checkpoint", str(ckp), "--resume", str(ckp), "--out", str(base / "rest")
    )
    return {
        "base": base, "full": full, "rest": rest, "killed": killed, "done": done, "seen": seen,
        "ckp": ckp, "meta": meta,
    }  # fmt: skip


def test_kill_9_then_resume_is_bit_for_bit(runs):
    assert runs["killed"] == -signal.SIGKILL  # it was killed, not finished
    n_save = round(T_FINAL / EVERY)
    assert 1 <= runs["done"] < n_save, runs["done"]  # killed mid-run, after some checkpoints
    assert runs["rest"].returncode == 0, runs["rest"].stdout + runs["rest"].stderr
    full, rest = _series(runs["base"] / "full"), _series(runs["base"] / "rest")
    assert set(full) == set(rest)
    for key, val in full.items():
        assert np.array_equal(val, rest[key]), key
    assert full["t"][-1] == pytest.approx(T_FINAL, abs=1e-12)
    left = sorted(p.name for p in runs["ckp"].parent.iterdir() if p.name.endswith(".tmp"))
    assert left == []  # a temporary file of the killed writer is removed by the next write


def test_swapped_checkpoint_is_refused(runs, tmp_path):
    """Experiment B = Example 1 with another plant f: same law, same shapes, other experiment."""
    text = EXAMPLE.read_text()
    f = tomllib.loads(text)["plant"]["f"]
    other = tmp_path / "other_plant.toml"
    other.write_text(
        text.replace(f'f = "{f}"', f'f = "{f} + 0.1*x2"').replace(
            'name = "example1"', 'name = "example1_other_plant"'
        )
    )
    assert tomllib.loads(other.read_text())["plant"]["f"] != f
    r = _loop(
        str(other), "--t-final", str(T_FINAL), "--resume", str(runs["ckp"]),
        "--out", str(tmp_path / "o"),
    )  # fmt: skip
    out = " ".join((r.stdout + r.stderr).split())  # rich wraps long lines
    assert r.returncode == 2, out
    assert "experiment digest differs" in out and "[plant] f" in out, out
    assert "'example1'" in out and "'example1_other_plant'" in out, out
    assert "Traceback" not in out
    assert not (tmp_path / "o" / "series.npz").exists()
    # the same file with only comments and indentation changed is the same experiment
    same = tmp_path / "example1_moved.toml"
    same.write_text("# moved and re-indented\n" + "\n".join("  " + x for x in text.splitlines()))
    assert ck.config_digest(tomllib.loads(same.read_text())) == runs["meta"]["experiment"]["digest"]
