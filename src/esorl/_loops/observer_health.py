"""The observer's health, from what a real controller has: the innovation y - x̂_1 and x̂_{n+1}.

The ESO theory bounds the innovation of an observer that tracks the state and the total
uncertainty (:func:`esorl._core.observer_bounds.innovation_bound`, derived in
``docs/observer-health.md``): ``|y - x̂_1| <= 2 ε^n ‖f‖_1 M_{n+1}`` (+ the measurement error's
share) once the start-up transient has decayed (:func:`~esorl._core.observer_bounds.
peaking_time`). The rules, as the set X's (:mod:`esorl._loops.status`):

- **failure** (``Kind.OBSERVER_LOST``): the innovation is above the bound at a saved time of the
  last :data:`~esorl._loops.verdicts.TAIL` (10 %) of the run, or x̂_{n+1} is beyond
  2 M_{n+1} there: the observer has lost the state or the total uncertainty, and the control
  u = û0 - x̄_{n+1}/g0 (eq. (27)) cancels a wrong value. The time is the start of the sustained
  violation (no gap longer than a quarter of the tail, or two saved samples, between violations
  from then on);
- **warning**: the innovation was above the bound after the start-up peaking but is within it
  over the last 10 % (a transient the observer recovered from);
- nothing during the start-up peaking (t <= the peaking time);
- **failure** (``Kind.RINGING``, :func:`ringing`): x̂_{n+1} changes faster, on the mean over the
  last 10 %, than any total uncertainty within M_{n+1} can make it
  (:func:`~esorl._core.observer_bounds.rate_bound`: |dx̂_{n+1}/dt| <= l_{n+1} ‖f‖_1 M_{n+1}/ε,
  twice that, plus :func:`~esorl._core.observer_bounds.noise_rate` with a noisy y): the loop
  rings through the cancellation -x̄_{n+1}/g0 of eq. (27); a fast window that dies out is a
  warning.

With measurement noise only the innovation is judged (its bound includes the noise's share):
x̂_{n+1} carries the noise amplified by s^n/p(εs), the ESO's n-fold differentiation of y, which
the output bound M_{n+1} of eq. (28) is there to cut.

Without M_{n+1} (no bound on the total uncertainty) the bound is infinite and nothing is judged.
The rule is :func:`esorl._loops.verdicts.innovation_exceeds` (NumPy or jax.numpy arrays).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from esorl._core.observer_bounds import (
    INNOVATION_MARGIN,
    innovation_bound,
    noise_rate,
    peaking_time,
    rate_bound,
)
from esorl._loops.verdicts import TAIL, Failure, Kind, innovation_exceeds, rate_exceeds, swing_rate


def xhat_ext_exceeds(xhat_ext: Any, M_ext: Any, xp: Any = np) -> Any:
    """x̂_{n+1} beyond 2 M_{n+1} (or not finite), per sample: the estimate of the total
    uncertainty far outside the bound the total uncertainty has (eq. (28))."""
    return ~(xp.abs(xhat_ext) <= INNOVATION_MARGIN * M_ext)


#: The start-up peaking lasts until the transient's envelope stays below this fraction of the
#: bound (then the forced part, up to the bound itself, dominates).
PEAKING_FRACTION = 0.05


@dataclass(frozen=True)
class ObserverLimits:
    """The innovation bound and the end of the start-up peaking for one ESO and start."""

    bound: float
    t_peak: float  # the innovation's start-up transient is below 5 % of the bound from then on
    M_ext: float
    t_peak_ext: float = 0.0  # x̂_{n+1}'s (its error below M_{n+1}) from then on (inf: noisy y)
    rate: float = math.inf  # the largest mean rate of x̂_{n+1} (rate_bound (+ noise_rate); inf)
    t_peak_rate: float = math.nan  # x̂_{n+1}'s peaking time for its rate (nan: t_peak_ext)
    rate_noise: float = 0.0  # the noise's share of ``rate`` (noise_rate)

    @property
    def t_rate(self) -> float:
        """From when x̂_{n+1}'s rate is judged: its own peaking time, noisy y or not."""
        return self.t_peak_ext if math.isnan(self.t_peak_rate) else self.t_peak_rate


@functools.lru_cache(maxsize=256)
def _limits(
    L: tuple[float, ...], eps: float, M_ext: float, e0: tuple[float, ...], meas: float,
    noisy: bool, nrate: float = 0.0,
) -> ObserverLimits:  # fmt: skip
    bound = innovation_bound(L, eps, M_ext, measurement=meas)
    if not math.isfinite(bound):
        return ObserverLimits(bound, 0.0, M_ext)
    # with measurement noise x̂_{n+1} carries it amplified by s^n/p(εs) (the ESO differentiates
    # y n times): its bound is not judged, the innovation's (with the noise's share) is
    t_rate = peaking_time(L, eps, e0, M_ext, row=len(L) - 1)
    t_ext = math.inf if noisy else t_rate
    # its rate: with noise, the bound plus the noise's share (noise_rate; none given: not judged)
    rate = math.inf if noisy and not nrate > 0 else rate_bound(L, eps, M_ext) + float(nrate)
    t_peak = peaking_time(L, eps, e0, PEAKING_FRACTION * bound)
    share = float(nrate) if noisy and math.isfinite(rate) else 0.0
    return ObserverLimits(bound, t_peak, M_ext, t_ext, rate, t_rate, share)


def observer_limits(
    eso: Any, box: Any, xhat0: Any, measurement: float = 0.0, noisy: bool = False,
    noise_rate: float = 0.0,
) -> ObserverLimits:  # fmt: skip
    """:class:`ObserverLimits` of ``eso`` (L, ε, M) started from ``xhat0``: the initial errors
    are bounded by sup_X |x_i| + |x̂_i(0)| and M_{n+1} + |x̂_{n+1}(0)| (without X: |x̂_i(0)|);
    ``measurement``: a bound on the measurement error (noise, hold); ``noisy``: y carries
    measurement noise (x̂_{n+1}'s bound is then not judged, its rate only with ``noise_rate``,
    the noise's share of it, :func:`~esorl._core.observer_bounds.noise_rate`)."""
    L = tuple(float(v) for v in np.asarray(eso.L, dtype=float).reshape(-1))
    M = np.asarray(eso.M, dtype=float).reshape(-1)
    xh0 = np.abs(np.asarray(xhat0, dtype=float).reshape(-1))
    sup = np.abs(np.asarray(box, dtype=float)).max(axis=1) if box is not None else xh0[:-1] * 0
    e0 = np.concatenate([sup + xh0[:-1], [M[-1] + xh0[-1]]])
    e0 = np.where(np.isfinite(e0), e0, 0.0)
    return _limits(L, float(eso.eps), float(M[-1]), tuple(e0.tolist()), float(measurement),
                   bool(noisy), float(noise_rate))  # fmt: skip


@dataclass(frozen=True)
class ObserverHealth:
    """The verdict on the observer of one run (:func:`observer_health`)."""

    failure: Failure | None
    warning: str | None
    innovation_max_tail: float | None  # max |y - x̂_1| over the last TAIL of the run
    limits: ObserverLimits


def _start_of_sustained(t: np.ndarray, bad: np.ndarray, gap: float) -> int:
    """Index of the first violation after which no two violations are more than ``gap`` apart
    and the last one is within ``gap`` of the end."""
    idx = np.nonzero(bad)[0]
    if idx.size == 0:
        return -1
    jumps = np.nonzero(np.diff(t[idx]) > gap)[0]
    return int(idx[jumps[-1] + 1]) if jumps.size else int(idx[0])


def observer_health(t: Any, nu: Any, xhat_ext: Any, limits: ObserverLimits) -> ObserverHealth:
    """Judge the saved innovation ``nu`` = y - x̂_1 and ``xhat_ext`` = x̂_{n+1} (module notes)."""
    t = np.asarray(t, dtype=float).reshape(-1)
    nu = np.asarray(nu, dtype=float).reshape(-1)
    xe = np.asarray(xhat_ext, dtype=float).reshape(-1)
    b = limits.bound
    if not math.isfinite(b) or t.size < 2:
        return ObserverHealth(None, None, None, limits)
    span = t[-1] - t[0]
    tail = t >= t[0] + (1.0 - TAIL) * span
    after = t > t[0] + limits.t_peak
    with np.errstate(invalid="ignore"):
        bad = innovation_exceeds(nu, b) & after
        big = xhat_ext_exceeds(xe, limits.M_ext) & (t > t[0] + limits.t_peak_ext)
    a = np.abs(nu[tail])
    nmax = float(np.where(np.isfinite(a), a, np.inf).max()) if a.size else None
    if (bad & tail).any() or (big & tail).any():
        gap = max(0.25 * TAIL * span, 2.0 * float(np.median(np.diff(t))))  # two saved samples
        k = _start_of_sustained(t, bad | big, gap)
        kt = int(np.argmax(np.where(tail, np.where(np.isfinite(nu), np.abs(nu), np.inf), -1.0)))
        xmax = float(np.abs(xe[tail]).max())
        m = limits.M_ext
        if (bad & tail).any():
            text = (
                f"observer lost track at t = {t[k]:.4g} s: |y - x̂1| = {abs(nu[kt]):.3g} at t = "
                f"{t[kt]:.4g} s against a bound of {b:.3g} (2 ε^n ‖f‖_1 M_{{n+1}}, "
                f"docs/observer-health.md), |x̂_{{n+1}}| up to {xmax:.3g} (M_{{n+1}} = {m:g}) "
                f"over the last {TAIL:.0%} of the run"
            )
        else:
            text = (
                f"observer lost the total uncertainty at t = {t[k]:.4g} s: |x̂_{{n+1}}| up to "
                f"{xmax:.3g} over the last {TAIL:.0%} of the run, beyond 2 M_{{n+1}} = "
                f"{INNOVATION_MARGIN * m:g} (the total uncertainty exceeds its bound M_{{n+1}}, so "
                f"x̄_{{n+1}} cannot cancel it, eq. (27)-(28); |y - x̂1| = {abs(nu[kt]):.3g} "
                f"against a bound of {b:.3g})"
            )
        data = {"bound": b, "t_worst": float(t[kt]), "xhat_ext_absmax_tail": xmax, "M_ext": m}
        return ObserverHealth(
            Failure(Kind.OBSERVER_LOST, text, float(t[k]), abs(float(nu[kt])), data),
            None, nmax, limits,
        )  # fmt: skip
    ring = ringing(t, xe, limits, tail)
    if ring.failure is not None:
        return ObserverHealth(ring.failure, None, nmax, limits)
    warning = ring.warning
    if bad.any():
        k = int(np.argmax(np.where(bad, np.abs(nu), -1.0)))
        first = int(np.argmax(bad))
        last = int(np.nonzero(bad)[0][-1])
        warning = (
            f"the observer's innovation |y - x̂1| exceeded its bound {b:.3g} during t = "
            f"{t[first]:.4g}-{t[last]:.4g} s (up to {abs(nu[k]):.3g} at t = {t[k]:.4g} s; "
            f"the start-up peaking ends at t = {t[0] + limits.t_peak:.3g} s) and is within it "
            f"over the last {TAIL:.0%} of the run"
        )
    return ObserverHealth(None, warning, nmax, limits)


def _share(limits: ObserverLimits) -> str:
    """The noise's share of the rate bound, for the status words ("" without noise)."""
    return f" + {limits.rate_noise:.3g}/s of measurement noise" if limits.rate_noise > 0 else ""


class Ringing(NamedTuple):
    """The verdict of :func:`ringing`: a failure (sustained over the last 10 %), or a warning."""

    failure: Failure | None
    warning: str | None


def window_rates(t: np.ndarray, xe: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """The mean rate of x̂_{n+1} (:func:`~esorl._loops.verdicts.swing_rate`) over the window
    (t_i - ``width``, t_i] ending at each saved time, and the window's start (cumulative sums:
    one pass). ``xe``: one series (T,) or one per member (B, T), on the times ``t`` (T,)."""
    with np.errstate(invalid="ignore"):
        steps = np.abs(np.diff(xe, axis=-1))
    steps = np.where(np.isfinite(steps), steps, np.inf)
    zero = np.zeros(steps.shape[:-1] + (1,))
    cum = np.concatenate([zero, np.cumsum(steps, axis=-1)], axis=-1)
    j = np.searchsorted(t, t - width, side="left")
    span = t - t[j]
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(span > 0, (cum - cum[..., j]) / np.where(span > 0, span, 1.0), 0.0)
    return rate, t[j]


def ringing(t: np.ndarray, xe: np.ndarray, limits: ObserverLimits, tail: np.ndarray) -> Ringing:
    """The loop rings: x̂_{n+1} (and with it the cancellation -x̄_{n+1}/g0 in u, eq. (27))
    changes faster, on the mean over the last 10 % of the run, than any total uncertainty within
    M_{n+1} can make it (:func:`~esorl._core.observer_bounds.rate_bound`): a failure, dated by
    the first window of a quarter of the tail from which every later one is too fast. Windows
    too fast after x̂_{n+1}'s start-up peaking but not over the last 10 %: a warning."""
    r = limits.rate
    if not math.isfinite(r) or t.size < 3:
        return Ringing(None, None)
    span = t[-1] - t[0]
    rate, start = window_rates(t, xe, 0.25 * TAIL * span)
    with np.errstate(invalid="ignore"):
        fast = rate_exceeds(rate, r) & (start > t[0] + limits.t_rate) & (start < t)
    tail_rate = float(swing_rate(t[tail], xe[tail]))
    swing = float(np.ptp(xe[tail])) if np.isfinite(xe[tail]).all() else math.inf
    if bool(rate_exceeds(tail_rate, r)) and t[tail][0] > t[0] + limits.t_rate:
        gap = max(0.25 * TAIL * span, 2.0 * float(np.median(np.diff(t))))
        k = _start_of_sustained(t, fast, gap)
        t0 = float(start[k]) if k >= 0 else float(t[tail][0])
        text = (
            f"the loop rings from t = {t0:.4g} s: x̂_{{n+1}} changes at a mean rate of "
            f"{tail_rate:.3g}/s over the last {TAIL:.0%} of the run (swing {swing:.3g}), above the "
            f"{r:.3g}/s a total uncertainty within M_{{n+1}} = {limits.M_ext:g} can make it "
            f"(2 l_{{n+1}} ‖f‖_1 M_{{n+1}}/ε{_share(limits)}, docs/observer-health.md): u's "
            f"cancellation -x̄_{{n+1}}/g0 (eq. (27)) oscillates with it"
        )
        data = {"rate_bound": r, "swing_tail": swing, "M_ext": limits.M_ext,
                "rate_noise": limits.rate_noise}  # fmt: skip
        return Ringing(Failure(Kind.RINGING, text, t0, tail_rate, data), None)
    if fast.any():
        k = int(np.argmax(np.where(fast, rate, -1.0)))
        first, last = int(np.argmax(fast)), int(np.nonzero(fast)[0][-1])
        warning = (
            f"x̂_{{n+1}} changed faster than a total uncertainty within M_{{n+1}} can make it "
            f"(mean rate up to {rate[k]:.3g}/s against {r:.3g}/s) during t = "
            f"{start[first]:.4g}-{t[last]:.4g} s, and is within it over the last {TAIL:.0%} of "
            "the run"
        )
        return Ringing(None, warning)
    return Ringing(None, None)


def observer_quiet(t: Any, nu: Any, xhat_ext: Any, limits: list[ObserverLimits]) -> Any:
    """Per member, nothing for :func:`observer_health` to say: no innovation above its bound and
    x̂_{n+1} within 2 M_{n+1} after the start-up peaking (``nu``, ``xhat_ext`` (B, T), ``t``
    (T,), one :class:`ObserverLimits` per member). Such a member's verdict has no observer line."""
    bound = np.array([m.bound for m in limits])
    M_ext = np.array([m.M_ext for m in limits])
    tp = np.array([m.t_peak for m in limits])
    tpe = np.array([m.t_peak_ext for m in limits])
    rb = np.array([m.rate for m in limits])
    tpr = np.array([m.t_rate for m in limits])
    t = np.asarray(t, dtype=float)
    xe = np.asarray(xhat_ext, dtype=float)
    with np.errstate(invalid="ignore"):
        bad = innovation_exceeds(nu, bound[:, None]) & (t[None, :] > t[0] + tp[:, None])
        big = xhat_ext_exceeds(xhat_ext, M_ext[:, None]) & (t[None, :] > t[0] + tpe[:, None])
    quiet = ~np.any((bad | big) & np.isfinite(bound)[:, None], axis=1)
    if t.size >= 3 and np.isfinite(rb).any():  # ringing: no window of x̂_{n+1} too fast
        rate, start = window_rates(t, xe, 0.25 * TAIL * (t[-1] - t[0]))
        with np.errstate(invalid="ignore"):
            fast = rate_exceeds(rate, rb[:, None]) & (start[None, :] > t[0] + tpr[:, None])
        quiet &= ~np.any(fast & (t > start)[None, :] & np.isfinite(rb)[:, None], axis=1)
    return quiet


# --- online: one sample at a time (the Controller) ------------------------------------------------
#: The online rule's windows, in units of the observer's time constant ε: the innovation above its
#: bound for SUSTAIN_EPS·ε with no gap longer than GAP_EPS·ε is a lost observer.
SUSTAIN_EPS = 50.0
GAP_EPS = 12.5


class HealthTrack(NamedTuple):
    """What the online monitor keeps between samples (host floats): the start of the current
    run of violations, the last violation, the worst |y - x̂_1| of the run and when."""

    t_start: float = math.nan
    t_last: float = math.nan
    worst: float = 0.0
    t_worst: float = math.nan


def track_innovation(
    track: HealthTrack, t: float, nu: float, xhat_ext: float, limits: ObserverLimits, eps: float
) -> HealthTrack:
    """The track after one sample at ``t`` with innovation ``nu`` = y_k - x̂_1 and x̂_{n+1}
    (pure; the rule of :func:`observer_health` one sample at a time: nothing during the start-up
    peaking, a run of violations broken by a gap longer than ``GAP_EPS`` ε starts anew)."""
    bad = (t > limits.t_peak and bool(innovation_exceeds(nu, limits.bound))) or (
        t > limits.t_peak_ext and bool(xhat_ext_exceeds(xhat_ext, limits.M_ext))
    )
    if not bad:
        return track
    fresh = not math.isfinite(track.t_last) or t - track.t_last > GAP_EPS * eps
    a = abs(nu) if math.isfinite(nu) else math.inf
    if fresh:
        return HealthTrack(t, t, a, t)
    if a > track.worst:
        return HealthTrack(track.t_start, t, a, t)
    return track._replace(t_last=t)


def tracked_failure(
    track: HealthTrack, t_now: float, limits: ObserverLimits, eps: float
) -> Failure | None:
    """The lost observer of an online track: violations for at least ``SUSTAIN_EPS`` ε, the
    last within ``GAP_EPS`` ε of ``t_now``. None otherwise (a transient at most)."""
    if not math.isfinite(track.t_start):
        return None
    if t_now - track.t_last > GAP_EPS * eps or track.t_last - track.t_start < SUSTAIN_EPS * eps:
        return None
    text = (
        f"observer lost track at t = {track.t_start:.4g} s: |y - x̂1| = {track.worst:.3g} at "
        f"t = {track.t_worst:.4g} s against a bound of {limits.bound:.3g} (2 ε^n ‖f‖_1 "
        f"M_{{n+1}}, docs/observer-health.md)"
    )
    return Failure(Kind.OBSERVER_LOST, text, track.t_start, track.worst,
                   {"bound": limits.bound, "t_worst": track.t_worst})  # fmt: skip


#: The online ringing test's window, in units of ε: the mean rate of x̂_{n+1} is judged over
#: consecutive windows of RING_WINDOW_EPS·ε; windows too fast for SUSTAIN_EPS·ε in a row ring.
RING_WINDOW_EPS = 25.0


@functools.lru_cache(maxsize=64)
def ring_limits(
    limits: ObserverLimits, L: tuple[float, ...], eps: float, std: float, h: float
) -> ObserverLimits:
    """``limits`` with the rate bound of a y carrying white noise of standard deviation ``std``
    sampled every ``h`` (the Controller's dt): :func:`~esorl._core.observer_bounds.rate_bound`
    plus :func:`~esorl._core.observer_bounds.noise_rate` (x̂_{n+1} seen at every sample)."""
    share = noise_rate(L, eps, std, h)
    rate = rate_bound(L, eps, limits.M_ext) + share
    t_rate = limits.t_rate
    return replace(limits, rate=rate, rate_noise=share, t_peak_rate=t_rate)


class RingTrack:
    """What the online ringing test keeps between samples (mutable, host floats; cheap per
    step): the current window's start and the variation of x̂_{n+1} in it, the last x̂_{n+1},
    and the run of windows too fast (its start, its end and the fastest mean rate)."""

    __slots__ = ("w_start", "tv", "last", "t_ring", "t_fast", "worst", "bound")

    def __init__(self, values: Any = None) -> None:
        v = [math.nan, 0.0, math.nan, math.nan, math.nan, 0.0, math.inf]
        v[: 0 if values is None else len(values)] = [] if values is None else values
        self.w_start, self.tv, self.last, self.t_ring, self.t_fast, self.worst, self.bound = map(
            float, v
        )

    #: the number of fields (:meth:`as_array`)
    SIZE = 7

    def as_array(self) -> np.ndarray:
        """The fields as one array (a checkpoint's ``ring_track``)."""
        return np.array([self.w_start, self.tv, self.last, self.t_ring, self.t_fast, self.worst,
                         self.bound])  # fmt: skip

    def add(self, t: float, xe: float, limits: ObserverLimits, eps: float) -> None:
        """Account for x̂_{n+1} = ``xe`` at ``t`` (one sample)."""
        last = self.last
        self.last = xe
        if last != last:  # the first sample (NaN): the first window starts here
            self.w_start = t
            return
        d = xe - last
        self.tv += d if d >= 0 else -d
        if t - self.w_start >= RING_WINDOW_EPS * eps:
            self.close(t, limits)

    def close(self, t: float, limits: ObserverLimits) -> None:
        """End the window at ``t``: its mean rate against :attr:`ObserverLimits.rate`."""
        rate = self.tv / (t - self.w_start)
        self.bound = limits.rate
        if self.w_start > limits.t_rate and bool(rate_exceeds(rate, limits.rate)):
            if not math.isfinite(self.t_ring):
                self.t_ring, self.worst = self.w_start, 0.0
            self.t_fast = t
            self.worst = max(self.worst, rate) if math.isfinite(rate) else math.inf
        else:
            self.t_ring, self.t_fast, self.worst = math.nan, math.nan, 0.0
        self.w_start, self.tv = t, 0.0

    def failure(self, t_now: float, limits: ObserverLimits | None, eps: float) -> Failure | None:
        """The loop rings: windows too fast in a row for at least ``SUSTAIN_EPS`` ε, the last
        ending within one window of ``t_now``; None otherwise (a transient at most). (The bound
        is the one of the last window, :attr:`bound`; ``limits`` gives M_{n+1} for the words.)"""
        w = RING_WINDOW_EPS * eps
        if not math.isfinite(self.t_ring) or t_now - self.t_fast > w + 1e-12 * abs(t_now):
            return None
        if self.t_fast - self.t_ring < SUSTAIN_EPS * eps * (1 - 1e-9):
            return None
        m = "" if limits is None else f" = {limits.M_ext:g}"
        text = (
            f"the loop rings from t = {self.t_ring:.4g} s: x̂_{{n+1}} changes at a mean rate of up "
            f"to {self.worst:.3g}/s over windows of {w:.3g} s, above the {self.bound:.3g}/s a "
            f"total uncertainty within M_{{n+1}}{m} can make it (2 l_{{n+1}} ‖f‖_1 M_{{n+1}}/ε"
            f"{'' if limits is None else _share(limits)}, docs/observer-health.md)"
        )
        return Failure(Kind.RINGING, text, self.t_ring, self.worst, {"rate_bound": self.bound})
