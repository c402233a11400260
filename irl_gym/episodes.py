"""The one episode loop: reset, act, step until the episode ends (or a step limit), with hooks.

Every place in irl-gym that drives an env for an episode (evaluation, recording, candidate rollouts,
replays, GIFs) goes through :func:`run_episode`, so the reset/act/step/end conventions are written once:

- a policy is an object with an SB3-style ``predict(obs, deterministic=True)`` (SB3 models, BC policies) or
  a callable ``policy(obs, env) -> action`` (scripted experts, replays); a callable's ``reset(seed=)``, when it
  has one, is called with the episode's reset seed (:func:`act` picks the action);
- ``terminated`` and ``truncated`` stay apart; a ``max_steps`` limit ends the episode as truncated
  (``EpisodeEnd.limit_reached``) unless its last step terminated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class Step:
    """One transition, as :func:`run_episode` hands it to ``on_step``.

    Attributes:
        t: step index in the episode (0-based).
        obs: the observation the action was chosen on.
        action: the action taken.
        next_obs: the observation after the step.
        reward: the env's reward.
        terminated: the step ended in a terminal state.
        truncated: the env truncated the episode at this step.
        info: the env's info dict.
    """

    t: int
    obs: Any
    action: Any
    next_obs: Any
    reward: float
    terminated: bool
    truncated: bool
    info: dict


@dataclass(frozen=True)
class EpisodeEnd:
    """How an episode ended.

    Attributes:
        steps: steps taken.
        terminated: the last step was terminal.
        truncated: the env truncated it, or the step limit ended it (``limit_reached``).
        limit_reached: ``max_steps`` ended the episode.
        total_reward: the sum of the env's rewards.
        final_obs: the last observation.
    """

    steps: int
    terminated: bool
    truncated: bool
    limit_reached: bool
    total_reward: float
    final_obs: Any


def act(policy: Any, obs: Any, env: Any) -> Any:
    """The action of ``policy`` at ``obs``: ``predict(obs, deterministic=True)`` (a size-1 array as a scalar, except
    in a Box action space, where it keeps the space's shape: Pendulum's ``(1,)``), else ``policy(obs, env)``.

    Example:
        >>> act(lambda obs, env: obs * 2, 3, None)
        6
    """
    if hasattr(policy, "predict"):  # SB3 model, BCPolicy
        action, _ = policy.predict(obs, deterministic=True)
        space = getattr(env, "action_space", None)
        if isinstance(space, gym.spaces.Box):
            return np.asarray(action, dtype=space.dtype).reshape(space.shape)
        return action.item() if isinstance(action, np.ndarray) and action.size == 1 else action
    return policy(obs, env)


def run_episode(env: Any, policy: Any, *, seed: int | None = None, options: dict | None = None,
                max_steps: int | None = None, on_reset: Callable[[Any, dict], None] | None = None,
                on_step: Callable[[Step], None] | None = None) -> EpisodeEnd:
    """Run one episode of ``policy`` in ``env``.

    Args:
        env: a Gymnasium env (not closed here).
        policy: see the module docstring.
        seed: the reset seed (also passed to a callable policy's ``reset(seed=)``).
        options: the reset options.
        max_steps: end the episode after this many steps (as truncated); ``None``: the env's own end.
        on_reset: called with ``(obs, info)`` after the reset.
        on_step: called with each :class:`Step`.

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("CartPole-v1")
        >>> end = run_episode(env, lambda obs, env: 0, seed=0)
        >>> end.terminated, end.steps == end.total_reward
        (True, True)
    """
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "reset") and not hasattr(policy, "predict"):
        policy.reset(seed=seed)
    if on_reset is not None:
        on_reset(obs, info)
    t, total, terminated, truncated, limit = 0, 0.0, False, False, False
    while not (terminated or truncated):
        if max_steps is not None and t >= max_steps:
            truncated = limit = True
            break
        action = act(policy, obs, env)
        next_obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        if on_step is not None:
            on_step(Step(t, obs, action, next_obs, float(reward), bool(terminated), bool(truncated), info))
        obs, t = next_obs, t + 1
    return EpisodeEnd(t, bool(terminated), bool(truncated), limit, total, obs)
