"""The sizes of an ``irl-gym run``: the learner's and the trainer's own configs, and what only the run has.

:class:`RunConfig` is composed of a :class:`~irl_gym.trajectory.learn.LearnConfig` (``learn``: candidates,
rounds, beam, ...) and a :class:`~irl_gym.highway.agents.TrainConfig` (``train``: the SB3 algorithm, steps,
envs, reward scale, ...), each with the run's defaults; the run fills in per stage what it owns (the
algorithm, seeds, workers, the cache, the traffic). The command line's flat option names map onto those
fields through :data:`FLAT` (:meth:`RunConfig.from_flat`).
"""

from __future__ import annotations

import dataclasses
import pathlib
from dataclasses import dataclass, field

from irl_gym.highway.training import TrainConfig
from irl_gym.highway.experts import STYLES
from irl_gym.trajectory.learn import LearnConfig


def default_learn() -> LearnConfig:
    """The run's learner defaults: 16 candidates per demo, 3 constraint-generation rounds over a rotating 5 demos,
    beam 2 with one safe reserve node, crashes infeasible, over the style features."""
    return LearnConfig(candidates=16, rounds=3, beam=2, reserve=1, plan_demos=5, crash="infeasible",
                       features={"kind": "highway_style"})


def default_train() -> TrainConfig:
    """The run's SB3 defaults: DQN, 3·10⁴ steps on 2 envs, the crash valued at a 25 % risk over the style's demos
    (``crash_risk`` 0.25, :func:`irl_gym.highway.crash.crash_reward_for_risk`), evaluated every quarter of training
    (``eval_every`` ``None``), no checkpoints, the reward scale ``"auto"`` (:func:`rl_reward_scale`). With the
    accelerated simulation the default run takes under 5 min here, and its SB3 tailgater is nearest the tailgating
    expert (at 6·10³ steps and the reward's own crash value it was nearest the evasive one)."""
    return TrainConfig(algo="dqn", steps=30_000, n_envs=2, eval_every=None, checkpoint_every=0, reward_scale="auto",
                       crash_risk=0.25)


@dataclass
class RunConfig:
    """Sizes of a run. The default (one style, MaxEnt, ≤ 10 min here), :meth:`quick` (≤ 2 min, for the
    integration test) and :meth:`full` (the flagship table).

    Attributes:
        styles / algos: the styles learned and the IRL algorithms (``"maxent"``, ``"mmp"``).
        demos: expert demonstrations per style (reset seeds ``seed, seed + 1, ...``).
        learn: the learner's config (``algo``, ``workers``, ``cache_dir`` and ``seed`` are the run's).
        train: the SB3 trainer's config (``env_config``, ``seed``, ``demos`` are the run's; ``eval_every`` ``None``:
            a quarter of the steps; ``reward_scale`` ``"auto"``: :func:`rl_reward_scale`).
        rl_demos: prefill each DQN's replay buffer with its style's demos.
        rl_seeds: SB3 agents per learned reward, at seeds ``seed, seed + 1, ...`` (see :func:`agent_label`).
        planner_agents: also drive the beam-search planner with each learned reward.
        diagnose: with the planner agents, the diagnostic of each learned reward in the report
            (:func:`irl_gym.highway.diagnostic.diagnose`).
        planner_beam / planner_reserve: the evaluation planner's beam and safe reserve.
        planner_episodes / planner_shift_episodes: its held-out episodes (``None``: ``eval_episodes`` /
            ``shift_episodes``).
        eval_episodes / shift_episodes / eval_seed: held-out episodes in the default and shifted traffic, from seed
            ``eval_seed``.
        env_config: highway-env overrides of the run's traffic.
        workers: worker processes.
        gifs: write a GIF per agent.
        seed: seeds demos, proposals, SB3 and BC.
    """

    styles: tuple[str, ...] = ("tailgating",)
    algos: tuple[str, ...] = ("maxent",)
    demos: int = 10
    learn: LearnConfig = field(default_factory=default_learn)
    train: TrainConfig = field(default_factory=default_train)
    rl_demos: bool = False
    rl_seeds: int = 1
    planner_agents: bool = True
    diagnose: bool = True
    planner_beam: int = 3
    planner_reserve: int = 2
    planner_episodes: int | None = None
    planner_shift_episodes: int | None = None
    eval_episodes: int = 10
    shift_episodes: int = 5
    eval_seed: int = 100
    env_config: dict | None = None
    workers: int = 2
    gifs: bool = True
    seed: int = 0
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_flat(cls, **kw) -> "RunConfig":
        """A run config from flat option names: the run's own fields and those of :data:`FLAT`
        (``candidates=8, rl_steps=1000, ...``).

        Example:
            >>> RunConfig.from_flat(candidates=8, rl_steps=1000).learn.candidates
            8

        Raises:
            TypeError: a name that is neither.
        """
        learn, train, own = {}, {}, {}
        for k, v in kw.items():
            if k in FLAT:
                part, name = FLAT[k]
                (learn if part == "learn" else train)[name] = v
            elif k in {f.name for f in dataclasses.fields(cls)}:
                own[k] = v
            else:
                raise TypeError(f"RunConfig has no option {k!r}")
        if "features" in learn and isinstance(learn["features"], str):  # a feature-map kind
            learn["features"] = {"kind": learn["features"]}
        cfg = cls(**own)
        return dataclasses.replace(cfg, learn=dataclasses.replace(cfg.learn, **learn), train=dataclasses.replace(cfg.train, **train))

    @classmethod
    def quick(cls, **kw) -> "RunConfig":
        """Tiny sizes (a smoke run of the whole pipeline); ``kw`` as :meth:`from_flat`."""
        return cls.from_flat(**({"demos": 3, "candidates": 4, "rounds": 0, "beam": 2, "rl_steps": 300, "n_envs": 1, "rl_crash_risk": None,
                                 "eval_episodes": 2, "shift_episodes": 1, "env_config": {"duration": 8, "vehicles_count": 8},
                                 "gifs": True, "rl_eval_every": 300} | kw))

    @classmethod
    def full(cls, **kw) -> "RunConfig":
        """The flagship sizes; ``kw`` as :meth:`from_flat`."""
        return cls.from_flat(**({"styles": STYLES, "algos": ("maxent", "mmp"), "demos": 20, "candidates": 16, "rounds": 3,
                                 "plan_demos": 10, "rl_steps": 50_000, "rl_crash_risk": None, "eval_episodes": 20, "shift_episodes": 8,
                                 "planner_episodes": 10, "planner_shift_episodes": 5} | kw))


FLAT: dict[str, tuple[str, str]] = {
    "candidates": ("learn", "candidates"), "rounds": ("learn", "rounds"), "beam": ("learn", "beam"),
    "reserve": ("learn", "reserve"), "plan_demos": ("learn", "plan_demos"), "crash": ("learn", "crash"),
    "features": ("learn", "features"), "refine_rounds": ("learn", "refine_rounds"), "refine_beam": ("learn", "refine_beam"),
    "refine_reserve": ("learn", "refine_reserve"), "feature_tolerance": ("learn", "feature_tolerance"),
    "average_rounds": ("learn", "average_rounds"), "calibrate_rounds": ("learn", "calibrate_rounds"),
    "calibrate_margin": ("learn", "calibrate_margin"), "calibrate_constraints": ("learn", "calibrate_constraints"),
    "candidate_weights": ("learn", "candidate_weights"),
    "rl_algo": ("train", "algo"), "rl_steps": ("train", "steps"), "n_envs": ("train", "n_envs"),
    "rl_eval_every": ("train", "eval_every"), "rl_reward_scale": ("train", "reward_scale"),
    "rl_hyperparameters": ("train", "hyperparameters"), "rl_crash_risk": ("train", "crash_risk"),
    "rl_overlap": ("train", "overlap"), "rl_keep_best": ("train", "keep_best"),
    "rl_teacher_episodes": ("train", "teacher_episodes"), "rl_teacher_share": ("train", "teacher_share"),
    "rl_teacher_margin": ("train", "teacher_margin"), "rl_teacher_pretrain": ("train", "teacher_pretrain"),
    "rl_teacher_margin_spread": ("train", "teacher_margin_spread"),
}
"""Flat option names (as the command line and earlier configs spell them) -> (``"learn"``/``"train"``, field)."""


def rl_reward_scale(cfg: RunConfig) -> float | str | None:
    """The :class:`~irl_gym.highway.agents.TrainConfig` ``reward_scale`` of a run's SB3 agents.

    ``"auto"`` (the default) is ``"huber"`` for DQN, whose Huber TD loss otherwise hides the crash's cost (see
    :func:`irl_gym.highway.agents.huber_reward_scale`), and ``None`` (no scale) for PPO, whose value loss is squared.
    """
    return resolve_rl_reward_scale(cfg.train.reward_scale, cfg.train.algo)


def resolve_rl_reward_scale(scale: float | str | None, rl_algo: str) -> float | str | None:
    """``scale`` with ``"auto"`` resolved for ``rl_algo`` (see :func:`rl_reward_scale`)."""
    if scale == "auto":
        return "huber" if rl_algo == "dqn" else None
    return scale


def learn_settings(cfg: RunConfig, algo: str) -> dict:
    """The settings that shape a run's learned reward (recorded with it, compared when a run resumes)."""
    lc = cfg.learn
    return {"algo": algo, "demos": cfg.demos, "candidates": lc.candidates, "rounds": lc.rounds, "beam": lc.beam,
            "reserve": lc.reserve, "seed": cfg.seed, "plan_demos": lc.plan_demos, "crash": lc.crash,
            "features": _features_setting(lc.features)} | (
        {"refine_rounds": lc.refine_rounds, "refine_beam": lc.refine_beam, "refine_reserve": lc.refine_reserve}
        if lc.refine_rounds else {}) | ({"feature_tolerance": lc.feature_tolerance} if lc.feature_tolerance else {}) | (
        {"average_rounds": lc.average_rounds} if lc.average_rounds > 1 else {}) | (
        {"candidate_weights": lc.candidate_weights} if lc.candidate_weights != "uniform" else {}) | (
        {"calibrate_rounds": lc.calibrate_rounds, "calibrate_margin": lc.calibrate_margin,
         "calibrate_constraints": lc.calibrate_constraints} if lc.calibrate_rounds else {})


def _features_setting(features: dict | None):
    """A feature-map config as a run records it: its kind alone when it has no options (as runs always recorded
    it), else the whole config, so that a run resumed with other feature options does not reuse the reward."""
    if features is None:
        return None
    return features["kind"] if set(features) == {"kind"} else dict(features)


def rl_seeds_of(cfg: RunConfig) -> list[int]:
    """The SB3 seeds of a run: ``seed, seed + 1, ..., seed + rl_seeds - 1``."""
    if cfg.rl_seeds < 1:
        raise ValueError(f"rl_seeds must be ≥ 1, got {cfg.rl_seeds}")
    return [cfg.seed + k for k in range(cfg.rl_seeds)]


def agent_dir(work: pathlib.Path, style: str, algo: str, rl_seed: int, cfg: RunConfig) -> pathlib.Path:
    """The work folder of the SB3 agent on ``style``'s ``algo`` reward at ``rl_seed``: ``agent-STYLE-ALGO`` for
    the run's own seed, ``agent-STYLE-ALGO-seedN`` for the others (see :func:`agent_label`)."""
    return work / f"agent-{style}-{agent_label(algo, rl_seed, cfg).removeprefix('irl-')}"


def agent_label(algo: str, rl_seed: int, cfg: RunConfig) -> str:
    """The table label of the SB3 agent on ``algo``'s reward at ``rl_seed``: ``irl-ALGO`` for the run's own
    seed (its work folder ``agent-STYLE-ALGO``, as in a one-seed run), ``irl-ALGO-seedN`` for the others."""
    return f"irl-{algo}" if rl_seed == cfg.seed else f"irl-{algo}-seed{rl_seed}"
