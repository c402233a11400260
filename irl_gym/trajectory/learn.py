"""Learn a reward from demonstrations by trajectory-level MaxEnt or MMP: candidate sets, constraint generation.

Works in any env family that a :class:`~irl_gym.trajectory.domain.TrajectoryDomain` describes (an env
factory, a per-step signature, proposal controllers, a planner, agent drives); highway-env's is
:data:`irl_gym.highway.domain.HIGHWAY`. For demonstrations recorded with a feature map and reset seeds:

1. replay every demo from its reset seed with the feature map to learn over (``LearnConfig.features``,
   default the recorded one; then the replay is checked to reproduce the recorded features);
2. roll out the domain's proposal controllers from each demo's start state (highway: style experts with
   varied parameters, randomised drivers, perturbed replays of the demo's actions, random actions), cached on
   disk by (domain, env config, seed, controller, feature map, horizon) and run in worker processes;
3. fit the cost (MaxEnt: L-BFGS on the convex likelihood; MMP: subgradient eq. 13.10) over each demo's
   support — with ``crash="infeasible"`` (default) its crash-free candidates only;
4. for ``rounds`` rounds, plan from each demo's start under the current cost (MMP: loss-augmented) with the
   domain's planner, add the plans to the candidate sets and refit (constraint generation);
5. optionally (``calibrate_rounds``) calibrate the reward against the planner's own plans
   (:mod:`irl_gym.trajectory.calibration`).

With ``LearnConfig.policy_candidates`` (agent directories, e.g. SB3 agents trained on an earlier reward), each
policy also drives from every demo's start state and its trajectory joins that demo's candidates: the
reward is refitted to rank what the agents did below what the expert did (policy-in-the-loop constraint
generation, as adversarial IRL does with its policy's samples, here one round at a time).

The result is a :class:`irl_gym.rewards.LinearReward` with reward = -cost, over the learned feature map,
ready for :class:`wrappers.LearnedReward`; with crashes infeasible it carries a ``crash_reward``
(:func:`crash_reward_of`) for ``LearnedReward(terminal="infeasible")``.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from irl_gym.demos import Demonstrations, DemonstrationError
from irl_gym.envspec import env_config_of as generic_env_config_of
from irl_gym.features.base import make_feature_map
from irl_gym.rewards import LinearReward, NeuralReward, RewardModel
from irl_gym.trajectory import calibration, maxent, mmp
from irl_gym.trajectory.domain import TrajectoryDomain, domain_for_env, resolve_domain
from irl_gym.trajectory.rollout import Trajectory, cached_map

ALGOS = ("maxent", "mmp")
CRASH_MODES = ("infeasible", "absorbing")
CANDIDATE_WEIGHTS = ("uniform", "proposal")
CALIBRATE_CONSTRAINTS = ("calibration", "all")


@dataclass
class LearnConfig:
    """Options of :func:`learn`.

    Attributes:
        algo: ``"maxent"`` or ``"mmp"``.
        candidates: proposal trajectories per demo.
        rounds: constraint-generation rounds (plans under the current cost join the candidate sets).
        beam: beam width of the constraint-generation planner.
        reserve: safe nodes the planner keeps beside its beam (dead-end avoidance, see
            :mod:`irl_gym.highway.planner`).
        beta: MaxEnt rationality.
        l2: MaxEnt L2 regularisation (standardised weights).
        lam / alpha / schedule / iterations: MMP regulariser, step size, step schedule, steps per fit.
        margin_scale: MMP margin size (multiplies l in [0, 1]).
        workers: worker processes for rollouts and plans.
        cache_dir: candidate cache (``None``: no cache).
        seed: seeds the proposal library.
        plan_demos: demos planned per constraint-generation round (``None``: all); a rotating subset keeps
            rounds affordable on large demo sets.
        reward: ``"linear"`` (default) or ``"neural"`` (a torch MLP per step; MaxEnt only).
        hidden: hidden sizes of the neural reward.
        features: a feature-map config (``make_feature_map`` dict, e.g. ``{"kind": "highway_style"}``) to
            learn over instead of the one the demos were recorded with (the demos are replayed from their
            seeds, so any map over the simulator state works); ``None``: the recorded map.
        policy_candidates: agent directories (for highway: SB3 agents, BC policies, ``expert:STYLE``, anything
            :func:`irl_gym.highway.agents.load_policy` loads) that drive from each demo's start state, deterministically,
            in the learner's traffic with the observation they were trained on; each drive joins the demo's
            candidates (replayed from its actions, like every candidate). ``()`` (default): none.
        crash: how a crash (terminal step) counts; ``None`` (default): the domain's ``default_crash`` (highway:
            ``"infeasible"``; any other Gymnasium env: ``"absorbing"``, since ending an episode can be its goal).
            ``"infeasible"``: the demonstrators never crash,
            so crashing trajectories are outside the support — crashed candidates leave the MaxEnt
            normaliser and the MMP constraint set (of every demo that did not crash itself: a crashed demo
            keeps them, as the assumption does not hold for it), and the planner returns a crashed plan only when no
            crash-free one completes. ``"absorbing"``: crashed candidates stay in, valued as their absorbing
            state to the horizon (:func:`irl_gym.features.absorbing_features`), and the cost must learn to
            avoid crashes from the demos alone.
        domain: the :class:`~irl_gym.trajectory.domain.TrajectoryDomain` as ``"module:attribute"``; ``None``
            (default): the installed domain for the dataset's env id (:func:`~irl_gym.trajectory.domain.domain_for_env`).
        bc_proposals: for a domain with ``demo_policies`` (the generic one): behaviour-cloning proposal policies
            (with ε-random actions) added to every demo's candidates; 0: none.
        policy_steps / policy_algo: for a domain without a planner, the SB3 steps and algorithm of each
            constraint-generation round's agent, trained on the current reward (policy in the loop).
        policy_hyperparameters / policy_n_envs: that agent's SB3 keyword arguments over the algorithm's defaults (e.g.
            a tuned set such as rl-baselines3-zoo's) and its parallel envs; ``None`` / 1 (default): SB3's defaults,
            one env. A round's agent must be strong enough to find what the current reward pays for, or the round
            adds nothing the candidates did not already rule out.
        candidate_weights: MaxEnt's importance weights of the candidates by how they were proposed.
            ``"uniform"`` (default): every candidate counts once (the candidate set is the support).
            ``"proposal"``: each proposal (perturbed replays, random actions, BC, each policy round, plans, each
            highway controller family) weighs one trajectory in the normaliser, its ``n_m`` candidates ``1 / n_m``
            each: the candidates of a proposal estimate what it proposes rather than add up, so a proposal that
            draws many near-copies of the demo no longer outweighs one that draws few, different trajectories.
            MMP has no normaliser and ignores it.
        feature_tolerance: stop constraint generation on feature matching instead of a fixed count: after each
            round's plans (or policy drives), when their feature expectations per step are within this (max over
            features of ``|mean(phi_new) - mean(phi_demo)| / H``, paired by demo) of the demos', the current reward
            is kept and no more rounds run; ``rounds`` is then the most rounds. ``None`` (default): always
            ``rounds`` rounds. Each round's ``plan_feature_gap`` and ``plan_margin`` (the new trajectories'
            learned return per step above their demos') are in the report's curves either way.
        refine_rounds / refine_beam / refine_reserve: after the ``rounds`` rounds, this many more rounds with a
            wider planner (coarse to fine: the narrow beam's plans rule out the gross mistakes cheaply, the wide
            beam's find what a strong planner, e.g. the evaluation's, would make of the reward). The first
            ``rounds`` rounds are the same jobs as without refinement, so the plan cache serves them.
            Highway (a domain with a planner) only.
        average_rounds: return the mean of the last this many fits' cost weights (the final fit's included) instead
            of the final fit's. Constraint generation can swing between rewards that each rule out the last round's
            plans and prefer another way of missing the demos; the mean of the swing is a reward between them. 0 or 1
            (default): the final fit. Linear rewards only.
        calibrate_rounds / calibrate_margin: after learning (and ``average_rounds``), this many rounds of planner
            calibration (:mod:`irl_gym.trajectory.calibration`): plan from every demo's start under the current
            reward with the refinement planner (``refine_beam``, ``refine_reserve``); when the plans score above
            the demos (by more than ``-calibrate_margin`` per step on average), the learned weights are moved the
            least, in standardised units, that makes the demos' mean feature sums score at least as well as each
            calibration round's plans (``calibrate_constraints="calibration"``, default; ``"all"``: each
            constraint-generation round's plans too), by ``calibrate_margin`` learned reward per step. MaxEnt
            matches the demos' feature expectations under its own soft distribution over the candidates, the planner
            takes the argmax; calibration makes the argmax's features answer to the demos'
            (apprenticeship learning's projection, Abbeel & Ng 2004). The reward is the last projection; rounds stop
            early once the plans no longer score above the demos. 0 (default): none. Linear rewards, a domain
            with a planner (highway) only.
    """

    algo: str = "maxent"
    candidates: int = 32
    rounds: int = 3
    beam: int = 2
    reserve: int = 1
    beta: float = 1.0
    l2: float = 1e-3
    lam: float = 1e-2
    alpha: float = 0.5
    schedule: str = "sqrt"
    iterations: int = 300
    margin_scale: float = 1.0
    workers: int = 1
    cache_dir: str | None = None
    seed: int = 0
    reward: str = "linear"
    hidden: tuple[int, ...] = (32, 32)
    plan_demos: int | None = None
    features: dict | None = None
    crash: str | None = None
    policy_candidates: tuple[str, ...] = ()
    domain: str | None = None
    bc_proposals: int = 4
    policy_steps: int = 20_000
    policy_algo: str = "ppo"
    policy_hyperparameters: dict | None = None
    policy_n_envs: int = 1
    candidate_weights: str = "uniform"
    feature_tolerance: float | None = None
    refine_rounds: int = 0
    refine_beam: int = 16
    refine_reserve: int = 4
    average_rounds: int = 0
    calibrate_rounds: int = 0
    calibrate_margin: float = 0.0
    calibrate_constraints: str = "calibration"

    def __post_init__(self):
        if isinstance(self.policy_candidates, (str, bytes)) or not all(isinstance(a, str) for a in self.policy_candidates):
            raise ValueError(f"policy_candidates must be a sequence of agent directories (str), got {self.policy_candidates!r}")
        self.policy_candidates = tuple(self.policy_candidates)
        if self.crash is not None and self.crash not in CRASH_MODES:
            raise ValueError(f"crash must be one of {CRASH_MODES}, got {self.crash!r}")
        if self.features is not None and not (isinstance(self.features, dict) and "kind" in self.features):
            raise ValueError(f"features must be a feature-map config dict with a 'kind' key, got {self.features!r}")
        if self.reward not in ("linear", "neural"):
            raise ValueError(f"reward must be 'linear' or 'neural', got {self.reward!r}")
        if self.reward == "neural" and self.algo != "maxent":
            raise ValueError("the neural reward is learned with algo='maxent' (MMP's subgradient method is linear)")
        if self.candidate_weights not in CANDIDATE_WEIGHTS:
            raise ValueError(f"candidate_weights must be one of {CANDIDATE_WEIGHTS}, got {self.candidate_weights!r}")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.candidates < 1:
            raise ValueError(f"candidates must be ≥ 1, got {self.candidates}")
        if self.reserve < 0:
            raise ValueError(f"reserve must be ≥ 0, got {self.reserve}")
        if self.bc_proposals < 0 or self.policy_steps < 1 or self.policy_n_envs < 1:
            raise ValueError(f"bc_proposals ≥ 0, policy_steps ≥ 1 and policy_n_envs ≥ 1 required, got {self.bc_proposals}, "
                             f"{self.policy_steps}, {self.policy_n_envs}")
        if self.policy_hyperparameters is not None and not isinstance(self.policy_hyperparameters, dict):
            raise ValueError(f"policy_hyperparameters must be a dict of SB3 arguments, got {self.policy_hyperparameters!r}")
        if self.feature_tolerance is not None and not self.feature_tolerance > 0:
            raise ValueError(f"feature_tolerance must be > 0 or None, got {self.feature_tolerance!r}")
        if self.refine_rounds < 0 or self.refine_beam < 1 or self.refine_reserve < 0:
            raise ValueError(f"refine_rounds ≥ 0, refine_beam ≥ 1 and refine_reserve ≥ 0 required, got "
                             f"{self.refine_rounds}, {self.refine_beam}, {self.refine_reserve}")
        if self.average_rounds < 0:
            raise ValueError(f"average_rounds must be ≥ 0, got {self.average_rounds}")
        if self.average_rounds > 1 and self.reward == "neural":
            raise ValueError("average_rounds averages linear cost weights: not for reward='neural'")
        if self.calibrate_rounds < 0 or not self.calibrate_margin >= 0:
            raise ValueError(f"calibrate_rounds ≥ 0 and calibrate_margin ≥ 0 required, got {self.calibrate_rounds}, "
                             f"{self.calibrate_margin!r}")
        if self.calibrate_constraints not in CALIBRATE_CONSTRAINTS:
            raise ValueError(f"calibrate_constraints must be one of {CALIBRATE_CONSTRAINTS}, got {self.calibrate_constraints!r}")
        if self.calibrate_rounds and self.reward == "neural":
            raise ValueError("calibrate_rounds projects linear cost weights: not for reward='neural'")
        if self.rounds < 0 or self.beam < 1 or self.workers < 1:
            raise ValueError(f"rounds ≥ 0, beam ≥ 1 and workers ≥ 1 required, got {self.rounds}, {self.beam}, {self.workers}")


@dataclass
class LearnReport:
    """What :func:`learn` did: weights by feature name, the training curve per fit, sizes and timings."""

    algo: str
    feature_names: list[str]
    cost_weights: list[float]
    curves: list[dict] = field(default_factory=list)
    candidates_per_demo: list[int] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    replay_max_abs_diff: float = 0.0
    env_config: dict | None = None
    #: per ``LearnConfig.policy_candidates`` agent: its drives, how many crashed, and the learned reward's mean
    #: margin of each demo over the agent's crash-free drive from the same start (return, undiscounted sum)
    policy_candidates: list[dict] = field(default_factory=list)
    #: per ``LearnConfig.calibrate_rounds`` round: its plans' ``plan_feature_gap`` and ``plan_margin`` under the
    #: reward they were planned with, their mean per-step ``feature_gaps`` by feature (plans minus demos), and (when the weights moved) the projection's ``constraints``, ``active``
    #: (binding) ones, standardised ``change`` against the start's ``start_norm``, and the ``violation`` left
    calibration: list[dict] = field(default_factory=list)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)


def env_config_of(demos: Demonstrations) -> dict | None:
    """The env config the demos were recorded with (from the dataset's env spec)."""
    ours = demos.metadata.get("irl_gym", {})
    if ours.get("env_config") is not None:
        return ours["env_config"]
    spec = demos.metadata.get("env_spec")
    if not spec:
        return None
    try:
        return json.loads(spec).get("kwargs", {}).get("config")
    except (TypeError, json.JSONDecodeError):
        return None


def env_id_of(demos: Demonstrations) -> str | None:
    """The env id of the dataset's env spec (``None`` when it records none)."""
    return (generic_env_config_of(demos) or {}).get("id")


def action_list(actions: np.ndarray) -> list:
    """A demo's actions as JSON-able data (ints for Discrete, lists of floats for Box)."""
    a = np.asarray(actions)
    return a.astype(int).tolist() if np.issubdtype(a.dtype, np.integer) else a.astype(float).tolist()


def _workdir(cfg: LearnConfig) -> pathlib.Path:
    """Where proposal policies learned during ``learn`` are written: under the cache, else a temporary folder."""
    if cfg.cache_dir is not None:
        return pathlib.Path(cfg.cache_dir) / "policies"
    return pathlib.Path(tempfile.mkdtemp(prefix="irl-gym-policies-"))


def _group(flat: list, sizes: list[int]) -> list[list]:
    """``flat`` cut into consecutive lists of ``sizes``."""
    out, i = [], 0
    for n in sizes:
        out.append(list(flat[i : i + n]))
        i += n
    return out


def _dedupe(trajs: list[Trajectory]) -> list[Trajectory]:
    seen, out = set(), []
    for t in trajs:
        key = t.actions.tobytes()
        if key not in seen:
            seen.add(key)
            out.append(t)
    return out


def _check_inputs(demos: Demonstrations, cfg: LearnConfig) -> tuple[dict, list[str]]:
    """The feature-map config to learn over and its names; raises :class:`DemonstrationError` on bad demos."""
    if len(demos) == 0:
        raise DemonstrationError("learn: no demonstrations")
    recorded = demos.feature_map_config
    if cfg.features is None and (recorded is None or demos[0].features is None):
        raise DemonstrationError("learn: the demonstrations carry no features / feature-map config; record them with "
                                 "features=... or pass LearnConfig(features=<feature-map config>)")
    if any(ep.seed is None for ep in demos):
        raise DemonstrationError("learn: every episode needs its reset seed to replay its start state")
    if cfg.features is not None:
        return cfg.features, list(make_feature_map(cfg.features).names)
    return recorded, list(demos.feature_names)


def _policy_drives(dom: TrajectoryDomain, cfg: LearnConfig, demos: Demonstrations, specs: list[list[dict]],
                   env_cfg: dict | None, H: int) -> list[list[list[tuple]]]:
    """Append each policy candidate's drive from every demo's start to that demo's specs (as ``actions``);
    returns the drives' signatures, per agent and demo, to check their replays by."""
    signatures = []
    for agent in cfg.policy_candidates:  # after the library's draws: the proposals are the same with or without
        drives = dom.drive(agent, demos, env_cfg, H)
        for ss, (acts, _) in zip(specs, drives):
            ss.append({"kind": "actions", "actions": acts})
        signatures.append([sig for _, sig in drives])
    return signatures


def _check_policy_replays(cfg: LearnConfig, cands: list[list[Trajectory]], n_lib: list[int], signatures) -> None:
    """A policy's drive, replayed from its actions, must be the drive (the same signature step by step)."""
    for i, (cs, n) in enumerate(zip(cands, n_lib)):
        for k, tr in enumerate(cs[n:]):
            sig = [tuple(x) for x in signatures[k][i]]
            replayed = [tuple(x) for x in tr.signature[: len(tr.actions)].tolist()]
            if len(tr.actions) != len(sig) or replayed != sig:
                raise RuntimeError(f"policy candidate {cfg.policy_candidates[k]!r}: its drive from demo {i}'s start "
                                   f"replayed otherwise from its actions (the agent's env and the learner's differ in "
                                   f"more than the observation)")


def proposal_label(spec: dict) -> str:
    """The proposal a candidate's controller spec belongs to (see ``LearnConfig.candidate_weights``)."""
    kind = str(spec.get("kind", ""))
    if kind == "policy":
        return "bc" if "/bc-" in str(spec.get("agent", "")) or str(spec.get("agent", "")).startswith("bc-") else "policy"
    return kind


def _labelled(trajs: list[Trajectory], labels: list[str]) -> list[Trajectory]:
    return [dataclasses.replace(t, proposal=lab) for t, lab in zip(trajs, labels)]


def proposal_log_weights(support: list[list[Trajectory]]) -> list[np.ndarray]:
    """Per demo, the log importance weights ``-log n_m`` of its candidates by proposal (see
    ``LearnConfig.candidate_weights``): each proposal's ``n_m`` candidates together weigh one trajectory.

    Example:
        >>> t = lambda p: Trajectory(np.zeros(1), np.zeros((1, 1)), np.zeros((1, 1)), False, proposal=p)
        >>> np.exp(proposal_log_weights([[t("a"), t("a"), t("a"), t("b")]])[0]).round(3).tolist()
        [0.333, 0.333, 0.333, 1.0]
    """
    out = []
    for cs in support:
        labels = [c.proposal for c in cs]
        counts = {lab: labels.count(lab) for lab in set(labels)}
        out.append(np.array([-np.log(counts[lab]) for lab in labels]))
    return out


def _fit(cfg: LearnConfig, replays: list[Trajectory], support: list[list[Trajectory]], names: list[str], w,
         neural: NeuralReward | None, H: int) -> maxent.FitResult:
    """One fit of the cost over each demo's support (MaxEnt linear or neural, or MMP)."""
    cand_phi = [np.stack([c.feature_sum for c in cs]) if cs else np.zeros((0, len(names))) for cs in support]
    demo_phi = np.stack([r.feature_sum for r in replays])
    if neural is not None:
        return maxent.fit_maxent_neural(np.stack([r.features for r in replays]),
                                        [np.stack([c.features for c in cs]) if cs else np.zeros((0, H, len(names)))
                                         for cs in support], neural, beta=cfg.beta, seed=cfg.seed)
    if cfg.algo == "maxent":
        lw = proposal_log_weights(support) if cfg.candidate_weights == "proposal" else None
        return maxent.fit_maxent(demo_phi, cand_phi, beta=cfg.beta, l2=cfg.l2, w0=w, log_weights=lw)
    losses = [np.array([mmp.margin_loss(c.signature, r.signature) for c in cs]) for cs, r in zip(support, replays)]
    return mmp.fit_mmp(demo_phi, cand_phi, losses, lam=cfg.lam, alpha=cfg.alpha, schedule=cfg.schedule,
                       iterations=cfg.iterations, w0=w, margin_scale=cfg.margin_scale)


def _plan_job(dom: TrajectoryDomain, ep, env_cfg: dict | None, fmap: dict, H: int, beam: int, reserve: int, crash: str,
              w, neural: NeuralReward | None) -> dict:
    """One plan job from ``ep``'s start under the current cost (or neural reward)."""
    pj = {"domain": dom.name, "env_config": env_cfg, "seed": int(ep.seed), "options": ep.options, "features": fmap,
          "horizon": H, "beam": beam} | ({"reserve": reserve} if reserve else {}) \
        | ({"crash": "infeasible"} if crash == "infeasible" else {})
    return pj | ({"reward": neural.to_dict()} if neural is not None else {"cost_weights": w.tolist()})


def _plan_jobs(dom: TrajectoryDomain, cfg: LearnConfig, demos: Demonstrations, replays: list[Trajectory], rnd: int,
               env_cfg: dict | None, fmap: dict, H: int, w, neural: NeuralReward | None, crash: str) -> tuple[list[int], list[dict]]:
    """Round ``rnd``'s demos to plan from (a rotating subset of ``plan_demos``) and their plan jobs (the refinement
    rounds, after ``cfg.rounds``, with the wider planner)."""
    beam, reserve = (cfg.refine_beam, cfg.refine_reserve) if rnd >= cfg.rounds else (cfg.beam, cfg.reserve)
    n_plan = len(demos) if cfg.plan_demos is None else min(cfg.plan_demos, len(demos))
    subset = [(rnd * n_plan + j) % len(demos) for j in range(n_plan)]  # rotate through the demos
    jobs = []
    for i in subset:
        pj = _plan_job(dom, demos[i], env_cfg, fmap, H, beam, reserve, crash, w, neural)
        if cfg.algo == "mmp":
            pj |= {"demo_signature": replays[i].signature.tolist(), "margin_scale": cfg.margin_scale}
        jobs.append(pj)
    return subset, jobs


def _set_gap(new: list[tuple[int, Trajectory]], replays: list[Trajectory], H: int) -> np.ndarray:
    """A planned set's mean feature sums minus its demos', per step: the row ``g`` of its calibration constraint."""
    return np.mean([t.feature_sum - replays[i].feature_sum for i, t in new], axis=0) / H


def _calibrate(dom: TrajectoryDomain, cfg: LearnConfig, demos: Demonstrations, replays: list[Trajectory],
               support: list[list[Trajectory]], plan_sets: list[list[tuple[int, Trajectory]]], env_cfg: dict | None,
               fmap: dict, names: list[str], H: int, w: np.ndarray, crash: str, progress: bool) -> tuple[np.ndarray, list[dict]]:
    """``cfg.calibrate_rounds`` rounds of planner calibration from the learned cost ``w`` (see ``LearnConfig``)."""
    d = len(names)
    demo_phi = np.stack([r.feature_sum for r in replays])
    scale = maxent.feature_scale(demo_phi, [np.stack([c.feature_sum for c in cs]) if cs else np.zeros((0, d)) for cs in support])
    gaps = [_set_gap(new, replays, H) for new in plan_sets if new] if cfg.calibrate_constraints == "all" else []
    w0, w = np.asarray(w, dtype=np.float64), np.asarray(w, dtype=np.float64)
    out: list[dict] = []
    for k in range(cfg.calibrate_rounds):
        jobs = [_plan_job(dom, ep, env_cfg, fmap, H, cfg.refine_beam, cfg.refine_reserve, crash, w, None) for ep in demos]
        plans = cached_map("plans", jobs, cfg.cache_dir, workers=cfg.workers, progress=progress,
                           desc=f"calibration {k + 1}", unit="plan")
        new = list(enumerate(plans))
        gap, margin = _round_match(new, replays, LinearReward.from_cost_weights(w, names, feature_map=fmap), H)
        g = _set_gap(new, replays, H)
        entry = {"round": k + 1, "plan_feature_gap": gap, "plan_margin": margin,
                 "plan_collisions": int(sum(bool(p.terminated) for p in plans)),
                 "feature_gaps": {n: float(x) for n, x in zip(names, g)}}
        out.append(entry)
        if margin <= -cfg.calibrate_margin:
            entry["stopped"] = "the demos score at least as well as the plans"
            break
        gaps.append(g)
        p = calibration.project_cost(w0, np.stack(gaps), cfg.calibrate_margin, scale)
        w = p.cost_weights
        entry |= {"constraints": len(gaps), "active": p.active, "change": p.change, "start_norm": p.start_norm,
                  "violation": p.violation}
    return w, out


def learn(demos: Demonstrations, config: LearnConfig | None = None, *, progress: bool = False,
          env_config: dict | None = None) -> tuple[RewardModel, LearnReport]:
    """Learn a reward explaining ``demos`` (see the module docstring).

    Args:
        demos: demonstrations recorded with a feature map and reset seeds.
        config: :class:`LearnConfig`.
        progress: progress bars for rollouts and plans.
        env_config: override the env config read from the dataset.

    Raises:
        DemonstrationError: no features, no feature-map config, or episodes without a reset seed.
        ValueError: no trajectory domain for the dataset's env.
    """
    cfg = config or LearnConfig()
    fmap, names = _check_inputs(demos, cfg)
    dom = resolve_domain(cfg.domain) if cfg.domain is not None else domain_for_env(env_id_of(demos))
    env_cfg = env_config if env_config is not None else dom.env_config_of(demos)
    crash = cfg.crash or getattr(dom, "default_crash", "infeasible")
    if cfg.calibrate_rounds and not getattr(dom, "has_planner", True):
        raise ValueError(f"calibrate_rounds plans with the domain's planner: the {dom.name!r} domain has none")
    workdir = _workdir(cfg)
    H = max(len(ep) for ep in demos)
    rng = np.random.default_rng(cfg.seed)
    timings: dict[str, float] = {}

    def job(ep, controller):
        return {"domain": dom.name, "env_config": env_cfg, "seed": int(ep.seed), "options": ep.options,
                "controller": controller, "features": fmap, "horizon": H}

    # 1. replay the demos
    t0 = time.perf_counter()
    if hasattr(dom, "check_replay"):
        dom.check_replay(demos, env_cfg)
    replays = cached_map("candidates", [job(ep, {"kind": "actions", "actions": action_list(ep.actions)}) for ep in demos],
                         cfg.cache_dir, workers=cfg.workers, progress=progress, desc="replay demos", unit="demo")
    same_map = fmap == demos.feature_map_config and demos[0].features is not None
    diff = max(float(np.max(np.abs(r.features[: len(ep)] - ep.features))) for r, ep in zip(replays, demos)) if same_map else 0.0
    if diff > 1e-6:
        warnings.warn(f"replaying the demos from their seeds differs from the recorded features by {diff:.3g}: "
                      "was the env config the same?", stacklevel=2)
    # 2. proposal candidates (and the policy candidates' drives)
    specs = [dom.proposals(ep.actions, cfg.candidates, np.random.default_rng(rng.integers(2**31))) for ep in demos]
    if cfg.bc_proposals and hasattr(dom, "demo_policies"):  # after the library's draws, like the policy candidates
        extra = dom.demo_policies(demos, env_cfg, seed=cfg.seed, workdir=workdir, per_demo=cfg.bc_proposals)
        specs = [ss + [dict(e) for e in extra] for ss in specs]
    n_lib = [len(ss) for ss in specs]
    signatures = _policy_drives(dom, cfg, demos, specs, env_cfg, H)
    trajs = cached_map("candidates", [job(ep, sp) for ep, ss in zip(demos, specs) for sp in ss], cfg.cache_dir,
                       workers=cfg.workers, progress=progress, desc="candidates", unit="traj")
    cands = _group(_labelled(trajs, [proposal_label(sp) for ss in specs for sp in ss]), [len(ss) for ss in specs])
    _check_policy_replays(cfg, cands, n_lib, signatures)
    policy_trajs = [[cs[n + k] for cs, n in zip(cands, n_lib)] for k in range(len(cfg.policy_candidates))]
    timings["rollouts_s"] = time.perf_counter() - t0

    # 3./4. fit, then plan and refit for each constraint-generation round
    report = LearnReport(cfg.algo, names, [], env_config=env_cfg)
    w = None
    neural = NeuralReward(names, hidden=cfg.hidden, feature_map=fmap, seed=cfg.seed) if cfg.reward == "neural" else None
    t1 = time.perf_counter()
    timings["plans_s"] = 0.0
    total_rounds = cfg.rounds + (cfg.refine_rounds if getattr(dom, "has_planner", True) else 0)
    fits = []
    plan_sets: list[list[tuple[int, Trajectory]]] = []  # each planner round's (demo index, plan) pairs
    for rnd in range(total_rounds + 1):
        cands = [_dedupe([c for c in cs if not np.array_equal(c.actions, r.actions)]) for cs, r in zip(cands, replays)]
        # crash='infeasible': crashed candidates leave the support of demos that did not crash themselves
        support = [[c for c in cs if not c.terminated] if crash == "infeasible" and not r.terminated else cs
                   for cs, r in zip(cands, replays)]
        fit = _fit(cfg, replays, support, names, w, neural, H)
        w = fit.cost_weights
        fits.append(np.asarray(w, dtype=np.float64))
        report.curves.append({"round": rnd, "objective": fit.objective, "gap": fit.gap, "converged": fit.converged,
                              "iterations": fit.iterations, "candidates": int(np.mean([len(c) for c in support]))})
        if rnd == total_rounds:
            break
        tp = time.perf_counter()
        if getattr(dom, "has_planner", True):
            planned, plan_jobs = _plan_jobs(dom, cfg, demos, replays, rnd, env_cfg, fmap, H, w, neural, crash)
            plans = cached_map("plans", plan_jobs, cfg.cache_dir, workers=cfg.workers, progress=progress,
                               desc=f"plans round {rnd + 1}", unit="plan")
            for i, p in zip(planned, plans):
                cands[i].append(dataclasses.replace(p, proposal="plan"))
            new = list(zip(planned, plans))
            plan_sets.append(new)
        else:  # policy in the loop: an agent trained on the current reward drives from every demo's start
            current = neural if neural is not None else LinearReward.from_cost_weights(w, names, feature_map=fmap)
            round_specs = dom.policy_round(current, demos, env_cfg, horizon=H, round_index=rnd, seed=cfg.seed,
                                           steps=cfg.policy_steps, algo=cfg.policy_algo, workdir=workdir, progress=progress,
                                           hyperparameters=cfg.policy_hyperparameters, n_envs=cfg.policy_n_envs)
            drives = cached_map("candidates", [job(ep, sp) for ep, ss in zip(demos, round_specs) for sp in ss], cfg.cache_dir,
                                workers=cfg.workers, progress=progress, desc=f"policy round {rnd + 1}", unit="traj")
            drives = _labelled(drives, [f"policy round {rnd + 1}"] * len(drives))
            grouped = _group(drives, [len(ss) for ss in round_specs])
            for cs, got in zip(cands, grouped):
                cs.extend(got)
            new = [(i, t) for i, got in enumerate(grouped) for t in got]
        timings["plans_s"] += time.perf_counter() - tp
        gap, margin = _round_match(new, replays, neural if neural is not None else
                                   LinearReward.from_cost_weights(w, names, feature_map=fmap), H)
        report.curves[-1] |= {"plan_feature_gap": gap, "plan_margin": margin}
        if cfg.feature_tolerance is not None and gap <= cfg.feature_tolerance:
            report.curves[-1]["stopped"] = "feature tolerance"
            break
    timings["fit_s"] = time.perf_counter() - t1 - timings["plans_s"]
    if cfg.average_rounds > 1 and neural is None:
        k = min(cfg.average_rounds, len(fits))
        w = np.mean(fits[-k:], axis=0)
        report.curves[-1]["averaged_fits"] = k
    if cfg.calibrate_rounds:
        tc = time.perf_counter()
        w, report.calibration = _calibrate(dom, cfg, demos, replays, support, plan_sets, env_cfg, fmap, names, H, w,
                                           crash, progress)
        timings["calibration_s"] = time.perf_counter() - tc
    report.cost_weights = [] if w is None else [float(x) for x in w]
    report.candidates_per_demo = [len(c) for c in cands]
    report.timings_s = timings
    report.replay_max_abs_diff = diff
    reward = neural if neural is not None else LinearReward.from_cost_weights(w, names, feature_map=fmap)
    report.policy_candidates = _policy_margins(cfg, reward, replays, policy_trajs)
    if crash == "infeasible":
        reward.crash_reward = crash_reward_of(reward, replays + [c for cs in support for c in cs])
    return reward, report


def _round_match(new: list[tuple[int, Trajectory]], replays: list[Trajectory], reward: RewardModel, H: int) -> tuple[float, float]:
    """A round's new trajectories against their demos: the largest per-feature gap of their mean per-step feature
    expectations (paired by demo) and their mean learned return per step above the demo's (``nan`` when none)."""
    if not new:
        return float("nan"), float("nan")
    d = _set_gap(new, replays, H)
    m = np.mean([float(np.sum(reward(t.features)) - np.sum(reward(replays[i].features))) for i, t in new]) / H
    return float(np.max(np.abs(d))), float(m)


def _policy_margins(cfg: LearnConfig, reward: RewardModel, replays: list[Trajectory], policy_trajs) -> list[dict]:
    """Per policy candidate: its drives, how many crashed, and the mean learned-return margin of each demo
    over the agent's crash-free drive from the same start."""
    out = []
    for agent, drives in zip(cfg.policy_candidates, policy_trajs):
        ok = [(r, d) for r, d in zip(replays, drives) if not d.terminated]
        gap = float(np.mean([float(np.sum(reward(r.features))) - float(np.sum(reward(d.features))) for r, d in ok])) if ok else None
        out.append({"agent": agent, "drives": len(drives), "crashed": len(drives) - len(ok), "demo_margin": gap})
    return out


def crash_reward_of(reward: RewardModel, trajectories: list[Trajectory]) -> float:
    """The per-step reward a crash is worth when crashes are infeasible: ``r_min - (r_max - r_min)`` over
    the steps of the crash-free ``trajectories`` (the demos and the support). Every feasible step is worth
    at least ``r_min``, so ending in a crash (the crash step and the absorbing state after it valued at this
    floor, :class:`wrappers.LearnedReward` ``terminal="infeasible"``) is worse than any way of driving on
    that the support contains, by at least the reward's own spread per step."""
    steps = [t.features for t in trajectories if not t.terminated]
    if not steps:
        raise ValueError("crash_reward_of: no crash-free trajectory to bound the reward over")
    r = reward(np.concatenate(steps))
    lo, hi = float(r.min()), float(r.max())
    return lo - (hi - lo)
