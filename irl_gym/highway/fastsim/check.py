"""Lockstep comparison of a fast and a stock highway env: the equality check behind the tests and
``scripts/check_fast_sim.py``.

Two envs (``make_highway_env()`` and ``make_highway_env(fast_observation=False, fast_simulation=False)``) are
reset with the same seed and driven by two copies of the same controller; after every step the observation,
reward, ``terminated``, ``truncated`` and ``info`` must be the same bits and the same types, and so must the
state of every vehicle on the road (position, heading, speed, lanes, targets, timer, action, crash flags), so
that a divergence shows at the step it happens, not when it reaches the observed cars.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import gymnasium as gym
from irl_gym.highway.fast_obs import FastKinematics
from irl_gym.highway.fastsim import accelerate
from irl_gym.highway.env import make_highway_env
from irl_gym.highway.fastsim import is_accelerated
from irl_gym.highway.experts import StyleExpert, style_params

VEHICLE_FIELDS = ("position", "heading", "speed", "lane_index", "target_lane_index", "target_speed", "timer",
                  "action", "crashed", "impact", "speed_index", "DELTA")
"""Vehicle attributes compared after every step (those a vehicle has)."""


def diff(a: Any, b: Any, path: str = "") -> str | None:
    """First difference between two values, or ``None``: exact bits for floats and arrays (``-0.0 != 0.0``,
    NaN equal to NaN), equal types, dicts key by key, sequences item by item."""
    if type(a) is not type(b):
        return f"{path}: type {type(a).__name__} != {type(b).__name__} ({a!r} vs {b!r})"
    if isinstance(a, np.ndarray):
        if a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes():
            return f"{path}: arrays differ\n{a!r}\nvs\n{b!r}"
        return None
    if isinstance(a, (float, np.floating)):
        same = np.float64(a).tobytes() == np.float64(b).tobytes() or (math.isnan(a) and math.isnan(b))
        return None if same else f"{path}: {a!r} != {b!r}"
    if isinstance(a, dict):
        if list(a) != list(b):
            return f"{path}: keys {list(a)} != {list(b)}"
        for k in a:
            d = diff(a[k], b[k], f"{path}[{k!r}]")
            if d:
                return d
        return None
    if isinstance(a, (list, tuple)):
        if len(a) != len(b):
            return f"{path}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            d = diff(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    return None if a == b else f"{path}: {a!r} != {b!r}"


def scene_diff(fast_env, stock_env) -> str | None:
    """First difference between the vehicles of two envs' roads (same order, fields :data:`VEHICLE_FIELDS`)."""
    fv, sv = fast_env.unwrapped.road.vehicles, stock_env.unwrapped.road.vehicles
    if len(fv) != len(sv):
        return f"road: {len(fv)} vehicles != {len(sv)}"
    for i, (f, s) in enumerate(zip(fv, sv)):
        for name in VEHICLE_FIELDS:
            if hasattr(f, name) or hasattr(s, name):
                d = diff(getattr(f, name, None), getattr(s, name, None), f"vehicle {i}.{name}")
                if d:
                    return d
    return None


def step_diff(fast_out: tuple, stock_out: tuple) -> str | None:
    """First difference between two ``env.step`` results (obs, reward, terminated, truncated, info)."""
    for name, a, b in zip(("obs", "reward", "terminated", "truncated", "info"), fast_out, stock_out):
        d = diff(a, b, name)
        if d:
            return d
    return None


class Controller:
    """A controller ``(obs, env) -> action``, deep-copyable with its state: ``"random"`` (seeded uniform
    actions) or an expert style (``StyleExpert(style_params(kind), noise=0.0, seed=seed)``, reset with
    ``seed``, as ``irl_gym.trajectory.rollout.make_controller`` builds it)."""

    def __init__(self, kind: str, seed: int):
        self.kind = kind
        if kind == "random":
            self.rng = np.random.default_rng(seed)
        else:

            self.expert = StyleExpert(style_params(kind), noise=0.0, seed=seed)
            self.expert.reset(seed=seed)

    def __call__(self, obs, env) -> int:
        if self.kind == "random":
            return int(self.rng.integers(env.action_space.n))
        return self.expert(obs, env)


@dataclass
class Report:
    """Outcome of :func:`compare`: episodes and steps compared, and the first mismatch (``None``: all equal)."""

    episodes: int = 0
    steps: int = 0
    copies: int = 0
    mismatch: str | None = None
    accelerated: bool = True
    notes: list[str] = field(default_factory=list)


def _lockstep(fast, stock, ctl_f, ctl_s, obs_f, obs_s, max_steps: int, label: str, report: Report):
    """Step two envs with their controllers for up to ``max_steps`` steps or until the episode ends.

    Returns:
        ``(obs_f, obs_s, done)`` after the last step, or ``None`` at the first difference (then in
        ``report.mismatch``).
    """
    done = False
    for t in range(max_steps):
        a_f, a_s = ctl_f(obs_f, fast), ctl_s(obs_s, stock)
        if a_f != a_s:
            report.mismatch = f"{label} step {t}: controllers chose {a_f} vs {a_s}"
            return None
        out_f, out_s = fast.step(a_f), stock.step(a_s)
        report.steps += 1
        d = step_diff(out_f, out_s) or scene_diff(fast, stock)
        if d:
            report.mismatch = f"{label} step {t} (action {a_f}): {d}"
            return None
        obs_f, obs_s = out_f[0], out_s[0]
        done = bool(out_f[2] or out_f[3])
        if done:
            break
    return obs_f, obs_s, done


def make_pair(config: dict | None = None, env_id: str | None = None) -> tuple:
    """``(fast, stock)`` envs: irl-gym's (:func:`~irl_gym.highway.env.make_highway_env` with and without
    ``fast_observation``/``fast_simulation``), or, with ``env_id``, ``gym.make(env_id, config=config)`` with the
    layer (:func:`~irl_gym.highway.fastsim.accelerate` and the numpy observation) and without."""
    if env_id is None:

        return make_highway_env(config), make_highway_env(config, fast_observation=False, fast_simulation=False)


    kwargs = {} if config is None else {"config": config}
    return FastKinematics(accelerate(gym.make(env_id, **kwargs))), gym.make(env_id, **kwargs)


def compare(config: dict | None, kind: str, seeds, copy_at: int | None = None, report: Report | None = None,
            env_id: str | None = None) -> Report:
    """Run episodes of ``kind`` (see :class:`Controller`) on a fast and a stock env in lockstep.

    Args:
        config: highway env config overrides (:func:`irl_gym.highway.env.make_highway_env`).
        kind: ``"random"`` or an expert style.
        seeds: reset seeds, one episode each (the controller is seeded with the same seed).
        copy_at: if set, at this step of each episode also ``copy.deepcopy`` both unwrapped envs and their
            controllers, run the copies in lockstep to the end, then finish the originals.
        report: a :class:`Report` to add to.
        env_id: compare ``gym.make(env_id)`` envs instead of irl-gym's (see :func:`make_pair`).

    Returns:
        The report (stops at the first mismatch).
    """

    report = report or Report()
    fast, stock = make_pair(config, env_id)
    horizon = 10 ** 6
    for seed in seeds:
        ctl_f, ctl_s = Controller(kind, seed), Controller(kind, seed)
        (obs_f, info_f), (obs_s, info_s) = fast.reset(seed=seed), stock.reset(seed=seed)
        report.accelerated &= is_accelerated(fast) and not is_accelerated(stock)
        label = f"{kind} config={config} seed={seed}"
        info_f.pop("action"), info_s.pop("action")  # reset's info["action"] is an unseeded action_space.sample()
        d = diff(obs_f, obs_s, "reset obs") or diff(info_f, info_s, "reset info") or scene_diff(fast, stock)
        if d:
            report.mismatch = f"{label}: {d}"
            return report
        done = False
        if copy_at is not None:
            out = _lockstep(fast, stock, ctl_f, ctl_s, obs_f, obs_s, copy_at, label, report)
            if out is None:
                return report
            obs_f, obs_s, done = out
            if not done:
                cf, cs = copy.deepcopy(fast.unwrapped), copy.deepcopy(stock.unwrapped)
                report.copies += 1
                if _lockstep(cf, cs, copy.deepcopy(ctl_f), copy.deepcopy(ctl_s), obs_f, obs_s, horizon,
                             label + " (deepcopy)", report) is None:
                    return report
        if not done and _lockstep(fast, stock, ctl_f, ctl_s, obs_f, obs_s, horizon, label, report) is None:
            return report
        report.episodes += 1
    return report
