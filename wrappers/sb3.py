"""The SB3 ``VecEnv`` form of :class:`wrappers.LearnedReward` (the only wrapper that needs stable-baselines3)."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from irl_gym.rewards import RewardModel
from wrappers.learned_reward import as_reward_model, batch_features, resolve_features


class LearnedRewardVecEnv(VecEnvWrapper):
    """SB3 ``VecEnv`` form of :class:`LearnedReward`: one batched reward call per step.

    Features come from ``info["features"]`` when the sub-envs are wrapped in :class:`ComputeFeatures`
    (needed for maps that read the simulator state, which lives in the worker processes); otherwise from
    the observations, using ``info["terminal_observation"]`` as ``s'`` on the step an episode ends (SB3
    auto-resets, so the returned observation is already the next episode's first).

    Args:
        venv: the SB3 vector env.
        reward: the reward model.
        features: the feature map for the observation path (default: from ``reward.feature_map``); not
            used when the sub-envs report ``info["features"]``.
    """

    def __init__(self, venv: VecEnv, reward: RewardModel, features: Any = None):
        super().__init__(venv)
        self.reward_model = as_reward_model(reward)
        self._features = features
        self._resolved: Any = None
        self._last_obs: np.ndarray | None = None
        self._actions: np.ndarray | None = None

    def reset(self):
        obs = self.venv.reset()
        self._last_obs = obs
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, env_rewards, dones, infos = self.venv.step_wait()
        if all("features" in info for info in infos):
            phi = np.stack([info["features"] for info in infos])
        else:
            if self._resolved is None:
                self._resolved = resolve_features(self.reward_model, self._features)
            next_obs = np.array(obs, copy=True)
            for i, (done, info) in enumerate(zip(dones, infos)):
                if done and info.get("terminal_observation") is not None:
                    next_obs[i] = info["terminal_observation"]
            phi = batch_features(self._resolved, self._last_obs, self._actions, next_obs)
        rewards = self.reward_model(phi).astype(np.float32)
        for info, er, r in zip(infos, env_rewards, rewards):
            info["env_reward"] = float(er)
            info["learned_reward"] = float(r)
        self._last_obs = obs
        return obs, rewards, dones, infos
