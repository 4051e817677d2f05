"""esorl: ESO-based reinforcement-learning disturbance-rejection control.

The method of "ESO-based reinforcement learning and disturbance rejection" (Sections II-III): an
extended state observer estimates the state and the total uncertainty of a plant in normal form, the
control cancels the estimated uncertainty, and an actor-critic learns the optimal policy of the
nominal system online by simulation of experience on a fixed grid of points.

Process-wide settings
---------------------
Importing esorl changes two things for the whole process (``XLA_FLAGS`` also for the processes it
starts; details in :mod:`esorl._base.runtime`), each with its switch:

* ``jax_enable_x64``: float64 everywhere; the method's gains (ε = 0.01, ς1 = 2000) need it. No
  switch.
* ``XLA_FLAGS``: four XLA CPU settings that make one closed-loop solve 3-4x faster, added unless
  the user set them; they take effect if no JAX operation has run yet. ``ESORL_XLA_TUNING=0``
  leaves ``XLA_FLAGS`` alone.
The ``esorl`` command (:mod:`esorl_cli`) also sets ``EQX_ON_ERROR=nan`` unless it is set (equinox's
checks give NaN instead of a host callback, so the compiled solves can be stored in the persistent
compile cache; same numbers), turns on that cache (``--no-cache`` or ``ESORL_CACHE_DIR=off`` to
skip) and ends without the interpreter's teardown (``ESORL_FAST_EXIT=0`` to skip).
"""

import importlib.metadata as _metadata

from esorl._base.runtime import tune_xla

tune_xla()  # before JAX's backend starts (ESORL_XLA_TUNING=0 to skip; see above)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

try:
    __version__ = _metadata.version("esorl")  # written once, in pyproject.toml
except _metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

from esorl._base.errors import CheckpointError as CheckpointError  # noqa: E402
from esorl._base.errors import ConfigError as ConfigError  # noqa: E402
from esorl._base.errors import ExpressionError as ExpressionError  # noqa: E402
from esorl._base.options import Actuator as Actuator  # noqa: E402
from esorl._base.options import LoopOptions as LoopOptions  # noqa: E402
from esorl._base.options import Noise as Noise  # noqa: E402
from esorl._base.options import SolverOptions as SolverOptions  # noqa: E402
from esorl._base.options import SweepSpec as SweepSpec  # noqa: E402
from esorl._base.runtime import enable_compile_cache as enable_compile_cache  # noqa: E402
from esorl._config.experiment import Experiment as Experiment  # noqa: E402
from esorl._config.load import load_experiment as load_experiment  # noqa: E402
from esorl._core.basis import Basis as Basis  # noqa: E402
from esorl._core.basis import grid as grid  # noqa: E402
from esorl._core.controller import ControlLaw as ControlLaw  # noqa: E402
from esorl._core.controller import ControllerState as ControllerState  # noqa: E402
from esorl._core.learning import Learner as Learner  # noqa: E402
from esorl._core.learning import LearningGains as LearningGains  # noqa: E402
from esorl._core.observer import ESO as ESO  # noqa: E402
from esorl._core.observer import gains_from_poles as gains_from_poles  # noqa: E402
from esorl._core.observer import is_hurwitz as is_hurwitz  # noqa: E402
from esorl._core.observer import observer_matrix as observer_matrix  # noqa: E402
from esorl._core.plant import Cost as Cost  # noqa: E402
from esorl._core.plant import NominalModel as NominalModel  # noqa: E402
from esorl._core.plant import Plant as Plant  # noqa: E402
from esorl._core.rates import Rates as Rates  # noqa: E402
from esorl._core.rates import rates as rates  # noqa: E402
from esorl._core.reference import care as care  # noqa: E402
from esorl._core.reference import weights_in_basis as weights_in_basis  # noqa: E402
from esorl._core.saturation import s as s  # noqa: E402
from esorl._core.saturation import saturate as saturate  # noqa: E402
from esorl._experiments.checks import check_experiment as check_experiment  # noqa: E402
from esorl._experiments.diagnostics import diagnose as diagnose  # noqa: E402
from esorl._experiments.run import run as run  # noqa: E402
from esorl._experiments.run import run_sampled as run_sampled  # noqa: E402
from esorl._loops.baselines import AdrcLoop as AdrcLoop  # noqa: E402
from esorl._loops.baselines import LqrEsoLoop as LqrEsoLoop  # noqa: E402
from esorl._loops.baselines import NoObserverLoop as NoObserverLoop  # noqa: E402
from esorl._loops.baselines import OracleLoop as OracleLoop  # noqa: E402
from esorl._loops.result import SimulationResult as SimulationResult  # noqa: E402
from esorl._loops.sampled import Controller as Controller  # noqa: E402
from esorl._loops.sampled_checkpoint import Checkpointing as Checkpointing  # noqa: E402
from esorl._loops.sampled_loop import simulate_sampled as simulate_sampled  # noqa: E402
from esorl._loops.simulate import ClosedLoop as ClosedLoop  # noqa: E402
from esorl._loops.simulate import simulate as simulate  # noqa: E402
from esorl._studies.batch import BatchResult as BatchResult  # noqa: E402
from esorl._studies.batch import BatchSummary as BatchSummary  # noqa: E402
from esorl._studies.batch import simulate_batch as simulate_batch  # noqa: E402
from esorl._studies.batch import simulate_summary as simulate_summary  # noqa: E402
from esorl._studies.compare import Comparison as Comparison  # noqa: E402
from esorl._studies.compare import compare as compare  # noqa: E402
from esorl._studies.sweep import run_sweep as run_sweep  # noqa: E402

__all__ = [
    "BatchResult",
    "BatchSummary",
    "SweepSpec",
    "run_sweep",
    "simulate_batch",
    "simulate_summary",
    "Actuator",
    "Controller",
    "LoopOptions",
    "Noise",
    "simulate_sampled",
    "AdrcLoop",
    "Comparison",
    "LqrEsoLoop",
    "NoObserverLoop",
    "OracleLoop",
    "compare",
    "diagnose",
    "enable_compile_cache",
    "rates",
    "Rates",
    "check_experiment",
    "run",
    "run_sampled",
    "Basis",
    "CheckpointError",
    "Checkpointing",
    "ClosedLoop",
    "ConfigError",
    "ControlLaw",
    "ControllerState",
    "Cost",
    "ESO",
    "Experiment",
    "ExpressionError",
    "Learner",
    "LearningGains",
    "NominalModel",
    "Plant",
    "SimulationResult",
    "SolverOptions",
    "care",
    "gains_from_poles",
    "grid",
    "is_hurwitz",
    "load_experiment",
    "observer_matrix",
    "s",
    "saturate",
    "simulate",
    "weights_in_basis",
]
