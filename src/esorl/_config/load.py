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


def read_config(source: str | Path | dict[str, Any]) -> tuple[dict[str, Any], Path | None]:
    """The parsed TOML of ``source`` (a copy when a dict is given) and its path, if any."""
    if isinstance(source, dict):
        return copy.deepcopy(source), None
    path = Path(source)
    if not path.is_file():
        raise ConfigError(f"experiment file: got '{path}'; expected an existing TOML file")
    try:
        return tomllib.loads(path.read_text()), path
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"experiment file '{path}': not valid TOML ({err})") from err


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
