"""Gymnasium adapter (public path ``esorl.gym``): :class:`PlantEnv`, see
:mod:`esorl._adapters.gym`.
"""

from esorl._adapters.gym import PlantEnv as PlantEnv

__all__ = ["PlantEnv"]
