"""Entry point of the ``esorl`` command (``python -m esorl_cli`` too).

The command runs its compiled solves through JAX's persistent compile cache, which does not store
an executable with host callbacks; equinox's runtime checks (``error_if``) are such callbacks
unless equinox runs them in its NaN mode. equinox reads its documented switch, the environment
variable ``EQX_ON_ERROR``, once when it is imported, so this module sets ``EQX_ON_ERROR=nan``
(unless the user set it: their value wins) before it imports esorl, and with it equinox. The
library itself (``import esorl``) changes no such setting. The solves report failures through
their status either way (``throw=False``) and give the same numbers in every mode.
"""

import os


def main() -> None:
    """The ``esorl`` command: :func:`esorl._cli.app.main` with equinox's NaN checks."""
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    from esorl._cli.app import main as app_main

    app_main()
