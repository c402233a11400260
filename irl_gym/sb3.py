"""Train an unmodified SB3 agent on a learned reward in any Gymnasium env, and evaluate policies on the env's own
reward.

- :func:`train_on_reward`: ``LearnedReward(env, reward, terminal=...)`` (:mod:`wrappers`), then SB3's PPO, A2C,
  DQN, SAC or TD3 for ``steps`` env steps; :func:`train_agent_dir` writes it as an agent directory.
- :func:`evaluate` runs a policy for held-out reset seeds and returns the env's return per episode with its mean
  and 95 % interval, and the learned return when a reward is given.

**Episodes that end early.** ``terminal="absorbing"`` (the default here) values a terminal step as the absorbing
state that follows, paid to the horizon, as the trajectory-level learners pad early-ending candidates
(:func:`irl_gym.features.absorbing_features`). Then adding a constant to the reward changes no comparison between
a policy that ends the episode and one that goes on: both are paid for ``H`` steps. Without it (``"plain"``) a
reward that is negative at every step teaches the agent to end episodes as soon as it can (the survival bias).
"""

from __future__ import annotations

import os
import pathlib
import shutil
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from irl_gym.agents import load_agent, write_agent
from irl_gym.envspec import horizon_of, make_env
from irl_gym.episodes import run_episode
from irl_gym.features import make_feature_map
from irl_gym.parallel import parallel_map
from irl_gym.rewards import RewardModel, load_reward, reward_from_dict
from wrappers import LearnedReward

SB3_ALGOS = ("ppo", "a2c", "dqn", "sac", "td3")
DISCRETE_ONLY = ("dqn",)
CONTINUOUS_ONLY = ("sac", "td3")


@dataclass
class SB3Config:
    """Options of :func:`train_on_reward`.

    Attributes:
        algo: one of :data:`SB3_ALGOS` (``dqn`` needs Discrete actions; ``sac`` / ``td3`` Box actions).
        steps: env steps.
        seed: seeds SB3 and the env resets.
        n_envs: parallel envs (SB3 ``DummyVecEnv``).
        terminal: how a terminal step is valued (:class:`wrappers.LearnedReward`): ``"absorbing"`` (default, see
            the module docstring) or ``"plain"``.
        hyperparameters: SB3 keyword arguments over the algorithm's own defaults (e.g. ``{"gamma": 0.99}``).
        net_arch: hidden sizes of the policy/value networks.
        normalize_reward: scale the learned reward by a running estimate of the return's standard deviation (SB3's
            ``VecNormalize(norm_obs=False, norm_reward=True)``, as imitation does for AIRL/GAIL): a learned reward's
            scale is arbitrary (MaxEnt's weights are only as large as the demos' separation needs), and the
            optimiser's step sizes assume rewards of order one. Acting is unchanged (observations are not normalised).
        torch_threads: torch intra-op threads while training (``None``: torch's setting). One by default: small
            MLP batches gain nothing from more, and idle OpenMP threads take the cores the envs need.
    """

    algo: str = "ppo"
    steps: int = 50_000
    seed: int = 0
    n_envs: int = 1
    terminal: str = "absorbing"
    hyperparameters: dict | None = None
    net_arch: tuple[int, ...] = (64, 64)
    normalize_reward: bool = True
    torch_threads: int | None = 1

    def __post_init__(self):
        if self.algo not in SB3_ALGOS:
            raise ValueError(f"algo must be one of {SB3_ALGOS}, got {self.algo!r}")
        if self.steps < 1 or self.n_envs < 1:
            raise ValueError(f"steps and n_envs must be ≥ 1, got {self.steps}, {self.n_envs}")
        if self.terminal not in ("absorbing", "plain"):
            raise ValueError(f"terminal must be 'absorbing' or 'plain', got {self.terminal!r}")
        if self.hyperparameters is not None and not isinstance(self.hyperparameters, dict):
            raise ValueError(f"hyperparameters must be a dict of SB3 arguments, got {type(self.hyperparameters).__name__}")


def sb3_class(algo: str):
    """The SB3 algorithm class of ``algo``."""
    import stable_baselines3 as sb3  # lazy: heavy dependency, imported where used

    return {"ppo": sb3.PPO, "a2c": sb3.A2C, "dqn": sb3.DQN, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


def check_algo_fits(algo: str, action_space) -> None:
    """Refuse an algorithm that cannot act in ``action_space`` (DQN: Discrete; SAC, TD3: Box)."""
    if algo in DISCRETE_ONLY and not isinstance(action_space, gym.spaces.Discrete):
        raise ValueError(f"--algo {algo} needs a Discrete action space, the env has {action_space}; use ppo, a2c, sac or td3")
    if algo in CONTINUOUS_ONLY and not isinstance(action_space, gym.spaces.Box):
        raise ValueError(f"--algo {algo} needs a Box action space, the env has {action_space}; use ppo, a2c or dqn")


def reward_env(reward: RewardModel, env_config: dict, *, terminal: str, gamma: float):
    """``LearnedReward(make_env(env_config), reward)`` valued as :class:`SB3Config` ``terminal`` says."""
    env = make_env(env_config)
    return LearnedReward(env, reward, terminal=terminal, gamma=gamma, horizon=horizon_of(env, 1000))


def reward_normalizer(venv, gamma: float, clip: float = 10.0, epsilon: float = 1e-8):
    """``venv`` with its rewards divided by the running standard deviation of the discounted return, as SB3's
    ``VecNormalize(norm_obs=False, norm_reward=True)`` does, for what ``VecNormalize`` does not take: an
    off-policy algorithm on a Discrete observation space (SB3 2.x un-normalises each stored observation by
    indexing it as a vector). The rewards reach the replay buffer already scaled."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd  # lazy: heavy dependency, imported where used
    from stable_baselines3.common.vec_env import VecEnvWrapper  # lazy: heavy dependency, imported where used

    class RewardNormalizer(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.ret_rms = RunningMeanStd(shape=())
            self.returns = np.zeros(self.num_envs)

        def reset(self):
            self.returns = np.zeros(self.num_envs)
            return self.venv.reset()

        def step_wait(self):
            obs, rews, dones, infos = self.venv.step_wait()
            self.returns = self.returns * gamma + rews
            self.ret_rms.update(self.returns)
            rews = np.clip(rews / np.sqrt(self.ret_rms.var + epsilon), -clip, clip).astype(np.float32)
            self.returns[dones] = 0.0
            return obs, rews, dones, infos

    return RewardNormalizer(venv)


def train_on_reward(reward: RewardModel | None, env_config: dict, config: SB3Config | None = None, *, progress: bool = False,
                    tensorboard_log: str | None = None):
    """An SB3 model trained on ``reward`` in the env of ``env_config`` (see :class:`SB3Config`); ``reward=None``: on the
    env's own reward (the baseline a learned reward is compared with, by the same trainer)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize  # lazy: heavy dependency, imported where used

    cfg = config or SB3Config()
    cls = sb3_class(cfg.algo)
    probe = make_env(env_config)
    check_algo_fits(cfg.algo, probe.action_space)
    probe.close()
    hyper = dict(cfg.hyperparameters or {})
    gamma = float(hyper.get("gamma", 0.99))

    def make(i):
        def thunk():
            env = make_env(env_config) if reward is None else reward_env(reward, env_config, terminal=cfg.terminal, gamma=gamma)
            env.reset(seed=cfg.seed + i)
            return env
        return thunk

    venv = VecMonitor(DummyVecEnv([make(i) for i in range(cfg.n_envs)]))
    if cfg.normalize_reward and reward is not None:
        if isinstance(venv.observation_space, gym.spaces.Discrete) and cls.__name__ in ("DQN", "SAC", "TD3"):
            venv = reward_normalizer(venv, gamma)  # SB3's VecNormalize breaks off-policy replay of Discrete observations
        else:
            venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=gamma)
    venv.seed(cfg.seed)
    model = cls("MlpPolicy", venv, seed=cfg.seed, verbose=0, device="cpu", policy_kwargs={"net_arch": list(cfg.net_arch)},
                tensorboard_log=tensorboard_log, **hyper)
    import torch  # lazy: heavy dependency, imported where used

    threads = torch.get_num_threads()
    if cfg.torch_threads:
        torch.set_num_threads(int(cfg.torch_threads))
    try:
        model.learn(cfg.steps, progress_bar=progress)
    finally:
        torch.set_num_threads(threads)
        venv.close()
    return model


def train_agent_dir(reward_file: str | os.PathLike, out: str | os.PathLike, env_config: dict, config: SB3Config | None = None,
                    *, progress: bool = False) -> pathlib.Path:
    """Train on the reward in ``reward_file`` and write the agent directory ``out`` (``model.zip``, ``reward.npz``,
    ``agent.json`` with the env config and the training options); returns ``out``."""
    cfg = config or SB3Config()
    reward = load_reward(reward_file)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = train_on_reward(reward, env_config, cfg, progress=progress, tensorboard_log=str(out / "tb"))
    return save_sb3_agent(model, out, env_config, algo=cfg.algo, reward_file=reward_file,
                          meta={k: v for k, v in asdict(cfg).items() if k != "algo"})


def save_sb3_agent(model: Any, out: str | os.PathLike, env_config: dict, *, algo: str, reward_file: str | os.PathLike | None = None,
                   meta: dict | None = None) -> pathlib.Path:
    """Write an SB3 model as an agent directory ``out``: ``model.zip`` (written to a temporary name, then renamed),
    ``reward.npz`` (a copy of ``reward_file``, the reward it was trained on, when there is one) and ``agent.json``
    (``kind "sb3"``, ``algo``, the env config, and ``meta``, e.g. the training options). ``irl-gym evaluate`` and
    :func:`irl_gym.agents.load_agent` open it. Returns ``out``."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / ".model.zip.tmp.zip"
    model.save(tmp)
    os.replace(tmp, out / "model.zip")
    desc = {"kind": "sb3", "algo": algo, "model": "model.zip", "env": env_config}
    if reward_file is not None:
        if pathlib.Path(reward_file).resolve() != (out / "reward.npz").resolve():
            shutil.copyfile(reward_file, out / "reward.npz")
        desc["reward"] = "reward.npz"
    write_agent(out, desc | dict(meta or {}))
    return out


def _summary(x: np.ndarray) -> dict[str, Any]:
    from scipy import stats  # lazy: heavy dependency, imported where used

    m = float(np.mean(x))
    h = float(stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")
    return {"mean": m, "ci95": [m - h, m + h] if np.isfinite(h) else [None, None], "per_episode": [float(v) for v in x]}


def evaluate(policy: Any, env_config: dict, *, episodes: int = 10, seed: int = 100, reward: RewardModel | None = None) -> dict:
    """The env's own return of ``policy`` over ``episodes`` reset seeds ``seed, seed + 1, ...``.

    ``policy``: anything :func:`irl_gym.episodes.run_episode` drives, or a policy spec object (``__call__(obs)``).

    Returns:
        ``{"n_episodes", "seeds", "env_return": {"mean", "ci95", "per_episode"}, "episode_length": {...},
        "learned_return": {...} | None}`` (the learned return when ``reward`` carries its feature map).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be ≥ 1, got {episodes}")
    env = make_env(env_config)
    phi = make_feature_map(reward.feature_map) if reward is not None and reward.feature_map else None
    act = policy if hasattr(policy, "predict") else (lambda obs, _env: policy(obs))
    returns, learned, lengths = [], [], []
    for k in range(episodes):
        steps: list = []
        if hasattr(policy, "reset") and not hasattr(policy, "predict"):
            policy.reset(seed + k)
        on_step = (lambda s: steps.append(phi(s.obs, s.action, s.next_obs, env.unwrapped))) if phi is not None else None
        end = run_episode(env, act, seed=seed + k, on_step=on_step)
        returns.append(end.total_reward)
        lengths.append(end.steps)
        if phi is not None:
            learned.append(float(np.sum(reward(np.asarray(steps)))))
    env.close()
    return {"n_episodes": episodes, "seeds": list(range(seed, seed + episodes)), "env_return": _summary(np.array(returns)),
            "episode_length": _summary(np.array(lengths, dtype=float)),
            "learned_return": _summary(np.array(learned)) if phi is not None else None}


def evaluate_agent_spec(agent: str, env_config: dict, *, episodes: int = 10, seed: int = 100,
                        reward: RewardModel | None = None, workers: int = 1, progress: bool = False) -> dict:
    """:func:`evaluate` of an agent given by its spec (an agent directory, an SB3 ``.zip``, ``random``,
    ``module:function``; see :func:`irl_gym.agents.load_agent`), one episode per job through
    :func:`irl_gym.parallel.parallel_map` (``workers`` processes or Ray tasks, whichever backend is chosen): episode
    ``k`` loads the agent seeded with ``seed + k`` and runs from reset seed ``seed + k``, so the numbers do not
    depend on ``workers`` or the backend. Same result keys as :func:`evaluate`."""
    if episodes < 1:
        raise ValueError(f"episodes must be ≥ 1, got {episodes}")
    rd = reward.to_dict() if reward is not None else None
    jobs = [(str(agent), env_config, seed + k, rd) for k in range(episodes)]
    parts = parallel_map(_one_episode, jobs, workers=workers, progress=progress, desc="evaluate", unit="ep")
    learned = [p["learned_return"]["per_episode"][0] for p in parts if p["learned_return"] is not None]
    return {"n_episodes": episodes, "seeds": list(range(seed, seed + episodes)),
            "env_return": _summary(np.array([p["env_return"]["per_episode"][0] for p in parts])),
            "episode_length": _summary(np.array([p["episode_length"]["per_episode"][0] for p in parts], dtype=float)),
            "learned_return": _summary(np.array(learned)) if len(learned) == episodes else None}


def _one_episode(job: tuple) -> dict:
    agent, env_config, seed, rd = job
    probe = make_env(env_config)
    policy = load_agent(agent, probe, seed=seed)
    probe.close()
    return evaluate(policy, env_config, episodes=1, seed=seed, reward=reward_from_dict(rd) if rd is not None else None)

