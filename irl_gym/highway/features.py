"""Highway-env feature maps read from the simulator state: reward features and raw style measurements.

Both maps take the *unwrapped* highway env (after the step) through ``env`` and read
``env.vehicle`` / ``env.road`` (see :mod:`irl_gym.highway.scene`), because the Kinematics observation drops
cars more than two lengths behind the ego. Both keep a little per-episode memory (previous lane and speed);
``reset(env, obs)`` syncs it to the env's current state, so it may also be called mid-episode (e.g. after
restoring a deep-copied env).

:class:`HighwayFeatures` (reward features, normalised and smooth), in vector order:

====================  ===========================================================================  ========
name                  meaning [unit]                                                               range
====================  ===========================================================================  ========
``speed``             forward speed / ``speed_scale`` (40 m/s, highway-env's MAX_SPEED) [-]         [0, 1]
``lane_position``     lateral offset from the leftmost lane centre / (width * (lanes - 1)) [-]      ~[0, 1]
``lane_change``       1 when the ego's lane index changed during this step, else 0 [-]              {0, 1}
``collision``         1 when the ego has crashed [-]                                               {0, 1}
``off_road``          1 when the ego is off the road [-]                                           {0, 1}
``front_closeness``   exp(-g^2 / 2 sigma^2), g = bumper gap to the car ahead in the ego lane [-]    [0, 1]
``rear_closeness``    same for the car behind in the ego lane (being tailgated / cutting in) [-]    [0, 1]
``left_closeness``    same for the nearest car (ahead or behind) in the left lane; 0 at the edge    [0, 1]
``right_closeness``   same for the nearest car in the right lane; 0 at the edge [-]                [0, 1]
``nearest_closeness`` same for the nearest car in any lane, g = centre distance - car length [-]    [0, 1]
``front_headway``     min(time headway to the car ahead, 5 s) / 5 s; 1 with no car ahead [-]        [0, 1]
``accelerating``      max(speed change over the step, 0) / ``accel_scale`` (5 m/s) [-]              [0, 1]
``braking``           max(-speed change over the step, 0) / ``accel_scale`` (5 m/s) [-]             [0, 1]
====================  ===========================================================================  ========

``sigma`` (default 15 m) sets the closeness length scale: a gap of 15 m gives 0.61, 30 m gives 0.14.

:class:`HighwayMeasurements` (raw SI quantities for :func:`irl_gym.highway.metrics.style_metrics`):
``time_s`` (env time after the step, s), ``x_m`` (longitudinal position, m), ``speed_mps`` (forward speed,
m/s), ``acceleration_mps2`` (speed change over the step / step duration, m/s^2), ``lane_index`` (0 = leftmost),
``lateral_m`` (offset from lane 0's centre, m), ``lane_change`` (0/1), ``crashed`` (0/1), ``on_road`` (0/1),
``front_gap_m`` / ``rear_gap_m`` (bumper gaps in the ego lane, m, capped at 200 = none),
``front_headway_s`` (front gap / ego speed, s), ``rear_headway_s`` (rear gap / follower's speed, s),
``left_gap_m`` / ``right_gap_m`` (nearest car in the side lane, m; 200 at the road edge or none),
``clearance_m`` (centre distance to the nearest other car, m, capped at 200).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from irl_gym.features.base import make_feature_map, register_feature_map
from irl_gym.highway import scene

HEADWAY_CAP_S = 5.0
"""Time headways above this are treated as "free road" by the reward feature [s]."""


def _unwrapped(env):
    if env is None:
        raise ValueError(
            "highway feature maps read the simulator state: pass the env (env.unwrapped) as `env=`, got None"
        )
    u = getattr(env, "unwrapped", env)
    if getattr(u, "vehicle", None) is None or getattr(u, "road", None) is None:
        raise ValueError(f"`env` must be a highway-env env with a vehicle and a road, got {type(u).__name__}")
    return u


def _read_state(env) -> dict[str, Any]:
    """Everything both maps need, read once from the unwrapped env (SI units)."""
    u = _unwrapped(env)
    ego, road = u.vehicle, u.road
    lane_index = ego.lane_index
    own = scene.lane_gaps(road, ego, lane_index)
    left_idx, right_idx = scene.side_lane_indices(road, lane_index)
    left = scene.lane_gaps(road, ego, left_idx) if left_idx is not None else None
    right = scene.lane_gaps(road, ego, right_idx) if right_idx is not None else None
    n_lanes = scene.lane_count(road, lane_index)
    width = road.network.get_lane(lane_index).width_at(0.0)
    return {
        "ego": ego,
        "time": float(u.time),
        "dt": 1.0 / float(u.config["policy_frequency"]),
        "speed": scene.forward_speed(ego),
        "lane": int(lane_index[2]),
        "lateral": scene.lateral_position(road, ego),
        "lane_span": width * max(n_lanes - 1, 1),
        "own": own,
        "left": left,
        "right": right,
        "nearest": scene.nearest_distance(road, ego),
        "crashed": bool(ego.crashed),
        "on_road": bool(ego.on_road),
    }


def _front_headway(st: dict[str, Any]) -> float:
    """The ``front_headway`` feature of the state ``st``: min(gap to the car ahead / ego speed, 5 s) / 5 s, 1 with none."""
    own = st["own"]
    headway = own.front_gap / max(st["speed"], 1.0) if own.has_front else HEADWAY_CAP_S
    return min(headway, HEADWAY_CAP_S) / HEADWAY_CAP_S


class _HighwayMap:
    """Shared memory handling: previous lane index and forward speed."""

    kind = "highway"
    names: tuple[str, ...] = ()

    def __init__(self):
        self._prev_lane: int | None = None
        self._prev_speed: float | None = None

    @property
    def dim(self) -> int:
        return len(self.names)

    def reset(self, env, obs: Any = None) -> None:
        """Sync the per-episode memory (previous lane and speed) to ``env``'s current state."""
        self._sync(_read_state(env))

    def _sync(self, st: dict[str, Any]) -> None:
        """Set the per-episode memory from the state ``st`` (:func:`_read_state`); maps with more memory extend it."""
        self._prev_lane, self._prev_speed = st["lane"], st["speed"]

    def _step_memory(self, st: dict[str, Any]) -> tuple[float, float]:
        """``(lane_changed, speed_change_mps)`` since the previous call (0, 0 without memory)."""
        changed = 0.0 if self._prev_lane is None else float(st["lane"] != self._prev_lane)
        dv = 0.0 if self._prev_speed is None else st["speed"] - self._prev_speed
        self._prev_lane, self._prev_speed = st["lane"], st["speed"]
        return changed, dv


@register_feature_map("highway")
class HighwayFeatures(_HighwayMap):
    """Normalised, smooth reward features of a highway-env transition (see the module docstring table).

    Args:
        sigma: length scale of the Gaussian closeness features [m], > 0.
        speed_scale: forward speed that maps to ``speed == 1`` [m/s], > 0.
        accel_scale: speed change per step that maps to ``accelerating == 1`` / ``braking == 1`` [m/s], > 0.

    Example:
        >>> from irl_gym.highway import make_highway_env
        >>> env = make_highway_env({"duration": 5})
        >>> obs, _ = env.reset(seed=0)
        >>> phi = HighwayFeatures()
        >>> phi.reset(env.unwrapped, obs)
        >>> next_obs, *_ = env.step(1)
        >>> phi(obs, 1, next_obs, env.unwrapped).shape
        (13,)
    """

    kind = "highway"
    names = (
        "speed",
        "lane_position",
        "lane_change",
        "collision",
        "off_road",
        "front_closeness",
        "rear_closeness",
        "left_closeness",
        "right_closeness",
        "nearest_closeness",
        "front_headway",
        "accelerating",
        "braking",
    )

    def __init__(self, sigma: float = 15.0, speed_scale: float = 40.0, accel_scale: float = 5.0):
        super().__init__()
        for name, value in (("sigma", sigma), ("speed_scale", speed_scale), ("accel_scale", accel_scale)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"HighwayFeatures {name} must be a positive number, got {value!r}")
        self.sigma = float(sigma)
        self.speed_scale = float(speed_scale)
        self.accel_scale = float(accel_scale)

    def config(self) -> dict[str, Any]:
        return {"kind": self.kind, "sigma": self.sigma, "speed_scale": self.speed_scale, "accel_scale": self.accel_scale}

    def _closeness(self, gap: float, present: bool = True) -> float:
        return float(np.exp(-0.5 * (gap / self.sigma) ** 2)) if present else 0.0

    def __call__(self, obs: Any, action: Any, next_obs: Any, env=None) -> np.ndarray:
        """Features of the transition that just happened in ``env`` (unwrapped, after the step): ``(13,) float64``."""
        st = _read_state(env)
        changed, dv = self._step_memory(st)
        own, left, right = st["own"], st["left"], st["right"]
        nearest_gap = max(st["nearest"] - st["ego"].LENGTH, 0.0)
        return np.array(
            [
                st["speed"] / self.speed_scale,
                st["lateral"] / st["lane_span"],
                changed,
                float(st["crashed"]),
                float(not st["on_road"]),
                self._closeness(own.front_gap, own.has_front),
                self._closeness(own.rear_gap, own.has_rear),
                0.0 if left is None else self._closeness(left.min_gap, left.has_front or left.has_rear),
                0.0 if right is None else self._closeness(right.min_gap, right.has_front or right.has_rear),
                self._closeness(nearest_gap, st["nearest"] < scene.MAX_RANGE_M),
                _front_headway(st),
                min(max(dv, 0.0) / self.accel_scale, 1.0),
                min(max(-dv, 0.0) / self.accel_scale, 1.0),
            ],
            dtype=np.float64,
        )


    _STOPPED = ("speed", "lane_change", "accelerating", "braking")

    def absorbing(self, phi: np.ndarray) -> np.ndarray:
        """Features of the absorbing state after a terminal (crash) step with features ``phi``.

        highway-env brakes a crashed car to a standstill (``Vehicle.clip_actions``: acceleration = -speed,
        no steering) and ends the episode, so the state that persists to the horizon is the crash scene
        with the ego stopped: ``speed``, ``lane_change``, ``accelerating`` and ``braking`` are 0, the crash
        flag and the geometry (closeness, headway, lane position) keep their crash-step values. Valuing the
        crash this way (not as the crash step repeated) means a crash at speed does not lock in a high
        ``speed`` feature for the rest of the horizon.
        """
        out = np.array(phi, dtype=np.float64, copy=True)
        if out.shape != (len(self.names),):
            raise ValueError(f"{type(self).__name__}.absorbing: phi must have shape ({len(self.names)},), got {out.shape}")
        out[[self.names.index(n) for n in self._STOPPED]] = 0.0
        return out


SPEED_CENTRES_MPS: tuple[float, ...] = (17.5, 20.0, 22.5, 25.0, 27.5, 30.0)
"""Centres of :class:`HighwayStyleFeatures`' speed bumps [m/s] (traffic drives 21-24 m/s)."""
HEADWAY_CENTRES_S: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0)
"""Centres of :class:`HighwayStyleFeatures`' headway bumps [s] (``time_behind`` counts headways < 1 s)."""
STYLE_BASE_NAMES: tuple[str, ...] = tuple(n for n in HighwayFeatures.names if n not in ("accelerating", "braking"))
"""The :class:`HighwayFeatures` that :class:`HighwayStyleFeatures` keeps (all but the speed-change rates)."""


@register_feature_map("highway_style")
class HighwayStyleFeatures(HighwayFeatures):
    """Features for learning driving *styles*: :class:`HighwayFeatures` without its two rate features, plus
    Gaussian bumps over forward speed and front time headway.

    A linear reward over monotone features (``speed``, ``front_headway``) can only prefer *more* or *less*
    of them, so the best trajectory under it sits at an extreme (the fastest speed, the smallest or the
    largest gap) even when the demonstrator keeps a set-point (a tailgater's 0.9 s, an evasive driver's
    21 m/s). Bumps ``exp(-(x - c)^2 / 2 w^2)`` at a few centres ``c`` let the same linear reward prefer a
    *value*: the learned weights over the bumps are a (smoothed) preference profile over speed and headway.
    ``accelerating`` and ``braking`` are left out: they measure the speed *change* a planner sets directly,
    so a weight of either sign on one of them is collected by oscillating (``FASTER``, ``SLOWER``, ...)
    rather than by driving in a style; how a style brakes follows from the speed and gap it prefers.

    The vector is :data:`STYLE_BASE_NAMES` followed by ``speed_<c>`` for ``c`` in :data:`SPEED_CENTRES_MPS`
    (width ``speed_width`` m/s) and ``headway_<c>`` for ``c`` in :data:`HEADWAY_CENTRES_S` (width
    ``headway_width`` s; the headway is the one of ``front_headway``, ``5 s`` with no car ahead).

    With ``lane_change_gain`` one more feature follows the bumps: ``lane_change_gain``, the front headway a lane
    change bought, ``lane_change * clip(h - h_prev, 0, 1)`` with ``h`` the ``front_headway`` feature after the step
    and ``h_prev`` the one before it (in the lane the ego left). ``lane_change`` alone pays or charges every lane
    change alike, so a reward over it can only prefer changing lanes more or less often; with the gain it can pay
    for a change that leaves a slow car behind and charge one that buys nothing, which is how a driver who passes
    to go faster chooses when to change lanes.

    Args:
        speed_width: width of the speed bumps [m/s], > 0.
        headway_width: width of the headway bumps [s], > 0.
        lane_change_gain: add the ``lane_change_gain`` feature (default ``False``: the 24 features above).
        **kwargs: :class:`HighwayFeatures` options.

    Example:
        >>> HighwayStyleFeatures().dim
        24
    """

    kind = "highway_style"
    names = STYLE_BASE_NAMES + tuple(f"speed_{c:g}" for c in SPEED_CENTRES_MPS) + tuple(
        f"headway_{c:g}" for c in HEADWAY_CENTRES_S)
    _STOPPED = ("speed", "lane_change") + tuple(f"speed_{c:g}" for c in SPEED_CENTRES_MPS)
    _BASE = [HighwayFeatures.names.index(n) for n in STYLE_BASE_NAMES]
    _SPEED, _HEADWAY = HighwayFeatures.names.index("speed"), HighwayFeatures.names.index("front_headway")
    _CHANGE = HighwayFeatures.names.index("lane_change")

    def __init__(self, speed_width: float = 1.25, headway_width: float = 0.3, lane_change_gain: bool = False, **kwargs):
        super().__init__(**kwargs)
        for name, value in (("speed_width", speed_width), ("headway_width", headway_width)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"HighwayStyleFeatures {name} must be a positive number, got {value!r}")
        if not isinstance(lane_change_gain, bool):
            raise ValueError(f"HighwayStyleFeatures lane_change_gain must be true or false, got {lane_change_gain!r}")
        self.speed_width = float(speed_width)
        self.headway_width = float(headway_width)
        self.lane_change_gain = lane_change_gain
        if lane_change_gain:
            self.names = type(self).names + ("lane_change_gain",)
            self._STOPPED = type(self)._STOPPED + ("lane_change_gain",)
        self._prev_headway: float | None = None
        self._speed_c = np.asarray(SPEED_CENTRES_MPS)
        self._headway_c = np.asarray(HEADWAY_CENTRES_S)

    def config(self) -> dict[str, Any]:
        return super().config() | {"kind": self.kind, "speed_width": self.speed_width, "headway_width": self.headway_width} | (
            {"lane_change_gain": True} if self.lane_change_gain else {})

    def _sync(self, st: dict[str, Any]) -> None:
        super()._sync(st)
        self._prev_headway = _front_headway(st)

    def __call__(self, obs: Any, action: Any, next_obs: Any, env=None) -> np.ndarray:
        """Features of the transition that just happened in ``env`` (unwrapped, after the step): ``(24,) float64``
        (``(25,)`` with ``lane_change_gain``)."""
        base = super().__call__(obs, action, next_obs, env)
        speed = base[self._SPEED] * self.speed_scale
        headway = base[self._HEADWAY] * HEADWAY_CAP_S
        parts = [
            base[self._BASE],
            np.exp(-0.5 * ((speed - self._speed_c) / self.speed_width) ** 2),
            np.exp(-0.5 * ((headway - self._headway_c) / self.headway_width) ** 2),
        ]
        if self.lane_change_gain:
            h, prev = float(base[self._HEADWAY]), self._prev_headway
            changed = float(base[self._CHANGE])
            parts.append([0.0 if prev is None else changed * min(max(h - prev, 0.0), 1.0)])
            self._prev_headway = h
        return np.concatenate(parts)


@register_feature_map("highway_measurements")
class HighwayMeasurements(_HighwayMap):
    """Raw SI quantities per step for style metrics (names and units in the module docstring).

    Example:
        >>> m = HighwayMeasurements()
        >>> m.names[:3]
        ('time_s', 'x_m', 'speed_mps')
    """

    kind = "highway_measurements"
    names = (
        "time_s",
        "x_m",
        "speed_mps",
        "acceleration_mps2",
        "lane_index",
        "lateral_m",
        "lane_change",
        "crashed",
        "on_road",
        "front_gap_m",
        "front_headway_s",
        "rear_gap_m",
        "rear_headway_s",
        "left_gap_m",
        "right_gap_m",
        "clearance_m",
    )

    def config(self) -> dict[str, Any]:
        return {"kind": self.kind}

    def __call__(self, obs: Any, action: Any, next_obs: Any, env=None) -> np.ndarray:
        """Measurements after the step in ``env`` (unwrapped): ``(16,) float64``."""
        st = _read_state(env)
        changed, dv = self._step_memory(st)
        own, left, right = st["own"], st["left"], st["right"]
        cap = scene.MAX_RANGE_M
        return np.array(
            [
                st["time"],
                float(st["ego"].position[0]),
                st["speed"],
                dv / st["dt"],
                float(st["lane"]),
                st["lateral"],
                changed,
                float(st["crashed"]),
                float(st["on_road"]),
                own.front_gap,
                own.front_gap / max(st["speed"], 1.0),
                own.rear_gap,
                own.rear_gap / max(own.rear_speed, 1.0),
                cap if left is None else left.min_gap,
                cap if right is None else right.min_gap,
                st["nearest"],
            ],
            dtype=np.float64,
        )


PROFILE_SPEEDS_MPS: tuple[float, ...] = tuple(float(v) for v in range(16, 32))
"""Forward speeds at which :func:`style_profiles` reads a reward's speed profile [m/s]."""
PROFILE_HEADWAYS_S: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)
"""Front time headways at which :func:`style_profiles` reads a reward's headway profile [s] (5 s: free road)."""


def style_profiles(weights, feature_names, feature_map: dict) -> dict[str, list[list[float]]] | None:
    """What a linear reward over :class:`HighwayStyleFeatures` pays per step for a forward speed and for a front
    time headway: the ``speed`` feature with the speed bumps, and ``front_headway`` with the headway bumps, each
    read at :data:`PROFILE_SPEEDS_MPS` / :data:`PROFILE_HEADWAYS_S` (the other features held fixed).

    Bumps let the reward prefer a set-point, but with nothing tying neighbouring bumps together the fit can also
    make a profile that swings between them (a deep trough between two of the meta-action target speeds, say), which
    a planner steps around and an RL agent is trapped by; the profile shows that at a glance.

    Args:
        weights: the reward's per-feature weights (reward, not cost: :attr:`irl_gym.rewards.LinearReward.weights`).
        feature_names: their names.
        feature_map: the reward's feature-map config.

    Returns:
        ``{"speed": [[v, r], ...], "headway": [[h, r], ...]}``, or ``None`` when ``feature_map`` is not a
        ``highway_style`` config.

    Example:
        >>> fm = HighwayStyleFeatures().config()
        >>> w = [1.0 if n == "speed_25" else 0.0 for n in HighwayStyleFeatures.names]
        >>> prof = style_profiles(w, HighwayStyleFeatures.names, fm)
        >>> max(prof["speed"], key=lambda p: p[1])[0]
        25.0
    """
    if not isinstance(feature_map, dict) or feature_map.get("kind") != HighwayStyleFeatures.kind:
        return None
    fmap = make_feature_map(feature_map)
    w = dict(zip(feature_names, np.asarray(weights, dtype=np.float64)))
    sw, hw = fmap.speed_width, fmap.headway_width

    def speed_r(v: float) -> float:
        return w.get("speed", 0.0) * v / fmap.speed_scale + sum(
            w.get(f"speed_{c:g}", 0.0) * np.exp(-0.5 * ((v - c) / sw) ** 2) for c in SPEED_CENTRES_MPS)

    def headway_r(h: float) -> float:
        return w.get("front_headway", 0.0) * min(h, HEADWAY_CAP_S) / HEADWAY_CAP_S + sum(
            w.get(f"headway_{c:g}", 0.0) * np.exp(-0.5 * ((h - c) / hw) ** 2) for c in HEADWAY_CENTRES_S)

    return {"speed": [[v, float(speed_r(v))] for v in PROFILE_SPEEDS_MPS],
            "headway": [[h, float(headway_r(h))] for h in PROFILE_HEADWAYS_S]}
