"""SQIL: soft Q imitation learning on an unmodified stable-baselines3 DQN (Discrete actions) or SAC (Box actions).

Reddy, S., Dragan, A. D. and Levine, S. (2020), "SQIL: Imitation Learning via Reinforcement Learning with Sparse
Rewards", ICLR (arXiv:1905.11108).

SQIL is off-policy RL with a constant reward: 1 for the expert's transitions, 0 for the agent's own. Every
minibatch is half expert transitions (reward 1), half the agent's (its env reward replaced by 0 when it is stored),
so the agent learns to return to the states where it can act as the expert did and stay there. The env's own reward
is never used for learning (SB3's episode statistics still report it).

It is plugged into SB3 through the replay buffer alone: :class:`SQILReplayBuffer` (``replay_buffer_class``, with the
demonstrations in ``replay_buffer_kwargs``) is a ``ReplayBuffer`` whose ``add`` stores reward 0 and whose
``sample`` returns ``batch_size // 2`` of the agent's transitions followed by the rest from the expert's.

**Episode ends.** An expert transition is terminal (``done = 1``: no bootstrapping past it) only where its episode
*terminated*; a truncated episode's last step (a time limit, a recording cut short) bootstraps like any other. The
agent's transitions get SB3's own time-limit handling (``handle_timeout_termination=True``: a truncation is not a
done).

**Box actions.** SB3's off-policy algorithms store Box actions scaled to [-1, 1]; the expert's actions are scaled
the same way (after clipping to the bounds) before they are mixed in.

Importing this module does not import stable-baselines3: :class:`SQILReplayBuffer` is defined on first access.

Example:
    >>> from irl_gym import demos
    >>> from irl_gym.envspec import env_config_of
    >>> from irl_gym.sqil import SQILConfig, train_sqil
    >>> d = demos.load("runs/cartpole")                                       # doctest: +SKIP
    >>> model = train_sqil(d, env_config_of(d), SQILConfig(steps=50_000))      # doctest: +SKIP
    >>> action, _ = model.predict(obs, deterministic=True)                    # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from irl_gym.demos import DemonstrationError, Demonstrations, Transitions
from irl_gym.envspec import make_env
from irl_gym.sb3 import check_algo_fits, sb3_class

SQIL_ALGOS = ("auto", "dqn", "sac")
"""The values of :class:`SQILConfig` ``algo``."""

DQN_DEFAULTS: dict[str, Any] = {
    "learning_rate": 2.3e-3, "batch_size": 64, "buffer_size": 100_000, "learning_starts": 1_000, "gamma": 0.95,
    "target_update_interval": 10, "train_freq": 256, "gradient_steps": 128, "exploration_fraction": 0.16,
    "exploration_final_eps": 0.04,
}
"""DQN keyword arguments of :func:`train_sqil` over SB3's own: rl-baselines3-zoo's tuned CartPole-v1 DQN, but with
``gamma`` 0.95 instead of 0.99. Once the agent's own transitions (reward 0) cover the expert's states, what ranks the
expert's action above the others is the reward gap, about 1/2 against Q-values of order 1/(1 - gamma); with 0.99 the
greedy policy collapsed and recovered repeatedly after ~20k steps (CartPole, seed 2: 95 at 50k), with 0.95 it stayed
at 500. :class:`SQILConfig` ``hyperparameters`` override them."""

SAC_DEFAULTS: dict[str, Any] = {}
"""SAC keyword arguments over SB3's own (none: SB3's defaults)."""

DEFAULT_NET_ARCH = {"dqn": (256, 256), "sac": (256, 256)}
"""Hidden sizes of the Q (and policy) networks when :class:`SQILConfig` ``net_arch`` is ``None``."""

RESERVED = ("replay_buffer_class", "replay_buffer_kwargs", "policy", "env", "seed", "policy_kwargs", "device",
            "tensorboard_log")
"""SB3 arguments :func:`train_sqil` sets itself (``policy_kwargs`` through ``net_arch``)."""


@dataclass
class SQILConfig:
    """Options of :func:`train_sqil`.

    Attributes:
        algo: ``"auto"`` (DQN for Discrete actions, SAC for Box), ``"dqn"`` or ``"sac"``.
        steps: env steps.
        seed: seeds SB3 (networks, exploration, the minibatches) and the env resets.
        hyperparameters: SB3 keyword arguments over :data:`DQN_DEFAULTS` / :data:`SAC_DEFAULTS` (not those in
            :data:`RESERVED`).
        net_arch: hidden sizes of the networks; ``None``: :data:`DEFAULT_NET_ARCH`.
        torch_threads: torch intra-op threads while training (``None``: torch's setting).
    """

    algo: str = "auto"
    steps: int = 50_000
    seed: int = 0
    hyperparameters: dict | None = None
    net_arch: tuple[int, ...] | None = None
    torch_threads: int | None = 1

    def __post_init__(self):
        if self.algo not in SQIL_ALGOS:
            raise ValueError(f"algo must be one of {SQIL_ALGOS} (SQIL needs an off-policy algorithm), got {self.algo!r}")
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {self.steps!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an int, got {self.seed!r}")
        if self.hyperparameters is not None:
            if not isinstance(self.hyperparameters, dict):
                raise ValueError(f"hyperparameters must be a dict of SB3 arguments, got {type(self.hyperparameters).__name__}")
            bad = sorted(set(self.hyperparameters) & set(RESERVED))
            if bad:
                raise ValueError(f"hyperparameters: {bad} are set by SQIL itself (net_arch: SQILConfig.net_arch); "
                                 f"not allowed: {list(RESERVED)}")
        if self.net_arch is not None:
            arch = tuple(self.net_arch)
            if not arch or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in arch):
                raise ValueError(f"net_arch must be a non-empty tuple of ints >= 1 or None, got {self.net_arch!r}")
            self.net_arch = arch


def resolve_algo(algo: str, action_space: gym.Space) -> str:
    """``"dqn"`` or ``"sac"`` for ``algo`` in ``action_space`` (``"auto"``: by the space).

    Raises:
        ValueError: ``algo`` does not fit the action space, or the space is neither Discrete nor Box.
    """
    if algo == "auto":
        if isinstance(action_space, gym.spaces.Discrete):
            return "dqn"
        if isinstance(action_space, gym.spaces.Box):
            return "sac"
        raise ValueError(f"SQIL needs a Discrete (DQN) or Box (SAC) action space, the env has {action_space}")
    if algo not in ("dqn", "sac"):
        raise ValueError(f"algo must be one of {SQIL_ALGOS}, got {algo!r}")
    check_algo_fits(algo, action_space)
    return algo


def _expert_arrays(demonstrations: Demonstrations | Transitions, observation_space: gym.Space,
                   action_space: gym.Space) -> dict[str, np.ndarray]:
    """The expert's transitions as the buffer stores them: obs ``(N, *obs_shape)``, actions ``(N, action_dim)``
    (Box: scaled to [-1, 1]), next obs, dones ``(N,)`` (1 only where an episode terminated)."""
    from stable_baselines3.common.preprocessing import get_action_dim, get_obs_shape  # lazy: heavy dependency

    tr = demonstrations.transitions() if isinstance(demonstrations, Demonstrations) else demonstrations
    if not isinstance(tr, Transitions):
        raise ValueError(f"demonstrations must be Demonstrations or Transitions, got {type(demonstrations).__name__}")
    n = len(tr)
    if n == 0:
        raise DemonstrationError("SQIL needs at least one expert transition")
    obs_shape = get_obs_shape(observation_space)
    try:
        obs = np.asarray(tr.obs, dtype=observation_space.dtype).reshape(n, *obs_shape)
        next_obs = np.asarray(tr.next_obs, dtype=observation_space.dtype).reshape(n, *obs_shape)
        acts = np.asarray(tr.acts, dtype=np.float64).reshape(n, get_action_dim(action_space))
    except ValueError as e:
        raise DemonstrationError(f"demonstrations do not fit the env's spaces ({observation_space}, {action_space}): {e}") from None
    if isinstance(action_space, gym.spaces.Box):
        low = np.asarray(action_space.low, np.float64).reshape(-1)
        high = np.asarray(action_space.high, np.float64).reshape(-1)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"SQIL with Box actions needs finite action bounds (SB3 scales actions to [-1, 1]), got {action_space}")
        acts = 2.0 * (np.clip(acts, low, high) - low) / (high - low) - 1.0
    return {"obs": obs, "next_obs": next_obs, "actions": acts, "dones": np.asarray(tr.terminated, np.float32).reshape(n)}


def _define_buffer():
    from stable_baselines3.common.buffers import ReplayBuffer  # lazy: heavy dependency, imported where used
    from stable_baselines3.common.type_aliases import ReplayBufferSamples  # lazy: heavy dependency
    import torch  # lazy: heavy dependency, imported where used

    class SQILReplayBuffer(ReplayBuffer):
        """SB3's ``ReplayBuffer`` for SQIL: the agent's transitions are stored with reward 0; ``sample(n)`` returns
        ``n // 2`` of them followed by ``n - n // 2`` expert transitions with reward 1.

        Args:
            buffer_size / observation_space / action_space / device / n_envs / optimize_memory_usage /
                handle_timeout_termination: as SB3's ``ReplayBuffer`` (the agent's part).
            demonstrations: the expert's :class:`irl_gym.demos.Demonstrations` (or their ``transitions()``).

        Raises:
            DemonstrationError: no transitions, or ones that do not fit the spaces.
        """

        def __init__(self, buffer_size: int, observation_space: gym.Space, action_space: gym.Space, device: Any = "auto",
                     n_envs: int = 1, optimize_memory_usage: bool = False, handle_timeout_termination: bool = True, *,
                     demonstrations: Demonstrations | Transitions):
            super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                             optimize_memory_usage=optimize_memory_usage, handle_timeout_termination=handle_timeout_termination)
            data = _expert_arrays(demonstrations, observation_space, action_space)
            n = len(data["obs"])
            expert = ReplayBuffer(n, observation_space, action_space, device=device, n_envs=1,
                                  handle_timeout_termination=False)
            expert.observations[:, 0] = data["obs"]
            expert.next_observations[:, 0] = data["next_obs"]
            expert.actions[:, 0] = data["actions"].astype(expert.actions.dtype)
            expert.dones[:, 0] = data["dones"]
            expert.rewards[:, 0] = 1.0
            expert.full, expert.pos = True, 0
            self.expert_buffer = expert

        @property
        def n_expert(self) -> int:
            """The number of expert transitions."""
            return self.expert_buffer.buffer_size

        def add(self, obs, next_obs, action, reward, done, infos) -> None:
            """Store the agent's transition with reward 0 (its env reward is not used)."""
            super().add(obs, next_obs, action, np.zeros_like(np.asarray(reward, dtype=np.float32)), done, infos)

        def sample(self, batch_size: int, env: Any = None):
            """``batch_size // 2`` agent transitions (reward 0), then ``batch_size - batch_size // 2`` expert ones (reward 1)."""
            n_agent = batch_size // 2
            agent = super().sample(n_agent, env)
            expert = self.expert_buffer.sample(batch_size - n_agent, env)
            parts = [(getattr(agent, f), getattr(expert, f)) for f in agent._fields]
            # fields a plain ReplayBuffer leaves unset (SB3's n-step ``discounts``) stay unset
            return ReplayBufferSamples(*(None if a is None or b is None else torch.cat((a, b)) for a, b in parts))

    SQILReplayBuffer.__module__ = __name__
    SQILReplayBuffer.__qualname__ = "SQILReplayBuffer"
    return SQILReplayBuffer


def sqil_buffer_class() -> type:
    """:class:`SQILReplayBuffer` (defined, and SB3 imported, on the first call; the same class after)."""
    cls = globals().get("SQILReplayBuffer")
    if cls is None:
        cls = globals()["SQILReplayBuffer"] = _define_buffer()
    return cls


def __getattr__(name: str):
    # SQILReplayBuffer subclasses an SB3 class; SB3 (with torch) is imported only when it is first used. The class
    # is kept in the module's namespace, so pickles of SB3 models (their replay_buffer_class) find it by name.
    if name == "SQILReplayBuffer":
        return sqil_buffer_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def train_sqil(demos: Demonstrations, env_config: dict, config: SQILConfig | None = None, *, progress: bool = False,
               tensorboard_log: str | None = None):
    """SQIL (see the module docstring): an SB3 DQN or SAC trained for ``config.steps`` env steps in the env of
    ``env_config`` with :class:`SQILReplayBuffer` on ``demos``.

    Args:
        demos: the expert's demonstrations (their spaces must be the env's).
        env_config: the env (:func:`irl_gym.envspec.make_env`; ``irl_gym.envspec.env_config_of(demos)``).
        config: options (:class:`SQILConfig`).
        progress: SB3's progress bar.
        tensorboard_log: SB3's TensorBoard log folder.

    Returns:
        The trained SB3 model (``predict(obs, deterministic=True)``; :func:`irl_gym.sb3.evaluate` takes it). Its
        ``replay_buffer_kwargs`` hold the expert transitions, so ``model.save`` keeps them and ``model.learn``
        continues SQIL.

    Raises:
        ValueError: a bad config, an algorithm that does not fit the action space, a Dict (or other) observation
            space, or demonstrations of other spaces or with no transitions
            (:class:`irl_gym.demos.DemonstrationError`).
    """
    import torch  # lazy: heavy dependency, imported where used
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor  # lazy: heavy dependency

    cfg = config or SQILConfig()
    if not isinstance(cfg, SQILConfig):
        raise ValueError(f"config must be a SQILConfig, got {type(cfg).__name__}")
    if not isinstance(demos, Demonstrations):
        raise ValueError(f"demos must be Demonstrations (irl_gym.demos.load), got {type(demos).__name__}")
    probe = make_env(env_config)
    try:
        algo = resolve_algo(cfg.algo, probe.action_space)
        if not isinstance(probe.observation_space, (gym.spaces.Box, gym.spaces.Discrete)):
            raise ValueError(f"SQIL here needs a Box or Discrete observation space, the env has {probe.observation_space}")
        demos.check_env(probe)
        if len(demos) == 0 or sum(len(ep) for ep in demos) == 0:
            raise DemonstrationError("SQIL needs at least one expert transition; the demonstrations have none")
    finally:
        probe.close()
    hyper = dict(DQN_DEFAULTS if algo == "dqn" else SAC_DEFAULTS) | dict(cfg.hyperparameters or {})
    arch = cfg.net_arch or DEFAULT_NET_ARCH[algo]

    def thunk():
        env = make_env(env_config)
        env.reset(seed=cfg.seed)
        return env

    venv = VecMonitor(DummyVecEnv([thunk]))
    venv.seed(cfg.seed)
    threads = torch.get_num_threads()
    if cfg.torch_threads:
        torch.set_num_threads(int(cfg.torch_threads))
    try:
        try:
            model = sb3_class(algo)("MlpPolicy", venv, seed=cfg.seed, verbose=0, device="cpu",
                                    policy_kwargs={"net_arch": list(arch)}, tensorboard_log=tensorboard_log,
                                    replay_buffer_class=sqil_buffer_class(),
                                    replay_buffer_kwargs={"demonstrations": demos.transitions()}, **hyper)
        except TypeError as e:  # an SB3 argument the algorithm does not take
            raise ValueError(f"hyperparameters {sorted(cfg.hyperparameters or {})} refused by SB3's {algo.upper()}: "
                             f"{e}") from None
        model.learn(cfg.steps, progress_bar=progress)
    finally:
        torch.set_num_threads(threads)
        venv.close()
    return model
