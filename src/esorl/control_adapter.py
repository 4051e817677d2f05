"""python-control adapter (public path ``esorl.control_adapter``), see
:mod:`esorl._adapters.control`.
"""

from esorl._adapters.control import closed_loop as closed_loop
from esorl._adapters.control import controller_state_vector as controller_state_vector
from esorl._adapters.control import controller_system as controller_system
from esorl._adapters.control import initial_state as initial_state
from esorl._adapters.control import plant_system as plant_system

__all__ = [
    "closed_loop",
    "controller_state_vector",
    "controller_system",
    "initial_state",
    "plant_system",
]
