"""SB3 callback that logs what matters when training on a learned reward.

Every finished training episode: its learned and env returns (``rollout/ep_learned_return``,
``rollout/ep_env_return``, ``rollout/ep_crashed``). Every ``eval_every`` steps: the current policy driven
deterministically from held-out seeds, scored with :func:`irl_gym.highway.metrics.style_metrics`
(``eval/<metric>``) and the learned return. Everything goes to SB3's logger (tensorboard when enabled).
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from irl_gym.highway.metrics import rollout_episodes, style_metrics
from irl_gym.features import make_feature_map
from irl_gym.highway.env import make_highway_env


class StyleEvalCallback(BaseCallback):
    """Log learned/env returns per episode and periodic style metrics on held-out seeds.

    Args:
        env_config: highway-env overrides of the evaluation env.
        eval_seeds: held-out reset seeds.
        eval_every: steps between evaluations (0: never).
        reward: the learned reward model (for the learned return of evaluation episodes), or ``None``.
    """

    def __init__(self, env_config, eval_seeds, eval_every: int, reward=None, verbose: int = 0):
        super().__init__(verbose)
        self.env_config, self.eval_seeds, self.eval_every, self.reward = env_config, list(eval_seeds), int(eval_every), reward
        self._learned = None
        self._env = None
        self._last_eval = 0
        self.history: list[dict] = []

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._learned, self._env, self._crashed = np.zeros(n), np.zeros(n), np.zeros(n, bool)

    def _on_step(self) -> bool:
        infos, dones = self.locals.get("infos", []), self.locals.get("dones", [])
        rewards = self.locals.get("rewards")
        for i, info in enumerate(infos):
            self._learned[i] += float(rewards[i]) if rewards is not None else 0.0
            self._env[i] += float(info.get("env_reward", 0.0))
            self._crashed[i] = bool(info.get("crashed", False))
            if dones[i]:
                self.logger.record_mean("rollout/ep_learned_return", self._learned[i])
                self.logger.record_mean("rollout/ep_env_return", self._env[i])
                self.logger.record_mean("rollout/ep_crashed", float(self._crashed[i]))
                self._learned[i] = self._env[i] = 0.0
        if self.eval_every and self.num_timesteps - self._last_eval >= self.eval_every:
            self._last_eval = self.num_timesteps
            self.evaluate()
        return True

    def evaluate(self) -> dict:

        env = make_highway_env(self.env_config)
        features = make_feature_map(self.reward.feature_map) if self.reward is not None and self.reward.feature_map else None
        eps = rollout_episodes(env, self.model, self.eval_seeds, features=features)
        env.close()
        m = style_metrics(eps)
        row = {"timesteps": int(self.num_timesteps)} | {k: float(v) for k, v in m.mean.items()}
        for k, v in m.mean.items():
            self.logger.record(f"eval/{k}", float(v))
        if features is not None:
            row["learned_return"] = float(np.mean([self.reward(ep.features).sum() for ep in eps]))
            self.logger.record("eval/learned_return", row["learned_return"])
        self.history.append(row)
        return row
