"""esorl: ESO-based reinforcement-learning disturbance-rejection control.

The method of "ESO-based reinforcement learning and disturbance rejection" (Sections II-III): an
extended state observer estimates the state and the total uncertainty of a plant in normal form, the
control cancels the estimated uncertainty, and an actor-critic learns the optimal policy of the
nominal system online by simulation of experience on a fixed grid of points.
"""

from ._runtime import tune_xla

tune_xla()  # before JAX's backend starts; see esorl._runtime (ESORL_XLA_TUNING=0 to skip)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from ._baselines import AdrcLoop as AdrcLoop  # noqa: E402
from ._baselines import LqrEsoLoop as LqrEsoLoop  # noqa: E402
from ._baselines import NoObserverLoop as NoObserverLoop  # noqa: E402
from ._baselines import OracleLoop as OracleLoop  # noqa: E402
from ._basis import Basis as Basis  # noqa: E402
from ._basis import grid as grid  # noqa: E402
from ._batch import BatchResult as BatchResult  # noqa: E402
from ._batch import simulate_batch as simulate_batch  # noqa: E402
from ._compare import Comparison as Comparison  # noqa: E402
from ._compare import compare as compare  # noqa: E402
from ._controller import ControlLaw as ControlLaw  # noqa: E402
from ._controller import ControllerState as ControllerState  # noqa: E402
from ._diagnostics import Rates as Rates  # noqa: E402
from ._diagnostics import diagnose as diagnose  # noqa: E402
from ._diagnostics import rates as rates  # noqa: E402
from ._errors import CheckpointError as CheckpointError  # noqa: E402
from ._errors import ConfigError as ConfigError  # noqa: E402
from ._errors import ExpressionError as ExpressionError  # noqa: E402
from ._experiment import Experiment as Experiment  # noqa: E402
from ._experiment import load_experiment as load_experiment  # noqa: E402
from ._learning import Learner as Learner  # noqa: E402
from ._learning import LearningGains as LearningGains  # noqa: E402
from ._mixed import LoopOptions as LoopOptions  # noqa: E402
from ._mixed import Noise as Noise  # noqa: E402
from ._mixed import simulate_sampled as simulate_sampled  # noqa: E402
from ._observer import ESO as ESO  # noqa: E402
from ._observer import gains_from_poles as gains_from_poles  # noqa: E402
from ._observer import is_hurwitz as is_hurwitz  # noqa: E402
from ._observer import observer_matrix as observer_matrix  # noqa: E402
from ._plant import Cost as Cost  # noqa: E402
from ._plant import NominalModel as NominalModel  # noqa: E402
from ._plant import Plant as Plant  # noqa: E402
from ._reference import care as care  # noqa: E402
from ._reference import weights_in_basis as weights_in_basis  # noqa: E402
from ._result import SimulationResult as SimulationResult  # noqa: E402
from ._runtime import enable_compile_cache as enable_compile_cache  # noqa: E402
from ._sampled import Actuator as Actuator  # noqa: E402
from ._sampled import Controller as Controller  # noqa: E402
from ._saturation import s as s  # noqa: E402
from ._saturation import saturate as saturate  # noqa: E402
from ._simulate import ClosedLoop as ClosedLoop  # noqa: E402
from ._simulate import SolverOptions as SolverOptions  # noqa: E402
from ._simulate import simulate as simulate  # noqa: E402
from ._sweep import SweepSpec as SweepSpec  # noqa: E402
from ._sweep import run_sweep as run_sweep  # noqa: E402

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
