"""The one highway-env configuration every highway learner, expert and recorder shares.

All highway work in irl-gym runs on ``highway-fast-v0`` with a ``DiscreteMetaAction`` whose cruise-control
set-points are :data:`TARGET_SPEEDS`. Keeping one factory means demonstrations, learned rewards, BC and SB3
agents all see the same action semantics (``0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER``).
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers the highway-* env ids)
import numpy as np
import inspect
from irl_gym.highway.fast_obs import FastKinematics
from irl_gym.highway.fastsim import accelerate

ENV_ID = "highway-fast-v0"
"""Gymnasium id of the base environment (5 Hz simulation, 1 Hz decisions, 3 lanes, 20 cars, 30 s)."""

TARGET_SPEEDS: tuple[float, ...] = tuple(float(v) for v in np.linspace(15.0, 35.0, 5))
"""Speed set-points of ``FASTER``/``SLOWER`` in m/s: 15, 20, 25, 30, 35.

highway-env's default (20, 25, 30) cannot express a fast aggressive driver (traffic drives 21-24 m/s) nor
slow down below traffic. Steps of 5 m/s keep ``SLOWER`` a real brake (a finer grid makes one ``SLOWER``
only ~2 m/s of deceleration per 1 s decision, too weak to avoid rear-ending a slower car)."""

ACTIONS: dict[str, int] = {"LANE_LEFT": 0, "IDLE": 1, "LANE_RIGHT": 2, "FASTER": 3, "SLOWER": 4}
"""Meta-action indices of DiscreteMetaAction. LANE_LEFT moves to a lower lane id (lane 0 is leftmost)."""

OBSERVATION: dict[str, Any] = {"type": "Kinematics"}
"""The observation every learner sees by default: highway-env's own ``Kinematics`` (the ego and its 4 nearest
cars; cars more than two car lengths, 10 m, behind the ego are not listed). ``{"observation": {"see_behind":
True, "vehicles_count": 7}}`` in an env config shows the cars behind too; measured on the evasive MaxEnt agent
(docs/experiments/evasive.md) it did not bring the agent nearer its expert, so the default stays
highway-env's."""

LEGACY_OBSERVATION: dict[str, Any] = {"type": "Kinematics", "see_behind": False, "vehicles_count": 5}
"""The observation of agents saved before ``agent.json`` recorded one (no ``"observation"`` key): highway-env's
default ``Kinematics``, spelled out so that it stays what those agents saw whatever :data:`OBSERVATION` is."""

DEFAULT_CONFIG: dict[str, Any] = {
    "action": {"type": "DiscreteMetaAction", "target_speeds": list(TARGET_SPEEDS)},
    "observation": OBSERVATION,
}
"""Overrides applied on top of highway-fast-v0's own defaults (see :func:`highway_config`)."""


def merge_config(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict update (nested dicts such as ``"action"`` are merged, not replaced)."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_config(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def highway_config(config: dict[str, Any] | None = None) -> dict[str, Any]:
    """The env config dict: :data:`DEFAULT_CONFIG` recursively updated with ``config``.

    Args:
        config: highway-env config overrides, e.g. ``{"duration": 15, "vehicles_count": 10}``.

    Raises:
        ValueError: ``config`` is not a dict, or overrides the action type (every learner must share it).
    """
    if config is None:
        config = {}
    if not isinstance(config, dict):
        raise ValueError(f"env config must be a dict of highway-env options, got {type(config).__name__}: {config!r}")
    merged = merge_config(DEFAULT_CONFIG, config)
    check_ranges(merged)
    if merged["action"].get("type") != "DiscreteMetaAction":
        raise ValueError(
            "env config 'action.type' must stay 'DiscreteMetaAction' (the shared irl-gym action space), "
            f"got {merged['action'].get('type')!r}"
        )
    return merged


_RANGES: dict[str, tuple[type, float, str]] = {
    "lanes_count": (int, 1, "an integer ≥ 1"), "vehicles_count": (int, 0, "an integer ≥ 0"),
    "controlled_vehicles": (int, 1, "an integer ≥ 1"), "duration": (float, 1e-9, "a number > 0"),
    "vehicles_density": (float, 1e-9, "a number > 0"), "policy_frequency": (float, 1e-9, "a number > 0"),
    "simulation_frequency": (float, 1e-9, "a number > 0"),
}


def check_ranges(config: dict[str, Any]) -> None:
    """Refuse highway-env options outside their meaningful range (e.g. a negative lane count), naming the option,
    instead of a numpy error from inside highway-env.

    Example:
        >>> check_ranges({"lanes_count": -1})
        Traceback (most recent call last):
        ...
        ValueError: env config 'lanes_count' must be an integer ≥ 1, got -1
    """
    for key, (kind, low, what) in _RANGES.items():
        if key not in config:
            continue
        v = config[key]
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and v >= low and (kind is float or float(v).is_integer())
        if not ok:
            raise ValueError(f"env config {key!r} must be {what}, got {v!r}")


def observation_config(config: dict[str, Any] | None = None) -> dict[str, Any]:
    """The observation config of a highway config: :data:`OBSERVATION` with ``config["observation"]`` merged in."""
    return highway_config(config)["observation"]


def canonical_observation(obs: dict[str, Any] | None) -> dict[str, Any] | None:
    """``obs`` with highway-env's defaults for a ``Kinematics`` observation filled in, so that two configs that
    make the same observation compare equal (``{"type": "Kinematics"}`` and one that spells out
    ``vehicles_count=5, see_behind=False``). Other observation types are returned as they are."""
    if obs is None or obs.get("type") != "Kinematics":
        return obs

    from highway_env.envs.common.observation import KinematicObservation  # lazy: heavy dependency, imported where used

    params = inspect.signature(KinematicObservation.__init__).parameters.values()
    full = {p.name: p.default for p in params if p.default is not inspect.Parameter.empty} | dict(obs)
    full["features"] = list(full.get("features") or KinematicObservation.FEATURES)
    return full


def make_highway_env(config: dict[str, Any] | None = None, render_mode: str | None = None, *,
                     fast_observation: bool = True, fast_simulation: bool = True) -> gym.Env:
    """Make ``highway-fast-v0`` with the shared irl-gym action config.

    Args:
        config: highway-env config overrides merged into :data:`DEFAULT_CONFIG` (nested dicts merge).
        render_mode: ``None`` or ``"rgb_array"`` (headless 600x150 frames).
        fast_observation: compute the ``Kinematics`` observation with numpy instead of pandas
            (:class:`irl_gym.highway.fast_obs.FastKinematics`: the identical array, a faster step).
        fast_simulation: run the traffic on :mod:`irl_gym.highway.fastsim` (the same bits as highway-env's
            simulation, several times faster); ``False`` gives highway-env's own. Falls back to it, with a
            warning, on a highway-env version the layer was not verified against.

    Returns:
        The env (with gymnasium's usual wrappers, and :class:`~irl_gym.highway.fast_obs.FastKinematics` outermost
        unless ``fast_observation=False``); ``env.unwrapped`` is the ``HighwayEnvFast``.

    Example:
        >>> env = make_highway_env({"duration": 10})
        >>> obs, info = env.reset(seed=0)
        >>> env.unwrapped.vehicle.target_speeds.tolist()
        [15.0, 20.0, 25.0, 30.0, 35.0]
    """
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
    env = gym.make(ENV_ID, config=highway_config(config), render_mode=render_mode)
    if fast_simulation:

        accelerate(env)
    if fast_observation:

        env = FastKinematics(env)
    return env
