"""Agents on highway-env: SB3 agents trained on a learned reward, BC policies and scripted experts,
behind one "agent directory" format so ``irl-gym evaluate`` treats them alike.

An agent directory holds ``agent.json`` (``{"kind": "sb3"|"bc"|"expert", "env_config": ..., "observation": ...,
...}``; ``observation`` is the full observation config the policy was trained on, see :func:`agent_env_config`) and
the kind's files (``model.zip`` for SB3, ``policy.npz`` for BC, ``reward.npz`` — the reward an SB3 agent was
trained on). A scripted expert can also be named directly as ``expert:STYLE``.

Training SB3 agents on a learned reward (and how a crash is valued) is :mod:`irl_gym.highway.training`.
"""

from __future__ import annotations

import json
import os
import pathlib

import gymnasium as gym
import numpy as np

from irl_gym.atomic import write_json_atomic
from irl_gym.bc import BCPolicy
from irl_gym.demos import Demonstrations
from irl_gym.features import make_feature_map
from irl_gym.highway.env import LEGACY_OBSERVATION, highway_config, make_highway_env, merge_config, observation_config
from irl_gym.highway.experts import StyleExpert, style_params
from irl_gym.highway.features import HighwayMeasurements
from irl_gym.highway.metrics import rollout_episodes, style_metrics
from irl_gym.rewards import load_reward
from irl_gym.trajectory.learn import env_config_of

AGENT_FILE = "agent.json"


def observation_of(demos: Demonstrations) -> dict | None:
    """The observation config the demos were recorded with: the env spec's (the full config the recorder's env
    was made with), else the one :func:`env_config_of` resolves to; ``None`` when the dataset records neither."""
    spec = demos.metadata.get("env_spec")
    if spec:
        try:
            obs = (json.loads(spec).get("kwargs", {}).get("config") or {}).get("observation")
        except (TypeError, json.JSONDecodeError, AttributeError):
            obs = None
        if obs is not None:
            return obs
    if demos.metadata.get("irl_gym", {}).get("env_config") is not None:
        return observation_config(env_config_of(demos))
    return None


def read_agent(agent: str | os.PathLike) -> dict:
    """The agent description: ``agent.json`` of a directory, or ``{"kind": "expert", ...}`` for ``expert:STYLE``."""
    s = str(agent)
    if s.startswith("expert:"):

        style = s.split(":", 1)[1]
        style_params(style)  # validates the style name
        return {"kind": "expert", "style": style, "env_config": None}
    path = pathlib.Path(agent)
    if not (path / AGENT_FILE).is_file():
        raise FileNotFoundError(f"{s!r} is not an agent directory (no {AGENT_FILE}) nor 'expert:STYLE'")
    meta = json.loads((path / AGENT_FILE).read_text())
    if meta.get("kind") not in ("sb3", "bc", "expert"):
        raise ValueError(f"{path / AGENT_FILE}: unknown agent kind {meta.get('kind')!r}")
    return meta


def load_policy(agent: str | os.PathLike):
    """A policy usable by :func:`irl_gym.highway.metrics.rollout_episodes` (``predict`` or ``(obs, env)``)."""
    meta = read_agent(agent)
    if meta["kind"] == "expert":

        return StyleExpert(meta["style"], noise=float(meta.get("noise", 0.0)), seed=0)
    path = pathlib.Path(agent)
    if meta["kind"] == "bc":

        return BCPolicy.load(path)
    from stable_baselines3 import DQN, PPO  # lazy: heavy dependency, imported where used

    cls = {"dqn": DQN, "ppo": PPO}[meta["algo"]]
    return cls.load(path / meta.get("model", "model.zip"), device="cpu")


def agent_observation(meta: dict) -> dict | None:
    """The observation config an agent was trained on (``None`` for a scripted expert, which reads the state).

    ``agent.json``'s ``"observation"``; agents saved before it was recorded saw
    :data:`irl_gym.highway.env.LEGACY_OBSERVATION` with their own ``env_config``'s observation merged in.
    """

    if meta.get("kind") == "expert":
        return None
    if meta.get("observation") is not None:
        return meta["observation"]
    return merge_config(LEGACY_OBSERVATION, (meta.get("env_config") or {}).get("observation") or {})


def agent_env_config(agent_or_meta, env_config: dict | None = None, *, use_agent_config: bool = True) -> dict:
    """The full highway config to run an agent in: its own ``env_config`` (unless ``use_agent_config`` is
    false), ``env_config`` merged on top, and the observation it was trained on (:func:`agent_observation`)
    unless ``env_config`` sets one itself. Traffic may change between evaluations; what the policy sees may not."""

    meta = agent_or_meta if isinstance(agent_or_meta, dict) else read_agent(agent_or_meta)
    cfg = merge_config(highway_config(meta.get("env_config") if use_agent_config else None), env_config or {})
    obs = agent_observation(meta)
    if obs is not None and "observation" not in (env_config or {}):
        cfg["observation"] = obs
    return cfg


def horizon_of(env_config: dict | None) -> int:
    """Decision steps per episode of a highway config (duration x policy frequency)."""

    cfg = highway_config(env_config)
    spec_cfg = gym.spec("highway-fast-v0").kwargs.get("config", {}) or {}
    duration = cfg.get("duration", spec_cfg.get("duration", 30))
    freq = cfg.get("policy_frequency", spec_cfg.get("policy_frequency", 1))
    return int(round(duration * freq))


def save_bc_agent(policy, out: str | os.PathLike, env_config: dict | None, observation: dict | None = None) -> pathlib.Path:
    """Write a BC policy as an agent directory; ``observation``: the observation config of the demos it was
    cloned from (default: ``env_config``'s, see :func:`irl_gym.highway.env.observation_config`)."""

    out = pathlib.Path(out)
    policy.save(out)
    write_json_atomic(out / AGENT_FILE, {"kind": "bc", "env_config": env_config,
                                   "observation": observation or observation_config(env_config),
                                   "best_epoch": policy.history.best_epoch})
    return out


def check_agent_observation(agent, policy, env, env_config: dict) -> None:
    """Refuse to run ``policy`` (loaded from ``agent``) in ``env`` (made from ``env_config``) when the env's
    observations have another shape than the ones it was trained on: a clear error naming both, instead of
    numpy's broadcasting error deep in the first ``predict``. Policies without an observation space pass."""
    space = getattr(policy, "observation_space", None)
    if getattr(space, "shape", None) is not None and space.shape != env.observation_space.shape:
        raise ValueError(f"agent {str(agent)!r} takes observations of shape {space.shape}, but its env config's observation "
                         f"{env_config.get('observation')} gives {env.observation_space.shape}: set \"observation\" in its "
                         f"{AGENT_FILE} (or in --env-config) to the one it was trained on")


def open_agent(agent, env_config: dict | None = None, *, use_agent_config: bool = True):
    """``(policy, env, cfg)``: ``agent`` loaded, and a highway env made from :func:`agent_env_config` (``cfg``),
    checked by :func:`check_agent_observation` (the env is closed before the error is raised). The caller
    closes ``env``."""

    cfg = agent_env_config(agent, env_config, use_agent_config=use_agent_config)
    policy = load_policy(agent)
    env = make_highway_env(cfg)
    try:
        check_agent_observation(agent, policy, env, cfg)
    except ValueError:
        env.close()
        raise
    return policy, env, cfg


def evaluate_agent(agent: str | os.PathLike, episodes: int = 10, seed: int = 100, env_config: dict | None = None,
                   *, use_agent_config: bool = True) -> dict:
    """Style metrics and env return of an agent over ``episodes`` seeds ``seed, seed+1, ...``.

    Returns ``{"agent", "kind", "seeds", "metrics" (StyleMetrics), "env_return": (mean, lo, hi),
    "learned_return": (mean, lo, hi) | None, "episodes": [...]}``.
    """

    meta = read_agent(agent)
    policy, env, _ = open_agent(agent, env_config, use_agent_config=use_agent_config)
    seeds = list(range(seed, seed + episodes))
    reward = None
    if meta["kind"] == "sb3" and meta.get("reward"):

        reward = load_reward(pathlib.Path(agent) / meta["reward"])
    features = make_feature_map(reward.feature_map) if reward is not None and reward.feature_map else None
    eps = rollout_episodes(env, policy, seeds, measurements=HighwayMeasurements(), features=features)
    env.close()
    returns = np.array([ep.rewards.sum() for ep in eps])
    learned = np.array([reward(ep.features).sum() for ep in eps]) if reward is not None and eps[0].features is not None else None
    return {"agent": str(agent), "kind": meta["kind"], "seeds": seeds, "metrics": style_metrics(eps),
            "env_return": _mean_ci(returns), "learned_return": None if learned is None else _mean_ci(learned), "episodes": eps}


def _mean_ci(x: np.ndarray) -> tuple[float, float, float]:
    from scipy import stats  # lazy: heavy dependency, imported where used

    m = float(np.mean(x))
    if len(x) < 2:
        return m, float("nan"), float("nan")
    h = float(stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x)))
    return m, m - h, m + h
