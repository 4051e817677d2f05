"""gymnax-style environment of an experiment's plant (public path ``esorl.gymnax``; needs the
``rl`` extra: ``pip install 'esorl[rl]'``): :class:`PlantGymnaxEnv`, pure JAX, the environment the
deep-RL peer of ``esorl compare --peers rl`` trains on; see :mod:`esorl._studies.gymnax_env`.
"""

from esorl._studies.gymnax_env import EnvParams as EnvParams
from esorl._studies.gymnax_env import EnvState as EnvState
from esorl._studies.gymnax_env import PlantGymnaxEnv as PlantGymnaxEnv

__all__ = ["EnvParams", "EnvState", "PlantGymnaxEnv"]
