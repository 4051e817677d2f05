"""Reading an experiment: TOML file (or dict) → :class:`~esorl.Experiment`, with the remedy."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._config import remedy
from esorl._config.experiment import Experiment, build

#: At most this nesting depth of tables and arrays in an experiment (the schema's deepest is 3:
#: ``[learning] grid.points`` or a list of lists of numbers). Deeper data is refused before
#: anything recursive (TOML's parser, a copy, a digest) touches it.
MAX_NESTING = 32
#: At most this many bytes in an experiment file (the largest example is a few kB).
MAX_FILE_BYTES = 16 * 2**20


def read_config(source: str | Path | dict[str, Any]) -> tuple[dict[str, Any], Path | None]:
    """The parsed TOML of ``source`` (a copy when a dict is given) and its path, if any.

    The file must be UTF-8 (TOML's encoding; a byte that is not is named with its offset), at most
    :data:`MAX_FILE_BYTES` long and nested at most :data:`MAX_NESTING` deep.
    """
    if isinstance(source, dict):
        check_nesting(source, "experiment")
        return copy.deepcopy(source), None
    path = Path(source)
    if not path.is_file():
        raise ConfigError(f"experiment file: got '{path}'; expected an existing TOML file")
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(
                f"experiment file '{path}': {size} bytes; expected at most {MAX_FILE_BYTES}"
            )
        with path.open("rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ConfigError(
            f"experiment file '{path}': cannot be read ({err.strerror or err})"
        ) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise ConfigError(
            f"experiment file '{path}': byte {err.start} (line {line}) is "
            f"{data[err.start : err.start + 1]!r}, not UTF-8; expected a UTF-8 text file (TOML)"
        ) from None
    _check_brackets(text, path)
    try:
        cfg = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"experiment file '{path}': not valid TOML ({err})") from None
    except RecursionError:  # guarded by _check_brackets; this is the parser's own limit
        raise ConfigError(
            f"experiment file '{path}': nested too deep for TOML's parser; expected at most "
            f"{MAX_NESTING} levels of arrays and inline tables"
        ) from None
    check_nesting(cfg, f"experiment file '{path}'")
    return cfg, path


def _check_brackets(text: str, path: Path) -> None:
    """Refuse text whose arrays and inline tables open more than :data:`MAX_NESTING` levels deep
    (an upper bound of the TOML nesting: brackets inside strings and comments count too, which
    no valid experiment comes near), before TOML's recursive parser sees it."""
    depth = top = 0
    for i, ch in enumerate(text):
        if ch in "[{":
            depth += 1
            if depth > top:
                top = depth
                if top > MAX_NESTING + 2:  # [[table]] headers and a string's brackets: slack
                    line = text.count("\n", 0, i) + 1
                    raise ConfigError(
                        f"experiment file '{path}': line {line}, character {i}: arrays or tables "
                        f"nested more than {MAX_NESTING} deep; expected at most {MAX_NESTING}"
                    )
        elif ch in "]}":
            depth = max(0, depth - 1)


def check_nesting(cfg: Any, where: str) -> None:
    """Raise a ConfigError for data nested more than :data:`MAX_NESTING` deep (iteratively)."""
    stack: list[tuple[Any, int, str]] = [(cfg, 0, "")]
    while stack:
        value, depth, key = stack.pop()
        if depth > MAX_NESTING:
            raise ConfigError(
                f"{where}: '{key[:120]}' is nested {depth} deep; expected at most "
                f"{MAX_NESTING} levels of tables and arrays"
            )
        if isinstance(value, dict):
            stack.extend((v, depth + 1, f"{key}.{k}" if key else str(k)) for k, v in value.items())
        elif isinstance(value, list | tuple):
            stack.extend((v, depth + 1, f"{key}[{i}]") for i, v in enumerate(value))


def load_experiment(source: str | Path | dict[str, Any]) -> Experiment:
    """Read, validate and build an experiment from a TOML file (or an already-parsed dict).

    With ``[learning] precondition = true`` the remedy (:mod:`esorl._config.remedy`) rewrites the
    configuration in two pure steps, each built and checked like the user's file; the record's
    ``remedy`` says what it did, and :func:`esorl.run` maps results back to the original basis.

    Raises
    ------
    ConfigError
        Naming the table, the key, the value received and what was expected.
    """
    cfg, path = read_config(source)
    learning = cfg.get("learning")
    if not (isinstance(learning, dict) and "precondition" in learning):
        return build(cfg, path)
    flag = learning.pop("precondition")
    if not isinstance(flag, bool):
        raise V.fail("[learning] precondition", flag, "true or false")
    if not flag:
        return build(cfg, path)
    original = build(copy.deepcopy(cfg), path)
    scale = remedy.basis_scale(original.controller.learner)
    mid_cfg = remedy.rescaled_config(cfg, original, scale)
    mid = build(copy.deepcopy(mid_cfg), path)
    out_cfg, info = remedy.tuned_config(mid_cfg, mid, scale)
    exp = build(out_cfg, path)
    exp.remedy = info
    return exp
