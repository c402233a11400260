"""highway-env's ``Kinematics`` observation without pandas: the same array, about a third of the env step less.

``KinematicObservation.observe`` builds a pandas DataFrame per step (one record per observed vehicle,
``to_dict`` of the ego vehicle once more per other vehicle, pandas ``clip`` and column selection): a third of
``highway-fast-v0``'s step time on this project's machines (``scripts/bench_env.py``). :class:`FastKinematicObservation`
computes the identical float32 array with numpy from the same ``to_dict`` records, in the same float64
arithmetic (``utils.lmap`` and ``np.clip`` on the same values), so observations, recorded demos, replays and
SB3 agents are unchanged bit for bit (tested step by step against highway-env's own ``observe`` over every
option: features, absolute, normalize, clip, order, see_behind, observe_intentions).

:class:`FastKinematics` is the wrapper :func:`irl_gym.highway.env.make_highway_env` applies: highway-env makes a
new observation type at every ``reset`` (``define_spaces``), so after each ``define_spaces`` (a hook on the
env instance, kept by deep copies of it, so that the reset's own observation is computed the fast way too) and
after each reset it swaps a plain ``KinematicObservation`` for the fast one with the same settings. Anything
else (another observation type, a subclass) is left alone.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from highway_env import utils
from highway_env.envs.common.observation import KinematicObservation
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

_RELATIVE = ("x", "y", "vx", "vy")
_PLAIN_TO_DICT = (Vehicle.to_dict, RoadObject.to_dict)  # both subtract the origin's x, y, vx, vy and nothing else


class FastKinematicObservation(KinematicObservation):
    """:class:`highway_env.envs.common.observation.KinematicObservation` with a numpy ``observe``."""

    def observe(self) -> np.ndarray:
        if not self.env.road:
            return np.zeros(self.space().shape)
        ego = self.observer_vehicle
        ego_d = ego.to_dict()
        records = [ego_d]
        close = self.env.road.close_objects_to(ego, self.env.PERCEPTION_DISTANCE, count=self.vehicles_count - 1,
                                               see_behind=self.see_behind, sort=self.order == "sorted",
                                               vehicles_only=not self.include_obstacles)
        for v in close[-self.vehicles_count + 1:] if close else ():
            if type(v).to_dict not in _PLAIN_TO_DICT:  # a class with its own to_dict: let it handle the origin
                records.append(v.to_dict(None if self.absolute else ego, observe_intentions=self.observe_intentions))
                continue
            d = v.to_dict(None, observe_intentions=self.observe_intentions)
            if not self.absolute:  # what to_dict(origin) does, with the ego's record made once
                for key in _RELATIVE:
                    d[key] -= ego_d[key]
            records.append(d)
        if any(f not in d for d in records for f in self.features):  # pandas' NaN-filling / KeyError cases
            return super().observe()
        obs = np.array([[d[f] for f in self.features] for d in records], dtype=np.float64)
        if self.normalize:
            self._normalize(obs)
        if obs.shape[0] < self.vehicles_count:
            obs = np.concatenate([obs, np.zeros((self.vehicles_count - obs.shape[0], len(self.features)))])
        if self.order == "shuffled":
            self.env.np_random.shuffle(obs[1:])
        return obs.astype(self.space().dtype)

    def _normalize(self, obs: np.ndarray) -> None:
        """``normalize_obs`` on the array's columns (same lazy default ranges, same lmap and clip)."""
        if not self.features_range:
            self.normalize_obs({})  # sets highway-env's default ranges from the ego's side lanes, touches nothing
        for feature, f_range in self.features_range.items():
            if feature in self.features:
                j = self.features.index(feature)
                col = utils.lmap(obs[:, j], [f_range[0], f_range[1]], [-1, 1])
                obs[:, j] = np.clip(col, -1, 1) if self.clip else col


def speed_up(unwrapped) -> bool:
    """Swap ``unwrapped.observation_type`` for :class:`FastKinematicObservation` if it is a plain
    ``KinematicObservation``; returns whether it did."""
    ot = getattr(unwrapped, "observation_type", None)
    if type(ot) is not KinematicObservation:
        return False
    fast = FastKinematicObservation.__new__(FastKinematicObservation)
    fast.__dict__.update(ot.__dict__)
    unwrapped.observation_type = fast
    return True


class _FastDefineSpaces:
    """``env.define_spaces`` of a :class:`FastKinematics` env: highway-env's, then :func:`speed_up`."""

    def __init__(self, env):
        self.env = env

    def __call__(self) -> None:
        type(self.env).define_spaces(self.env)
        speed_up(self.env)


class FastKinematics(gym.Wrapper):
    """Drive highway-env's ``Kinematics`` observation with :class:`FastKinematicObservation` (from the next
    ``define_spaces``, i.e. ``reset``, on)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        unwrapped = env.unwrapped
        if callable(getattr(type(unwrapped), "define_spaces", None)) and \
                not isinstance(unwrapped.__dict__.get("define_spaces"), _FastDefineSpaces):
            unwrapped.define_spaces = _FastDefineSpaces(unwrapped)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        speed_up(self.env.unwrapped)
        return obs, info
