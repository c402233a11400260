"""How a crash is valued when SB3 trains on a learned highway reward: the crash's per-step value from a
tolerated crash risk, and the reward scale that lets DQN's Huber loss see a crash's cost.

Learned rewards say nothing about crashes when they were learned with crashes infeasible (the demonstrators
never crash), so the trainer sets the crash's value: :func:`crash_reward_for_risk` from a crash risk the
agent may accept, and :func:`huber_reward_scale` keeps DQN's TD errors where its loss is quadratic.
"""

from __future__ import annotations

import numpy as np

#: How ``TrainConfig.crash_risk`` sets the crash value (recorded in agent.json, compared when a run resumes):
#: :func:`crash_reward_for_risk` over the demos, not capped by the reward's own value. Agents recorded before
#: the rule had no ``crash_rule`` and were capped at the reward's ``crash_reward``.
CRASH_RULE = "risk over the demos"
CRASH_RULE_CAPPED = "risk over the demos, capped at the reward's crash_reward"


def huber_reward_scale(reward, terminal: str, gamma: float, step_rewards=None, delta: float = 1.0) -> float:
    """A reward factor that keeps every discounted return within ``delta / 2`` in magnitude.

    Why. SB3's DQN fits Q with the Huber (smooth L1) loss, ``delta = 1``. For a TD target that is ``a``
    (driving on) with probability ``1 - p`` and a crash value ``b`` with ``|b - a| >> delta`` otherwise, the
    Huber minimiser is ``a - delta p/(1 - p)`` — a median-like estimate that moves by less than ``delta`` for
    any ``p < 1/2`` *whatever the crash costs*. A crash risk then barely lowers Q: an agent on a learned
    highway reward (crash worth ~-38 at gamma 0.8, steps ~+1) kept Q ≈ 4 for an action that rear-ends the
    car ahead, and raising the crash cost changed nothing. Scaling all rewards by ``kappa`` (a positive factor:
    the optimal policy is unchanged) so that ``|Q| <= delta / 2`` everywhere keeps every TD error within
    ``delta``, where the Huber loss is the squared loss and Q is the mean — the expected crash cost.

    Rule: ``kappa = delta (1 - gamma) / (2 m)``, with ``m`` the largest per-step magnitude the agent can be
    paid: ``|crash_reward|`` (``terminal="infeasible"``: the crash step pays ``crash_reward * sum gamma^k``,
    at most ``|crash_reward| / (1 - gamma)``) and ``max |step_rewards|`` (e.g. the demos' per-step rewards).

    Raises:
        ValueError: neither a crash reward (with ``terminal="infeasible"``) nor step rewards to bound by.
    """
    if not 0 < gamma < 1:
        raise ValueError(f"huber_reward_scale needs 0 < gamma < 1, got {gamma}")
    mags = []
    if terminal == "infeasible" and getattr(reward, "crash_reward", None) is not None:
        mags.append(abs(float(reward.crash_reward)))
    if step_rewards is not None and len(step_rewards):
        mags.append(float(np.max(np.abs(step_rewards))))
    if not mags or max(mags) <= 0:
        raise ValueError("reward_scale='huber' needs a reward with crash_reward (terminal 'infeasible') or demos to bound "
                         "the per-step reward by")
    return float(delta * (1.0 - gamma) / (2.0 * max(mags)))


def resolve_reward_scale(reward_scale, algo: str, reward, terminal: str, gamma: float, step_rewards=None) -> float:
    """The factor :class:`TrainConfig` ``reward_scale`` stands for."""
    if reward_scale is None:
        return 1.0
    if reward_scale == "huber":
        if algo != "dqn":
            raise ValueError("reward_scale='huber' is for DQN (its Huber TD loss); pass a number for other algorithms")
        return huber_reward_scale(reward, terminal, gamma, step_rewards)
    if isinstance(reward_scale, str):
        raise ValueError(f"reward_scale must be a positive number, 'huber' or None, got {reward_scale!r}")
    x = float(reward_scale)
    if not (np.isfinite(x) and x > 0):
        raise ValueError(f"reward_scale must be positive, got {reward_scale!r}")
    return x


def crash_reward_for_risk(step_rewards, risk: float) -> float:
    """The per-step crash value that makes a crash risk of ``risk`` or more never worth taking.

    Rule. A risky action may gain at most ``s = hi - lo`` per step over a safe one (``lo``, ``hi``: the
    lowest and highest per-step reward of the feasible driving ``step_rewards``, e.g. the demos'), over the
    effective horizon ``1/(1 - gamma)``. If it ends in a crash with probability ``q``, and a crash is
    worth ``c`` per step from then on (``terminal="infeasible"``), it loses at least ``q (lo - c)`` per step
    of that horizon against driving on safely. The gamble is not worth it once ``q (lo - c) >= (1 - q) s``,
    so setting ``c = lo - s (1 - q)/q`` rules out every gamble with crash probability ``>= q`` (the
    discount factors cancel). ``q = 1/2`` gives ``lo - s``, :func:`irl_gym.trajectory.learn.crash_reward_of`'s
    rule over the learner's support.

    The value replaces the reward's own ``crash_reward``; it is not capped by it. The learner's value is the
    same rule at ``q = 1/2`` over a wider set (its whole support, bad candidates included), so over the demos'
    own spread it can stand for a much smaller risk: for the flagship's evasive MaxEnt reward ``-8.09`` is
    ``q = 0.12`` over its demos, where the aggressive reward's ``-2.03`` is ``q = 0.41``. One ``risk`` thus
    means the same risk tolerance for every reward.

    Args:
        step_rewards: per-step learned rewards of crash-free driving (at least one).
        risk: ``q`` in (0, 1).
    """
    q = float(risk)
    if not 0.0 < q < 1.0:
        raise ValueError(f"crash_risk must be in (0, 1), got {risk!r}")
    r = np.asarray(step_rewards, dtype=np.float64)
    if r.size == 0 or not np.all(np.isfinite(r)):
        raise ValueError("crash_reward_for_risk needs finite per-step rewards of crash-free driving")
    lo, hi = float(r.min()), float(r.max())
    return float(lo - (hi - lo) * (1.0 - q) / q)


def crash_risk_of(crash_reward: float, step_rewards) -> float:
    """The crash risk ``q`` a per-step crash value stands for over ``step_rewards`` (the inverse of
    :func:`crash_reward_for_risk`): ``s / (lo - c + s)``; 1 when the crash is worth ``lo`` or more."""
    r = np.asarray(step_rewards, dtype=np.float64)
    lo, s = float(r.min()), float(r.max() - r.min())
    gap = lo - float(crash_reward)
    if gap <= 0:
        return 1.0
    return float(s / (gap + s)) if s > 0 else 0.0


def learned_return(reward, traj, horizon: int | None = None) -> float:
    """The reward's return over the horizon: the steps driven, and for a crash (with the reward's ``crash_reward``,
    crashes infeasible) the crash step and every step after it at ``crash_reward``, as
    :class:`wrappers.LearnedReward` ``terminal="infeasible"`` values them; else the padded (absorbing) features.

    ``traj``: a :class:`Trajectory` (features padded to the horizon) or an episode whose features stop where it
    ended (:func:`irl_gym.highway.metrics.rollout_episodes`), then with ``horizon`` the steps a crash is valued to
    (``None``: the features' length)."""
    r = np.asarray(reward(traj.features), dtype=np.float64)
    crash = getattr(reward, "crash_reward", None)
    if traj.terminated and crash is not None:
        T = len(traj.actions)
        return float(r[: T - 1].sum() + ((len(r) if horizon is None else int(horizon)) - T + 1) * float(crash))
    return float(r.sum())
