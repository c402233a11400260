"""Evaluate a learned highway reward without RL: held-out likelihood, and a planner driving with it.

- :func:`heldout_likelihood`: mean log-likelihood and rank of held-out demos among their candidates.
- :func:`planner_episodes`: plan with the (loss-free) beam search under the learned cost from each seed,
  then replay the plans through :func:`irl_gym.highway.metrics.rollout_episodes` to get measured episodes for
  :func:`irl_gym.highway.metrics.style_metrics`. The env is deterministic given seed and actions, so the
  replay is exactly the planned trajectory.
"""

from __future__ import annotations

import numpy as np

from irl_gym.trajectory.rollout import cached_map
from irl_gym.rewards import LinearReward, RewardModel
from irl_gym.highway.domain import HIGHWAY
from irl_gym.highway.metrics import rollout_episodes
from irl_gym.highway.env import make_highway_env
from irl_gym.trajectory.maxent import demo_ranks, log_likelihoods


class OpenLoop:
    """Replays a fixed action sequence (IDLE after its end)."""

    def __init__(self, actions):
        self.actions, self.t = [int(a) for a in actions], 0

    def reset(self, seed=None):
        self.t = 0

    def __call__(self, obs, env):
        a = self.actions[self.t] if self.t < len(self.actions) else 1
        self.t += 1
        return a


def plan_actions(reward: RewardModel, seeds, *, env_config: dict | None, horizon: int, beam: int = 3,
                 reserve: int = 0, crash: str = "absorbing", workers: int = 1, progress: bool = False,
                 cache_dir: str | None = None, options: list | None = None) -> list[list[int]]:
    """Beam-search plans (action lists) under ``reward`` (cost = -reward) from each seed (``reserve``: safe
    nodes kept beside the beam; ``crash``: ``"absorbing"`` or ``"infeasible"``; see
    :mod:`irl_gym.highway.planner`). ``cache_dir``: read and write the plans in the candidate cache (a plan is
    a function of its job: the same reward, seed and settings give the same plan). ``options``: the reset
    options per seed (default none)."""
    if reward.feature_map is None:
        raise ValueError("planner evaluation needs a reward with its feature-map config")
    seeds = list(seeds)
    options = [None] * len(seeds) if options is None else list(options)
    jobs = [{"domain": HIGHWAY.name, "env_config": env_config, "seed": int(s), "options": o, "features": reward.feature_map,
             "horizon": int(horizon), "reward": reward.to_dict(), "beam": beam}
            | ({"reserve": int(reserve)} if reserve else {}) | ({"crash": crash} if crash != "absorbing" else {})
            for s, o in zip(seeds, options)]
    return [t.actions.tolist() for t in cached_map("plans", jobs, cache_dir, workers=workers, progress=progress, desc="plan", unit="plan")]


def planner_episodes(reward: RewardModel, seeds, *, env_config: dict | None = None, horizon: int = 30,
                     beam: int = 3, reserve: int = 0, crash: str = "absorbing", workers: int = 1,
                     progress: bool = False, cache_dir: str | None = None) -> list:
    """Measured episodes of the planner driving under ``reward`` from each seed."""

    plans = plan_actions(reward, seeds, env_config=env_config, horizon=horizon, beam=beam, reserve=reserve,
                         crash=crash, workers=workers, progress=progress, cache_dir=cache_dir)
    env = make_highway_env(env_config)
    out = []
    for s, acts in zip(seeds, plans):
        out += rollout_episodes(env, OpenLoop(acts), [int(s)], max_steps=horizon)
    env.close()
    return out


def heldout_likelihood(reward: LinearReward, demo_phi: np.ndarray, cand_phi: list[np.ndarray], beta: float = 1.0) -> dict:
    """Mean log-likelihood, mean rank and top-1 rate of held-out demos among their candidates."""

    w = reward.cost_weights
    ranks = demo_ranks(w, demo_phi, cand_phi)
    return {"mean_log_likelihood": float(log_likelihoods(w, demo_phi, cand_phi, beta).mean()),
            "mean_rank": float(ranks.mean()), "top1": float(np.mean(ranks == 0)),
            "mean_candidates": float(np.mean([len(c) for c in cand_phi]))}
