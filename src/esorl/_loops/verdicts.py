"""Verdicts as data: the kinds of failure of a run, and the rules that find them, once each.

A run's outcome is a tuple of :class:`Failure` records, each of one :class:`Kind` (an
enumeration, as diffrax's ``RESULTS``) with the time and the value that decided it; the status
text (``"ok"`` or the failures' words joined by ``"; "``, :func:`status_text`) is made from
them only for output, and ``summary.json`` carries them as ``failures: [{kind, t, value, ...}]``
(:meth:`Failure.as_dict`).

The rules here work on NumPy or ``jax.numpy`` arrays (``xp``), with any leading axes (a run's
saved samples, a batch's members), so the single run (:func:`esorl._loops.status.assess`), the
block of clean members (:func:`esorl._loops.status.clean_verdicts`) and the reductions inside a
summary batch's solve (:mod:`esorl._studies.batch`) call the same function:

- :func:`set_violation`, :func:`outside_set`: x outside the box X (or not finite);
- :func:`model_violations`: g0 = 0, the plant's g zero or of the other sign, f0 or g0 beyond
  M_f, M_g (or not finite);
- :func:`a4_zero`: Σ μ_i μ_iᵀ singular to rounding (A4, eq. (30));
- :func:`innovation_exceeds`: the observer's innovation y - x̂_1 beyond the bound the ESO
  theory allows (:func:`esorl._core.observer_bounds.innovation_bound`);
- :func:`swing_rate`, :func:`rate_exceeds`: x̂_{n+1} changing faster, on the mean over a window,
  than a total uncertainty within M_{n+1} can make it (:func:`esorl._core.observer_bounds.
  rate_bound`).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

#: The last part of a run (fraction of its saved time span) in which the state must be inside X,
#: as at the end, to count as back in X after an excursion (and the observer within its bound).
TAIL = 0.1

#: λmin(Σ μ_i μ_iᵀ) <= A4_REL_TOL · λmax counts as A4 = 0 (eq. (30)): singular to rounding.
A4_REL_TOL = 1e-12


class Kind(enum.Enum):
    """The kinds of failure of a run; the value is the words a status starts with."""

    DIVERGED = "diverged"
    SOLVER_STOPPED = "solver stopped"
    PLANT_SOLVER_STOPPED = "plant solver stopped"
    PLANT_SOLVER_FAILED = "plant solver failed"
    LEFT_X = "left X"
    GREW = "x grew without bound"
    OBSERVER_LOST = "observer lost"
    RINGING = "the loop rings"
    POLICY_NOT_STABILISING = "learned policy not stabilising"
    NO_CONTROL_AUTHORITY = "no control authority"
    A4_FAILS = "A4 fails"


@dataclass(frozen=True)
class Failure:
    """One failure of a run: its kind, when (``t``, s) and the value that decided it.

    ``text`` is the status words of this failure (what :func:`status_text` joins); ``data`` the
    other numbers, for ``summary.json``'s ``failures`` list (:meth:`as_dict`).
    """

    kind: Kind
    text: str
    t: float | None = None
    value: float | None = None
    data: Mapping[str, Any] = field(default_factory=dict)
    #: (head, cause) of a solver's stop, where a cause found later is put in between
    parts: tuple[str, ...] = field(default=(), compare=False, repr=False)

    def with_cause(self, cause: str) -> Failure:
        """The failure with ``cause`` (why the solve stopped) named before its own words:
        ``"head: cause, so tail"``."""
        if len(self.parts) == 2:
            head, tail = self.parts
            text = f"{head}: {cause}, so {tail}"
        else:
            text = f"{self.text}: {cause}"
        return replace(self, text=text, data={**self.data, "cause": cause})

    def as_dict(self) -> dict[str, Any]:
        """``{"kind": ..., "t": ..., "value": ..., **data}`` (strict JSON after ``strict_json``)."""
        return {"kind": self.kind.name.lower(), "t": self.t, "value": self.value, **self.data}


#: The words of a sampled loop's stops of its plant solver (a state that left X is named first).
PLANT_STOPS = (Kind.PLANT_SOLVER_STOPPED.value, Kind.PLANT_SOLVER_FAILED.value)


def status_text(failures: Iterable[Failure]) -> str:
    """``"ok"`` or the failures' words joined by ``"; "`` (the status of a run)."""
    return "; ".join(f.text for f in failures) or "ok"


def failure_kinds(failures: Iterable[Failure]) -> str:
    """The kinds, without times and values (``"left X; diverged"``; ``"ok"`` for none)."""
    return "; ".join(f.kind.value for f in failures) or "ok"


def kind_of_text(part: str) -> str:
    """The kind a status part starts with (a status read back from an old table), else the part."""
    if part == "ok":
        return "ok"
    for kind in Kind:
        if part.startswith(kind.value):
            return kind.value
    return part


# --- the rules, on NumPy or jax.numpy arrays ------------------------------------------------------
def box_widths(box: Any, xp: Any = np) -> Any:
    """hi - lo of each side of X, 1 where a side has no width (the scale of a violation)."""
    w = box[:, 1] - box[:, 0]
    return xp.where(w > 0, w, 1.0)


def set_violation(x: Any, box: Any, xp: Any = np) -> Any:
    """By how much each x_j is outside [lo_j, hi_j], relative to the width (> 0 outside),
    shape of ``x`` (..., n)."""
    return xp.maximum(box[:, 0] - x, x - box[:, 1]) / box_widths(box, xp)


def outside_set(x: Any, box: Any, xp: Any = np) -> Any:
    """x outside X or not finite, per sample (the last axis of ``x`` is the state)."""
    return xp.any(set_violation(x, box, xp) > 0, axis=-1) | ~xp.all(xp.isfinite(x), axis=-1)


def model_violations(g: Any, f0: Any, g0: Any, Mf: Any, Mg: Any, xp: Any = np) -> tuple[Any, ...]:
    """The model checks per sample, as boolean masks: g0 = 0; the plant's g zero or of the other
    sign than g0 (g0 != 0); |f0| > M_f or f0 not finite; |g0| > M_g or g0 not finite."""
    zero_g0 = xp.isfinite(g0) & (g0 == 0.0)
    wrong = xp.isfinite(g) & xp.isfinite(g0) & (g * g0 <= 0.0) & ~zero_g0
    over_f0 = ~xp.isfinite(f0) | (xp.abs(f0) > Mf)
    over_g0 = ~xp.isfinite(g0) | (xp.abs(g0) > Mg)
    return zero_g0, wrong, over_f0, over_g0


def a4_zero(eig: Any, xp: Any = np) -> Any:
    """A4 (eq. (30)) is zero: from the ascending eigenvalues of Σ μ_i μ_iᵀ (..., l), λmax <= 0 or
    λmin <= :data:`A4_REL_TOL` · λmax (False where an eigenvalue is not finite: not judged)."""
    lo, hi = eig[..., 0], eig[..., -1]
    finite = xp.all(xp.isfinite(eig), axis=-1)
    return finite & ~((hi > 0.0) & (lo > A4_REL_TOL * hi))


def innovation_exceeds(nu: Any, bound: Any, xp: Any = np) -> Any:
    """|y - x̂_1| above the bound of the ESO theory, or not finite, per sample (``bound``
    broadcast against ``nu``; an infinite bound: never)."""
    return ~(xp.abs(nu) <= bound)


def swing_rate(t: Any, v: Any, xp: Any = np) -> Any:
    """The mean rate of change of ``v`` over the saved times ``t`` (last axis): its total
    variation Σ|v_{k+1} - v_k| over t[-1] - t[0] (not finite where ``v`` is not). The samples'
    variation is at most the signal's, so it never exceeds the signal's largest rate."""
    span = t[..., -1] - t[..., 0]
    tv = xp.sum(xp.abs(xp.diff(v, axis=-1)), axis=-1)
    return tv / xp.where(span > 0, span, 1.0)


def rate_exceeds(rate: Any, bound: Any) -> Any:
    """A mean rate of x̂_{n+1} above :func:`~esorl._core.observer_bounds.rate_bound`, or not
    finite (an infinite bound: never; Python floats give a bool)."""
    within = rate <= bound
    return (not within) if isinstance(within, bool) else ~within
