"""Replace an env's reward with a learned reward model: single env and gymnasium vector env (the SB3 ``VecEnv``
form, :class:`wrappers.sb3.LearnedRewardVecEnv`, is in :mod:`wrappers.sb3` so that these need no SB3)."""

from __future__ import annotations

import os
from typing import Any, Generic, SupportsFloat, TypeVar

import gymnasium as gym
import numpy as np

from irl_gym.features import absorbing_features, make_feature_map
from irl_gym.rewards import RewardModel, load_reward, reward_from_dict

TERMINAL_MODES = ("plain", "absorbing", "infeasible")
"""How :class:`LearnedReward` values a terminal (crash) step."""

ObsType = TypeVar("ObsType")
ActType = TypeVar("ActType")


def as_reward_model(reward: Any) -> RewardModel:
    if isinstance(reward, RewardModel):
        return reward
    if isinstance(reward, dict):
        return reward_from_dict(reward)
    if isinstance(reward, (str, os.PathLike)):
        return load_reward(reward)
    raise TypeError(f"reward must be a RewardModel, a reward file path or a to_dict() dict, got {type(reward).__name__}")


def resolve_features(reward: RewardModel, features: Any) -> Any:
    if features is None:
        if reward.feature_map is None:
            raise ValueError(
                "the reward model carries no feature-map config: pass features=<feature map> explicitly"
            )
        features = make_feature_map(reward.feature_map)
    if tuple(features.names) != tuple(reward.feature_names):
        raise ValueError(
            f"feature map names {list(features.names)} differ from the reward's {list(reward.feature_names)}"
        )
    return features


class ComputeFeatures(gym.Wrapper[ObsType, ActType, ObsType, ActType], Generic[ObsType, ActType]):
    """Put ``phi(s, a, s')`` into ``info["features"]`` each step (``(d,) float64``).

    Used inside vectorised workers so feature maps that read the simulator state (highway) run where the
    simulator lives; :class:`LearnedRewardVecEnv` then evaluates the reward for all envs in one call.
    """

    def __init__(self, env: gym.Env[ObsType, ActType], features: Any):
        gym.Wrapper.__init__(self, env)
        self.features = features
        self._last_obs: Any = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if hasattr(self.features, "reset"):
            self.features.reset(self.env.unwrapped, obs)
        self._last_obs = obs
        return obs, info

    def step(self, action: ActType):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["features"] = np.asarray(self.features(self._last_obs, action, obs, self.env.unwrapped), dtype=np.float64)
        self._last_obs = obs
        return obs, reward, terminated, truncated, info


class LearnedReward(
    gym.Wrapper[ObsType, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs, Generic[ObsType, ActType]
):
    """Replace the reward with ``reward(phi(s, a, s'))``; the env's own reward goes to ``info["env_reward"]``.

    Args:
        env: the env to wrap.
        reward: a :class:`irl_gym.rewards.RewardModel` (e.g. ``load_reward("style.npz")``), a reward file
            path, or a model's ``to_dict()``.
        features: the feature map; default: rebuilt from ``reward.feature_map``. Its names must equal the
            reward's feature names.

        terminal: ``"plain"`` (default: a terminal step gets its own reward) or ``"absorbing"``: a terminal
            state (e.g. a crash) is valued as absorbing — the state after it keeps paying its reward until
            the horizon, so the terminal step's reward is ``r(phi_n) + r(phi_abs) * sum_{k=1}^{H-n} gamma^k``
            (``n`` steps taken; ``phi_abs = absorbing_features(features, phi_n)``, the feature map's absorbing
            state — highway: the crash scene with the ego stopped; maps without one repeat ``phi_n``). This
            removes the survival bias of rewards that are negative at every step (ending early is not a way
            out), and matches the IRL learners, which pad crashed trajectories the same way.
            ``"infeasible"``: for rewards learned with crashes infeasible (``reward.crash_reward`` set, see
            :func:`irl_gym.trajectory.learn.crash_reward_of`): the terminal step and the absorbing state after
            it are all worth ``crash_reward``, i.e. the terminal step's reward is
            ``crash_reward * sum_{k=0}^{H-n} gamma^k`` — below what any crash-free continuation earns.
        gamma: the agent's discount (for ``"absorbing"`` / ``"infeasible"``).
        horizon: the episode length in steps ``H`` (for ``"absorbing"``).
        scale: a positive factor on the reward the agent gets, terminal valuation included (default 1). It
            leaves the optimal policy unchanged; :func:`irl_gym.highway.agents.huber_reward_scale` uses it to keep
            returns inside the quadratic zone of DQN's Huber loss.

    ``info["features"]`` holds the step's feature vector, ``info["learned_reward"]`` the step's learned
    reward (before any terminal valuation).

    Example:
        >>> import gymnasium as gym
        >>> from irl_gym.features import ObservationActionFeatures
        >>> from irl_gym.rewards import LinearReward
        >>> base = gym.make("CartPole-v1")
        >>> phi = ObservationActionFeatures(base.observation_space, base.action_space)
        >>> env = LearnedReward(base, LinearReward([0, 0, -1, 0, 0, 0], phi.names, phi.config()))
        >>> _ = env.reset(seed=0)
        >>> _, r, *_ , info = env.step(0)
        >>> "env_reward" in info
        True
    """

    def __init__(self, env: gym.Env[ObsType, ActType], reward: RewardModel | str | os.PathLike | dict, features: Any = None,
                 *, terminal: str = "plain", gamma: float = 1.0, horizon: int | None = None, scale: float = 1.0):
        reward = as_reward_model(reward)
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number, got {scale!r}")
        if terminal not in TERMINAL_MODES:
            raise ValueError(f"terminal must be one of {TERMINAL_MODES}, got {terminal!r}")
        if terminal != "plain" and (horizon is None or horizon < 1 or not 0 < gamma <= 1):
            raise ValueError(f"terminal={terminal!r} needs horizon ≥ 1 and 0 < gamma ≤ 1, got horizon={horizon}, gamma={gamma}")
        if terminal == "infeasible" and reward.crash_reward is None:
            raise ValueError("terminal='infeasible' needs a reward with crash_reward set (learned with "
                             "crash='infeasible'); use terminal='absorbing' for this reward")
        # Record plain data, not live objects (RecordConstructorArgs deep-copies what it is given).
        gym.utils.RecordConstructorArgs.__init__(
            self, reward=reward.to_dict(), features=None if features is None or isinstance(features, dict) else features.config(),
            terminal=terminal, gamma=gamma, horizon=horizon, scale=scale,
        )
        gym.Wrapper.__init__(self, env)
        self.reward_model = reward
        if isinstance(features, dict):
            features = make_feature_map(features)
        self.features = resolve_features(reward, features)
        self.terminal, self.gamma, self.horizon = terminal, float(gamma), horizon
        self.scale = float(scale)
        self._last_obs: Any = None
        self._t = 0

    def terminal_factor(self, steps_taken: int) -> float:
        """Multiplier of a terminal step's reward: 1 (plain) or sum_{k=0}^{H-n} gamma^k (absorbing), n =
        steps taken including the terminal one."""
        if self.terminal == "plain":
            return 1.0
        remaining = max(int(self.horizon) - steps_taken, 0)
        return float(remaining + 1) if self.gamma == 1.0 else float((1 - self.gamma ** (remaining + 1)) / (1 - self.gamma))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if hasattr(self.features, "reset"):
            self.features.reset(self.env.unwrapped, obs)
        self._last_obs = obs
        self._t = 0
        return obs, info

    def step(self, action: ActType) -> tuple[ObsType, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        phi = np.asarray(self.features(self._last_obs, action, obs, self.env.unwrapped), dtype=np.float64)
        r = float(self.reward_model(phi[None])[0])
        info["learned_reward"] = r  # the step's own reward, before any terminal valuation
        if terminated and self.terminal == "infeasible":
            r = float(self.reward_model.crash_reward) * self.terminal_factor(self._t)
        elif terminated and self.terminal == "absorbing":
            rest = self.terminal_factor(self._t) - 1.0  # sum_{k=1}^{H-n} gamma^k
            if rest > 0.0:
                r_abs = float(self.reward_model(absorbing_features(self.features, phi)[None])[0])
                r += r_abs * rest
        self._last_obs = obs
        info["env_reward"] = float(env_reward)
        info["features"] = phi
        return obs, r * self.scale, terminated, truncated, info


def batch_features(features: Any, obs: np.ndarray, acts: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    if hasattr(features, "batch"):
        return features.batch(obs, acts, next_obs)
    return np.stack([features(o, a, n) for o, a, n in zip(obs, acts, next_obs)])


class LearnedRewardVectorEnv(gym.vector.VectorWrapper):
    """Gymnasium ``VectorEnv`` form of :class:`LearnedReward` (one batched reward call per step).

    Handles both autoreset modes: ``NEXT_STEP`` (gymnasium's default: the step after an episode ends is a
    reset step, whose reward is set to 0) and ``SAME_STEP`` (``s'`` is ``info["final_obs"]``). Features come
    from ``info["features"]`` (sub-envs wrapped in :class:`ComputeFeatures`) or from observations.
    """

    def __init__(self, env: gym.vector.VectorEnv, reward: RewardModel, features: Any = None):
        super().__init__(env)
        self.reward_model = as_reward_model(reward)
        self._features = features
        self._resolved: Any = None
        self._last_obs: np.ndarray | None = None
        self._was_done = np.zeros(env.num_envs, dtype=bool)
        mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        self._same_step = str(getattr(mode, "value", mode)) == "SameStep"

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_obs = obs
        self._was_done[:] = False
        return obs, info

    def step(self, actions):
        obs, env_rewards, terminated, truncated, info = self.env.step(actions)
        if "features" in info:
            phi = np.asarray(info["features"], dtype=np.float64)
        else:
            if self._resolved is None:
                self._resolved = resolve_features(self.reward_model, self._features)
            next_obs = np.array(obs, copy=True)
            if self._same_step and "final_obs" in info:
                for i in np.flatnonzero(info.get("_final_obs", np.zeros(len(obs), bool))):
                    next_obs[i] = info["final_obs"][i]
            phi = batch_features(self._resolved, self._last_obs, np.asarray(actions), next_obs)
        rewards = self.reward_model(phi)
        if not self._same_step:
            rewards = np.where(self._was_done, 0.0, rewards)  # reset steps carry no transition
        info = dict(info)
        info["env_reward"] = np.asarray(env_rewards, dtype=np.float64)
        self._was_done = np.logical_or(terminated, truncated)
        self._last_obs = obs
        return obs, rewards, terminated, truncated, info
