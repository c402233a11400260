"""Gymnasium environments shipped with irl-gym, registered on import of :mod:`irl_gym`.

highway-env's ids (``highway-v0``, ``highway-fast-v0``, ...) are registered by :mod:`irl_gym.highway` (which
imports highway-env), not here: the core imports no domain.
"""

import gymnasium as gym


def _register(env_id: str, entry_point: str, **kwargs) -> None:
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=entry_point, **kwargs)


_register("irl_gym/TerrainGrid-v0", "irl_gym.envs.terrain:TerrainGridEnv")
_register("irl_gym/PointMass-v0", "irl_gym.envs.point_mass:PointMassEnv")

