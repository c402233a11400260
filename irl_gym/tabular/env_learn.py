"""Exact tabular IRL from demonstrations of a Gymnasium env with a finite model (a ``P`` table, as the toy-text
envs FrozenLake, Taxi and CliffWalking have): the env becomes a :class:`~irl_gym.tabular.mdp.FiniteMDP`, the
episodes state/action paths, and MaxEnt or MMP learns a cost per state.

The learned reward is a :class:`irl_gym.rewards.LinearReward` over
:class:`irl_gym.features.ObservationActionFeatures` of the state an action leads to (``use_next_obs=True``):
weight ``-w_s`` on state ``s``'s one-hot entry, 0 on the actions. :class:`wrappers.LearnedReward` then pays in the
real env what the MDP's planner was paid, one step later: the MDP pays ``w`` of each state a path visits
(the fixed start state included, which no policy changes) to the horizon, the env pays ``w`` of each state
entered, and after a terminal step (FrozenLake's goal or a hole) its absorbing state repeats the terminal state's
features, so the goal's and the holes' values are paid to the horizon as in the MDP, where those states absorb.
With the state an action is taken in (``use_next_obs=False``) the absorbing state would repeat the state
*before* the terminal one, and the goal's value would never be paid.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from irl_gym.features import ObservationActionFeatures
from irl_gym.rewards import LinearReward
from irl_gym.tabular.maxent import MaxEntConfig, maxent_irl
from irl_gym.tabular.mdp import FiniteMDP
from irl_gym.tabular.mmp import MMPConfig, mmp
from irl_gym.tabular.paths import paths_from_demonstrations


def has_finite_model(env: gym.Env) -> bool:
    """Whether ``env`` exposes a transition table ``P`` over Discrete observations and actions."""
    u = env.unwrapped
    return (getattr(u, "P", None) is not None and isinstance(env.observation_space, gym.spaces.Discrete)
            and isinstance(env.action_space, gym.spaces.Discrete))


def learn_tabular(demos, env: gym.Env, *, algo: str = "maxent", horizon: int | None = None) -> tuple[LinearReward, dict[str, Any]]:
    """Learn a per-state reward from ``demos`` of ``env`` by exact MaxEnt (MCE) IRL or MMP.

    Args:
        demos: :class:`irl_gym.demos.Demonstrations` recorded in ``env`` (Discrete state ids as observations).
        env: the env (its ``P`` is read; see :meth:`FiniteMDP.from_gymnasium`).
        algo: ``"maxent"`` or ``"mmp"``.
        horizon: steps per path; default the env's time limit.

    Returns:
        ``(reward, report)``: the :class:`~irl_gym.rewards.LinearReward` (see the module docstring) and
        ``{"algo", "solver": "tabular", "n_states", "n_actions", "horizon", "converged", "iterations"}``.

    Raises:
        ValueError: ``algo`` is neither, the env has no finite model, or the demos do not fit it.
    """
    if algo not in ("maxent", "mmp"):
        raise ValueError(f"algo must be 'maxent' or 'mmp' for tabular IRL, got {algo!r}")
    if not has_finite_model(env):
        raise ValueError(f"env {env.spec.id if env.spec else env!r} has no finite model (P table over Discrete spaces)")
    mdp = FiniteMDP.from_gymnasium(env, horizon=horizon)
    paths = paths_from_demonstrations(demos, mdp)
    if algo == "maxent":
        res = maxent_irl(mdp, paths, MaxEntConfig())
        w, converged, iterations = res.cost_weights * res.beta, res.converged, res.n_iter
    else:
        res = mmp(mdp, paths, MMPConfig())
        w, converged, iterations = res.cost_weights, True, len(res.history.get("objective", []))
    phi = ObservationActionFeatures(env.observation_space, env.action_space, use_next_obs=True)
    weights = np.concatenate([-np.asarray(w, dtype=np.float64), np.zeros(int(env.action_space.n))])
    reward = LinearReward(weights, phi.names, phi.config())
    report = {"algo": algo, "solver": "tabular", "n_states": mdp.n_states, "n_actions": mdp.n_actions,
              "horizon": mdp.horizon, "converged": bool(converged), "iterations": int(iterations)}
    return reward, report
