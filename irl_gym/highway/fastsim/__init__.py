"""A faster highway-env simulation that is bit-identical to highway-env's own.

About 94 % of a highway-env step is the IDM/MOBIL traffic: for every vehicle and every frame, neighbour
searches that project every other vehicle on a lane, and small numpy calls on scalars (``np.clip``,
``np.arcsin``, ``np.dot`` of 2-vectors). This layer keeps highway-env's scene, models and order of
operations and swaps, per env, the classes of the objects it builds at every ``reset``:

- the ``Road`` becomes a :class:`~irl_gym.highway.fastsim.road.FastRoad` (neighbours from a per-lane sorted
  table built once per frame; collision checks skip pairs too far apart to touch);
- ``IDMVehicle``/``MDPVehicle`` become :class:`~irl_gym.highway.fastsim.vehicles.FastIDMVehicle` /
  :class:`~irl_gym.highway.fastsim.vehicles.FastMDPVehicle` (IDM, lateral control, kinematics and lane
  updates on Python floats, operation for operation).

Observations, rewards, ``terminated``/``truncated`` and ``info`` are the same bits as highway-env's at every
step (``tests/test_fast_sim.py``, ``scripts/check_fast_sim.py``); stock and fast envs coexist in one process
(nothing global is patched), and ``copy.deepcopy(env.unwrapped)`` copies a fast env that stays fast and
exact (the reset hook and the swapped classes are ordinary instance state; the per-frame tables only live
inside ``Road.act``).

The layer is verified against highway-env :data:`VERIFIED_VERSION`; on another version :func:`accelerate` warns
and leaves the env stock. Where this machine's numpy and :mod:`math` disagree in a bit (numpy's AVX-512 loops,
a BLAS ``ddot`` with fused multiply-adds; :func:`~irl_gym.highway.fastsim.numerics.check_numerics`), those
operations call numpy as highway-env does (:func:`~irl_gym.highway.fastsim.numerics.scalar_ops`) and the rest
stay on floats. Scenes it does not know (other lane shapes, other vehicle
classes, obstacles, ``neighbour_vehicles_connected_lanes``, ``show_trajectories``) stay stock too.

Example:
    >>> import gymnasium as gym
    >>> env = accelerate(gym.make("highway-fast-v0"))
    >>> _ = env.reset(seed=0)
    >>> is_accelerated(env)
    True
"""

from __future__ import annotations

import warnings

import highway_env
from highway_env.road.road import Road

from irl_gym.highway.fastsim.road import FastRoad, attach_geometry
from irl_gym.highway.fastsim.vehicles import FAST_OF, FAST_TYPES, FastIDMVehicle, FastMDPVehicle, speed_up_vehicles

__all__ = ["VERIFIED_VERSION", "FastIDMVehicle", "FastMDPVehicle", "FastRoad", "accelerate", "is_accelerated",
           "speed_up_scene", "supported"]

VERIFIED_VERSION = "1.12.2"
"""The highway-env version this layer reproduces bit for bit (``highway_env.__version__``)."""


def supported(warn: bool = True) -> bool:
    """Whether the layer may be used here: highway-env is :data:`VERIFIED_VERSION`. Otherwise (with ``warn``)
    issues a ``warnings.warn`` that says why. (Float substitutions that do not reproduce numpy's bits here
    are replaced by numpy calls, :func:`~irl_gym.highway.fastsim.numerics.scalar_ops`; they do not switch the
    layer off.)"""
    version = getattr(highway_env, "__version__", None)
    if version != VERIFIED_VERSION:
        reason = f"highway-env {version} is installed; the fast simulation is verified against {VERIFIED_VERSION}"
    else:
        return True
    if warn:
        warnings.warn(f"{reason}: using highway-env's own simulation", RuntimeWarning, stacklevel=3)
    return False


def speed_up_scene(unwrapped) -> bool:
    """Swap the current road and vehicles of a highway-env env for their fast classes, in place.

    Args:
        unwrapped: a highway-env ``AbstractEnv`` after ``_reset`` (``road`` built).

    Returns:
        Whether the scene is now fast. A scene with anything the layer does not reproduce (see the module
        docstring) is left as it is and ``False`` returned.
    """
    road = getattr(unwrapped, "road", None)
    if type(road) not in (Road, FastRoad) or road.objects or road.record_history:
        return False
    if road.neighbour_vehicles_connected_lanes or not all(type(v) in FAST_OF or type(v) in FAST_TYPES
                                                           for v in road.vehicles):
        return False
    lanes = attach_geometry(road.network)
    if lanes is None:
        return False
    road._fs_lanes, road._fs_frame = lanes, None
    road.__class__ = FastRoad
    return speed_up_vehicles(road)


class _FastReset:
    """``env._reset`` of an accelerated env: highway-env's ``_reset`` (new road and vehicles), then
    :func:`speed_up_scene`. An instance attribute, so that deep copies of the env keep it."""

    def __init__(self, env):
        self.env = env

    def __call__(self) -> None:
        type(self.env)._reset(self.env)
        speed_up_scene(self.env)


def accelerate(env):
    """Switch ``env`` (a highway-env env, wrapped or not) to the fast simulation from its next ``reset`` on
    (and its current scene, if any); returns ``env``.

    Falls back to highway-env's own simulation, with a warning, where :func:`supported` is false.
    """
    unwrapped = env.unwrapped
    if not supported():
        return env
    if not isinstance(unwrapped.__dict__.get("_reset"), _FastReset):
        unwrapped._reset = _FastReset(unwrapped)
    if getattr(unwrapped, "road", None) is not None:
        speed_up_scene(unwrapped)
    return env


def is_accelerated(env) -> bool:
    """Whether ``env``'s current scene runs on the fast simulation (its road is a :class:`FastRoad`)."""
    return type(getattr(env.unwrapped, "road", None)) is FastRoad
