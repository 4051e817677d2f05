"""A real-time loop at 1 kHz (issue 27): the plant in another process, the controller paced by the
clock, y and u exchanged over a local (Unix-domain) socket every millisecond.

Run ``python benchmarks/bench_realtime.py [--seconds S] [--rt] [FILE ...]`` (default 60 s each of
examples/example1.toml and examples/zoo/n4_nonlinear.toml, a 4th-order plant). The plant process
integrates the experiment's true plant (eq. (1): f, g, the zero dynamics, ω(t), printed to C by
sympy, RK4 with 4 sub-steps a sample) over each sample with the received u held, and sends
y = x1 at the next sample time. The controller process is ``esorl.Controller.from_toml``
(its default: the discrete ESO, the C step when a compiler is found). Every tick t_k = t_0 + k h:
sleep, then spin, until t_k; receive y_k; ``u = ctrl.step(y_k, h)``; send u_k. A deadline miss is
a tick whose u_k was sent after t_k + h. The garbage collector is frozen and off during the loop
(as a real-time Python loop would run); nothing else is tuned (no CPU pinning), and with ``--rt``
both processes ask for real-time scheduling (SCHED_FIFO, priority 50; it needs the privilege).

Printed per plant: the backend, deadline misses (and the cycles that by themselves took over
1 ms: a miss also follows every earlier overrun until the loop has caught up), the step time
(median, p99, max, µs), the tick's start lateness and the whole cycle (receive + step + send)
past t_k (p99, max), and whether the loop worked: the final |x| and J = ∫ Q(x) + R u² dt
reported by the plant, and whether the plant's final state equals, bit for bit, that of the same
loop run offline in one process (same controller, same integration, no clock): "ok" needs both
that and max |x(T)| < 0.05.
"""

from __future__ import annotations

import gc
import math
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
H = 1e-3


def make_plant(file: str, workdir: str):
    """The true plant of ``file`` (f, g, the zero dynamics, ω(t), and the running cost Q + R u²)
    printed by sympy's C99 printer into a small C file, RK4 over a sample, compiled and loaded:
    ``advance(v, u, t, h)`` updates v = (x, z, J) in place (a ctypes double array). Returns
    ``(advance, v0)``. The plant's own cost (about 2 µs a sample in C, 0.1-0.3 ms in Python) then
    stays out of the controller's way on a 2-core machine."""
    import ctypes

    import sympy as sp
    from sympy.printing.c import C99CodePrinter

    from esorl._base.expressions import parse, symbol_names
    from esorl._config.experiment import _constants
    from esorl._config.load import load_experiment, read_config
    from esorl._loops.ctrl_loader import FLAGS, compiler

    cfg = read_config(file)[0]
    exp = load_experiment(cfg)
    P, Nm = cfg["plant"], cfg["nominal"]
    n = int(P["n"])
    zd = P.get("zero_dynamics", []) or []
    zd = [zd] if isinstance(zd, str) else zd
    p = len(zd)
    xs, zs = symbol_names("x", n), symbol_names("z", p)
    syms = [*xs, *zs, "w", "t"]
    consts = _constants(cfg.get("constants", {}), syms)
    nom = {
        "f0": parse(Nm["f0"], xs, name="f0", names=consts),
        "g0": parse(Nm["g0"], xs, name="g0", names=consts),
    }
    names = {**consts, **nom}
    cost = exp.controller.learner.cost
    X = [sp.Symbol(s, real=True) for s in xs]
    if cost.Q_matrix is None:
        Q = parse(cfg["cost"]["Q"], xs, name="Q", names=consts)
    else:
        Qm = [[float(v) for v in r] for r in cost.Q_matrix]
        Q = sum(X[i] * Qm[i][j] * X[j] for i in range(n) for j in range(n))
    pr = C99CodePrinter({"strict": True})
    f = pr.doprint(parse(P["f"], syms, name="f", names=names))
    g = pr.doprint(parse(P["g"], syms, name="g", names=names))
    w = pr.doprint(parse(P.get("disturbance", "0"), ["t"], name="w", names=consts))
    fz = [pr.doprint(parse(e, syms, name="zd", names=consts)) for e in zd]
    N = n + p + 1
    lines = [f"  const double {s} = v[{i}];" for i, s in enumerate([*xs, *zs])]
    lines.append(f"  const double w = {w};")
    lines += [f"  dv[{i}] = x{i + 2};" for i in range(n - 1)]
    lines.append(f"  dv[{n - 1}] = ({f}) + ({g}) * u;")
    lines += [f"  dv[{n + j}] = {e};" for j, e in enumerate(fz)]
    lines.append(f"  dv[{N - 1}] = ({pr.doprint(Q)}) + {float(cost.R)!r} * u * u;")
    src = f"""#include <math.h>
static void rhs(double t, const double *v, double u, double *dv) {{
{chr(10).join(lines)}
  (void)t;
}}
void plant_advance(double *v, double u, double t, double h) {{
  double k1[{N}], k2[{N}], k3[{N}], k4[{N}], s[{N}], hh = h / 4;
  for (int i = 0; i < 4; ++i) {{
    double ti = t + i * hh;
    rhs(ti, v, u, k1);
    for (int j = 0; j < {N}; ++j) s[j] = v[j] + hh / 2 * k1[j];
    rhs(ti + hh / 2, s, u, k2);
    for (int j = 0; j < {N}; ++j) s[j] = v[j] + hh / 2 * k2[j];
    rhs(ti + hh / 2, s, u, k3);
    for (int j = 0; j < {N}; ++j) s[j] = v[j] + hh * k3[j];
    rhs(ti + hh, s, u, k4);
    for (int j = 0; j < {N}; ++j) v[j] += hh / 6 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]);
  }}
}}
"""
    c_file, lib = Path(workdir) / "plant.c", Path(workdir) / "libplant.so"
    c_file.write_text(src)
    cc = compiler()
    if cc is None:
        raise RuntimeError("bench_realtime needs a C compiler for its plant")
    subprocess.run([cc, *FLAGS, "-o", str(lib), str(c_file), "-lm"], check=True)
    dll = ctypes.CDLL(str(lib))
    dll.plant_advance.argtypes = [ctypes.c_void_p] + [ctypes.c_double] * 3
    dll.plant_advance.restype = None
    v = (ctypes.c_double * N)(*map(float, exp.x0), *map(float, exp.z0), 0.0)
    return dll.plant_advance, v


def realtime_priority() -> str:
    """SCHED_FIFO (priority 50) for this process where permitted (``--rt``): what it got."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        return "SCHED_FIFO 50"
    except (AttributeError, OSError) as err:
        return f"default scheduling (SCHED_FIFO refused: {err})"


def plant_process(file: str, fd: int, workdir: str, rt: bool = False) -> None:
    """The plant process: x, z integrated by RK4 over each sample with the received u held."""
    if rt:
        realtime_priority()
    advance, v = make_plant(file, workdir)
    sock = socket.socket(fileno=fd)
    t, k = 0.0, 0
    sock.send(struct.pack("<d", v[0]))
    while True:
        u, h = struct.unpack("<dd", sock.recv(16))
        if math.isnan(h):
            break
        advance(v, u, t, h)
        k += 1
        t = k * h
        sock.send(struct.pack("<d", v[0]))
    sock.send(struct.pack(f"<{len(v)}d", *v))


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q / 100 * len(s)))]


def controller_loop(file: str, seconds: float, rt: bool = False) -> dict:
    import esorl

    ctrl = esorl.Controller.from_toml(file)
    ctrl.warmup()
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    work = tempfile.mkdtemp(prefix="esorl-rt-")
    child = subprocess.Popen(
        [sys.executable, __file__, "--plant", file, str(b.fileno()), work, *(["--rt"] * rt)],
        pass_fds=[b.fileno()],
    )
    sched = realtime_priority() if rt else "default scheduling"
    b.close()
    y = struct.unpack("<d", a.recv(8))[0]  # the plant is up: y_0
    K = int(round(seconds / H))
    period = int(round(H * 1e9))
    late, steps, cycle = [0.0] * K, [0.0] * K, [0.0] * K
    misses = busy = 0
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
            busy += end - start > period
    finally:
        gc.enable()
        if rt and sched.startswith("SCHED_FIFO"):  # the offline loop below runs flat out
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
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
    advance, w = make_plant(file, tempfile.mkdtemp(prefix="esorl-rt-"))
    for k in range(K):
        advance(w, ref.step(w[0], H), k * H, H)
    return {
        "file": Path(file).stem, "backend": ctrl.backend, "K": K, "misses": misses,
        "step": (us(steps, 50), us(steps, 99), max(steps) / 1e3),
        "late": (us(late, 99), max(late) / 1e3), "cycle": (us(cycle, 99), max(cycle) / 1e3),
        "xT": xT, "J": v[-1], "same": list(v) == list(w), "busy": busy, "sched": sched,
        "ok": math.isfinite(v[-1]) and xT < 0.05 and list(v) == list(w),
    }  # fmt: skip


def main() -> int:
    if "--plant" in sys.argv:
        i = sys.argv.index("--plant")
        plant_process(sys.argv[i + 1], int(sys.argv[i + 2]), sys.argv[i + 3], "--rt" in sys.argv)
        return 0
    seconds = float(sys.argv[sys.argv.index("--seconds") + 1]) if "--seconds" in sys.argv else 60
    files = [a for a in sys.argv[1:] if a.endswith(".toml")] or [
        str(ROOT / "examples" / "example1.toml"), str(ROOT / "examples/zoo/n4_nonlinear.toml")
    ]  # fmt: skip
    print(f"1 kHz for {seconds:g} s; cores: {os.cpu_count()}; load: {os.getloadavg()}")
    sched_note = []
    print(
        "| plant | backend | ticks | deadline misses (cycles over 1 ms) | "
        "step median / p99 / max (µs) | "
        "start late p99 / max (µs) | cycle p99 / max (µs) | max |x(T)| | J | = offline | loop |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for f in files:
        r = controller_loop(f, seconds, "--rt" in sys.argv)
        s, lt, cy = r["step"], r["late"], r["cycle"]
        print(
            f"| {r['file']} | {r['backend']} | {r['K']} | {r['misses']} ({r['busy']}) | "
            f"{s[0]:.1f} / "
            f"{s[1]:.1f} / {s[2]:.0f} | {lt[0]:.1f} / {lt[1]:.0f} | {cy[0]:.1f} / {cy[1]:.0f} | "
            f"{r['xT']:.2e} | {r['J']:.6g} | {r['same']} | {'ok' if r['ok'] else 'FAILED'} |",
            flush=True,
        )
        sched_note.append(f"{r['file']}: {r['sched']}")
    print("scheduling: " + "; ".join(sched_note))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
