"""esorl: ESO-based reinforcement-learning disturbance-rejection control.

The method of "ESO-based reinforcement learning and disturbance rejection" (Sections II-III): an
extended state observer estimates the state and the total uncertainty of a plant in normal form, the
control cancels the estimated uncertainty, and an actor-critic learns the optimal policy of the
nominal system online by simulation of experience on a fixed grid of points.
"""

from esorl._base.runtime import tune_xla

tune_xla()  # before JAX's backend starts; see esorl._base.runtime (ESORL_XLA_TUNING=0 to skip)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from esorl._base.errors import CheckpointError as CheckpointError  # noqa: E402
from esorl._base.errors import ConfigError as ConfigError  # noqa: E402
from esorl._base.errors import ExpressionError as ExpressionError  # noqa: E402
from esorl._base.runtime import enable_compile_cache as enable_compile_cache  # noqa: E402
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
from esorl._core.reference import care as care  # noqa: E402
from esorl._core.reference import weights_in_basis as weights_in_basis  # noqa: E402
from esorl._core.saturation import s as s  # noqa: E402
from esorl._core.saturation import saturate as saturate  # noqa: E402
from esorl._experiments.diagnostics import Rates as Rates  # noqa: E402
from esorl._experiments.diagnostics import diagnose as diagnose  # noqa: E402
from esorl._experiments.diagnostics import rates as rates  # noqa: E402
from esorl._experiments.experiment import Experiment as Experiment  # noqa: E402
from esorl._experiments.experiment import load_experiment as load_experiment  # noqa: E402
from esorl._loops.baselines import AdrcLoop as AdrcLoop  # noqa: E402
from esorl._loops.baselines import LqrEsoLoop as LqrEsoLoop  # noqa: E402
from esorl._loops.baselines import NoObserverLoop as NoObserverLoop  # noqa: E402
from esorl._loops.baselines import OracleLoop as OracleLoop  # noqa: E402
from esorl._loops.mixed import LoopOptions as LoopOptions  # noqa: E402
from esorl._loops.mixed import Noise as Noise  # noqa: E402
from esorl._loops.mixed import simulate_sampled as simulate_sampled  # noqa: E402
from esorl._loops.result import SimulationResult as SimulationResult  # noqa: E402
from esorl._loops.sampled import Actuator as Actuator  # noqa: E402
from esorl._loops.sampled import Controller as Controller  # noqa: E402
from esorl._loops.simulate import ClosedLoop as ClosedLoop  # noqa: E402
from esorl._loops.simulate import SolverOptions as SolverOptions  # noqa: E402
from esorl._loops.simulate import simulate as simulate  # noqa: E402
from esorl._studies.batch import BatchResult as BatchResult  # noqa: E402
from esorl._studies.batch import simulate_batch as simulate_batch  # noqa: E402
from esorl._studies.compare import Comparison as Comparison  # noqa: E402
from esorl._studies.compare import compare as compare  # noqa: E402
from esorl._studies.sweep import SweepSpec as SweepSpec  # noqa: E402
from esorl._studies.sweep import run_sweep as run_sweep  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "BatchResult",
    "SweepSpec",
    "run_sweep",
    "simulate_batch",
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
    "Basis",
    "CheckpointError",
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
