"""A real-time loop at 1 kHz (issue 27): the plant in another process, the controller paced by the
clock, y and u exchanged over a local (Unix-domain) socket every millisecond.

Run ``python benchmarks/bench_realtime.py [--seconds S] [FILE ...]`` (default 60 s each of
examples/example1.toml and examples/zoo/n4_nonlinear.toml, a 4th-order plant). The plant process
integrates the experiment's true plant (eq. 1: f, g, the zero dynamics, ω(t); sympy-lambdified
to ``math`` functions, RK4 with 4 sub-steps a sample) over each sample with the received u held,
and sends y = x1 at the next sample time. The controller process is ``esorl.Controller.from_toml``
(its default: the discrete ESO, the C step when a compiler is found). Every tick t_k = t_0 + k h:
sleep, then spin, until t_k; receive y_k; ``u = ctrl.step(y_k, h)``; send u_k. A deadline miss is
a tick whose u_k was sent after t_k + h. The garbage collector is frozen and off during the loop
(as a real-time Python loop would run); nothing else is tuned (no CPU pinning, no real-time
scheduling).

Printed per plant: the backend, deadline misses, the step time (median, p99, max, µs), the tick's
start lateness and the whole cycle (receive + step + send) past t_k (p99, max), and whether the
loop worked: the final |x| and J = ∫ Q(x) + R u² dt reported by the plant, and whether the plant's
final state equals, bit for bit, that of the same loop run offline in one process (same
controller, same integration, no clock): "ok" needs both that and max |x(T)| < 0.05.
"""

from __future__ import annotations

import gc
import math
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
H = 1e-3


def make_plant(file: str):
    """The true plant of ``file`` as ``rhs(t, v, u)`` of v = (x, z, J) in plain Python floats, and
    v(0): f, g, the zero dynamics and ω(t) lambdified by sympy to ``math`` functions."""
    import sympy as sp

    from esorl._base.expressions import parse, symbol_names
    from esorl._config.experiment import _constants
    from esorl._config.load import load_experiment, read_config

    cfg = read_config(file)[0]
    exp = load_experiment(cfg)
    P, Nm = cfg["plant"], cfg["nominal"]
    n = int(P["n"])
    zd = P.get("zero_dynamics", []) or []
    zd = [zd] if isinstance(zd, str) else zd
    xs, zs = symbol_names("x", n), symbol_names("z", len(zd))
    syms = [*xs, *zs, "w", "t"]
    consts = _constants(cfg.get("constants", {}), syms)
    nom = {
        "f0": parse(Nm["f0"], xs, name="f0", names=consts),
        "g0": parse(Nm["g0"], xs, name="g0", names=consts),
    }
    names = {**consts, **nom}
    ssyms = [sp.Symbol(s, real=True) for s in syms]
    f = sp.lambdify(ssyms, parse(P["f"], syms, name="f", names=names), "math")
    g = sp.lambdify(ssyms, parse(P["g"], syms, name="g", names=names), "math")
    fz = [sp.lambdify(ssyms, parse(e, syms, name="zd", names=consts), "math") for e in zd]
    w = sp.lambdify([sp.Symbol("t", real=True)], parse(P.get("disturbance", "0"), ["t"],
                    name="w", names=consts), "math")  # fmt: skip
    cost = exp.controller.learner.cost
    Qm = None if cost.Q_matrix is None else [list(map(float, r)) for r in cost.Q_matrix]
    Qf = None if Qm is not None else sp.lambdify(
        [sp.Symbol(s, real=True) for s in xs], parse(cfg["cost"]["Q"], xs, name="Q"), "math"
    )  # fmt: skip
    R = float(cost.R)

    def Q(x):
        if Qm is None:
            return Qf(*x)
        return sum(x[i] * Qm[i][j] * x[j] for i in range(n) for j in range(n))

    def rhs(t, v, u):
        x, z = v[:n], v[n : n + len(zd)]
        a = (*x, *z, w(t), t)
        dx = [*x[1:], f(*a) + g(*a) * u]
        return [*dx, *(fn(*a) for fn in fz), Q(x) + R * u * u]

    return rhs, [*map(float, exp.x0), *map(float, exp.z0), 0.0]


def plant_process(file: str, fd: int) -> None:
    """The plant process: x, z integrated by RK4 over each sample with the received u held."""
    rhs, v = make_plant(file)
    sock = socket.socket(fileno=fd)
    t, k = 0.0, 0
    sock.send(struct.pack("<d", v[0]))
    while True:
        u, h = struct.unpack("<dd", sock.recv(16))
        if math.isnan(h):
            break
        v = advance(rhs, v, u, t, h)
        k += 1
        t = k * h
        sock.send(struct.pack("<d", v[0]))
    sock.send(struct.pack(f"<{len(v)}d", *v))


def advance(rhs, v: list[float], u: float, t: float, h: float) -> list[float]:
    """The plant over [t, t + h] with u held: 4 classical RK4 steps."""
    hh = h / 4

    def axpy(a: float, x: list[float], y: list[float]) -> list[float]:
        return [yi + a * xi for xi, yi in zip(x, y, strict=True)]

    for i in range(4):
        ti = t + i * hh
        k1 = rhs(ti, v, u)
        k2 = rhs(ti + hh / 2, axpy(hh / 2, k1, v), u)
        k3 = rhs(ti + hh / 2, axpy(hh / 2, k2, v), u)
        k4 = rhs(ti + hh, axpy(hh, k3, v), u)
        v = [a + hh / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in
             zip(v, k1, k2, k3, k4, strict=True)]  # fmt: skip
    return v


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q / 100 * len(s)))]


def controller_loop(file: str, seconds: float) -> dict:
    import esorl

    ctrl = esorl.Controller.from_toml(file)
    ctrl.warmup()
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    child = subprocess.Popen(
        [sys.executable, __file__, "--plant", file, str(b.fileno())], pass_fds=[b.fileno()]
    )
    b.close()
    y = struct.unpack("<d", a.recv(8))[0]  # the plant is up: y_0
    K = int(round(seconds / H))
    period = int(round(H * 1e9))
    late, steps, cycle = [0.0] * K, [0.0] * K, [0.0] * K
    misses = 0
    clock = time.perf_counter_ns
    pack, unpack, recv, send = struct.pack, struct.unpack, a.recv, a.send
    gc.collect()
    gc.freeze()
    gc.disable()
    t0 = clock() + 20_000_000
    try:
        for k in range(K):
            tk = t0 + k * period
            while True:
                rem = tk - clock()
                if rem <= 0:
                    break
                if rem > 300_000:
                    time.sleep((rem - 200_000) * 1e-9)
            start = clock()
            y = unpack("<d", recv(8))[0] if k else y
            s0 = clock()
            u = ctrl.step(y, H)
            s1 = clock()
            send(pack("<dd", u, H))
            end = clock()
            late[k], steps[k], cycle[k] = start - tk, s1 - s0, end - tk
            misses += end > tk + period
    finally:
        gc.enable()
    recv(8)  # y_K
    send(pack("<dd", 0.0, math.nan))
    data = recv(8 * 64)
    v = struct.unpack(f"<{len(data) // 8}d", data)
    child.wait(timeout=30)
    n = int(ctrl.law.n)
    us = lambda xs, q: _pct(xs, q) / 1e3  # noqa: E731
    xT = max(abs(x) for x in v[:n])
    # the same loop offline, in this process, without the clock: the same numbers bit for bit
    # (the exchange only moved them between processes; no sample was skipped)
    ref = esorl.Controller.from_toml(file)
    rhs, w = make_plant(file)
    for k in range(K):
        w = advance(rhs, w, ref.step(w[0], H), k * H, H)
    return {
        "file": Path(file).stem, "backend": ctrl.backend, "K": K, "misses": misses,
        "step": (us(steps, 50), us(steps, 99), max(steps) / 1e3),
        "late": (us(late, 99), max(late) / 1e3), "cycle": (us(cycle, 99), max(cycle) / 1e3),
        "xT": xT, "J": v[-1], "same": list(v) == list(w),
        "ok": math.isfinite(v[-1]) and xT < 0.05 and list(v) == list(w),
    }  # fmt: skip


def main() -> int:
    if "--plant" in sys.argv:
        i = sys.argv.index("--plant")
        plant_process(sys.argv[i + 1], int(sys.argv[i + 2]))
        return 0
    seconds = float(sys.argv[sys.argv.index("--seconds") + 1]) if "--seconds" in sys.argv else 60
    files = [a for a in sys.argv[1:] if a.endswith(".toml")] or [
        str(ROOT / "examples" / "example1.toml"), str(ROOT / "examples/zoo/n4_nonlinear.toml")
    ]  # fmt: skip
    print(f"1 kHz for {seconds:g} s; cores: {os.cpu_count()}; load: {os.getloadavg()}")
    print(
        "| plant | backend | ticks | deadline misses | step median / p99 / max (µs) | "
        "start late p99 / max (µs) | cycle p99 / max (µs) | max |x(T)| | J | = offline | loop |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for f in files:
        r = controller_loop(f, seconds)
        s, lt, cy = r["step"], r["late"], r["cycle"]
        print(
            f"| {r['file']} | {r['backend']} | {r['K']} | {r['misses']} | {s[0]:.1f} / "
            f"{s[1]:.1f} / {s[2]:.0f} | {lt[0]:.1f} / {lt[1]:.0f} | {cy[0]:.1f} / {cy[1]:.0f} | "
            f"{r['xT']:.2e} | {r['J']:.6g} | {r['same']} | {'ok' if r['ok'] else 'FAILED'} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
