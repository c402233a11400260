"""DAgger: dataset aggregation on top of behaviour cloning, with a programmatic expert or a person at the keyboard.

Ross, S., Gordon, G. J. and Bagnell, J. A. (2011), "A Reduction of Imitation Learning and Structured Prediction to
No-Regret Online Learning", AISTATS (arXiv:1011.0686).

Behaviour cloning trains on the states the expert visits; the learner then drifts into states it never saw and its
errors compound. DAgger asks the expert what it would do in the states the *learner* visits:

1. round 0: the initial dataset D_0 (the demonstrations, or, without them, expert roll-outs) and a BC fit π_0 on it;
2. round i = 1 … N: roll out the mixture β_i π* + (1 − β_i) π_{i−1} (at each step the expert's action is executed
   with probability β_i, else the learner's), label every visited state s with the expert's action π*(s), aggregate
   D_i = D_{i−1} ∪ {(s, π*(s))} and refit BC on D_i (from scratch by default, as in the paper; or warm-started).

:func:`train_dagger` runs it with any expert :func:`irl_gym.agents.load_agent` opens (``random``, an SB3 ``.zip``,
an agent directory, ``module:function``, ``file.py:function``), a policy object, or ``"manual"``: a person whose key
at every step is the label (:class:`irl_gym.manual.KeyboardPolicy`; the env renders in a window). Both go through
the same roll-out code; only where the label comes from differs.

The aggregated dataset can be written as a Minari dataset (:func:`irl_gym.demos.load` reads it back): the visited
observations with **the expert's labels as the actions** (not the executed actions), the env's rewards of the
executed actions, and per step in the episode ``infos``: ``beta``, ``expert_executed`` (1 where the expert's action
was the one executed) and, for Discrete actions, ``executed_action``.

Example:
    >>> from irl_gym.bc.dagger import DAggerConfig, train_dagger
    >>> result = train_dagger(None, {"id": "CartPole-v1", "kwargs": {}}, "irl_gym.envs.experts:cartpole",
    ...                       DAggerConfig(rounds=3), dataset_out="runs/cartpole-dagger")  # doctest: +SKIP
    >>> result.history[-1].get("agreement")                                               # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import pathlib
import shutil
import uuid
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from irl_gym.agents import load_agent
from irl_gym.bc import BCConfig, BCPolicy, train_bc
from irl_gym.demos import Demonstrations, Episode
from irl_gym.envspec import make_env
from irl_gym.episodes import act, run_episode
from irl_gym.manual import KeyboardPolicy, ManualStop, check_agent_controls
from irl_gym.recording import MANUAL, rebuild_spec
from wrappers import RecordDemonstrations

BETA_SCHEDULES = ("linear", "exponential", "constant")
"""The schedules of :class:`DAggerConfig` ``beta_schedule``."""

INFO_KEYS = ("beta", "expert_executed", "executed_action")
"""Per-step entries of a written dataset's episode ``infos`` (``executed_action``: Discrete actions only)."""


@dataclass
class DAggerConfig:
    """Options of :func:`train_dagger`.

    Attributes:
        rounds: DAgger iterations after the initial BC fit (round 0).
        steps_per_round: env steps collected per round: whole episodes until at least this many. Also the size of
            round 0 when there are no demonstrations.
        beta_rampdown_rounds: the ``"linear"`` schedule: β_i = max(0, 1 − i / beta_rampdown_rounds)
            (imitation's ``LinearBetaSchedule``), the probability that the expert's action is the one executed.
        bc: behaviour-cloning options of every fit.
        seed: seeds the reset seeds, the expert-or-learner draws and the expert (``random``).
        max_steps: end each episode after this many steps (as truncated); ``None``: the env's own end.
        beta_schedule: ``"linear"`` (above), ``"exponential"`` (β_i = beta_decay ** i) or ``"constant"``
            (β_i = beta_constant for i ≥ 1; the paper's β_i = 1[i = 1] is ``beta_constant=0``, the expert's data
            being round 0). Round 0 is the expert's under every schedule (β_0 = 1).
        beta_decay: the ``"exponential"`` schedule's factor, in (0, 1].
        beta_constant: the ``"constant"`` schedule's value, in [0, 1].
        warm_start: refit each round starting from the previous round's policy (its weights and input
            standardisation) instead of from scratch (default, as in the paper).
        torch_threads: torch intra-op threads while fitting (``None``: torch's setting).
    """

    rounds: int = 10
    steps_per_round: int = 500
    beta_rampdown_rounds: int = 15
    bc: BCConfig = field(default_factory=BCConfig)
    seed: int = 0
    max_steps: int | None = None
    beta_schedule: str = "linear"
    beta_decay: float = 0.5
    beta_constant: float = 0.0
    warm_start: bool = False
    torch_threads: int | None = 1

    def __post_init__(self):
        for name, low in (("rounds", 0), ("steps_per_round", 1), ("beta_rampdown_rounds", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an int, got {self.seed!r}")
        if self.max_steps is not None and (isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int)
                                           or self.max_steps < 1):
            raise ValueError(f"max_steps must be an int >= 1 or None, got {self.max_steps!r}")
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ValueError(f"beta_schedule must be one of {BETA_SCHEDULES}, got {self.beta_schedule!r}")
        if not 0.0 < float(self.beta_decay) <= 1.0:
            raise ValueError(f"beta_decay must be in (0, 1], got {self.beta_decay!r}")
        if not 0.0 <= float(self.beta_constant) <= 1.0:
            raise ValueError(f"beta_constant must be in [0, 1], got {self.beta_constant!r}")
        if not isinstance(self.bc, BCConfig):
            raise ValueError(f"bc must be a BCConfig, got {type(self.bc).__name__}")


@dataclass
class DAggerResult:
    """What :func:`train_dagger` returns.

    Attributes:
        policy: the BC policy fitted on the whole aggregated dataset (after the last round).
        dataset: the aggregated dataset's path when ``dataset_out`` was given, else ``None``.
        history: one dict per round (round 0 first): ``round``, ``beta``, ``source`` (``"demos"``, ``"expert"``
            or ``"mixture"``), ``episodes``, ``steps``, ``expert_executed`` (fraction of steps where the expert's
            action was executed), ``agreement`` (Discrete: fraction of the round's states where the learner that was
            rolled out chose the expert's label; ``None`` in round 0), ``action_mse`` (Box: the learner's mean
            squared distance to the labels), ``mean_return`` (the env's return of the round's episodes),
            ``transitions`` (aggregated so far), ``bc_best_epoch``, ``bc_val_accuracy`` (Discrete), and
            ``stopped`` (a person ended the run with Esc).
    """

    policy: BCPolicy
    dataset: pathlib.Path | None
    history: list[dict]


def beta_at(round_index: int, config: DAggerConfig | None = None) -> float:
    """The probability that the expert's action is executed in round ``round_index`` (0: the initial data).

    Example:
        >>> linear = DAggerConfig(beta_rampdown_rounds=4)
        >>> beta_at(0, linear), beta_at(1, linear), beta_at(4, linear), beta_at(9, linear)
        (1.0, 0.75, 0.0, 0.0)
        >>> beta_at(2, DAggerConfig(beta_schedule="exponential", beta_decay=0.5))
        0.25
    """
    cfg = config or DAggerConfig()
    if isinstance(round_index, bool) or not isinstance(round_index, int) or round_index < 0:
        raise ValueError(f"round_index must be an int >= 0, got {round_index!r}")
    if round_index == 0:
        return 1.0
    if cfg.beta_schedule == "linear":
        return float(max(0.0, 1.0 - round_index / cfg.beta_rampdown_rounds))
    if cfg.beta_schedule == "exponential":
        return float(cfg.beta_decay) ** round_index
    return float(cfg.beta_constant)


# ---------------------------------------------------------------------------------------------- the expert
def _as_action(space: gym.Space, action: Any) -> Any:
    """``action`` as ``space`` takes it (a Python int; an array of the space's dtype and shape), or ``None`` when it
    is no action of ``space`` (a float for a Discrete space, an int or a wrong size for a Box)."""
    a = np.asarray(action)
    if isinstance(space, gym.spaces.Discrete):
        if a.size != 1 or a.dtype.kind not in "iu":
            return None
        out = int(a.reshape(-1)[0])
    elif isinstance(space, gym.spaces.Box):
        if a.dtype.kind != "f" or a.size != int(np.prod(space.shape)):
            return None
        out = a.astype(space.dtype).reshape(space.shape)
    else:
        out = action
    return out if space.contains(out) else None


class _Expert:
    """The expert as ``label(obs, env) -> action``, whatever it was given as (see :func:`train_dagger`)."""

    def __init__(self, expert: Any, env: gym.Env, seed: int):
        self.name = expert if isinstance(expert, str) else os.fspath(expert) if isinstance(expert, os.PathLike) \
            else type(expert).__name__
        self.manual = isinstance(expert, str) and expert == MANUAL
        self.owned_keyboard = False
        if self.manual:
            check_agent_controls(env)
            self.policy: Any = KeyboardPolicy()
            self.owned_keyboard = True
            self.call = lambda obs, env: self.policy(obs, env)
        elif isinstance(expert, (str, os.PathLike)):
            self.policy = load_agent(expert, env, seed=seed)  # a Policy: policy(obs), reset(seed)
            self.call = lambda obs, env: self.policy(obs)
        elif hasattr(expert, "predict"):
            self.policy = expert
            self.call = lambda obs, env: act(self.policy, obs, env)
        elif callable(expert):
            self.policy = expert
            self.call = (lambda obs, env: self.policy(obs, env)) if _positional(expert) >= 2 else (lambda obs, env: self.policy(obs))
        else:
            raise ValueError(f"expert must be a policy spec (as irl-gym record --policy takes it), {MANUAL!r} or a policy "
                             f"object with predict() or __call__, got {expert!r}")

    def reset(self, seed: int | None) -> None:
        if callable(getattr(self.policy, "reset", None)) and not hasattr(self.policy, "predict"):
            self.policy.reset(seed)

    def __call__(self, obs: Any, env: gym.Env, *, checking: bool = False) -> Any:
        if checking:
            try:
                raw = self.call(obs, env)
            except Exception as e:
                raise ValueError(f"expert {self.name!r} failed on an observation of the env ({env.observation_space}): "
                                 f"{type(e).__name__}: {e}") from None
        else:
            raw = self.call(obs, env)
        action = _as_action(env.action_space, raw)
        if action is None:
            raise ValueError(f"expert {self.name!r} returned {raw!r}, not an action of the env's action space "
                             f"{env.action_space}")
        return action

    def check(self, env: gym.Env, seed: int) -> None:
        """Ask a programmatic expert for one action, so that one not made for this env fails before any work."""
        if self.manual:
            return
        obs, _ = env.reset(seed=seed)
        self.reset(seed)
        self(obs, env, checking=True)

    def close(self) -> None:
        if self.owned_keyboard:
            self.policy.close()


def _positional(fn: Any) -> int:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return 1
    return sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)


# ---------------------------------------------------------------------------------------------- roll-outs
@dataclass
class _Rollout:
    """One episode of the mixture: the visited observations, the expert's labels and what was executed."""

    seed: int | None
    beta: float
    obs: list = field(default_factory=list)
    labels: list = field(default_factory=list)
    executed: list = field(default_factory=list)
    learner: list = field(default_factory=list)
    by_expert: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    terminated: bool = False
    truncated: bool = True

    def episode(self, space: gym.Space, ep_id: int) -> Episode:
        acts = np.asarray(self.labels, dtype=np.int64 if isinstance(space, gym.spaces.Discrete) else space.dtype)
        return Episode(observations=np.asarray(self.obs), actions=acts, rewards=np.asarray(self.rewards, np.float64),
                       terminated=self.terminated, truncated=self.truncated, seed=self.seed, id=ep_id)

    def infos(self, discrete: bool) -> list[dict]:
        rows = [{"beta": self.beta, "expert_executed": float(e)} | ({"executed_action": float(a)} if discrete else {})
                for a, e in zip(self.executed, self.by_expert)]
        return [{"beta": self.beta}] + rows  # row 0: the reset


class _Mixture:
    """``policy(obs, env)`` for :func:`run_episode`: labels the state with the expert, executes the expert's action
    with probability ``beta``, else the learner's, and keeps all three for the caller."""

    def __init__(self, expert: _Expert, learner: BCPolicy | None, beta: float, rng: np.random.Generator):
        self.expert, self.learner, self.beta, self.rng = expert, learner, float(beta), rng
        self.last: tuple[Any, Any, bool] | None = None

    def reset(self, seed: int | None = None) -> None:
        self.expert.reset(seed)

    def __call__(self, obs: Any, env: gym.Env) -> Any:
        label = self.expert(obs, env)
        learner = None if self.learner is None else _as_action(env.action_space, act(self.learner, obs, env))
        by_expert = bool(self.rng.random() < self.beta) or learner is None  # one draw per step, whatever beta is
        self.last = (label, learner, by_expert)
        return label if by_expert else learner


def _roll_out(env: gym.Env, mixture: _Mixture, steps: int, seeds: np.random.Generator, max_steps: int | None
              ) -> tuple[list[_Rollout], bool]:
    """Whole episodes of ``mixture`` until at least ``steps`` steps; ``True`` with them when a person stopped."""
    out: list[_Rollout] = []
    total = 0
    while total < steps:
        roll = _Rollout(seed=int(seeds.integers(2**31 - 1)), beta=mixture.beta)

        def on_step(s, roll=roll):
            label, learner, by_expert = mixture.last
            roll.obs.append(s.next_obs)
            roll.labels.append(label)
            roll.executed.append(s.action)
            roll.learner.append(learner)
            roll.by_expert.append(by_expert)
            roll.rewards.append(s.reward)

        try:
            end = run_episode(env, mixture, seed=roll.seed, max_steps=max_steps,
                              on_reset=lambda obs, info, roll=roll: roll.obs.append(obs), on_step=on_step)
        except ManualStop:  # keep what was stepped, as truncated
            if roll.labels:
                out.append(roll)
            return out, True
        roll.terminated, roll.truncated = end.terminated, not end.terminated
        if roll.labels:
            out.append(roll)
        total += end.steps
    return out, False


def _round_stats(rolls: list[_Rollout], discrete: bool) -> dict:
    labels = [np.asarray(x) for r in rolls for x in r.labels]
    learner = [None if x is None else np.asarray(x) for r in rolls for x in r.learner]
    n = len(labels)
    stats: dict[str, Any] = {
        "episodes": len(rolls), "steps": n,
        "expert_executed": float(np.mean([e for r in rolls for e in r.by_expert])) if n else None,
        "mean_return": float(np.mean([np.sum(r.rewards) for r in rolls])) if rolls else None,
        "agreement": None, "action_mse": None,
    }
    if n and all(x is not None for x in learner):
        if discrete:
            stats["agreement"] = float(np.mean([int(a) == int(b) for a, b in zip(labels, learner)]))
        else:
            stats["action_mse"] = float(np.mean([np.mean((a - b) ** 2) for a, b in zip(labels, learner)]))
    return stats


# ---------------------------------------------------------------------------------------------- the dataset
class _Replay(gym.Env):
    """Replays one recorded episode step by step (whatever action it is given), so that
    :class:`wrappers.RecordDemonstrations` writes it with the actions it is stepped with: the labels."""

    metadata: dict = {"render_modes": []}

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, spec: Any):
        self.observation_space, self.action_space = observation_space, action_space
        self.spec = spec
        self.episode: Episode | None = None
        self.rows: list[dict] = []
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return self.episode.observations[0], dict(self.rows[0])

    def step(self, action):
        ep, t = self.episode, self.t
        self.t += 1
        last = self.t == len(ep)
        return (ep.observations[t + 1], float(ep.rewards[t]), bool(last and ep.terminated), bool(last and not ep.terminated),
                dict(self.rows[t + 1]))


def _check_out(out: pathlib.Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"dataset_out {str(out)!r} already exists: write the aggregated dataset to a new path")


def write_dataset(episodes: list[Episode], infos: list[list[dict]], env: gym.Env, out: str | os.PathLike, *,
                  description: str) -> pathlib.Path:
    """Write ``episodes`` (actions = the labels) with their per-step ``infos`` as a Minari dataset at ``out``,
    through :class:`wrappers.RecordDemonstrations` into a hidden folder beside ``out``, renamed into place at the end.

    The dataset's env spec is ``env``'s (its render mode left out), so :func:`irl_gym.recording.make_recorded_env`
    rebuilds the env from it.

    Raises:
        ValueError: ``out`` exists and is not an empty folder.
    """
    out = pathlib.Path(out).absolute()
    _check_out(out)
    discrete = isinstance(env.action_space, gym.spaces.Discrete)
    keys = INFO_KEYS if discrete else tuple(k for k in INFO_KEYS if k != "executed_action")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.writing-{uuid.uuid4().hex}"
    replay = _Replay(env.observation_space, env.action_space, rebuild_spec(env))
    rec = RecordDemonstrations(replay, tmp, dataset_id=f"{out.name}-v0", info_keys=keys, description=description)
    try:
        for ep, rows in zip(episodes, infos):
            if not len(ep):
                continue
            replay.episode, replay.rows = ep, rows
            rec.reset(seed=ep.seed)
            for a in ep.actions:
                rec.step(a)
        rec.close()
        if out.exists():
            out.rmdir()  # empty (checked above)
        os.rename(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


# ---------------------------------------------------------------------------------------------- DAgger
def _demo_infos(ep: Episode, discrete: bool) -> list[dict]:
    rows = [{"beta": 1.0, "expert_executed": 1.0} | ({"executed_action": float(np.asarray(a).item())} if discrete else {})
            for a in ep.actions]
    return [{"beta": 1.0}] + rows


def _plain_episode(ep: Episode, ep_id: int) -> Episode:
    """A demo episode as aggregated data: its (s, a) pairs, without recorded features (the rounds' episodes have none)."""
    return dataclasses.replace(ep, features=None, feature_names=(), measurements=None, measurement_names=(), id=ep_id)


def train_dagger(demos: Demonstrations | None, env_config: dict, expert: Any, config: DAggerConfig | None = None, *,
                 dataset_out: str | os.PathLike | None = None, progress: bool = False) -> DAggerResult:
    """DAgger (see the module docstring): BC on the demonstrations, then ``config.rounds`` rounds of mixture roll-outs
    labelled by the expert, aggregation and a BC refit.

    Args:
        demos: the initial demonstrations (round 0; their actions are taken as the expert's labels), or ``None``:
            round 0 is ``steps_per_round`` steps of the expert's own roll-outs.
        env_config: the env (:func:`irl_gym.envspec.make_env`); ``irl_gym.envspec.env_config_of(demos)`` gives the
            demonstrations' own.
        expert: a policy spec as ``irl-gym record --policy`` takes it (``random``, ``model.zip``, an agent directory,
            ``module:function``, ``file.py:function``), a policy object (``predict(obs, deterministic=True)``, or a
            callable ``policy(obs)`` / ``policy(obs, env)``), or ``"manual"``: a person at the keyboard labels every
            state (the env is made with ``render_mode="human"``; Esc ends the run early, keeping the data so far).
        config: options (:class:`DAggerConfig`).
        dataset_out: write the aggregated dataset there (a new path; see the module docstring), atomically.
        progress: show a progress bar over the rounds.

    Returns:
        :class:`DAggerResult`.

    Raises:
        ValueError: a bad config or env config, an expert spec no loader opens, an expert whose action does not fit
            the env (or that fails on its observations), demonstrations of another env's spaces
            (:class:`irl_gym.demos.DemonstrationError`), or an existing ``dataset_out``.
    """
    import torch  # lazy: heavy dependency, imported where used

    cfg = config or DAggerConfig()
    if not isinstance(cfg, DAggerConfig):
        raise ValueError(f"config must be a DAggerConfig, got {type(cfg).__name__}")
    if demos is not None and not isinstance(demos, Demonstrations):
        raise ValueError(f"demos must be Demonstrations (irl_gym.demos.load) or None, got {type(demos).__name__}")
    if dataset_out is not None:
        _check_out(pathlib.Path(dataset_out).absolute())
    manual = isinstance(expert, str) and expert == MANUAL
    env = make_env(env_config, render_mode="human" if manual else None)
    labeller: _Expert | None = None
    threads = torch.get_num_threads()
    try:
        if demos is not None:
            demos.check_env(env)
            if len(demos) == 0:
                raise ValueError("demos has no episodes: pass None to start from the expert's roll-outs")
        space = env.action_space
        if not isinstance(space, (gym.spaces.Discrete, gym.spaces.Box)):
            raise ValueError(f"DAgger (on behaviour cloning) needs a Discrete or Box action space, the env has {space}")
        discrete = isinstance(space, gym.spaces.Discrete)
        coins_seq, seeds_seq = np.random.SeedSequence(cfg.seed).spawn(2)
        coins, seeds = np.random.default_rng(coins_seq), np.random.default_rng(seeds_seq)
        labeller = _Expert(expert, env, seed=cfg.seed)
        labeller.check(env, seed=int(np.random.default_rng(cfg.seed).integers(2**31 - 1)))
        if cfg.torch_threads:
            torch.set_num_threads(int(cfg.torch_threads))

        episodes: list[Episode] = []
        infos: list[list[dict]] = []
        history: list[dict] = []
        stopped = False

        def fit(prev: BCPolicy | None) -> BCPolicy:
            data = Demonstrations(tuple(episodes), env.observation_space, space)
            return train_bc(data, cfg.bc, init=prev if cfg.warm_start else None)

        def add(rolls: list[_Rollout]) -> None:
            for r in rolls:
                episodes.append(r.episode(space, len(episodes)))
                infos.append(r.infos(discrete))

        bar = tqdm(total=cfg.rounds + 1, desc="dagger", unit="round", disable=not progress)
        # round 0: the demonstrations, or the expert's own roll-outs
        if demos is not None:
            for ep in demos:
                if len(ep):
                    episodes.append(_plain_episode(ep, len(episodes)))
                    infos.append(_demo_infos(ep, discrete))
            stats = {"episodes": len(episodes), "steps": sum(len(e) for e in episodes), "expert_executed": 1.0,
                     "mean_return": float(np.mean([e.rewards.sum() for e in episodes])) if episodes else None,
                     "agreement": None, "action_mse": None}
            source = "demos"
        else:
            rolls, stopped = _roll_out(env, _Mixture(labeller, None, 1.0, coins), cfg.steps_per_round, seeds, cfg.max_steps)
            add(rolls)
            stats, source = _round_stats(rolls, discrete), "expert"
        if not episodes:
            raise ValueError("round 0 collected no steps: nothing to fit")
        policy = fit(None)
        history.append(_entry(0, 1.0, source, stats, episodes, policy, stopped))
        bar.update(1)
        bar.set_postfix(transitions=history[-1]["transitions"])
        for i in range(1, cfg.rounds + 1):
            if stopped:
                break
            beta = beta_at(i, cfg)
            rolls, stopped = _roll_out(env, _Mixture(labeller, policy, beta, coins), cfg.steps_per_round, seeds, cfg.max_steps)
            if not rolls:
                break
            add(rolls)
            stats = _round_stats(rolls, discrete)
            policy = fit(policy)
            history.append(_entry(i, beta, "mixture", stats, episodes, policy, stopped))
            bar.update(1)
            bar.set_postfix(beta=f"{beta:.2f}", ret=f"{stats['mean_return']:.1f}",
                            agree="-" if stats["agreement"] is None else f"{stats['agreement']:.3f}")
        bar.close()
        path = None
        if dataset_out is not None:
            how = "keyboard (manual)" if manual else labeller.name
            path = write_dataset(
                episodes, infos, env, dataset_out,
                description=(f"irl-gym DAgger: {len(history)} rounds, expert {how}. Actions are the expert's labels of "
                             "the visited states, not the executed actions (infos: executed_action for Discrete "
                             "actions, expert_executed, beta)"))
        return DAggerResult(policy=policy, dataset=path, history=history)
    finally:
        torch.set_num_threads(threads)
        if labeller is not None:
            labeller.close()
        env.close()


def _entry(i: int, beta: float, source: str, stats: dict, episodes: list[Episode], policy: BCPolicy, stopped: bool) -> dict:
    h = policy.history
    acc = h.val_accuracy[h.best_epoch] if policy.discrete and h.best_epoch >= 0 else None
    return {"round": i, "beta": float(beta), "source": source, **stats, "transitions": int(sum(len(e) for e in episodes)),
            "bc_best_epoch": int(h.best_epoch), "bc_val_accuracy": None if acc is None else float(acc), "stopped": bool(stopped)}
