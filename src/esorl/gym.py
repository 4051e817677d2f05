"""Gymnasium adapter (public path ``esorl.gym``): :class:`PlantEnv`, registered as
``"esorl/Plant-v0"`` (``gymnasium.make("esorl/Plant-v0", experiment="file.toml")``), see
:mod:`esorl._adapters.gym`.
"""

from esorl._adapters.gym import ENV_ID as ENV_ID
from esorl._adapters.gym import PlantEnv as PlantEnv
from esorl._adapters.gym import make_env as make_env
from esorl._adapters.gym import register as register

register()

__all__ = ["ENV_ID", "PlantEnv", "make_env", "register"]
