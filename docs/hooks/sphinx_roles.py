"""Sphinx cross-reference roles in the API pages, rendered as code (an MkDocs hook).

esorl's numpydoc docstrings cite other objects with Sphinx's roles (``:func:`esorl.run```,
``:class:`~esorl.SolverOptions```), which mkdocstrings passes through as text: ":func:" followed
by the name in code. :func:`on_page_content` drops the role and, as Sphinx does for a leading
``~``, shows only the last component of the name.
"""

from __future__ import annotations

import re
from typing import Any

ROLE = re.compile(r":(?:func|class|meth|mod|data|attr|exc|obj|ref):(<code>)")
TILDE = re.compile(r"<code>~((?:[\w]+\.)*)(\w+)</code>")


def on_page_content(html: str, page: Any, config: Any, files: Any) -> str:
    """MkDocs hook: ``:role:<code>~a.b.c</code>`` becomes ``<code>c</code>``."""
    html = ROLE.sub(r"\1", html)
    return TILDE.sub(r"<code>\2</code>", html)
