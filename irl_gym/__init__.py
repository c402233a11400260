"""irl-gym: inverse reinforcement learning for Gymnasium environments.

The generic core (demonstrations, feature maps, reward models, the learners, the wrappers) imports no
domain; :mod:`irl_gym.highway` is the highway-env domain (import it to use highway-env's envs).
"""

from irl_gym import envs as _envs  # noqa: F401  (registers irl_gym/... environments)

__version__ = "0.1.0"
