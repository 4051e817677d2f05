"""The sample-time check of ``esorl check``: is h small enough for the sampled loop's observer?

The limits on ω_o·h (ω_o the fastest observer pole max|λ(E)|/ε) are those measured by
benchmarks/bench_sample_time.py, per scheme and observer order
(:data:`~esorl._core.discrete_observer.SAMPLE_LIMITS`, issue 14).
"""

from __future__ import annotations

from esorl._config.experiment import Experiment
from esorl._core.discrete_observer import sample_limit, sample_ratio, sample_time_warning
from esorl._experiments.report import Check


def sample_time_check(exp: Experiment, sample_time: float | None = None) -> Check | None:
    """The line for ``[loop] sample_time`` (or ``sample_time``); None without a sample time.

    Level ``"warn"`` when h is above the observer's limit (the value and the limit are named).
    """
    lo = exp.loop
    h = lo.sample_time if sample_time is None else float(sample_time)
    if h is None:
        return None
    eso = exp.controller.eso
    q, lim = sample_ratio(eso, h), sample_limit(lo.observer, eso.order)
    msg = sample_time_warning(eso, h, lo.observer)
    return Check(
        f"sample time vs the {lo.observer} observer",
        f"ω_o·h = {q:.3g} (h = {h:g} s)",
        f"ω_o·h <= {lim:g} (h <= {h * lim / q:.3g} s)",
        msg is None,
        "" if msg is None else msg,
        level="pass" if msg is None else "warn",
    )
