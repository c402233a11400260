"""The discriminators of GAIL (Ho & Ermon 2016) and AIRL (Fu, Luo & Levine 2018), as torch networks over
normalised features.

- :class:`RunningNorm`: a running mean / variance of the inputs (Chan et al.'s pairwise update), updated on every
  discriminator batch, as imitation's ``RunningNorm`` input layer is; :meth:`RunningNorm.fold_into` folds it into
  the first ``Linear`` layer of the network behind it.
- :class:`GAILDiscriminator`: ``D(s, a) = sigmoid(l(s, a))``, ``l`` an MLP over the observation and the action
  (one-hot if Discrete); the generator's reward is ``-log(1 - D) = softplus(l)``.
- :class:`AIRLDiscriminator`: ``f(s, a, s') = g(s) + gamma (1 - done) h(s') - h(s)``, ``g`` the state-only reward
  and ``h`` a potential, both MLPs; the discriminator's logit is ``f - log pi(a|s)``.
  :meth:`AIRLDiscriminator.reward_model` writes ``g`` as an :class:`irl_gym.rewards.NeuralReward`.

All networks are float64 (:class:`irl_gym.rewards.MLP`), initialised from their own seed, leaving torch's global
random state alone.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Sequence

import gymnasium as gym
import numpy as np
import torch
from torch.nn import functional as F

from irl_gym.features import ObservationActionFeatures
from irl_gym.rewards import MLP, NeuralReward


@dataclass(frozen=True)
class TransitionBatch:
    """Transitions as numpy arrays: ``obs (N, ...)``, ``acts (N, ...)``, ``next_obs (N, ...)``, ``terminated (N,)``
    (the step ended the episode in a terminal state; a time-limit cut is not terminal)."""

    obs: np.ndarray
    acts: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)

    def take(self, idx: np.ndarray) -> "TransitionBatch":
        """The rows ``idx``."""
        return TransitionBatch(self.obs[idx], self.acts[idx], self.next_obs[idx], self.terminated[idx])

    @staticmethod
    def concat(parts: Sequence["TransitionBatch"]) -> "TransitionBatch":
        """The rows of ``parts``, one after the other."""
        return TransitionBatch(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("obs", "acts", "next_obs", "terminated")))


class RunningNorm:
    """``(x - mean) / sqrt(var + eps)`` with the mean and variance of every batch passed to :meth:`update`.

    Starts as the identity (mean 0, variance 1, count 0), like imitation's ``RunningNorm``.

    Example:
        >>> n = RunningNorm(1)
        >>> n.update(torch.tensor([[1.0], [3.0]], dtype=torch.float64))
        >>> float(n.mean[0]), float(n.var[0])
        (2.0, 1.0)
    """

    def __init__(self, dim: int, eps: float = 1e-5):
        self.eps = float(eps)
        self.mean = torch.zeros(dim, dtype=torch.float64)
        self.var = torch.ones(dim, dtype=torch.float64)
        self.count = 0

    def update(self, x: torch.Tensor) -> None:
        """Add the rows of ``x`` ``(N, dim)`` to the statistics."""
        n = int(x.shape[0])
        if n == 0:
            return
        bm, bv = x.mean(dim=0), x.var(dim=0, unbiased=False)
        tot = self.count + n
        delta = bm - self.mean
        self.mean = self.mean + delta * n / tot
        self.var = (self.var * self.count + bv * n + delta.square() * self.count * n / tot) / tot
        self.count = tot

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / torch.sqrt(self.var + self.eps)

    def fold_into(self, mlp: MLP) -> MLP:
        """A copy of ``mlp`` whose first ``Linear`` layer applies this normalisation: ``copy(x) == mlp(self(x))``."""
        out = copy.deepcopy(mlp)
        with torch.no_grad():
            scale = 1.0 / torch.sqrt(self.var + self.eps)
            first = out.net[0]
            w = mlp.net[0].weight * scale[None, :]
            first.weight.copy_(w)
            first.bias.copy_(mlp.net[0].bias - w @ self.mean)
        return out


def seeded_mlp(in_dim: int, hidden: Sequence[int], activation: str, seed: int) -> MLP:
    """An :class:`irl_gym.rewards.MLP` initialised from ``seed`` (torch's global random state is left as it was)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return MLP(in_dim, tuple(hidden), activation)


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


class GAILDiscriminator:
    """GAIL's discriminator ``D(s, a) = sigmoid(l(s, a))`` (expert: 1), ``l`` an MLP over the normalised
    observation and action (Ho & Ermon 2016, with imitation's expert-is-one convention).

    Args:
        observation_space / action_space: the env's spaces (Box or Discrete; Discrete ones are one-hot).
        hidden: hidden sizes of ``l``.
        activation: ``"relu"``, ``"tanh"`` or ``"elu"``.
        seed: initialisation seed.
    """

    needs_log_prob = False

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, hidden: Sequence[int] = (32, 32),
                 activation: str = "relu", seed: int = 0):
        self.features = ObservationActionFeatures(observation_space, action_space, use_next_obs=False, actions=True)
        self.norm = RunningNorm(self.features.dim)
        self.net = seeded_mlp(self.features.dim, hidden, activation, seed)

    def parameters(self):
        return list(self.net.parameters())

    def update_norms(self, batch: TransitionBatch) -> None:
        """Add the batch's inputs to the input normalisation's statistics."""
        self.norm.update(_t(self.features.batch(batch.obs, batch.acts, batch.next_obs)))

    def logits(self, batch: TransitionBatch, log_prob: torch.Tensor | None = None) -> torch.Tensor:
        """``l(s, a)`` ``(N,)``: high for expert-like transitions."""
        return self.net(self.norm(_t(self.features.batch(batch.obs, batch.acts, batch.next_obs))))

    def generator_reward(self, batch: TransitionBatch, log_prob: torch.Tensor | None = None) -> np.ndarray:
        """``-log(1 - D) = softplus(l)`` ``(N,)`` (positive: a survival bonus where episodes end early)."""
        with torch.no_grad():
            return F.softplus(self.logits(batch)).numpy()


class AIRLDiscriminator:
    """AIRL's discriminator ``D = exp(f) / (exp(f) + pi(a|s))``, i.e. logit ``f(s, a, s') - log pi(a|s)``, with the
    shaped reward ``f(s, a, s') = g(s) + gamma (1 - done) h(s') - h(s)`` (Fu, Luo & Levine 2018, eq. 4).

    Args:
        observation_space / action_space: the env's spaces.
        gamma: the shaping discount (the generator's discount in the paper).
        hidden: hidden sizes of the reward ``g``.
        potential_hidden: hidden sizes of the potential ``h``.
        activation: ``"relu"``, ``"tanh"`` or ``"elu"``.
        reward_next_obs: ``g`` of the next observation ``s'`` rather than of ``s``.
        seed: initialisation seed (``g`` from ``seed``, ``h`` from ``seed + 1``).
    """

    needs_log_prob = True

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, *, gamma: float, hidden: Sequence[int] = (32, 32),
                 potential_hidden: Sequence[int] = (32, 32), activation: str = "relu", reward_next_obs: bool = False,
                 seed: int = 0):
        self.gamma = float(gamma)
        self.g_features = ObservationActionFeatures(observation_space, action_space, use_next_obs=reward_next_obs, actions=False)
        self.s_features = ObservationActionFeatures(observation_space, action_space, use_next_obs=False, actions=False)
        self.hidden, self.activation = tuple(int(h) for h in hidden), activation
        self.g_norm = RunningNorm(self.g_features.dim)
        self.h_norm = RunningNorm(self.s_features.dim)
        self.g = seeded_mlp(self.g_features.dim, self.hidden, activation, seed)
        self.h = seeded_mlp(self.s_features.dim, potential_hidden, activation, seed + 1)

    def parameters(self):
        return list(self.g.parameters()) + list(self.h.parameters())

    def _states(self, obs: np.ndarray) -> torch.Tensor:
        return _t(self.s_features.batch(obs, obs, obs))

    def update_norms(self, batch: TransitionBatch) -> None:
        """Add the batch's inputs to the input normalisations' statistics (``h``: both ``s`` and ``s'``)."""
        self.g_norm.update(_t(self.g_features.batch(batch.obs, batch.acts, batch.next_obs)))
        self.h_norm.update(torch.cat([self._states(batch.obs), self._states(batch.next_obs)]))

    def state_reward(self, batch: TransitionBatch) -> torch.Tensor:
        """``g`` ``(N,)``: the disentangled, state-only reward."""
        return self.g(self.g_norm(_t(self.g_features.batch(batch.obs, batch.acts, batch.next_obs))))

    def shaped_reward(self, batch: TransitionBatch) -> torch.Tensor:
        """``f(s, a, s') = g + gamma (1 - terminated) h(s') - h(s)`` ``(N,)``."""
        h_s = self.h(self.h_norm(self._states(batch.obs)))
        h_next = self.h(self.h_norm(self._states(batch.next_obs)))
        alive = 1.0 - _t(batch.terminated.astype(np.float64))
        return self.state_reward(batch) + self.gamma * alive * h_next - h_s

    def logits(self, batch: TransitionBatch, log_prob: torch.Tensor | None = None) -> torch.Tensor:
        """``f(s, a, s') - log pi(a|s)`` ``(N,)``; ``log_prob``: the generator policy's ``log pi(a|s)``."""
        if log_prob is None:
            raise ValueError("AIRL's discriminator needs the generator policy's log pi(a|s) (log_prob)")
        return self.shaped_reward(batch) - log_prob

    def generator_reward(self, batch: TransitionBatch, log_prob: torch.Tensor | None = None) -> np.ndarray:
        """``log D - log(1 - D) = f - log pi(a|s)``; ``f`` alone when ``log_prob`` is ``None``."""
        with torch.no_grad():
            f = self.shaped_reward(batch)
            return (f if log_prob is None else f - log_prob).numpy()

    def reward_model(self, *, seed: int = 0) -> NeuralReward:
        """``g`` as a :class:`irl_gym.rewards.NeuralReward` over ``ObservationActionFeatures(..., actions=False)``,
        with the input normalisation folded into its first layer (it reproduces :meth:`state_reward`)."""
        model = NeuralReward(self.g_features.names, self.hidden, self.activation, feature_map=self.g_features.config(), seed=seed)
        model.module.load_state_dict(self.g_norm.fold_into(self.g).state_dict())
        return model
