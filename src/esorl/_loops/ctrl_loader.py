"""Load and step an exported esorl controller with ctypes (no esorl, no NumPy needed).

``esorl export FILE --out DIR --target c`` writes esorl_ctrl.c, esorl_ctrl.h and this file to
DIR. Build the shared library and step it::

    from esorl_ctrl import build, EsorlController
    ctrl = EsorlController(build("DIR"))     # cc -O2 -shared -fPIC -std=c99 esorl_ctrl.c -lm
    u = ctrl.step(y, 1e-3)                   # one sample: y_k, the coming sample's length (s)

``step`` raises :class:`StepError` (a ValueError, with ``.status``) when the C step refused the
input (a non-finite y, dt outside (0, dt_max], an infinite u_applied, a step that would leave the
state non-finite); the controller's state is then unchanged (see esorl_ctrl.h).
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

#: ``c->status`` codes of esorl_ctrl.h.
STATUS = {
    1: "y is not a finite number",
    2: "dt is not in (0, dt_max]",
    3: "u_applied is infinite (None or NAN means: the u this controller returned)",
    4: "the step would leave the controller state non-finite",
}
#: The extra doubles after the state vector in get_state/set_state: active, u, t_gamma, h_prev, t.
EXTRA = 5


class StepError(ValueError):
    """The C step refused its input (``status``: the code of esorl_ctrl.h); nothing changed."""

    def __init__(self, status: int, y: float, dt: float):
        self.status = status
        super().__init__(f"esorl_ctrl_step(y={y!r}, dt={dt!r}): {STATUS.get(status, status)}")


def compiler() -> str | None:
    """The C compiler: $CC, else cc, gcc or clang on the PATH (None when there is none)."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc) or None
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return found
    return None


FLAGS = ("-O2", "-std=c99", "-shared", "-fPIC", "-fno-fast-math")


def build(directory: str | os.PathLike[str] = ".", output: str | None = None,
          cc: str | None = None) -> Path:  # fmt: skip
    """Compile ``directory/esorl_ctrl.c`` into a shared library (returns its path)."""
    d = Path(directory)
    cc = cc or compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC, or install cc/gcc/clang)")
    ext = ".dylib" if sys.platform == "darwin" else ".so"
    lib = Path(output) if output else d / f"libesorl_ctrl{ext}"
    cmd = [cc, *FLAGS, "-o", str(lib), str(d / "esorl_ctrl.c"), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return lib


class EsorlController:
    """One controller (its own esorl_ctrl_t) of a compiled esorl_ctrl library."""

    def __init__(self, library: str | os.PathLike[str]):
        lib = ctypes.CDLL(str(library))
        lib.esorl_ctrl_sizeof.restype = ctypes.c_size_t
        lib.esorl_ctrl_nstate.restype = ctypes.c_int
        lib.esorl_ctrl_init.argtypes = [ctypes.c_void_p]
        lib.esorl_ctrl_init.restype = None
        lib.esorl_ctrl_step.argtypes = [ctypes.c_void_p] + [ctypes.c_double] * 3
        lib.esorl_ctrl_step.restype = ctypes.c_double
        lib.esorl_ctrl_get_state.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.esorl_ctrl_get_state.restype = None
        lib.esorl_ctrl_set_state.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.esorl_ctrl_set_state.restype = None
        self.lib = lib
        self.nstate = int(lib.esorl_ctrl_nstate())
        self._buf = ctypes.create_string_buffer(int(lib.esorl_ctrl_sizeof()))
        self._ptr = ctypes.addressof(self._buf)
        self._status = ctypes.c_int.from_buffer(self._buf)  # the struct's first member
        self._vec = (ctypes.c_double * (self.nstate + EXTRA))()
        # c->t and c->s read in place (no call, no copy): t_view.value, xhat_view[i]
        for name in ("esorl_ctrl_offset_t", "esorl_ctrl_offset_s"):
            getattr(lib, name).restype = ctypes.c_size_t
        self.t_view = ctypes.c_double.from_buffer(self._buf, int(lib.esorl_ctrl_offset_t()))
        self.xhat_view = (ctypes.c_double * self.nstate).from_buffer(
            self._buf, int(lib.esorl_ctrl_offset_s())
        )
        self._raw_step = lib.esorl_ctrl_step
        self.reset()

    def reset(self) -> None:
        """Back to the exported initial state (esorl_ctrl_init)."""
        self.lib.esorl_ctrl_init(self._ptr)

    def step(self, y: float, dt: float, u_applied: float | None = None) -> float:
        """One sample: returns the applied u (raises :class:`StepError`, state unchanged)."""
        ua = math.nan if u_applied is None else u_applied
        u = self._raw_step(self._ptr, y, dt, ua)
        if self._status.value:
            raise StepError(self._status.value, y, dt)
        return u

    @property
    def status(self) -> int:
        """The status of the last step (0: ok; :data:`STATUS`)."""
        return int(self._status.value)

    def get_state(self) -> list[float]:
        """The state vector (x̂, Θv, Θc, Γ row-major, α), then active, u, t_gamma, h_prev, t."""
        self.lib.esorl_ctrl_get_state(self._ptr, ctypes.addressof(self._vec))
        return list(self._vec)

    def set_state(self, values: list[float]) -> None:
        """Set what :meth:`get_state` returns (forgets the previous sample)."""
        if len(values) != self.nstate + EXTRA:
            raise ValueError(f"set_state: got {len(values)} values; expected {self.nstate + EXTRA}")
        self._vec[:] = [float(v) for v in values]
        self.lib.esorl_ctrl_set_state(self._ptr, ctypes.addressof(self._vec))
