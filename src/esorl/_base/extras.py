"""The optional parts of esorl (``pip install 'esorl[...]'``), checked before the work that needs
them.

:func:`require` imports the modules of an extra and raises :class:`~esorl.MissingExtraError`
naming the extra, the modules that are missing and the ``pip install`` line, so that a command
refuses at once (exit 2) instead of failing with a ``ModuleNotFoundError`` after its runs.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from esorl._base.errors import MissingExtraError

#: Each extra of pyproject.toml and the modules it provides (import names).
EXTRAS: dict[str, tuple[str, ...]] = {
    "table": ("pandas",),  # pyarrow (also in the extra) only adds sweep.parquet
    "mpc": ("do_mpc", "casadi"),
    "rl": ("rejax", "gymnax"),
    "ray": ("ray",),
    "gym": ("gymnasium",),
    "control": ("control",),
}


def install_line(extra: str) -> str:
    """``pip install 'esorl[extra]'``."""
    return f"pip install 'esorl[{extra}]'"


def require(extra: str, what: str) -> list[ModuleType]:
    """The modules of ``extra``, imported; :class:`~esorl.MissingExtraError` if one is missing.

    Parameters
    ----------
    extra : str
        A key of :data:`EXTRAS` (``"table"``, ``"mpc"``, ``"rl"``, ...).
    what : str
        What needs it, for the message (``"esorl sweep"``, ``"--peers rl"``).
    """
    modules, missing = [], []
    for name in EXTRAS[extra]:
        try:
            modules.append(importlib.import_module(name))
        except ImportError as err:
            if not isinstance(err, ModuleNotFoundError):
                why = str(err)
            elif err.name in (None, name):
                why = "not installed"
            else:
                why = f"it needs {err.name}, which is not installed"
            missing.append(f"{name}: {why}")
    if missing:
        raise MissingExtraError(
            f"{what} needs the optional part '{extra}' ({'; '.join(missing)}); "
            f"install it with: {install_line(extra)}"
        )
    return modules
