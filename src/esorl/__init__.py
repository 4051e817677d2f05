"""esorl: ESO-based reinforcement-learning disturbance-rejection control.

The method of "ESO-based reinforcement learning and disturbance rejection" (Sections II-III): an
extended state observer estimates the state and the total uncertainty of a plant in normal form, the
control cancels the estimated uncertainty, and an actor-critic learns the optimal policy of the
nominal system online by simulation of experience on a fixed grid of points.

Process-wide settings
---------------------
Importing esorl changes three things for the whole process (``XLA_FLAGS`` and
``OPENBLAS_NUM_THREADS`` also for the processes it starts; details in :mod:`esorl._base.runtime`),
each with its switch:

* ``jax_enable_x64``: float64 everywhere; the method's gains (ε = 0.01, ς1 = 2000) need it. No
  switch.
* ``XLA_FLAGS``: four XLA CPU settings that make one closed-loop solve 3-4x faster, added unless
  the user set them; they take effect if no JAX operation has run yet. ``ESORL_XLA_TUNING=0``
  leaves ``XLA_FLAGS`` alone.
* ``OPENBLAS_NUM_THREADS=1``: LAPACK's small l×l calls inside a solve on one thread (OpenBLAS's
  threads made a 147×147 solve 100x slower on a busy machine), unless the user set it or
  ``OMP_NUM_THREADS``; it takes effect if SciPy's linear algebra is not loaded yet.
The ``esorl`` command (:mod:`esorl_cli`) also sets ``EQX_ON_ERROR=nan`` unless it is set (equinox's
checks give NaN instead of a host callback, so the compiled solves can be stored in the persistent
compile cache; same numbers), turns on that cache (``--no-cache`` or ``ESORL_CACHE_DIR=off`` to
skip) and ends without the interpreter's teardown (``ESORL_FAST_EXIT=0`` to skip).

The public names are imported from their modules when first used (``esorl.run``,
``from esorl import Controller``), so that ``import esorl`` and ``esorl run`` load only what they
use.
"""

import importlib.metadata as _metadata
from typing import TYPE_CHECKING, Any

from esorl._base.runtime import limit_blas_threads, tune_xla

tune_xla()  # before JAX's backend starts (ESORL_XLA_TUNING=0 to skip; see above)
limit_blas_threads()  # before SciPy's OpenBLAS loads (OPENBLAS_NUM_THREADS set: left alone)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

try:
    __version__ = _metadata.version("esorl")  # written once, in pyproject.toml
except _metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

from esorl._base.errors import CheckpointError as CheckpointError  # noqa: E402
from esorl._base.errors import ConfigError as ConfigError  # noqa: E402
from esorl._base.errors import ExpressionError as ExpressionError  # noqa: E402
from esorl._base.errors import MissingExtraError as MissingExtraError  # noqa: E402
from esorl._base.errors import OutputError as OutputError  # noqa: E402
from esorl._base.options import Actuator as Actuator  # noqa: E402
from esorl._base.options import LoopOptions as LoopOptions  # noqa: E402
from esorl._base.options import Noise as Noise  # noqa: E402
from esorl._base.options import SolverOptions as SolverOptions  # noqa: E402
from esorl._base.options import SweepSpec as SweepSpec  # noqa: E402
from esorl._base.runtime import enable_compile_cache as enable_compile_cache  # noqa: E402

#: The public names imported when first used (module __getattr__): `import esorl` and the
#: command then load only what they run (`esorl run` needs no batch, sweep, comparison, ...).
_LAZY = {
    "Experiment": "esorl._config.experiment",
    "load_experiment": "esorl._config.load",
    "experiment": "esorl._config.load",
    "Basis": "esorl._core.basis",
    "grid": "esorl._core.basis",
    "ControlLaw": "esorl._core.controller",
    "ControllerState": "esorl._core.controller",
    "Learner": "esorl._core.learning",
    "LearningGains": "esorl._core.learning",
    "ESO": "esorl._core.observer",
    "gains_from_poles": "esorl._core.observer",
    "is_hurwitz": "esorl._core.observer",
    "observer_matrix": "esorl._core.observer",
    "Cost": "esorl._core.plant",
    "NominalModel": "esorl._core.plant",
    "Plant": "esorl._core.plant",
    "Rates": "esorl._core.rates",
    "rates": "esorl._core.rates",
    "care": "esorl._core.reference",
    "weights_in_basis": "esorl._core.reference",
    "s": "esorl._core.saturation",
    "saturate": "esorl._core.saturation",
    "check_experiment": "esorl._experiments.checks",
    "diagnose": "esorl._experiments.diagnostics",
    "run": "esorl._experiments.run",
    "run_sampled": "esorl._experiments.run",
    "AdrcLoop": "esorl._loops.baselines",
    "LqrEsoLoop": "esorl._loops.baselines",
    "NoObserverLoop": "esorl._loops.baselines",
    "OracleLoop": "esorl._loops.baselines",
    "SimulationResult": "esorl._loops.result",
    "Controller": "esorl._loops.sampled",
    "Checkpointing": "esorl._loops.sampled_checkpoint",
    "simulate_sampled": "esorl._loops.sampled_loop",
    "ClosedLoop": "esorl._loops.simulate",
    "simulate": "esorl._loops.simulate",
    "BatchResult": "esorl._studies.batch",
    "BatchSummary": "esorl._studies.batch",
    "simulate_batch": "esorl._studies.batch",
    "simulate_summary": "esorl._studies.batch",
    "Comparison": "esorl._studies.compare",
    "compare": "esorl._studies.compare",
    "run_sweep": "esorl._studies.sweep",
    "sampled_baseline": "esorl._loops.sampled_baselines",
    "BaselineController": "esorl._loops.sampled_baselines",
    "RandomPoints": "esorl._core.points",
    "HistoryStack": "esorl._core.points",
    "simulate_segmented": "esorl._loops.segmented",
    "HistoryOptions": "esorl._studies.peers_history",
    "RlOptions": "esorl._studies.peers_rl",
}

if TYPE_CHECKING:  # the same names, for type checkers
    from esorl._config.experiment import Experiment as Experiment
    from esorl._config.load import experiment as experiment
    from esorl._config.load import load_experiment as load_experiment
    from esorl._core.basis import Basis as Basis
    from esorl._core.basis import grid as grid
    from esorl._core.controller import ControlLaw as ControlLaw
    from esorl._core.controller import ControllerState as ControllerState
    from esorl._core.learning import Learner as Learner
    from esorl._core.learning import LearningGains as LearningGains
    from esorl._core.observer import ESO as ESO
    from esorl._core.observer import gains_from_poles as gains_from_poles
    from esorl._core.observer import is_hurwitz as is_hurwitz
    from esorl._core.observer import observer_matrix as observer_matrix
    from esorl._core.plant import Cost as Cost
    from esorl._core.plant import NominalModel as NominalModel
    from esorl._core.plant import Plant as Plant
    from esorl._core.points import HistoryStack as HistoryStack
    from esorl._core.points import RandomPoints as RandomPoints
    from esorl._core.rates import Rates as Rates
    from esorl._core.rates import rates as rates
    from esorl._core.reference import care as care
    from esorl._core.reference import weights_in_basis as weights_in_basis
    from esorl._core.saturation import s as s
    from esorl._core.saturation import saturate as saturate
    from esorl._experiments.checks import check_experiment as check_experiment
    from esorl._experiments.diagnostics import diagnose as diagnose
    from esorl._experiments.run import run as run
    from esorl._experiments.run import run_sampled as run_sampled
    from esorl._loops.baselines import AdrcLoop as AdrcLoop
    from esorl._loops.baselines import LqrEsoLoop as LqrEsoLoop
    from esorl._loops.baselines import NoObserverLoop as NoObserverLoop
    from esorl._loops.baselines import OracleLoop as OracleLoop
    from esorl._loops.result import SimulationResult as SimulationResult
    from esorl._loops.sampled import Controller as Controller
    from esorl._loops.sampled_baselines import BaselineController as BaselineController
    from esorl._loops.sampled_baselines import sampled_baseline as sampled_baseline
    from esorl._loops.sampled_checkpoint import Checkpointing as Checkpointing
    from esorl._loops.sampled_loop import simulate_sampled as simulate_sampled
    from esorl._loops.segmented import simulate_segmented as simulate_segmented
    from esorl._loops.simulate import ClosedLoop as ClosedLoop
    from esorl._loops.simulate import simulate as simulate
    from esorl._studies.batch import BatchResult as BatchResult
    from esorl._studies.batch import BatchSummary as BatchSummary
    from esorl._studies.batch import simulate_batch as simulate_batch
    from esorl._studies.batch import simulate_summary as simulate_summary
    from esorl._studies.compare import Comparison as Comparison
    from esorl._studies.compare import compare as compare
    from esorl._studies.peers_history import HistoryOptions as HistoryOptions
    from esorl._studies.peers_rl import RlOptions as RlOptions
    from esorl._studies.sweep import run_sweep as run_sweep


def __getattr__(name: str) -> Any:
    """A public name of :data:`_LAZY`, imported from its module on first use (then cached)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'esorl' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


#: The public names: those imported above and those of :data:`_LAZY` (each written once there;
#: ``tests/test_public_names.py`` checks that the type-checking imports name the same).
__all__ = [
    "CheckpointError",
    "ConfigError",
    "ExpressionError",
    "MissingExtraError",
    "OutputError",
    "Actuator",
    "LoopOptions",
    "Noise",
    "SolverOptions",
    "SweepSpec",
    "enable_compile_cache",
    *_LAZY,
]
