"""Running an experiment: the continuous loop (:func:`run`), sampled (:func:`run_sampled`).

The orchestration floor above the record (:class:`~esorl.Experiment`) and the loops: it reads the
record's typed options and hands them to :func:`esorl.simulate` or :func:`esorl.simulate_sampled`,
then maps a preconditioned run back to the original basis.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from esorl._base.errors import ConfigError
from esorl._base.options import (
    MAX_SAMPLES,
    MAX_SAVED,
    SolverOptions,
    check,
    check_horizon,
    check_memory,
    check_ratio,
)
from esorl._config.experiment import Experiment
from esorl._core.points import check_segments
from esorl._experiments.fit import run_fit
from esorl._loops.result import SimulationResult
from esorl._loops.segmented import simulate_segmented
from esorl._loops.simulate import simulate


def _in_original_basis(exp: Experiment, result: SimulationResult) -> SimulationResult:
    if exp.theta0_lqr_fit is not None:
        result.meta["theta0_lqr_fit_residual"] = exp.theta0_lqr_fit
    # does the basis fit? the HJB residual at the final weights (esorl._experiments.fit)
    rel, warning = run_fit(exp, result.series["theta_c"][-1])
    result.meta["hjb_residual_rel"] = rel
    if warning is not None:
        result.warnings.append(warning)
    return result if exp.remedy is None else result.to_original_basis(exp.remedy["scale"])


def check_run(
    exp: Experiment,
    *,
    t_final: float | None = None,
    sample_time: float | None = None,
    options: SolverOptions | None = None,
    names: tuple[str, str] = ("t_final", "sample_time"),
) -> None:
    """The horizon of a run of ``exp`` with these overrides, checked by the schema's rules before
    any work: t_final and sample_time by their ``RULES``; t_final / save_dt, t_final / dt and
    t_final / sample_time within the machine's limits (:func:`esorl._base.options.check_horizon`,
    :func:`~esorl._base.options.check_ratio`); the memory of the saved series
    (:func:`~esorl._base.options.check_memory`). ``names``: how errors name t_final and
    sample_time (the command line's ``--t-final``, ``--sample-time``).
    """
    opts = exp.options if options is None else options
    T = exp.t_final if t_final is None else check("simulation.t_final", t_final, names[0])
    check_horizon(T, opts, None, names[0])
    if sample_time is not None:
        h = check("loop.sample_time", sample_time, names[1])
        check_ratio(T, h, MAX_SAMPLES, names[1], "samples")
    if exp.points_schedule is not None:  # one solve per segment: t_final / T bounded
        check_segments(T, exp.points_schedule)
    lr = exp.controller.learner
    saved = min(int(T / opts.save_dt) + 1, MAX_SAVED)
    check_memory(exp.plant.n, exp.plant.p, lr.size, int(lr.points.shape[0]), saved)


def run(exp: Experiment, **overrides: Any) -> SimulationResult:
    """Simulate the experiment's closed loop (eq. (1) + eq. (27)); ``overrides`` may set ``t_final``
    or fields of :class:`~esorl.SolverOptions` (checked like the file's: :func:`check_run`)."""
    t_final = overrides.pop("t_final", exp.t_final)
    opts = replace(exp.options, **overrides) if overrides else exp.options
    check_run(exp, t_final=t_final, options=opts)
    if exp.points_schedule is not None:  # data points that change during the run
        moving = simulate_segmented(
            exp.plant, exp.controller, exp.points_schedule, exp.x0, exp.z0, exp.state0,
            t_final, opts, theta_ref=exp.theta_ref, set_box=exp.set_box, name=exp.name,
        )  # fmt: skip
        return _in_original_basis(exp, moving)
    result = simulate(
        exp.plant,
        exp.controller,
        exp.x0,
        exp.z0,
        exp.state0,
        t_final,
        opts,
        theta_ref=exp.theta_ref,
        set_box=exp.set_box,
        name=exp.name,
    )
    return _in_original_basis(exp, result)


def run_sampled(
    exp: Experiment,
    *,
    t_final: float | None = None,
    sample_time: float | None = None,
    checkpoint_every: float | None = None,
    checkpoint_path: str | Path | None = None,
    resume: str | Path | None = None,
) -> SimulationResult:
    """Run the experiment as a sampled loop with its ``[loop]`` options.

    ``sample_time`` overrides ``[loop] sample_time`` (one of them is required).
    """
    # imported here: the sampled loop (and diffrax with it) is not loaded by a continuous run
    from esorl._loops.sampled_checkpoint import Checkpointing
    from esorl._loops.sampled_loop import SAMPLED_OPTIONS, simulate_sampled

    lo = exp.loop
    h = sample_time if sample_time is not None else lo.sample_time
    if h is None:
        raise ConfigError("[loop] sample_time: missing; expected the sample time of the loop (s)")
    if exp.points_schedule is not None:
        raise ConfigError(
            f"[learning] grid.kind: got {exp.points_schedule.describe()['kind']!r}; expected fixed "
            "data points for a sampled loop (moving points run with the continuous loop only)"
        )
    check_run(exp, t_final=t_final, sample_time=h)
    result = simulate_sampled(
        exp.plant,
        exp.controller,
        exp.x0,
        exp.z0,
        h,
        exp.t_final if t_final is None else t_final,
        state0=exp.state0,
        loop=lo,
        # the experiment's save_dt and divergence bound; the plant's tolerances inside a sample
        # stay the sampled loop's own
        options=replace(exp.options, rtol=SAMPLED_OPTIONS.rtol, atol=SAMPLED_OPTIONS.atol),
        theta_ref=exp.theta_ref,
        set_box=exp.set_box,
        name=exp.name,
        checkpoint=Checkpointing(checkpoint_path, checkpoint_every, resume, exp.config),
    )
    return _in_original_basis(exp, result)
