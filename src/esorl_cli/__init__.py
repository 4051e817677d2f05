"""Entry point of the ``esorl`` command (``python -m esorl_cli`` too).

The command runs its compiled solves through JAX's persistent compile cache, which does not store
an executable with host callbacks; equinox's runtime checks (``error_if``) are such callbacks
unless equinox runs them in its NaN mode. equinox reads its documented switch, the environment
variable ``EQX_ON_ERROR``, once when it is imported, so this module sets ``EQX_ON_ERROR=nan``
(unless the user set it: their value wins) before it imports esorl, and with it equinox. The
library itself (``import esorl``) changes no such setting. The solves report failures through
their status either way (``throw=False``) and give the same numbers in every mode.
"""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

#: ``esorl run``'s figure helper, started before esorl is imported (:func:`main`); the run takes
#: it (:func:`esorl._loops.figure_helper.start`).
figure_helper: "subprocess.Popen[bytes] | None" = None


def main() -> None:
    """The ``esorl`` command: :func:`esorl._cli.app.main` with equinox's NaN checks."""
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    start_figure_helper(sys.argv[1:])
    from esorl._cli.app import main as app_main

    app_main()


def start_figure_helper(args: list[str]) -> None:
    """For ``esorl run`` with figures: start the process that draws them
    (:func:`esorl._loops.figure_helper.spawn`) now, so that its imports (matplotlib) run on the
    other core while this process imports esorl and JAX (about 1 s). The helper's module is
    loaded from its file, without importing esorl's package; when no core is free
    (``ESORL_FIGURE_HELPER`` decides otherwise) none is started."""
    global figure_helper
    if args[:1] != ["run"] or {"--no-figures", "--help", "-h"} & set(args):
        return
    spec = importlib.util.find_spec("esorl")  # finds the package, does not import it
    if spec is None or not spec.submodule_search_locations:
        return
    path = Path(list(spec.submodule_search_locations)[0]) / "_loops" / "figure_helper.py"
    boot = importlib.util.spec_from_file_location("esorl_cli._figure_boot", path)
    if boot is None or boot.loader is None:
        return
    module = importlib.util.module_from_spec(boot)
    boot.loader.exec_module(module)
    figure_helper = module.spawn()
