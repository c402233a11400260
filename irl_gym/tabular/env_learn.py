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

**Shaping** (``shaping_gamma``). The learned reward is dense and large, and an SB3 agent learns it slowly: what it
must discover is the value of each state under the reward, which the exact model already knows. With
``shaping_gamma=g`` the reward gets Ng, Harada and Russell's (1999) potential-based term
``g * Phi(s') - Phi(s)``, with ``Phi`` the learned reward's own optimal value at discount ``g`` in the model
(:func:`optimal_value`). An agent discounting by ``g`` has the same optimal policies under the shaped reward as
under the plain one, and under the shaped reward the best action's advantage is its expected one-step reward, so
little is left to learn. The shaped reward is over both observations (features with ``previous_obs=True``); in
the absorbing state after a terminal step ``s = s'`` and the shaped reward is 0, as it is for a state valued by
its potential. Give the agent's own discount (SB3's default 0.99): at another discount the term is not
policy-invariant.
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


def optimal_value(mdp: FiniteMDP, reward_entered: np.ndarray, gamma: float, *, tol: float = 1e-10, max_iter: int = 1_000_000) -> np.ndarray:
    """Optimal infinite-horizon value ``V(s) = max_a sum_s' P(s'|s,a) [r(s') + gamma V(s')]`` of a reward of the
    state each step enters, by value iteration to ``tol`` (relative to ``max |V|``). The MDP's absorbing terminal
    states are worth ``r(T) / (1 - gamma)``.

    Raises:
        ValueError: ``gamma`` outside ``(0, 1)`` or ``reward_entered`` not ``(S,)`` finite.
        RuntimeError: value iteration does not converge in ``max_iter`` sweeps.
    """
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must lie in (0, 1) for an infinite-horizon value, got {gamma!r}")
    r = np.asarray(reward_entered, dtype=np.float64)
    if r.shape != (mdp.n_states,) or not np.all(np.isfinite(r)):
        raise ValueError(f"reward_entered must be a finite ({mdp.n_states},) array, got shape {r.shape}")
    T, shape = mdp.transitions, (mdp.n_actions, mdp.n_states)
    expected_r = (T @ r).reshape(shape)
    v = expected_r.max(axis=0)
    for _ in range(max_iter):
        new = (expected_r + gamma * (T @ v).reshape(shape)).max(axis=0)
        if np.max(np.abs(new - v)) <= tol * (1.0 + np.max(np.abs(new))):
            return new
        v = new
    raise RuntimeError(f"value iteration did not converge in {max_iter} sweeps (gamma={gamma})")


def learn_tabular(demos, env: gym.Env, *, algo: str = "maxent", horizon: int | None = None,
                  shaping_gamma: float | None = None) -> tuple[LinearReward, dict[str, Any]]:
    """Learn a per-state reward from ``demos`` of ``env`` by exact MaxEnt (MCE) IRL or MMP.

    Args:
        demos: :class:`irl_gym.demos.Demonstrations` recorded in ``env`` (Discrete state ids as observations).
        env: the env (its ``P`` is read; see :meth:`FiniteMDP.from_gymnasium`).
        algo: ``"maxent"`` or ``"mmp"``.
        horizon: steps per path; default the env's time limit.
        shaping_gamma: add the potential-based shaping term of the module docstring, with the reward's own
            optimal value at this discount (the agent's discount) as the potential; default none.

    Returns:
        ``(reward, report)``: the :class:`~irl_gym.rewards.LinearReward` (see the module docstring) and
        ``{"algo", "solver": "tabular", "n_states", "n_actions", "horizon", "converged", "iterations"}``, plus
        ``"shaping_gamma"`` when shaped.

    Raises:
        ValueError: ``algo`` is neither, the env has no finite model, the demos do not fit it, or
            ``shaping_gamma`` is outside ``(0, 1)``.
    """
    if shaping_gamma is not None and not 0.0 < float(shaping_gamma) < 1.0:
        raise ValueError(f"shaping_gamma must lie in (0, 1) (the agent's discount), got {shaping_gamma!r}")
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
    r = -np.asarray(w, dtype=np.float64)  # the reward of each state entered
    shaped = shaping_gamma is not None
    phi = ObservationActionFeatures(env.observation_space, env.action_space, use_next_obs=True, previous_obs=shaped)
    if shaped:
        g = float(shaping_gamma)
        potential = optimal_value(mdp, r, g)
        weights = np.concatenate([r + g * potential, np.zeros(int(env.action_space.n)), -potential])
    else:
        weights = np.concatenate([r, np.zeros(int(env.action_space.n))])
    reward = LinearReward(weights, phi.names, phi.config())
    report = {"algo": algo, "solver": "tabular", "n_states": mdp.n_states, "n_actions": mdp.n_actions,
              "horizon": mdp.horizon, "converged": bool(converged), "iterations": int(iterations)} \
        | ({"shaping_gamma": float(shaping_gamma)} if shaped else {})
    return reward, report
