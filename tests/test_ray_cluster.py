"""``esorl sweep --backend ray`` against a real Ray cluster started the way users start one.

Two nodes on this machine, each its own ``ray start`` process (``--head --num-cpus=1`` and
``--address=HEAD --num-cpus=1``), both stopped by the fixture (by their process ids). A Monte Carlo
over x(0), one shape group, is split into member chunks that both nodes run; when the second node
dies during the sweep, its chunks are run again on the head: every member is in the table once.

The cluster is secured as Ray >= 2.5x secures one by default, with token authentication: the
session's token (tests/conftest.py, ``RAY_AUTH_TOKEN_PATH``) is given to both nodes and to this
driver. A driver with a wrong token, with none, or pointed at a port where nothing listens is
refused with exit 2 and one line naming the cause and the Ray setting (``esorl sweep`` in a
subprocess: a process keeps the first token it reads).

Reference: the same sweep on the local backend (the members are the same closed loops, so their
final Θc and J agree to rounding); Example 1's ideal weights Θ* = [1.5, 2, 1] (Section IV-A).
Skipped unless ray is installed (``pip install esorl[ray]``).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NoReturn

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from esorl import SweepSpec, run_sweep  # noqa: E402
from esorl._base.options import Dist  # noqa: E402

RAY = Path(sys.executable).with_name("ray")
pytestmark = pytest.mark.skipif(not RAY.exists(), reason="no ray executable next to python")
COLS = ["theta_c[0]", "theta_c[1]", "theta_c[2]", "J"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(args: list[str], tmp: str, name: str) -> subprocess.Popen:
    """``ray start ... --block`` as its own process group; its output goes to ``tmp/name.log``."""
    env = {**os.environ, "EQX_ON_ERROR": "nan", "RAY_USAGE_STATS_ENABLED": "0", "RAY_TMPDIR": tmp}
    env.pop("RAY_ADDRESS", None)
    with open(Path(tmp) / f"{name}.log", "wb") as log:
        return subprocess.Popen(
            [str(RAY), "start", *args, "--num-cpus=1", "--block", "--disable-usage-stats"],
            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=tmp,
        )  # fmt: skip


def _failed(what: str, proc: subprocess.Popen, tmp: str, name: str) -> NoReturn:
    """Fail the fixture with what ``ray start`` said (exit code and the end of its output)."""
    rc = proc.poll()
    tail = (Path(tmp) / f"{name}.log").read_bytes()[-3000:].decode(errors="replace")
    state = "still running" if rc is None else f"exited with code {rc}"
    pytest.fail(f"{what} ({name}: {state}); its output ends with:\n{tail}")


def _ours(tmp: str) -> list[int]:
    """Processes of this cluster: the ones whose command line or environment names its temp
    dir (gcs, raylets, workers), found in /proc."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if tmp.encode() in (d / "cmdline").read_bytes():
                pids.append(int(d.name))
        except OSError:
            continue
    return pids


def _stop(proc: subprocess.Popen, tmp: str | None = None) -> None:
    """End a ``ray start --block`` process group we started, then any of its processes left."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=20)
            break
        except subprocess.TimeoutExpired:
            continue
    if tmp is not None:
        for pid in _ours(tmp):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _nodes_alive() -> int:
    return sum(1 for n in ray.nodes() if n["Alive"])


def _head(tmp: str, ip: str, deadline: float) -> tuple[subprocess.Popen, int]:
    """Start the head node and wait until its GCS port opens. A free port is found by binding
    and releasing one, which another process may take first, so a head that exits before its
    port opens is started once more on a new port (its output is kept: ``tmp/head1.log``)."""
    for attempt in (1, 2):
        port = _free_port()
        name = f"head{attempt}"
        head = _start(["--head", f"--port={port}", "--include-dashboard=false"], tmp, name)
        while True:  # the GCS port opens once the head is up
            try:
                socket.create_connection((ip, port), timeout=1).close()
                return head, port
            except OSError:
                if time.monotonic() > deadline or (head.poll() is not None and attempt == 2):
                    try:
                        _failed("ray head node did not start", head, tmp, name)
                    finally:
                        _stop(head, tmp)
                if head.poll() is not None:
                    _stop(head, tmp)
                    break
                time.sleep(1)
    raise AssertionError("unreachable")


@pytest.fixture(scope="module")
def cluster():
    """A head node and a second node, each a ``ray start --block`` process; the driver (this
    process) joins with ``ray.init(address=...)`` as ``esorl sweep --address`` does."""
    if ray.is_initialized():
        ray.shutdown()
    tmp = tempfile.mkdtemp(prefix="/tmp/esr")  # short: Ray's socket paths live under it
    # Ray's folder (tmp/ray) for both nodes and this driver: Ray 2.9 looks for the raylet's
    # socket there (with `ray start --temp-dir` it did not find it and the driver aborted)
    with pytest.MonkeyPatch.context() as env:
        env.setenv("RAY_TMPDIR", tmp)
        ip = ray.util.get_node_ip_address()
        deadline = time.monotonic() + 180
        head, port = _head(tmp, ip, deadline)
        address = f"{ip}:{port}"
        node2 = None
        try:
            # the driver joins before the second node starts: with two raylets on one machine,
            # Ray 2.9's driver may pick the one that has not made its socket yet, and abort
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
            node2 = _start([f"--address={address}"], tmp, "node2")
            while _nodes_alive() < 2:
                if time.monotonic() > deadline or node2.poll() is not None:
                    _failed("second ray node did not join", node2, tmp, "node2")
                time.sleep(1)
            head_id = next(n["NodeID"] for n in ray.nodes()
                           if "node:__internal_head__" in n["Resources"])  # fmt: skip
            yield {"address": address, "node2": node2, "head_id": head_id, "tmp": tmp}
        finally:
            ray.shutdown()
            if node2 is not None:
                _stop(node2)
            _stop(head, tmp)


def _spec(samples: int) -> SweepSpec:
    return SweepSpec(
        vary={"initial.x": Dist("uniform", -2.0, 2.0)}, samples=samples, seed=3, t_final=6.0,
        save_dt=0.1, backend="ray",
    ).checked()  # fmt: skip


def _local(example1, samples: int):
    spec = _spec(samples)
    spec.backend = "local"
    return run_sweep(example1.config, spec, out=None, plots=False)


def test_chunks_of_one_group_run_on_both_nodes(cluster, example1, tmp_path):
    seen = []
    tab = run_sweep(example1.config, _spec(8), out=tmp_path, plots=False,
                    address=cluster["address"], chunk_members=2,
                    progress=lambda c, m, t: seen.append((c, m, t)))  # fmt: skip
    assert list(tab["member"]) == list(range(8))
    assert tab["node"].nunique() == 2  # one shape group, spread over both nodes
    assert list(tab["status"]) == ["ok"] * 8
    assert [s[1] for s in seen] == [2, 4, 6, 8] and seen[-1][2] == 8  # progress per chunk
    local = _local(example1, 8)
    assert np.allclose(tab[COLS].to_numpy(), local[COLS].to_numpy(), rtol=1e-9)
    assert np.allclose(
        local[["initial.x[0]", "initial.x[1]"]], tab[["initial.x[0]", "initial.x[1]"]]
    )
    rel = np.abs(tab[["theta_c[0]", "theta_c[1]", "theta_c[2]"]].to_numpy() - [1.5, 2.0, 1.0])
    assert (rel.max(axis=1) / 2.0 < 0.05).all()  # near Θ* after 6 s from anywhere in X
    import pandas as pd

    streamed = pd.read_parquet(tmp_path / "sweep.parquet")  # one row group per finished chunk
    assert sorted(streamed["member"]) == list(range(8))


def test_a_node_that_dies_loses_no_member_and_counts_none_twice(cluster, example1):
    node2 = cluster["node2"]
    killed: list[float] = []

    def progress(chunks: int, members: int, total: int) -> None:
        if not killed:  # the first chunk is back: node 2 holds a chunk now; it dies
            _stop(node2)
            killed.append(time.monotonic())

    tab = run_sweep(example1.config, _spec(12), out=None, plots=False,
                    address=cluster["address"], chunk_members=2, progress=progress)  # fmt: skip
    assert killed and node2.poll() is not None
    assert _nodes_alive() == 1
    assert list(tab["member"]) == list(range(12))  # nothing lost, nothing twice
    assert list(tab["status"]) == ["ok"] * 12
    local = _local(example1, 12)
    assert np.allclose(tab[COLS].to_numpy(), local[COLS].to_numpy(), rtol=1e-9)
    assert (tab["node"] == cluster["head_id"]).sum() >= 5  # the rest ran on the head


AUTH = hasattr(ray.exceptions, "AuthenticationError")  # Ray with token authentication


def _sweep_cli(address: str, env: dict[str, str], tmp_path: Path) -> subprocess.CompletedProcess:
    """``esorl sweep ... --backend ray --address ADDRESS`` in a fresh process with ``env``."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    cmd = [sys.executable, "-m", "esorl_cli", "sweep", str(EXAMPLE1), "--vary",
           "initial.x=uniform(-2,2)", "--samples", "2", "--t-final", "1", "--backend", "ray",
           "--address", address, "--out", str(tmp_path / "out"), "--no-plots"]  # fmt: skip
    return subprocess.run(
        cmd, env={**base, "RAY_USAGE_STATS_ENABLED": "0", **env}, capture_output=True,
        text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip


EXAMPLE1 = Path(__file__).resolve().parents[1] / "examples" / "example1.toml"


@pytest.mark.skipif(not AUTH, reason="this Ray has no token authentication")
def test_a_driver_with_a_wrong_token_or_none_is_refused_with_exit_2(cluster, tmp_path):
    wrong = tmp_path / "wrong_token"
    wrong.write_text("0" * 64)
    home = tmp_path / "home"  # no ~/.ray/auth_token there
    home.mkdir()
    cases = {
        "not the cluster's": {"RAY_AUTH_TOKEN_PATH": str(wrong), "HOME": str(home)},
        "no Ray token": {"HOME": str(home)},
        "RAY_AUTH_MODE=disabled here": {
            "RAY_AUTH_MODE": "disabled", "HOME": str(home),
        },
    }  # fmt: skip
    for cause, env in cases.items():
        done = _sweep_cli(cluster["address"], env, tmp_path)
        out = done.stdout + done.stderr
        assert done.returncode == 2, out
        line = " ".join(done.stdout.split())  # the console wraps at its width
        line = line[line.index("configuration error") :]
        assert cause in line and "refused this driver" in line, out
        assert "ray get-auth-token" in line or "RAY_AUTH_MODE" in line, out
        assert "Traceback" not in out and "internal error" not in out


def test_an_address_where_nothing_listens_is_refused_with_exit_2(tmp_path):
    port = _free_port()  # bound and released: nothing listens there
    done = _sweep_cli(f"127.0.0.1:{port}", {}, tmp_path)
    out = done.stdout + done.stderr
    assert done.returncode == 2, out
    line = " ".join(done.stdout.split())  # the console wraps at its width
    assert f"address: got '127.0.0.1:{port}'" in line, out
    assert f"ray start --head --port={port}" in line, out
