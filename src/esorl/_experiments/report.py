"""The lines of ``esorl check``'s report (:class:`Check`) and the samples of X it uses."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

Level = Literal["pass", "fail", "warn", "info"]
LEVELS: tuple[str, ...] = ("pass", "fail", "warn", "info")


@dataclass
class Check:
    """One line of the report: what was checked, the value found, the requirement, the verdict.

    Attributes
    ----------
    ok : bool
        Whether the requirement holds.
    level : {"pass", "fail", "warn", "info"}
        How to read the line: ``"fail"`` the run cannot be trusted (a hypothesis of Theorem 1
        that can be checked is violated), ``"warn"`` a sufficient condition or a diagnostic that
        does not hold, which does not predict a failure by itself, ``"info"`` numbers only.
        Default: ``"pass"`` if ``ok`` else ``"fail"``.
    """

    name: str
    value: str
    requirement: str
    ok: bool
    note: str = ""
    level: Level | None = None

    def __post_init__(self) -> None:
        if self.level is None:
            self.level = "pass" if self.ok else "fail"
        if self.level not in LEVELS:
            raise ValueError(f"Check.level: got {self.level!r}; expected one of {LEVELS}")

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "value": self.value,
            "requirement": self.requirement,
            "ok": self.ok,
            "level": self.level,
            "note": self.note,
        }


def sample_box(box: np.ndarray, max_points: int = 20000, max_per_axis: int = 41) -> np.ndarray:
    """A uniform grid over the box with at most ``max_points`` points (endpoints included)."""
    n = box.shape[0]
    a = int(max(2, min(max_per_axis, np.floor(max_points ** (1.0 / n)))))
    axes = [np.linspace(lo, hi, a) for lo, hi in box]
    return np.array(list(itertools.product(*axes)))


def fmt(v: float) -> str:
    """A number for a report line (4 significant digits)."""
    return f"{v:.4g}"
