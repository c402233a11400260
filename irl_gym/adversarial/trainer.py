"""The adversarial training loop of GAIL (Ho & Ermon 2016, "Generative Adversarial Imitation Learning") and AIRL
(Fu, Luo & Levine 2018, "Learning Robust Rewards with Adversarial Inverse Reinforcement Learning").

The generator is an unmodified stable-baselines3 PPO or SAC. Each round it runs ``model.learn(round_steps,
reset_num_timesteps=False)`` in a vector env whose reward is the discriminator's (GAIL: ``softplus(l(s, a))``,
AIRL: ``f(s, a, s') - log pi(a|s)``); the wrapper keeps the round's transitions, and the discriminator then takes
``n_disc_updates_per_round`` Adam steps of logistic loss, expert transitions (label 1) against the latest generator
transitions (label 0). See ``docs/algorithms/adversarial.md`` for the maths and what differs from imitation 1.0.1.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from irl_gym.adversarial.networks import AIRLDiscriminator, GAILDiscriminator, TransitionBatch
from irl_gym.demos import Demonstrations
from irl_gym.envspec import make_env
from irl_gym.rewards import RewardModel
from irl_gym.sb3 import check_algo_fits, reward_normalizer, sb3_class

ALGOS = ("auto", "ppo", "sac")
"""Generators: ``auto`` is PPO for Discrete actions, SAC for Box actions."""

REWARD_NORMALIZATIONS = ("running", "return", "none")
"""How the discriminator's reward is scaled before the generator sees it (:class:`AdversarialConfig`)."""

ACTIVATIONS = ("relu", "tanh", "elu")

PPO_DEFAULTS: dict[str, dict[str, Any]] = {
    "gail": {"n_steps": 256, "batch_size": 64, "ent_coef": 0.0, "learning_rate": 4e-4, "gamma": 0.95, "n_epochs": 5},
    "airl": {"n_steps": 256, "batch_size": 64, "ent_coef": 0.0, "learning_rate": 5e-4, "gamma": 0.95, "n_epochs": 5,
             "clip_range": 0.1, "vf_coef": 0.1},
}
"""PPO keyword arguments of the generator (over SB3's defaults): imitation's documented CartPole settings, with
shorter rollouts (``n_steps``) so that a 100 000-step budget has enough rounds."""

SAC_DEFAULTS: dict[str, dict[str, Any]] = {"gail": {}, "airl": {}}
"""SAC keyword arguments of the generator (over SB3's defaults)."""

SAC_ROUND_STEPS = 1000
"""Generator env steps per round for SAC when :attr:`AdversarialConfig.gen_train_timesteps` is ``None``."""

_RESERVED = ("policy", "env", "seed", "device", "verbose", "tensorboard_log")


@dataclass
class AdversarialConfig:
    """Options of :func:`train_gail` and :func:`train_airl`.

    Attributes:
        steps: generator env steps in total (``steps // round_steps`` rounds).
        algo: the generator: ``"auto"`` (PPO for Discrete actions, SAC for Box actions), ``"ppo"`` or ``"sac"``.
        n_envs: generator vector envs (SB3 ``DummyVecEnv``); ``None``: 8 for PPO, 1 for SAC.
        seed: seeds SB3 (torch, numpy), the env resets, the discriminator's initialisation and its minibatches.
        demo_batch_size: expert transitions per discriminator update (as many generator transitions beside them).
        n_disc_updates_per_round: discriminator updates after each round of generator training.
        gen_replay_buffer_capacity: generator transitions kept for the discriminator (the most recent);
            ``None``: one round's.
        gen_train_timesteps: generator env steps per round; ``None``: one PPO rollout (``n_steps × n_envs``), or
            :data:`SAC_ROUND_STEPS` for SAC. For PPO it must be a multiple of ``n_steps × n_envs``.
        disc_lr: the discriminator's Adam learning rate.
        hidden: hidden sizes of GAIL's discriminator / AIRL's reward ``g``.
        potential_hidden: hidden sizes of AIRL's potential ``h``.
        activation: ``"relu"`` (default), ``"tanh"`` or ``"elu"``.
        gamma: AIRL's shaping discount; ``None``: the generator's ``gamma``.
        reward_next_obs: AIRL: ``g`` of the next observation ``s'`` (``True``) or of ``s`` (``False``, the paper's
            ``g(s)``).
        entropy_reward: AIRL: pay the generator ``f - log pi(a|s)`` (``True``, the paper's ``log D - log(1 - D)``)
            or ``f`` (``False``, as imitation does); ``None``: ``True`` for PPO, ``False`` for SAC, whose own
            objective already has the entropy term.
        reward_normalization: ``"return"`` (default: divide by the running standard deviation of the discounted
            return, as SB3's ``VecNormalize(norm_obs=False, norm_reward=True)`` and :func:`irl_gym.sb3.train_on_reward`
            do), ``"running"`` (``(r - mean) / std`` over every reward paid so far, as imitation's training scripts
            do with ``NormalizedRewardNet`` and ``RunningNorm``) or ``"none"`` (as imitation's ``GAIL`` / ``AIRL``
            classes do by themselves).
        relabel_replay: SAC: recompute the rewards of each replayed minibatch with the current discriminator (as
            imitation's training scripts do), rather than replay the rewards paid when the steps were taken.
        hyperparameters: SB3 keyword arguments of the generator over :data:`PPO_DEFAULTS` / :data:`SAC_DEFAULTS`.
        net_arch: hidden sizes of the generator's policy and value networks; ``None``: SB3's default.
        torch_threads: torch intra-op threads while training (``None``: torch's setting).
    """

    steps: int = 100_000
    algo: str = "auto"
    n_envs: int | None = None
    seed: int = 0
    demo_batch_size: int = 1024
    n_disc_updates_per_round: int = 4
    gen_replay_buffer_capacity: int | None = None
    gen_train_timesteps: int | None = None
    disc_lr: float = 1e-3
    hidden: tuple[int, ...] = (32, 32)
    potential_hidden: tuple[int, ...] = (32, 32)
    activation: str = "relu"
    gamma: float | None = None
    reward_next_obs: bool = False
    entropy_reward: bool | None = None
    reward_normalization: str = "return"
    relabel_replay: bool = True
    hyperparameters: dict | None = None
    net_arch: tuple[int, ...] | None = None
    torch_threads: int | None = 1

    def __post_init__(self):
        def positive_int(name, value, allow_none=False):
            if value is None and allow_none:
                return
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer ≥ 1{' or None' if allow_none else ''}, got {value!r}")

        positive_int("steps", self.steps)
        positive_int("n_envs", self.n_envs, allow_none=True)
        positive_int("demo_batch_size", self.demo_batch_size)
        positive_int("n_disc_updates_per_round", self.n_disc_updates_per_round)
        positive_int("gen_replay_buffer_capacity", self.gen_replay_buffer_capacity, allow_none=True)
        positive_int("gen_train_timesteps", self.gen_train_timesteps, allow_none=True)
        positive_int("torch_threads", self.torch_threads, allow_none=True)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be an integer ≥ 0, got {self.seed!r}")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if isinstance(self.disc_lr, bool) or not isinstance(self.disc_lr, (int, float)) or not (math.isfinite(self.disc_lr) and self.disc_lr > 0):
            raise ValueError(f"disc_lr must be a positive number, got {self.disc_lr!r}")
        for name in ("hidden", "potential_hidden", "net_arch"):
            value = getattr(self, name)
            if value is None and name == "net_arch":
                continue
            try:
                sizes = tuple(value)
            except TypeError:
                raise ValueError(f"{name} must be a sequence of layer sizes ≥ 1, got {value!r}") from None
            if any(isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1 for h in sizes):
                raise ValueError(f"{name} must be a sequence of layer sizes ≥ 1, got {value!r}")
            setattr(self, name, tuple(int(h) for h in sizes))
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if self.gamma is not None and (isinstance(self.gamma, bool) or not isinstance(self.gamma, (int, float)) or not 0 < self.gamma <= 1):
            raise ValueError(f"gamma must be in (0, 1] or None, got {self.gamma!r}")
        if self.reward_normalization not in REWARD_NORMALIZATIONS:
            raise ValueError(f"reward_normalization must be one of {REWARD_NORMALIZATIONS}, got {self.reward_normalization!r}")
        for name in ("reward_next_obs", "relabel_replay"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.entropy_reward is not None and not isinstance(self.entropy_reward, bool):
            raise ValueError(f"entropy_reward must be True, False or None, got {self.entropy_reward!r}")
        if self.hyperparameters is not None:
            if not isinstance(self.hyperparameters, dict):
                raise ValueError(f"hyperparameters must be a dict of SB3 arguments, got {type(self.hyperparameters).__name__}")
            bad = sorted(set(self.hyperparameters) & set(_RESERVED))
            if bad:
                raise ValueError(f"hyperparameters must not set {bad}: the trainer sets them (seed: AdversarialConfig.seed)")


@dataclass
class AdversarialResult:
    """What :func:`train_gail` / :func:`train_airl` return.

    Attributes:
        policy: the trained SB3 generator (a PPO or SAC model).
        reward: AIRL: the disentangled state-only reward ``g`` as an :class:`irl_gym.rewards.NeuralReward`
            (``.env`` set to the env config; ``.save(path)`` writes it); GAIL: ``None``.
        history: per round: ``timesteps``, ``disc_loss``, ``disc_acc``, ``expert_acc``, ``gen_acc``,
            ``disc_entropy`` (means over the round's discriminator updates), ``gen_reward`` (mean discriminator reward
            paid to the generator, before normalisation), ``env_return`` (mean env return of the episodes that
            ended in the round; NaN if none).
        timings_s: ``generator``, ``discriminator`` and ``total`` seconds.
        discriminator: the trained :class:`Discriminator`.
        algo: the generator's algorithm (``"ppo"`` or ``"sac"``).
    """

    policy: Any
    reward: RewardModel | None
    history: dict[str, list[float]]
    timings_s: dict[str, float]
    discriminator: Any = None
    algo: str = ""


class Discriminator:
    """The trained discriminator with the generator it was trained against.

    Args:
        net: a :class:`~irl_gym.adversarial.networks.GAILDiscriminator` or
            :class:`~irl_gym.adversarial.networks.AIRLDiscriminator`.
        policy: the SB3 generator (its ``log pi(a|s)`` enters AIRL's logit).
    """

    def __init__(self, net: GAILDiscriminator | AIRLDiscriminator, policy: Any):
        self.net, self.policy = net, policy

    def _batch(self, obs, acts, next_obs, terminated) -> TransitionBatch:
        obs = np.asarray(obs)
        term = np.zeros(len(obs), bool) if terminated is None else np.asarray(terminated, bool).reshape(-1)
        return TransitionBatch(obs, np.asarray(acts), np.asarray(next_obs), term)

    def logits(self, obs, acts, next_obs, terminated=None) -> np.ndarray:
        """The discriminator's logits ``(N,)``: positive where it takes a transition for the expert's."""
        batch = self._batch(obs, acts, next_obs, terminated)
        lp = policy_log_prob(self.policy, batch.obs, batch.acts) if self.net.needs_log_prob else None
        with torch.no_grad():
            return self.net.logits(batch, lp).numpy()

    def expert_probability(self, obs, acts, next_obs, terminated=None) -> np.ndarray:
        """``D`` ``(N,)``: the probability that each transition is the expert's."""
        return 1.0 / (1.0 + np.exp(-self.logits(obs, acts, next_obs, terminated)))


def policy_log_prob(model: Any, obs: np.ndarray, acts: np.ndarray) -> torch.Tensor:
    """``log pi(a|s)`` ``(N,)`` float64 of an SB3 PPO (``policy.evaluate_actions``) or SAC model (its actor's squashed
    Gaussian, at the action rescaled to ``[-1, 1]``) for env actions ``acts``."""
    from stable_baselines3.common.policies import ActorCriticPolicy  # lazy: heavy dependency, imported where used
    from stable_baselines3.sac.policies import SACPolicy  # lazy: heavy dependency, imported where used

    policy = model.policy
    with torch.no_grad():
        obs_t, _ = policy.obs_to_tensor(np.asarray(obs))
        acts = np.asarray(acts)
        if isinstance(policy, ActorCriticPolicy):
            if isinstance(policy.action_space, gym.spaces.Discrete):
                a = torch.as_tensor(acts).long().reshape(-1)
            else:
                a = torch.as_tensor(acts, dtype=torch.float32).reshape(len(acts), -1)
            _, logp, _ = policy.evaluate_actions(obs_t, a)
        elif isinstance(policy, SACPolicy):
            mean, log_std, _ = policy.actor.get_action_dist_params(obs_t)
            dist = policy.actor.action_dist.proba_distribution(mean, log_std)
            scaled = policy.scale_action(acts.astype(np.float32).reshape(len(acts), -1))
            logp = dist.log_prob(torch.as_tensor(scaled, dtype=torch.float32))
        else:
            raise ValueError(f"AIRL needs a stochastic PPO or SAC policy for log pi(a|s), got {type(policy).__name__}")
    return logp.double().reshape(-1)


def discriminator_reward_vec_env(venv, reward_fn: Callable[[TransitionBatch], np.ndarray]):
    """``venv`` (an SB3 ``VecEnv``) with its reward replaced by ``reward_fn(transitions)``; it keeps every transition
    and reward it pays (:meth:`pop`) and the env return of each episode that ends (from ``info["episode"]``, so put a
    ``VecMonitor`` beneath it). ``info["env_reward"]`` holds the env's own reward."""
    from stable_baselines3.common.vec_env import VecEnvWrapper  # lazy: heavy dependency, imported where used

    class DiscriminatorReward(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self._last_obs: np.ndarray | None = None
            self._actions: np.ndarray | None = None
            self._parts: list[TransitionBatch] = []
            self._rewards: list[np.ndarray] = []
            self._returns: list[float] = []

        def reset(self):
            obs = self.venv.reset()
            self._last_obs = np.array(obs, copy=True)
            return obs

        def step_async(self, actions):
            self._actions = np.array(actions, copy=True)
            self.venv.step_async(actions)

        def step_wait(self):
            obs, env_rewards, dones, infos = self.venv.step_wait()
            next_obs = np.array(obs, copy=True)
            terminated = np.zeros(self.num_envs, dtype=bool)
            for i in np.flatnonzero(dones):
                next_obs[i] = infos[i]["terminal_observation"]
                terminated[i] = not infos[i].get("TimeLimit.truncated", False)
                if "episode" in infos[i]:
                    self._returns.append(float(infos[i]["episode"]["r"]))
            batch = TransitionBatch(self._last_obs, self._actions, next_obs, terminated)
            rewards = np.asarray(reward_fn(batch), dtype=np.float64).reshape(-1)
            for i, info in enumerate(infos):
                info["env_reward"] = float(env_rewards[i])
            self._parts.append(batch)
            self._rewards.append(rewards)
            self._last_obs = np.array(obs, copy=True)
            return obs, rewards.astype(np.float32), dones, infos

        def pop(self) -> tuple[TransitionBatch | None, np.ndarray, list[float]]:
            """The transitions, rewards and episode returns since the last call, in step order."""
            batch = TransitionBatch.concat(self._parts) if self._parts else None
            rewards = np.concatenate(self._rewards) if self._rewards else np.zeros(0)
            returns = self._returns
            self._parts, self._rewards, self._returns = [], [], []
            return batch, rewards, returns

    return DiscriminatorReward(venv)


def relabelling_replay_buffer_class():
    """An SB3 ``ReplayBuffer`` subclass whose minibatches carry rewards recomputed by its ``relabel`` keyword argument,
    ``relabel(transitions) -> rewards`` (``transitions``: a :class:`TransitionBatch` in the env's action units)."""
    from stable_baselines3.common.buffers import ReplayBuffer  # lazy: heavy dependency, imported where used

    class RelabellingReplayBuffer(ReplayBuffer):
        def __init__(self, *args, relabel: Callable[[TransitionBatch], np.ndarray], **kwargs):
            super().__init__(*args, **kwargs)
            self.relabel = relabel

        def _get_samples(self, batch_inds, env=None):
            samples = super()._get_samples(batch_inds, env)
            acts = samples.actions.numpy()
            if isinstance(self.action_space, gym.spaces.Box):  # SAC stores actions rescaled to [-1, 1]
                low, high = self.action_space.low, self.action_space.high
                acts = low + 0.5 * (acts + 1.0) * (high - low)
            obs_shape = self.obs_shape
            batch = TransitionBatch(samples.observations.numpy().reshape(-1, *obs_shape), acts,
                                    samples.next_observations.numpy().reshape(-1, *obs_shape),
                                    samples.dones.numpy().reshape(-1) > 0.5)
            rewards = torch.as_tensor(np.asarray(self.relabel(batch), dtype=np.float32).reshape(-1, 1))
            return samples._replace(rewards=rewards)

    return RelabellingReplayBuffer


class _RunningRewardNorm:
    """``(r - mean) / sqrt(var + eps)`` with the statistics of the rewards before the batch, then updated with it."""

    def __init__(self, eps: float = 1e-5):
        self.mean, self.var, self.count, self.eps = 0.0, 1.0, 0, eps

    def scale(self, r: np.ndarray) -> np.ndarray:
        """Normalise with the current statistics, leaving them as they are."""
        return (r - self.mean) / math.sqrt(self.var + self.eps)

    def __call__(self, r: np.ndarray) -> np.ndarray:
        out = self.scale(r)
        n = len(r)
        bm, bv = float(np.mean(r)), float(np.var(r))
        tot = self.count + n
        delta = bm - self.mean
        self.mean += delta * n / tot
        self.var = (self.var * self.count + bv * n + delta * delta * self.count * n / tot) / tot
        self.count = tot
        return out


class _EpochSampler:
    """Minibatches of ``batch`` indices of ``range(n)``: shuffled epochs, the incomplete tail dropped."""

    def __init__(self, n: int, batch: int, rng: np.random.Generator):
        self.n, self.batch, self.rng = n, batch, rng
        self.perm, self.pos = rng.permutation(n), 0

    def __call__(self) -> np.ndarray:
        if self.pos + self.batch > self.n:
            self.perm, self.pos = self.rng.permutation(self.n), 0
        idx = self.perm[self.pos : self.pos + self.batch]
        self.pos += self.batch
        return idx


def _disc_stats(logits: torch.Tensor, labels: torch.Tensor, loss: torch.Tensor) -> dict[str, float]:
    pred = logits > 0
    truth = labels > 0.5
    correct = pred == truth
    entropy = torch.distributions.Bernoulli(logits=logits).entropy().mean()
    return {"disc_loss": float(loss), "disc_acc": float(correct.double().mean()), "expert_acc": float(correct[truth].double().mean()),
            "gen_acc": float(correct[~truth].double().mean()), "disc_entropy": float(entropy)}


def _resolve_algo(algo: str, action_space: gym.Space) -> str:
    if algo == "auto":
        if isinstance(action_space, gym.spaces.Discrete):
            return "ppo"
        if isinstance(action_space, gym.spaces.Box):
            return "sac"
        raise ValueError(f"algo='auto' picks PPO for Discrete and SAC for Box actions; the env's actions are {action_space}")
    check_algo_fits(algo, action_space)
    return algo


def _train(kind: str, demos: Demonstrations, env_config: dict, config: AdversarialConfig | None, *, progress: bool,
           tensorboard_log: str | None) -> AdversarialResult:
    from stable_baselines3.common.callbacks import BaseCallback  # lazy: heavy dependency, imported where used
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor  # lazy: heavy dependency, imported where used

    t_start = time.perf_counter()
    cfg = AdversarialConfig() if config is None else config
    if not isinstance(cfg, AdversarialConfig):
        raise ValueError(f"config must be an AdversarialConfig, got {type(cfg).__name__}")
    if not isinstance(demos, Demonstrations) or len(demos) == 0:
        raise ValueError(f"demos must be non-empty Demonstrations (irl_gym.demos.load), got {demos!r:.80}")
    probe = make_env(env_config)
    demos.check_env(probe)
    obs_space, act_space = probe.observation_space, probe.action_space
    probe.close()
    for name, space in (("observation", obs_space), ("action", act_space)):
        if not isinstance(space, (gym.spaces.Box, gym.spaces.Discrete)):
            raise ValueError(f"{kind.upper()} needs Box or Discrete spaces; the env's {name} space is {space}")
    algo = _resolve_algo(cfg.algo, act_space)
    n_envs = cfg.n_envs if cfg.n_envs is not None else (8 if algo == "ppo" else 1)
    hyper = {**(PPO_DEFAULTS if algo == "ppo" else SAC_DEFAULTS)[kind], **(cfg.hyperparameters or {})}
    gen_gamma = float(hyper.get("gamma", 0.99))  # 0.99: SB3's default for PPO and SAC
    if algo == "ppo":
        rollout = int(hyper.get("n_steps", 2048)) * n_envs
        round_steps = cfg.gen_train_timesteps or rollout
        if round_steps % rollout:
            raise ValueError(f"gen_train_timesteps must be a multiple of PPO's rollout n_steps × n_envs = {rollout}, got {round_steps}")
    else:
        round_steps = cfg.gen_train_timesteps or SAC_ROUND_STEPS
    n_rounds = cfg.steps // round_steps
    if n_rounds < 1:
        raise ValueError(f"steps={cfg.steps} is less than one round of {round_steps} generator steps "
                         f"({'n_steps × n_envs' if algo == 'ppo' and not cfg.gen_train_timesteps else 'gen_train_timesteps'}); "
                         "raise steps or shorten the round")
    tr = demos.transitions()
    expert = TransitionBatch(tr.obs, tr.acts, tr.next_obs, tr.terminated)
    if cfg.demo_batch_size > len(expert):
        raise ValueError(f"demo_batch_size={cfg.demo_batch_size} is more than the {len(expert)} expert transitions; "
                         f"use demo_batch_size ≤ {len(expert)} or record more demonstrations")
    entropy_reward = cfg.entropy_reward if cfg.entropy_reward is not None else algo == "ppo"
    if kind == "gail":
        net: GAILDiscriminator | AIRLDiscriminator = GAILDiscriminator(obs_space, act_space, cfg.hidden, cfg.activation, seed=cfg.seed)
    else:
        net = AIRLDiscriminator(obs_space, act_space, gamma=cfg.gamma if cfg.gamma is not None else gen_gamma, hidden=cfg.hidden,
                                potential_hidden=cfg.potential_hidden, activation=cfg.activation,
                                reward_next_obs=cfg.reward_next_obs, seed=cfg.seed)
    holder: dict[str, Any] = {}
    norm = _RunningRewardNorm() if cfg.reward_normalization == "running" else None

    def reward_fn(batch: TransitionBatch) -> np.ndarray:
        lp = policy_log_prob(holder["model"], batch.obs, batch.acts) if kind == "airl" and entropy_reward else None
        r = net.generator_reward(batch, lp)
        holder.setdefault("raw", []).append(r)
        return norm(r) if norm is not None else r

    def make(_i):
        return lambda: make_env(env_config)

    venv = discriminator_reward_vec_env(VecMonitor(DummyVecEnv([make(i) for i in range(n_envs)])), reward_fn)
    buffering = venv
    if cfg.reward_normalization == "return":
        venv = reward_normalizer(venv, gen_gamma)

    def relabel(batch: TransitionBatch) -> np.ndarray:
        lp = policy_log_prob(holder["model"], batch.obs, batch.acts) if kind == "airl" and entropy_reward else None
        r = net.generator_reward(batch, lp)
        if norm is not None:
            return norm.scale(r)
        if cfg.reward_normalization == "return":
            return np.clip(r / np.sqrt(venv.ret_rms.var + 1e-8), -10.0, 10.0)
        return r

    relabelled = algo == "sac" and cfg.relabel_replay and "replay_buffer_class" not in hyper
    if relabelled:
        hyper["replay_buffer_class"] = relabelling_replay_buffer_class()
        hyper["replay_buffer_kwargs"] = dict(hyper.get("replay_buffer_kwargs") or {}) | {"relabel": relabel}
    venv.seed(cfg.seed)
    threads = torch.get_num_threads()
    if cfg.torch_threads:
        torch.set_num_threads(int(cfg.torch_threads))
    policy_kwargs = dict(hyper.pop("policy_kwargs", None) or {})
    if cfg.net_arch is not None:
        policy_kwargs["net_arch"] = list(cfg.net_arch)
    rng = np.random.default_rng([cfg.seed, 0xAD])
    history: dict[str, list[float]] = {k: [] for k in ("timesteps", "disc_loss", "disc_acc", "expert_acc", "gen_acc",
                                                       "disc_entropy", "gen_reward", "env_return")}
    t_gen = t_disc = 0.0
    bar = tqdm(total=n_rounds * round_steps, desc=kind, unit="step", disable=not progress, dynamic_ncols=True)

    class Progress(BaseCallback):
        def _on_step(self) -> bool:
            bar.update(self.training_env.num_envs)
            return True

    try:
        model = sb3_class(algo)("MlpPolicy", venv, seed=cfg.seed, verbose=0, device="cpu", tensorboard_log=tensorboard_log,
                                policy_kwargs=policy_kwargs or None, **hyper)
        holder["model"] = model
        opt = torch.optim.Adam(net.parameters(), lr=cfg.disc_lr)
        expert_idx = _EpochSampler(len(expert), cfg.demo_batch_size, rng)
        capacity = cfg.gen_replay_buffer_capacity
        gen_buffer: TransitionBatch | None = None
        labels = torch.cat([torch.ones(cfg.demo_batch_size, dtype=torch.float64), torch.zeros(cfg.demo_batch_size, dtype=torch.float64)])
        callback = Progress()
        for r in range(n_rounds):
            t0 = time.perf_counter()
            model.learn(round_steps, reset_num_timesteps=(r == 0), callback=callback, tb_log_name=kind, progress_bar=False)
            t_gen += time.perf_counter() - t0
            t0 = time.perf_counter()
            gen, _, returns = buffering.pop()
            raw = np.concatenate(holder.pop("raw", [np.zeros(0)]))
            if gen is not None:
                gen_buffer = gen if gen_buffer is None or capacity is None else TransitionBatch.concat([gen_buffer, gen])
                if capacity is not None and len(gen_buffer) > capacity:
                    gen_buffer = gen_buffer.take(np.arange(len(gen_buffer) - capacity, len(gen_buffer)))
            stats: list[dict[str, float]] = []
            for _ in range(cfg.n_disc_updates_per_round):
                both = TransitionBatch.concat([expert.take(expert_idx()), gen_buffer.take(rng.integers(0, len(gen_buffer), cfg.demo_batch_size))])
                net.update_norms(both)
                lp = policy_log_prob(model, both.obs, both.acts) if net.needs_log_prob else None
                logits = net.logits(both, lp)
                loss = F.binary_cross_entropy_with_logits(logits, labels)
                opt.zero_grad()
                loss.backward()
                opt.step()
                stats.append(_disc_stats(logits.detach(), labels, loss.detach()))
            means = {k: float(np.mean([s[k] for s in stats])) for k in stats[0]}
            means |= {"gen_reward": float(np.mean(raw)) if len(raw) else float("nan"),
                      "env_return": float(np.mean(returns)) if returns else float("nan"), "timesteps": float(model.num_timesteps)}
            for k in history:
                history[k].append(means[k])
                if k != "timesteps":
                    model.logger.record(f"{kind}/{k}", means[k])
            model.logger.dump(model.num_timesteps)
            bar.set_postfix(disc_acc=f"{means['disc_acc']:.2f}", env_return=f"{means['env_return']:.0f}", refresh=False)
            t_disc += time.perf_counter() - t0
    finally:
        bar.close()
        if relabelled and "model" in holder:  # keep model.save() free of the trainer's closures
            from stable_baselines3.common.buffers import ReplayBuffer  # lazy: heavy dependency, imported where used

            holder["model"].replay_buffer_class, holder["model"].replay_buffer_kwargs = ReplayBuffer, {}
        torch.set_num_threads(threads)
        venv.close()
    reward = None
    if kind == "airl":
        reward = net.reward_model(seed=cfg.seed)
        reward.env = dict(env_config)
    return AdversarialResult(policy=model, reward=reward, history=history,
                             timings_s={"generator": t_gen, "discriminator": t_disc, "total": time.perf_counter() - t_start},
                             discriminator=Discriminator(net, model), algo=algo)


def train_gail(demos: Demonstrations, env_config: dict, config: AdversarialConfig | None = None, *, progress: bool = False,
               tensorboard_log: str | None = None) -> AdversarialResult:
    """GAIL (Ho & Ermon 2016): an SB3 generator trained on ``softplus(l(s, a)) = -log(1 - D(s, a))``, ``D`` a
    discriminator trained to tell ``demos``' transitions from the generator's.

    Args:
        demos: the expert's demonstrations (their spaces must match the env's).
        env_config: the env (:mod:`irl_gym.envspec` config, e.g. ``irl_gym.envspec.env_config_of(demos)``).
        config: the options (:class:`AdversarialConfig`).
        progress: show a progress bar over generator steps.
        tensorboard_log: a folder for SB3's tensorboard logs (the generator's and ``gail/disc_*``).

    Returns:
        An :class:`AdversarialResult` with ``reward=None``.

    Raises:
        ValueError: bad options, demonstrations whose spaces differ from the env's, a budget under one round.
    """
    return _train("gail", demos, env_config, config, progress=progress, tensorboard_log=tensorboard_log)


def train_airl(demos: Demonstrations, env_config: dict, config: AdversarialConfig | None = None, *, progress: bool = False,
               tensorboard_log: str | None = None) -> AdversarialResult:
    """AIRL (Fu, Luo & Levine 2018): a discriminator with logit ``f(s, a, s') - log pi(a|s)``, ``f = g(s) +
    gamma h(s') - h(s)``, against an SB3 generator trained on ``f - log pi(a|s)``.

    Args:
        demos: the expert's demonstrations (their spaces must match the env's).
        env_config: the env (:mod:`irl_gym.envspec` config, e.g. ``irl_gym.envspec.env_config_of(demos)``).
        config: the options (:class:`AdversarialConfig`).
        progress: show a progress bar over generator steps.
        tensorboard_log: a folder for SB3's tensorboard logs (the generator's and ``airl/disc_*``).

    Returns:
        An :class:`AdversarialResult` whose ``reward`` is ``g``, the state-only reward that transfers to a fresh agent
        (an :class:`irl_gym.rewards.NeuralReward` with its input normalisation folded in and ``.env`` set).

    Raises:
        ValueError: as :func:`train_gail`.
    """
    return _train("airl", demos, env_config, config, progress=progress, tensorboard_log=tensorboard_log)
