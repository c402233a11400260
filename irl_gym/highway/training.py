"""Train unmodified SB3 agents on a learned highway reward: the trainer, its SB3 defaults, demo transitions for the
replay buffer, and the callback that logs returns and style metrics.

**Crash states (survival bias).** highway-env ends an episode on a crash, so with a learned reward that is
negative at every step, ending early looks good to an RL agent. :class:`wrappers.LearnedReward` with
``terminal="absorbing"`` (the default here) values a terminal (crash) step as an absorbing state that
keeps paying its reward for the rest of the episode's horizon, discounted: the terminal reward becomes
``r(phi_T) + r(phi_abs) * sum_{k=1}^{H-t-1} gamma^k``, with ``phi_abs`` the absorbing state's features (the
crash scene with the ego braked to a stop, :meth:`irl_gym.highway.features.HighwayFeatures.absorbing`).
That is the same accounting the IRL learners use (a crashed candidate trajectory is padded with the
absorbing features to the horizon), and it makes any constant reward offset irrelevant to the choice
between crashing and driving on.

Rewards learned with crashes *infeasible* (``irl_gym.trajectory.learn``, ``crash="infeasible"``, the default:
the demonstrators never crash, so crashing trajectories are outside the model's support and the reward
says nothing about them) carry a ``crash_reward``, a per-step value below every step of the crash-free
support (:func:`irl_gym.trajectory.learn.crash_reward_of`). ``terminal="auto"`` (the default) then uses
``terminal="infeasible"``: the crash step and the absorbing state after it are all worth ``crash_reward``,
so crashing is worse than any way of driving on the learner saw, whatever the reward's sign or offset.
"""

from __future__ import annotations

import inspect
import os
import pathlib
import shutil
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from irl_gym import demos as demos_mod
from irl_gym.atomic import write_json_atomic
from irl_gym.episodes import run_episode
from irl_gym.features import make_feature_map
from irl_gym.highway.agents import AGENT_FILE, horizon_of
from irl_gym.highway.crash import CRASH_RULE, crash_reward_for_risk, crash_risk_of, learned_return, resolve_reward_scale
from irl_gym.highway.env import make_highway_env, observation_config
from irl_gym.highway.metrics import rollout_episodes, style_metrics
from irl_gym.highway.planner_eval import OpenLoop, plan_actions
from irl_gym.replay import KeptPrefixReplayBuffer, MarginDQN
from irl_gym.rewards import load_reward
from wrappers import LearnedReward
from wrappers.learned_reward import TERMINAL_MODES


#: highway-env's DQN reference (scripts/sb3_highway_dqn.py): net [256, 256], gamma 0.8, 2e4 steps.
DQN_DEFAULTS: dict[str, Any] = dict(
    learning_rate=5e-4, buffer_size=15_000, learning_starts=200, batch_size=32, gamma=0.8, train_freq=1,
    gradient_steps=1, target_update_interval=50, exploration_fraction=0.7,
)


PPO_DEFAULTS: dict[str, Any] = dict(learning_rate=5e-4, n_steps=256, batch_size=64, n_epochs=10, gamma=0.8)


NET_ARCH = [256, 256]


def make_env_fn(env_config: dict | None, reward_dict: dict, gamma: float, horizon: int, terminal: str, seed: int,
                scale: float = 1.0):
    """A picklable factory of one training env: ``LearnedReward(make_highway_env(env_config), reward)``, reset with ``seed``."""
    def make():

        env = make_highway_env(env_config)
        env = LearnedReward(env, reward_dict, terminal=terminal, gamma=gamma, horizon=horizon, scale=scale)
        env.reset(seed=seed)
        return env

    return make


def resolve_terminal(terminal: str, reward) -> str:
    """``terminal`` with ``"auto"`` resolved for ``reward`` (see :class:`TrainConfig`)."""

    if terminal == "auto":
        return "infeasible" if getattr(reward, "crash_reward", None) is not None else "absorbing"
    if terminal not in TERMINAL_MODES:
        raise ValueError(f"terminal must be 'auto' or one of {TERMINAL_MODES}, got {terminal!r}")
    return terminal


@dataclass
class TrainConfig:
    """Options of :func:`train_agent`.

    Attributes:
        algo: ``"dqn"`` or ``"ppo"``.
        steps: environment steps.
        n_envs: parallel envs (``SubprocVecEnv`` when > 1).
        env_config: highway-env overrides (default: the reward's demos' config is not known here; pass it).
        seed: seeds SB3 and the envs.
        terminal: ``"auto"`` (default: ``"infeasible"`` for a reward that carries a ``crash_reward``, i.e. one
            learned with crashes infeasible, else ``"absorbing"``), ``"infeasible"``, ``"absorbing"`` (see the
            module docstring) or ``"plain"`` (the terminal step's own reward).
        eval_every: steps between style evaluations (0: none); ``eval_seeds`` are the held-out seeds.
        checkpoint_every: steps between checkpoints (0: none).
        demos: a demonstration dataset (Minari path/id, e.g. the expert demos the reward was learned from) to
            prefill a DQN's replay buffer with before ``learn`` (DQfD-style, the SB3 agent itself unmodified):
            each demo is replayed from its reset seed in the training env, its transitions relabelled by the
            learned reward with the same terminal valuation as the agent's own (see
            :func:`demo_transitions`), and added with ``replay_buffer.add``. Needs the demos' env config
            (``env_config``), since replaying checks that the observations match. ``None`` (default): none.
            A :class:`irl_gym.demos.Demonstrations` object is taken as is.
        crash_risk: the crash risk ``q`` in (0, 1) the agent may accept for a gain in reward (needs ``demos``
            and ``terminal`` resolving to ``"infeasible"``); ``None`` (default): the reward's own
            ``crash_reward``. See :func:`crash_reward_for_risk`: the crash is made worth
            ``lo - (hi - lo)(1 - q)/q`` per step (``lo``, ``hi``: the demos' per-step learned rewards), so a
            gamble that risks a crash with probability ``q`` or more is not worth any gain over the effective
            horizon. It replaces the reward's ``crash_reward`` (``q`` = 1/2 over the learner's support, which can
            stand for a much smaller risk over the demos); the agent's ``agent.json`` records both values and the
            risk the learner's value stands for (``crash_risk_learned``).
        demo_prefill: with ``demos``, prefill the replay buffer with them (default); ``False``: the demos only
            set ``crash_risk``'s crash value.
        reward_scale: a positive factor on the reward the agent is trained on (terminal valuation and demo
            transitions included; it leaves the optimal policy unchanged), ``"huber"`` (DQN only: the factor of
            :func:`huber_reward_scale`, which keeps every return inside the quadratic zone of DQN's Huber TD
            loss so that a crash risk moves the Q-value by its expected cost) or ``None`` (default: 1).
        hyperparameters: overrides of the SB3 algorithm's keyword arguments (``DQN_DEFAULTS`` / ``PPO_DEFAULTS``),
            e.g. ``{"gamma": 0.95}``; the discount also sets the terminal valuation and ``reward_scale="huber"``.
            Unknown names are refused. ``None`` (default): the defaults.
        overlap: DQN on ``n_envs`` > 1 subprocess envs: run each gradient step while the envs step (the learner
            would otherwise wait for the envs, and the envs for the learner). The gradient step of vec-step ``t`` then
            samples the replay buffer before transition ``t`` is added rather than after: the same number of gradient
            steps on the same schedule (``train_freq``, ``learning_starts``), each one transition behind SB3's own
            loop. The SB3 ``DQN`` is unmodified (:class:`OverlappedTraining`, a vec-env wrapper, makes the calls).
            ``False`` (default): SB3's own loop.
        keep_best: keep the policy of the evaluation (every ``eval_every`` steps on ``eval_seeds``, and the final one)
            with the highest learned return, a crash valued as the agent is trained (the crash step and every step
            after it to the horizon at the reward's crash value), as ``model.zip``; ``agent.json`` records which
            (``best_eval``). A DQN's last policy is not its best: under a learned tailgating reward one agent
            followed the car ahead 77 % of the time on three evaluation seeds at 75·10³ steps, its last policy 44 %.
            It selects by the learned reward only (no expert, no env reward). ``False`` (default): the last policy.
        teacher_episodes: DQN: prefill the replay buffer with this many drives of the beam-search planner under the
            learned reward (:func:`plan_transitions`; crashes infeasible when the agent's are), from reset seeds
            ``teacher_seed``, ``teacher_seed + 1``, ... (default 10 000 on, away from the evaluation and held-out
            seeds), replayed in the training env and relabelled exactly as the agent's own transitions. The planner
            shows the agent what the reward pays for; the SB3 agent is unmodified, and the buffer keeps the plans
            until ``buffer_size`` newer transitions replace them (set ``hyperparameters={"buffer_size": steps +
            ...}`` to keep them throughout). 0 (default): none.
        teacher_beam / teacher_reserve: the planner's beam width and safe reserve (:mod:`irl_gym.highway.planner`).
        teacher_workers: processes planning the teacher's drives.
        cache_dir: the candidate/plan cache the teacher's plans are read from and written to (``None``: none).
        teacher_share: DQN with prefilled transitions (``demos`` with ``demo_prefill``, ``teacher_episodes``): keep them
            in the replay buffer for the whole run (:class:`irl_gym.replay.KeptPrefixReplayBuffer`) and draw this
            fraction of every batch from them, in [0, 1) (0.5: RLPD's symmetric sampling). 0 (default): the buffer as
            SB3 has it (uniform, the prefill overwritten once the buffer wraps), unless ``teacher_margin`` is set.
        teacher_margin: DQN with prefilled transitions: after each gradient step, one more on DQfD's large-margin loss
            over a batch of them (:class:`irl_gym.replay.MarginDQN`): the prefilled action must beat every other by
            this margin, in learned reward per step (scaled as the agent's rewards are). 0 (default): none.
        teacher_margin_spread: the margin as this fraction of the spread (highest minus lowest) of the per-step
            learned rewards of ``demos`` (replayed as for ``crash_risk``, before any crash value), or, without demos,
            of the teacher's own transitions that did not crash; in place of ``teacher_margin`` (give one of the two).
            A margin fixed in reward units is too large for one reward and too small for another: the measured
            highway rewards' demo spreads run from 0.23 to 3.74 per step, and a sixth of it (``1/6``) is the rule the
            style experiments met the bar with (``docs/experiments/style-size.md``). ``agent.json``'s
            ``kept_prefill`` records the fraction and the margin it gave. 0 (default): ``teacher_margin`` as given.
        teacher_pretrain: DQN with prefilled transitions: this many gradient steps on them alone (TD, and the margin
            loss with ``teacher_margin``) before the agent takes its first step (DQfD's pre-training,
            :meth:`irl_gym.replay.MarginDQN.pretrain`), so it starts out driving like its teacher; pair it with a low
            ``exploration_initial_eps`` in ``hyperparameters``, or the first steps' random actions hide it. The
            prefilled transitions are kept as with ``teacher_share``. 0 (default): none.
        torch_threads: torch intra-op threads while training (``None``: leave torch's setting). One by
            default: the [256, 256] MLP's small batches gain nothing from more, and idle OpenMP threads spin
            on the cores the env workers need (measured with ``scripts/bench_train.py`` on 2 cores next to
            one other busy process: 1 env 8.3 steps/s with torch's default 2 threads, 45.7 with
            ``OMP_NUM_THREADS=1``).
    """

    algo: str = "dqn"
    steps: int = 20_000
    n_envs: int = 1
    env_config: dict | None = None
    seed: int = 0
    terminal: str = "auto"
    eval_every: int = 5_000
    eval_seeds: tuple[int, ...] = (200, 201, 202)
    checkpoint_every: int = 10_000
    net_arch: tuple[int, ...] = tuple(NET_ARCH)
    demos: Any = None
    crash_risk: float | None = None
    demo_prefill: bool = True
    reward_scale: float | str | None = None
    torch_threads: int | None = 1
    hyperparameters: dict | None = None
    overlap: bool = False
    keep_best: bool = False
    teacher_episodes: int = 0
    teacher_seed: int = 10_000
    teacher_beam: int = 4
    teacher_reserve: int = 2
    teacher_workers: int = 1
    cache_dir: str | None = None
    teacher_share: float = 0.0
    teacher_margin: float = 0.0
    teacher_pretrain: int = 0
    teacher_margin_spread: float = 0.0


def train_agent(reward_file: str | os.PathLike, out: str | os.PathLike, config: TrainConfig | None = None,
                *, progress: bool = True) -> pathlib.Path:
    """Train an unmodified SB3 agent on ``LearnedReward(highway-fast-v0)``; returns the agent directory.

    Writes ``out/agent.json``, ``out/model.zip``, ``out/reward.npz`` (a copy of the reward), tensorboard
    logs under ``out/tb`` (learned and env reward per episode, style metrics of periodic evaluations) and
    checkpoints under ``out/checkpoints``.
    """
    from stable_baselines3 import DQN, PPO  # lazy: heavy dependency, imported where used
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback  # lazy: heavy dependency, imported where used
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor  # lazy: heavy dependency, imported where used


    cfg = config or TrainConfig()
    if cfg.algo not in ("dqn", "ppo"):
        raise ValueError(f"algo must be 'dqn' or 'ppo', got {cfg.algo!r}")
    if cfg.steps < 1 or cfg.n_envs < 1:
        raise ValueError(f"steps and n_envs must be ≥ 1, got {cfg.steps}, {cfg.n_envs}")
    if cfg.teacher_episodes < 0 or cfg.teacher_beam < 1 or cfg.teacher_reserve < 0 or cfg.teacher_workers < 1:
        raise ValueError(f"teacher_episodes ≥ 0, teacher_beam ≥ 1, teacher_reserve ≥ 0 and teacher_workers ≥ 1 required, got "
                         f"{cfg.teacher_episodes}, {cfg.teacher_beam}, {cfg.teacher_reserve}, {cfg.teacher_workers}")
    if not (0 <= cfg.teacher_share < 1) or cfg.teacher_margin < 0:
        raise ValueError(f"teacher_share must be in [0, 1) and teacher_margin ≥ 0, got {cfg.teacher_share}, {cfg.teacher_margin}")
    if cfg.teacher_margin_spread < 0 or (cfg.teacher_margin_spread and cfg.teacher_margin):
        raise ValueError(f"give teacher_margin or teacher_margin_spread (a fraction ≥ 0 of the demos' reward spread), not both; "
                         f"got {cfg.teacher_margin}, {cfg.teacher_margin_spread}")
    if not isinstance(cfg.teacher_pretrain, int) or cfg.teacher_pretrain < 0:
        raise ValueError(f"teacher_pretrain must be an int ≥ 0 (gradient steps), got {cfg.teacher_pretrain!r}")
    keep = bool(cfg.teacher_share or cfg.teacher_margin or cfg.teacher_margin_spread or cfg.teacher_pretrain)
    if keep and (cfg.algo != "dqn" or not (cfg.teacher_episodes or (cfg.demos is not None and cfg.demo_prefill))):
        raise ValueError("teacher_share / teacher_margin(_spread) / teacher_pretrain act on a DQN's prefilled transitions: they need "
                         "algo='dqn' and teacher_episodes or demos (with demo_prefill)")
    if keep and ({"replay_buffer_class", "replay_buffer_kwargs", "optimize_memory_usage"} & set(cfg.hyperparameters or {})
                 or (cfg.hyperparameters or {}).get("n_steps", 1) != 1):
        raise ValueError("teacher_share / teacher_margin / teacher_pretrain bring their own replay buffer: leave replay_buffer_class, "
                         "replay_buffer_kwargs, optimize_memory_usage and n_steps out of the hyperparameters")
    reward = load_reward(reward_file)
    terminal = resolve_terminal(cfg.terminal, reward)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    hyper = sb3_hyperparameters(cfg.algo, cfg.hyperparameters)
    H = horizon_of(cfg.env_config)
    trans, crash_info, steps_r = None, {}, None
    if cfg.crash_risk is not None and cfg.demos is None:
        raise ValueError("crash_risk needs demos (their per-step rewards set the crash's value)")
    if cfg.demos is not None:
        if cfg.algo != "dqn" and cfg.demo_prefill:
            raise ValueError("demos prefill an off-policy replay buffer: only algo='dqn' takes them")

        d = demos_mod.load(cfg.demos) if isinstance(cfg.demos, (str, os.PathLike)) else cfg.demos
        if cfg.crash_risk is not None and terminal != "infeasible":
            raise ValueError(f"crash_risk sets the crash value of terminal='infeasible', got terminal={terminal!r}")
        if cfg.crash_risk is not None or cfg.teacher_margin_spread:
            steps_r = demo_transitions(d, reward, cfg.env_config, gamma=hyper["gamma"], horizon=H, terminal="plain")["rewards"]
        if cfg.crash_risk is not None:
            crash_info = {"crash_risk": float(cfg.crash_risk), "crash_reward_learned": float(reward.crash_reward),
                          "crash_risk_learned": crash_risk_of(reward.crash_reward, steps_r), "crash_rule": CRASH_RULE}
            reward.crash_reward = crash_reward_for_risk(steps_r, cfg.crash_risk)
            crash_info["crash_reward"] = float(reward.crash_reward)
        if cfg.demo_prefill:
            trans = demo_transitions(d, reward, cfg.env_config, gamma=hyper["gamma"], horizon=H, terminal=terminal)
    teach = None
    if cfg.teacher_episodes:
        if cfg.algo != "dqn":
            raise ValueError("the teacher's plans prefill an off-policy replay buffer: only algo='dqn' takes them")
        prefill = cfg.teacher_episodes * H + (0 if trans is None else len(trans["rewards"]))  # before the planning
        if prefill > hyper["buffer_size"]:
            raise ValueError(f"teacher_episodes: up to {prefill} prefilled transitions do not fit the replay buffer "
                             f"(buffer_size {hyper['buffer_size']}); pass fewer episodes or a larger buffer_size")
        teach = plan_transitions(reward, cfg.env_config, range(cfg.teacher_seed, cfg.teacher_seed + cfg.teacher_episodes),
                                 gamma=hyper["gamma"], horizon=H, terminal=terminal, beam=cfg.teacher_beam,
                                 reserve=cfg.teacher_reserve, workers=cfg.teacher_workers, cache_dir=cfg.cache_dir,
                                 progress=progress)
    margin = float(cfg.teacher_margin)
    if cfg.teacher_margin_spread:
        spread_of = steps_r if steps_r is not None else (
            None if teach is None else teach["rewards"][~(teach["dones"] & ~teach["timeouts"])])
        if spread_of is None or len(spread_of) == 0:
            raise ValueError("teacher_margin_spread needs demos or teacher drives that did not crash: their rewards set the margin")
        margin = float(cfg.teacher_margin_spread) * float(np.max(spread_of) - np.min(spread_of))
    scale = resolve_reward_scale(cfg.reward_scale, cfg.algo, reward, terminal, hyper["gamma"],
                                 None if trans is None else trans["rewards"])
    if trans is not None and scale != 1.0:
        trans = dict(trans, rewards=trans["rewards"] * scale)
    if teach is not None and scale != 1.0:
        teach = dict(teach, rewards=teach["rewards"] * scale)
    fns = [make_env_fn(cfg.env_config, reward.to_dict(), hyper["gamma"], H, terminal, cfg.seed + i, scale) for i in range(cfg.n_envs)]
    venv = SubprocVecEnv(fns) if cfg.n_envs > 1 else DummyVecEnv(fns)
    overlapped = None
    if cfg.overlap:
        if cfg.algo != "dqn" or cfg.n_envs < 2:
            raise ValueError(f"overlap runs DQN's gradient steps while n_envs ≥ 2 subprocess envs step; got algo={cfg.algo!r}, "
                             f"n_envs={cfg.n_envs}")
        venv = overlapped = OverlappedTraining(venv)
    venv = VecMonitor(venv)
    venv.seed(cfg.seed)
    cls = DQN if cfg.algo == "dqn" else PPO
    buffer_kw = {}
    if keep:
        cls, buffer_kw = MarginDQN, {"replay_buffer_class": KeptPrefixReplayBuffer,
                                     "replay_buffer_kwargs": {"share": float(cfg.teacher_share)}}
    hyper = rollout_per_env(cfg.algo, hyper, cfg.n_envs)
    model = cls("MlpPolicy", venv, policy_kwargs=dict(net_arch=list(cfg.net_arch)), seed=cfg.seed, verbose=0,
                tensorboard_log=str(out / "tb"), device="cpu", **hyper, **buffer_kw)
    if overlapped is not None:
        overlapped.attach(model, cfg.steps)
    n_demo = n_teach = 0
    if trans is not None:
        n_demo = prefill_replay_buffer(model, trans)
    if teach is not None:
        n_teach = prefill_replay_buffer(model, teach)
    kept = None
    if keep:
        kept = {"rows": model.replay_buffer.keep() * cfg.n_envs, "share": float(cfg.teacher_share), "margin": margin}
        if cfg.teacher_margin_spread:
            kept["margin_spread"] = float(cfg.teacher_margin_spread)
        model.margin = margin * scale
        if cfg.teacher_pretrain:
            kept["pretrain"] = model.pretrain(cfg.teacher_pretrain)
    if cfg.keep_best and not cfg.eval_every:
        raise ValueError("keep_best picks among the periodic evaluations: eval_every must be ≥ 1")
    style_cb = StyleEvalCallback(cfg.env_config, cfg.eval_seeds, cfg.eval_every, reward, horizon=H,
                                 best_path=out / "best_model.zip" if cfg.keep_best else None)
    callbacks = [style_cb]
    if cfg.checkpoint_every:
        callbacks.append(CheckpointCallback(max(cfg.checkpoint_every // cfg.n_envs, 1), str(out / "checkpoints"), name_prefix="model"))
    import torch  # lazy: heavy dependency, imported where used

    threads = torch.get_num_threads()
    if cfg.torch_threads:
        torch.set_num_threads(int(cfg.torch_threads))
    try:
        model.learn(cfg.steps, callback=CallbackList(callbacks), progress_bar=progress, tb_log_name=cfg.algo)
    finally:
        torch.set_num_threads(threads)
    if cfg.eval_every:
        style_cb.evaluate()  # the final policy too
    model.save(out / "model.zip")
    best = style_cb.best
    if cfg.keep_best and best is not None and best["timesteps"] != style_cb.history[-1]["timesteps"]:
        os.replace(out / "best_model.zip", out / "model.zip")
    elif cfg.keep_best:
        (out / "best_model.zip").unlink(missing_ok=True)
    venv.close()
    write_json_atomic(out / "eval_history.json", {"history": style_cb.history})
    if pathlib.Path(reward_file).resolve() != (out / "reward.npz").resolve():
        shutil.copyfile(reward_file, out / "reward.npz")
    write_json_atomic(out / AGENT_FILE, {
        "kind": "sb3", "algo": cfg.algo, "model": "model.zip", "reward": "reward.npz", "env_config": cfg.env_config,
        "observation": observation_config(cfg.env_config), "steps": cfg.steps, "n_envs": cfg.n_envs, "seed": cfg.seed,
        "terminal": terminal, "hyperparameters": hyper,
        "net_arch": list(cfg.net_arch), **({"overlap": True} if cfg.overlap else {}),
        **({"best_eval": best} if cfg.keep_best else {}),
        **({"teacher": {"episodes": cfg.teacher_episodes, "first_seed": cfg.teacher_seed, "beam": cfg.teacher_beam,
                        "reserve": cfg.teacher_reserve, "transitions": n_teach,
                        "crashed": int(np.sum(teach["dones"] & ~teach["timeouts"]))}} if teach is not None else {}),
        **({"kept_prefill": kept} if kept is not None else {}),
    } | ({"demos": str(cfg.demos) if isinstance(cfg.demos, (str, os.PathLike)) else "<in memory>", "demo_transitions": n_demo}
         if cfg.demos is not None else {}) | crash_info | ({"reward_scale": scale} if cfg.reward_scale is not None else {}))
    return out


def overlapped_training_class():
    """:class:`OverlappedTraining`'s class, built on SB3's ``VecEnvWrapper`` (imported when first needed)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper  # lazy: heavy dependency, imported where used

    class _Overlapped(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.model, self.every, self.vec_steps = None, 1, 0

        def attach(self, model, total_steps: int) -> None:
            from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit  # lazy: heavy dependency, imported where used

            if model.train_freq.unit != TrainFrequencyUnit.STEP:
                raise ValueError("overlap needs DQN's train_freq in steps")
            self.model, self.every = model, int(model.train_freq.frequency)
            # SB3's own loop then collects the whole run in one rollout (its one gradient step after it is the only
            # one it makes); the gradient steps are made here, on train_freq's schedule.
            model.train_freq = TrainFreq(-(-int(total_steps) // self.num_envs), TrainFrequencyUnit.STEP)

        def reset(self):
            return self.venv.reset()

        def step_async(self, actions):
            self.venv.step_async(actions)  # the envs step in their processes ...
            m = self.model
            self.vec_steps += 1
            if (m is not None and self.vec_steps % self.every == 0 and m.num_timesteps > m.learning_starts
                    and m.replay_buffer.size() > 0 and m.gradient_steps > 0):
                m.train(gradient_steps=m.gradient_steps, batch_size=m.batch_size)  # ... while the learner trains

        def step_wait(self):
            return self.venv.step_wait()

    return _Overlapped


def OverlappedTraining(venv):  # noqa: N802 (a class factory: SB3 is imported only when it is used)
    """Wrap a ``SubprocVecEnv`` so that a DQN's gradient steps run while its envs step (see ``TrainConfig.overlap``);
    call ``.attach(model, total_steps)`` once the model is built."""
    return overlapped_training_class()(venv)


def rollout_per_env(algo: str, hyper: dict[str, Any], n_envs: int) -> dict[str, Any]:
    """``hyper`` as the agent is built with it on ``n_envs`` envs: PPO's ``n_steps`` is per env (at least 16)."""
    if algo != "ppo":
        return hyper
    return dict(hyper, n_steps=max(hyper["n_steps"] // n_envs, 16))


def sb3_hyperparameters(algo: str, overrides: dict | None = None) -> dict[str, Any]:
    """The SB3 keyword arguments of ``algo``: its defaults with ``overrides`` on top.

    Raises:
        ValueError: ``overrides`` is not a dict, or names an argument the SB3 class does not take.
    """

    from stable_baselines3 import DQN, PPO  # lazy: heavy dependency, imported where used

    hyper = dict(DQN_DEFAULTS if algo == "dqn" else PPO_DEFAULTS)
    if overrides is None:
        return hyper
    if not isinstance(overrides, dict):
        raise ValueError(f"hyperparameters must be a dict of SB3 {algo.upper()} arguments, got {type(overrides).__name__}")
    cls = DQN if algo == "dqn" else PPO
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self", "policy", "env", "policy_kwargs", "seed", "verbose",
                                                                   "tensorboard_log", "device", "_init_setup_model"}
    bad = sorted(set(overrides) - allowed)
    if bad:
        raise ValueError(f"hyperparameters: {bad} are not arguments of SB3 {cls.__name__} (expected some of {sorted(allowed)})")
    gamma = overrides.get("gamma", hyper["gamma"])
    if not (isinstance(gamma, (int, float)) and 0 < gamma < 1):
        raise ValueError(f"hyperparameters: gamma must be in (0, 1), got {gamma!r}")
    return hyper | dict(overrides)


def demo_transitions(demos, reward, env_config: dict | None, *, gamma: float, horizon: int, terminal: str) -> dict[str, np.ndarray]:
    """The demos' transitions as the training env would have produced them, for a replay buffer.

    Each episode is replayed from its reset seed (and options) in ``LearnedReward(make_highway_env(env_config),
    reward, terminal=terminal, gamma=gamma, horizon=horizon)`` — exactly the agent's training env — stepping
    the recorded actions, so each transition carries the learned reward (with the agent's crash valuation)
    and SB3's done / timeout flags (a time-limit end is a timeout, bootstrapped; a crash is a true terminal).

    Returns ``{"obs", "next_obs", "actions", "rewards", "dones", "timeouts"}`` arrays, one row per step.

    Raises:
        ValueError: an episode has no seed, or its replayed observations differ from the recorded ones (the
            env config is not the demos').
    """

    env = LearnedReward(make_highway_env(env_config), reward, terminal=terminal, gamma=gamma, horizon=horizon)
    rows: dict[str, list] = {k: [] for k in ("obs", "next_obs", "actions", "rewards", "dones", "timeouts")}
    try:
        for ep in demos:
            if ep.seed is None:
                raise ValueError(f"demo episode {ep.id} has no reset seed: it cannot be replayed")
            if np.shape(ep.observations)[1:] != env.observation_space.shape:
                raise ValueError(f"demo episode {ep.id}: observations of shape {np.shape(ep.observations)[1:]}, the training "
                                 f"env's are {env.observation_space.shape}; train with the demos' observation config "
                                 f"(--env-config '{{\"observation\": ...}}') or record the demos again")
            acts = np.asarray(ep.actions).astype(int).ravel()
            run_episode(env, _checked_replay(ep, acts), seed=int(ep.seed), options=ep.options, max_steps=len(acts),
                        on_step=lambda st: _add_transition(rows, st))
    finally:
        env.close()
    return {k: np.asarray(v) for k, v in rows.items()}


def _checked_replay(ep, acts: np.ndarray):
    """A policy replaying ``acts`` that refuses to go on where the env's observation is not the recorded one."""
    t = iter(range(len(acts)))

    def policy(obs, env):
        k = next(t)
        if not np.allclose(obs, ep.observations[k], atol=1e-5):
            raise ValueError(f"demo episode {ep.id} step {k}: the replayed observation differs from the recorded "
                             "one; train with the demos' env config (--env-config)")
        return int(acts[k])

    return policy


def _add_transition(rows: dict[str, list], st) -> None:
    rows["obs"].append(st.obs)
    rows["next_obs"].append(st.next_obs)
    rows["actions"].append(int(st.action))
    rows["rewards"].append(float(st.reward))
    rows["dones"].append(bool(st.terminated or st.truncated))
    rows["timeouts"].append(bool(st.truncated and not st.terminated))


def plan_transitions(reward, env_config: dict | None, seeds, *, gamma: float, horizon: int, terminal: str, beam: int = 4,
                     reserve: int = 2, workers: int = 1, cache_dir: str | None = None,
                     progress: bool = False) -> dict[str, np.ndarray]:
    """The beam-search planner's drives under ``reward`` from each reset seed, as the training env would have produced
    them (the same rows as :func:`demo_transitions`): a teacher's transitions for a replay buffer.

    The planner (:func:`irl_gym.highway.planner_eval.plan_actions`, cost = −reward, crashes infeasible when
    ``terminal`` is ``"infeasible"``, else absorbing) plans ``horizon`` steps open loop from each seed; the env is
    deterministic given seed and actions, so replaying a plan in ``LearnedReward(make_highway_env(env_config),
    reward, terminal=terminal, gamma=gamma, horizon=horizon)`` drives exactly the planned trajectory, each step
    relabelled with the agent's own reward, crash valuation and done / timeout flags.
    """
    seeds = [int(s) for s in seeds]
    plans = plan_actions(reward, seeds, env_config=env_config, horizon=horizon, beam=beam, reserve=reserve,
                         crash="infeasible" if terminal == "infeasible" else "absorbing", workers=workers,
                         progress=progress, cache_dir=cache_dir)
    env = LearnedReward(make_highway_env(env_config), reward, terminal=terminal, gamma=gamma, horizon=horizon)
    rows: dict[str, list] = {k: [] for k in ("obs", "next_obs", "actions", "rewards", "dones", "timeouts")}
    try:
        for seed, acts in zip(seeds, plans):
            run_episode(env, OpenLoop(acts), seed=seed, max_steps=len(acts), on_step=lambda st: _add_transition(rows, st))
    finally:
        env.close()
    return {k: np.asarray(v) for k, v in rows.items()}


def prefill_replay_buffer(model, transitions: dict[str, np.ndarray]) -> int:
    """Add ``transitions`` (:func:`demo_transitions`) to an SB3 off-policy ``model.replay_buffer`` before
    ``learn`` (``n_envs`` rows per ``add``, as the buffer stores them; a remainder that does not fill a row is
    dropped). Returns the number of transitions added."""
    buf = model.replay_buffer
    n_envs = buf.n_envs
    n = (len(transitions["rewards"]) // n_envs) * n_envs
    for i in range(0, n, n_envs):
        sl = slice(i, i + n_envs)
        infos = [{"TimeLimit.truncated": bool(x)} for x in transitions["timeouts"][sl]]
        buf.add(transitions["obs"][sl], transitions["next_obs"][sl], transitions["actions"][sl].reshape(n_envs, 1),
                transitions["rewards"][sl].astype(np.float32), transitions["dones"][sl].astype(np.float32), infos)
    return n


class StyleEvalCallback(BaseCallback):
    """Log learned/env returns per episode and periodic style metrics on held-out seeds.

    Args:
        env_config: highway-env overrides of the evaluation env.
        eval_seeds: held-out reset seeds.
        eval_every: steps between evaluations (0: never).
        reward: the learned reward model (for the learned return of evaluation episodes), or ``None``.
    """

    def __init__(self, env_config, eval_seeds, eval_every: int, reward=None, verbose: int = 0, *, horizon: int | None = None,
                 best_path=None):
        super().__init__(verbose)
        self.env_config, self.eval_seeds, self.eval_every, self.reward = env_config, list(eval_seeds), int(eval_every), reward
        self.horizon, self.best_path, self.best = horizon, best_path, None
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
            row["valued_return"] = float(np.mean([learned_return(self.reward, ep, self.horizon) for ep in eps]))
            self.logger.record("eval/valued_return", row["valued_return"])
            if self.best_path is not None and (self.best is None or row["valued_return"] > self.best["valued_return"]):
                self.best = {"timesteps": row["timesteps"], "valued_return": row["valued_return"]}
                self.model.save(self.best_path)
        self.history.append(row)
        return row

