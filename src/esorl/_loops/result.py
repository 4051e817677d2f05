"""Result of a closed-loop run: time series, monitors, summary, ``.plot()`` and ``.save()``.

The series of every loop are assembled the same way (:func:`loop_series`): the saved loop states
(:class:`~esorl._loops.types.LoopState`) and the loop's monitors
(:meth:`~esorl._loops.interface.AbstractLoop.monitors`) at the save times.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import outputs
from esorl._base.export_cache import cached_jit
from esorl._base.options import SolverOptions
from esorl._base.runtime import device_array
from esorl._core.basis import points_box
from esorl._loops.interface import AbstractLoop
from esorl._loops.status import (
    CHECK_KEYS,
    assess,
    converged,
    set_excursions,
    solver_failure,
    weights_converged,
)
from esorl._loops.types import LoopState, RawSolution
from esorl._loops.verdicts import Failure

#: Time series stored in the NPZ file (name -> description).
SERIES = {
    "t": "time (s)",
    "x": "plant state x (T, n)",
    "z": "zero-dynamics state z (T, p)",
    "xhat": "ESO state x̂ (T, n+1)",
    "xbar": "saturated ESO output x̄ (T, n+1), eq. (28)",
    "x_ext": (
        "true total uncertainty x_{n+1} = Δf + Δg u (T,), eq. (8) (f0, g0 saturated, Remark 1)"
    ),
    "u": "control u (T,), eq. (27)",
    "u0": "learned nominal control û0(x̄, Θc) (T,), eq. (26)",
    "theta_v": "critic weights Θv (T, l)",
    "theta_c": "actor weights Θc (T, l)",
    "gamma_norm": "‖Γ‖ (T,)",
    "a4": "A4 quantity (1/N) λmin Σ μ_i μ_iᵀ/ρ_i (T,), eq. (30)",
    "bellman_rms": "RMS of the grid Bellman errors δ_i (T,), eq. (49)",
    "delta_t": "instantaneous Bellman error δ_t (T,), eq. (7)",
    "eso_error": "x_i - x̂_i, i = 1..n+1 (T, n+1)",
    "cost_rate": "running cost r(x, u) = Q(x) + R u² of the applied u (T,), eq. (24)",
    "cost_rate_u0": "running cost r(x, û0) = Q(x) + R û0² of the nominal part (T,)",
    "J": "accumulated cost ∫ Q(x) + R u² dt of the applied u (T,)",
    "J_u0": "accumulated cost ∫ Q(x) + R û0² dt of the nominal part û0 (T,)",
}

#: The series that are weights of the basis φ: a run in the normalised basis φ̃_j = φ_j / s_j maps
#: them back with Θ_j = Θ̃_j / s_j (:meth:`SimulationResult.to_original_basis`, ``esorl compare``).
WEIGHT_SERIES = ("theta_v", "theta_c")


@cached_jit  # filter_jit, its trace kept by the export cache
def monitor_series(
    loop: AbstractLoop, ts: Array, ys: LoopState, us: Array | None = None
) -> dict[str, Array]:
    """The loop's monitors at every save time: its ``monitors`` mapped over ``(ts, ys[, us])``.

    ``us``: the applied control at each save time, for a loop whose control is not a function of
    the saved state (the sampled loop's actuator); default the loop's ``control``.
    """
    if us is None:
        return jax.vmap(loop.monitors)(ts, ys)
    return jax.vmap(loop.monitors)(ts, ys, us)


def loop_series(
    loop: AbstractLoop,
    ts: np.ndarray | Array,
    ys: LoopState,
    k: int,
    us: np.ndarray | Array | None = None,
) -> dict[str, np.ndarray]:
    """The series of a run (:data:`SERIES`) at its first ``k`` save times ``ts``.

    The saved states (``ys``: finite everywhere, see :func:`zero_after_stop`) and the loop's
    monitors (:func:`monitor_series`).
    """
    tsj = device_array(ts)  # without us: the very call compile_monitors compiled ahead
    if us is None:
        mon = monitor_series(loop, tsj, ys)
    else:
        mon = monitor_series(loop, tsj, ys, jnp.asarray(us))
    series = {
        "t": np.asarray(ts)[:k],
        "x": np.asarray(ys.x)[:k],
        "z": np.asarray(ys.z)[:k],
        "xhat": np.asarray(ys.ctrl.xhat)[:k],
        "theta_v": np.asarray(ys.ctrl.theta_v)[:k],
        "theta_c": np.asarray(ys.ctrl.theta_c)[:k],
    }
    series.update(loop.cost_series(np.asarray(ys.J)[:k]))
    series.update({key: np.asarray(v)[:k] for key, v in mon.items()})
    return series


def zero_after_stop(ys: LoopState, valid: np.ndarray) -> LoopState:
    """The saved states as NumPy arrays, zero at the save times after a stop (they are inf)."""
    return jax.tree_util.tree_map(
        lambda a: np.where(valid.reshape((-1,) + (1,) * (np.ndim(a) - 1)), np.asarray(a), 0.0), ys
    )


def compile_monitors(loop: AbstractLoop, ts: np.ndarray, y0: LoopState) -> None:
    """Compile the monitors for a solve of ``loop`` from ``y0`` saved at ``ts``, ahead of it.

    The compiled function lands in JAX's cache, so :meth:`SimulationResult.from_raw` then only
    runs it. :func:`esorl.simulate` calls this while XLA compiles the solve on another thread.
    """
    like = jax.tree_util.tree_map(lambda a: np.zeros((len(ts),) + np.shape(a), a.dtype), y0)
    ys = zero_after_stop(like, np.ones(len(ts), dtype=bool))
    monitor_series.lower(loop, device_array(ts), ys).compile()  # type: ignore[attr-defined]


def strict_json(value: Any) -> Any:
    """``value`` with every non-finite float (and NumPy scalar or array) as JSON's null / lists.

    ``json.dumps(strict_json(v), allow_nan=False)`` then writes no bare ``Infinity``/``NaN``
    token, which strict JSON parsers reject.
    """
    if isinstance(value, dict):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if hasattr(value, "__array__") and not isinstance(value, (str, bytes)):  # a JAX array
        return strict_json(np.asarray(value))
    return value


def dumps_strict(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`strict_json` ``(value)`` with ``allow_nan=False``: the text every
    JSON file esorl writes (summary, comparison, sweep, zoo, reproduction report) goes through,
    so none holds a bare ``Infinity``/``NaN`` token (non-finite numbers are ``null``).
    ``kwargs``: those of ``json.dumps`` (``indent``, ``default`` for other objects)."""
    return json.dumps(strict_json(value), allow_nan=False, **kwargs)


class Summary(dict[str, Any]):
    """The summary of a run (:attr:`SimulationResult.summary`): a dict, which may also be called
    (``result.summary()``, what it was before it became an attribute) to give itself."""

    def __call__(self) -> Summary:
        return self


@dataclass
class SimulationResult:
    """Everything a closed-loop run produced.

    Attributes hold the time series listed in :data:`SERIES` (truncated at the stop time if the run
    stopped early), the final ``status`` (``"ok"`` or what went wrong, by the rules of
    :mod:`esorl._loops.status`), its ``warnings``, the ``checks`` of the learned policy and of the
    set X (:data:`~esorl._loops.status.CHECK_KEYS`) and run metadata.
    """

    series: dict[str, np.ndarray]
    status: str
    t_end: float
    t_final: float
    wall_s: float
    n_steps: int
    gamma_freeze_t: float | None
    gamma_bound: float
    basis_names: tuple[str, ...]
    theta_ref: np.ndarray | None = None
    set_box: np.ndarray | None = None
    name: str = "run"
    meta: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    checks: dict[str, Any] = field(default_factory=dict)
    #: the failures as data (``summary.json``'s ``failures``: kind, t, value, ...)
    failures: list[dict[str, Any]] = field(default_factory=list)

    def __getattr__(self, key: str) -> np.ndarray:
        series = self.__dict__.get("series", {})
        if key in series:
            return series[key]
        raise AttributeError(key)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @classmethod
    def from_series(
        cls,
        loop: AbstractLoop,
        series: dict[str, np.ndarray],
        *,
        status: str | Failure | None,
        t_end: float,
        t_final: float,
        wall_s: float,
        n_steps: int,
        t_gamma: float,
        theta_ref: Any = None,
        set_box: Any = None,
        name: str = "run",
        measurement: float = 0.0,
        noisy: bool = False,
        noise_rate: float = 0.0,
    ) -> SimulationResult:
        """A result from the series of a run of ``loop`` (:func:`loop_series`) and its outcome.

        ``status``: the solver's (:func:`~esorl._loops.status.solver_failure`, None: finished, or
        its words); the result's status adds the checks of :func:`~esorl._loops.status.assess`
        (the set X, the observer's health, the learned policy). ``t_gamma``: the time Γ froze
        (eq. (16)), ``inf`` if it never did. ``set_box``: the compact set X, (n, 2); default the box
        of the learner's data points (:func:`points_box`, what ``[learning] grid`` gives a TOML
        experiment), so that a run from Python is judged on X (``left X``) as the command line
        judges the same plant. ``measurement``: a bound on the error of the measured ``y_meas``
        (a sampled loop's noise and hold), ``noisy`` whether it carries noise, ``noise_rate`` the
        mean rate the noise gives the saved x̂_{n+1} (:func:`~esorl._core.observer_bounds.
        noise_rate`; 0: x̂_{n+1}'s rate not judged with noise), for the observer's health.
        """
        lr = loop.controller.learner
        box = points_box(lr.points) if set_box is None else np.asarray(set_box, dtype=float)
        verdict = assess(
            loop, status, series["t"], series["x"], box, series["theta_v"][-1],
            series["theta_c"][-1], z=series["z"], xhat=series["xhat"], u=series.get("u"),
            y=series.get("y_meas"), measurement=measurement, noisy=noisy, theta_ref=theta_ref,
            noise_rate=noise_rate,
        )  # fmt: skip
        return cls(
            series=series,
            status=verdict.status,
            t_end=float(t_end),
            t_final=float(t_final),
            wall_s=wall_s,
            n_steps=int(n_steps),
            gamma_freeze_t=float(t_gamma) if math.isfinite(t_gamma) else None,
            gamma_bound=float(lr.gains.gamma_bound),
            basis_names=lr.basis.names,
            theta_ref=None if theta_ref is None else np.asarray(theta_ref, dtype=float),
            set_box=box,
            name=name,
            warnings=verdict.warnings,
            checks=verdict.checks,
            failures=[f.as_dict() for f in verdict.failures],
        )

    @classmethod
    def from_raw(
        cls,
        loop: AbstractLoop,
        ts: np.ndarray,
        raw: RawSolution,
        t_final: float,
        wall_s: float,
        opts: SolverOptions,
        *,
        theta_ref: Any = None,
        set_box: Any = None,
        name: str = "run",
    ) -> SimulationResult:
        """The result of a solve of ``loop`` saved at ``ts`` (``esorl._loops.simulate.solve``)."""
        t_end = float(raw.t_end)
        valid = ts <= t_end + 1e-12
        series = loop_series(loop, ts, zero_after_stop(raw.ys, valid), int(valid.sum()))
        return cls.from_series(
            loop, series, status=solver_failure(loop, raw, t_end, t_final, opts), t_end=t_end,
            t_final=t_final, wall_s=wall_s, n_steps=int(raw.num_steps),
            t_gamma=float(raw.t_gamma), theta_ref=theta_ref, set_box=set_box, name=name,
        )  # fmt: skip

    def to_original_basis(self, scale: np.ndarray | list[float]) -> SimulationResult:
        """This run of a normalised basis φ̃_j = φ_j / s_j with the original weights Θ_j = Θ̃_j / s_j.

        The result mapping of ``[learning] precondition`` (:mod:`esorl._config.remedy`). The
        Bellman errors, the state and the control are the same in both bases; the A4 column stays
        the value in the normalised basis (the one the learning law sees).
        """
        s = np.asarray(scale, dtype=float)
        series = dict(self.series)
        for key in WEIGHT_SERIES:
            series[key] = series[key] / s
        meta = {**self.meta, "precondition_scale": s.tolist()}
        ref = None if self.theta_ref is None else self.theta_ref / s
        return replace(self, series=series, theta_ref=ref, meta=meta)

    # --- summary -----------------------------------------------------------------------------
    def theta_error(self) -> np.ndarray | None:
        """max_j |Θc_j(t) - Θ*_j| over time, or None without a reference."""
        if self.theta_ref is None:
            return None
        return np.abs(self.series["theta_c"] - self.theta_ref).max(axis=1)

    def convergence_time(self, rel_tol: float = 0.01) -> float | None:
        """Time after which max|Θc - Θ*| stays <= rel_tol · max|Θ*| (None if never)."""
        err = self.theta_error()
        if err is None or self.theta_ref is None:
            return None
        tol = rel_tol * float(np.abs(self.theta_ref).max())
        above = np.nonzero(err > tol)[0]
        t = self.series["t"]
        if above.size == 0:
            return float(t[0])
        if above[-1] == t.size - 1:
            return None
        return float(t[above[-1] + 1])

    def left_set_at(self) -> float | None:
        """First time the state x left the compact set X (``set_box``), or None."""
        if self.set_box is None:
            return None
        return set_excursions(self.series["t"], self.series["x"], self.set_box).first_exit_t

    def _ref_scale(self) -> float:
        return float(np.abs(self.theta_ref).max()) if self.theta_ref is not None else 1.0

    @property
    def summary(self) -> Summary:
        """The JSON summary, a dict (``result.summary["status"]``; see the docs for each key).

        Also callable, ``result.summary()``, for the code written when it was a method: the call
        returns the same dict.
        """
        return Summary(self._summary())

    def _summary(self) -> dict[str, Any]:
        s = self.series
        t = s["t"]
        last = t >= t[0] + 0.9 * (t[-1] - t[0])
        err = self.theta_error()
        out: dict[str, Any] = {
            "name": self.name,
            "status": self.status,
            "failures": [dict(f) for f in self.failures],
            "warnings": list(self.warnings),
            "t_final": self.t_final,
            "t_end": self.t_end,
            "theta_c": s["theta_c"][-1].tolist(),
            "theta_v": s["theta_v"][-1].tolist(),
            "theta_ref": None if self.theta_ref is None else self.theta_ref.tolist(),
            "theta_err_max": None if err is None else float(err[-1]),
            "theta_err_rel": None if err is None else float(err[-1] / self._ref_scale()),
            "t_converged_1pct": self.convergence_time(0.01),
            "converged": self.converged(),
            "weights_converged": self.weights_converged(),
            "basis": list(self.basis_names),
            "x_final": s["x"][-1].tolist(),
            "x_absmax_last_10pct": np.abs(s["x"][last]).max(axis=0).tolist(),
            "x_left_set_at": self.left_set_at(),
            **{k: self.checks.get(k) for k in CHECK_KEYS},
            "u_absmax": float(np.abs(s["u"]).max()),
            "a4_min": float(s["a4"].min()),
            "a4_final": float(s["a4"][-1]),
            "bellman_rms_final": float(s["bellman_rms"][-1]),
            "gamma_norm_final": float(s["gamma_norm"][-1]),
            "gamma_bound": self.gamma_bound,
            "gamma_freeze_t": self.gamma_freeze_t,
            "eso_error_absmax_after_1s": np.abs(s["eso_error"][t >= 1.0]).max(axis=0).tolist()
            if (t >= 1.0).any()
            else None,
            "J": float(s["J"][-1]),
            "J_u0": float(s["J_u0"][-1]) if "J_u0" in s else None,
            "n_steps": self.n_steps,
            "wall_s": self.wall_s,
        }
        out.update(self.meta)
        return out

    def _err_rel(self) -> float | None:
        err = self.theta_error()
        return None if err is None else float(err[-1] / self._ref_scale())

    def converged(self) -> bool:
        """The run worked: the status is ``"ok"`` and the weights converged
        (:meth:`weights_converged`), see :func:`esorl._loops.status.converged`."""
        return converged(self.checks, self._err_rel(), self.status)

    def weights_converged(self) -> bool:
        """The learning's own verdict: both checks of the policy hold and Θc is within 1 % of Θ*
        (without a reference: the grid Bellman error is small), whatever the status."""
        return weights_converged(self.checks, self._err_rel())

    # --- persistence -------------------------------------------------------------------------
    def save(
        self, directory: str | Path, *, source: str | Path | None = None, figures: bool = False
    ) -> Path:
        """Write ``series.npz`` (and a copy of the experiment file ``source`` as
        ``experiment.toml``, and the figures) and ``summary.json`` into ``directory``.

        All-or-nothing (:func:`esorl._base.outputs.bundle`): the folder is locked against other
        esorl processes, an old ``summary.json`` is removed first, every file is written under a
        temporary name and renamed into place, and ``summary.json`` comes last, only when every
        other file exists. A write that fails raises :class:`~esorl.OutputError` and leaves no
        summary (and no temporary file). ``summary.json`` is strict JSON: a non-finite number is
        written as ``null``.
        """
        with outputs.bundle(directory, "directory") as d:
            drawn = None
            if figures:  # by the helper process of esorl run, if it started one, meanwhile
                from esorl._loops.figure_helper import begin

                drawn = begin(self, d)
            outputs.save_npz(d / "series.npz", self.series)
            if source is not None:
                outputs.copy_file(source, d / "experiment.toml")
            if drawn is not None:
                drawn()
            outputs.write_text(d / outputs.SUMMARY, dumps_strict(self.summary, indent=2))
        return d

    @classmethod
    def load(cls, directory: str | Path) -> SimulationResult:
        """Read a result written by :meth:`save`."""
        d = Path(directory)
        summ = json.loads((d / "summary.json").read_text())
        with np.load(d / "series.npz") as data:
            series = {k: data[k] for k in data.files}
        known = {
            "name",
            "status",
            "t_final",
            "t_end",
            "wall_s",
            "n_steps",
            "gamma_freeze_t",
            "gamma_bound",
            "basis",
            "theta_ref",
        }
        return cls(
            series=series,
            status=summ["status"],
            t_end=summ["t_end"],
            t_final=summ["t_final"],
            wall_s=summ["wall_s"],
            n_steps=summ["n_steps"],
            gamma_freeze_t=summ["gamma_freeze_t"],
            gamma_bound=summ["gamma_bound"],
            basis_names=tuple(summ["basis"]),
            theta_ref=None if summ["theta_ref"] is None else np.asarray(summ["theta_ref"]),
            name=summ["name"],
            meta={k: v for k, v in summ.items() if k not in known and k not in cls._computed()},
            warnings=list(summ.get("warnings", [])),
            checks={k: summ.get(k) for k in CHECK_KEYS},
            failures=list(summ.get("failures", [])),
        )

    @staticmethod
    def _computed() -> set[str]:
        return {
            "theta_c",
            "theta_v",
            "theta_err_max",
            "theta_err_rel",
            "t_converged_1pct",
            "x_final",
            "x_absmax_last_10pct",
            "x_left_set_at",
            "warnings",
            "converged",
            "weights_converged",
            "failures",
            *CHECK_KEYS,
            "u_absmax",
            "a4_min",
            "a4_final",
            "bellman_rms_final",
            "gamma_norm_final",
            "eso_error_absmax_after_1s",
            "J",
            "J_u0",
        }

    def plot(self, directory: str | Path | None = None) -> dict[str, Any]:
        """Draw the run's figures (see :func:`esorl.plots.run_figures`); save PNGs if asked."""
        from esorl._loops.plots import run_figures

        return run_figures(self, directory)
