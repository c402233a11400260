"""Learn a reward from highway demonstrations: candidate sets, MaxEnt or MMP, constraint generation.

The pipeline, for demonstrations recorded with a feature map (e.g. ``irl-gym record``):

1. replay every demo from its reset seed with the feature map to learn over (``LearnConfig.features``,
   default the recorded one; then the replay is checked to reproduce the recorded features);
2. roll out a library of proposal controllers from each demo's start state (style experts with varied
   parameters, randomised drivers, perturbed replays of the demo's actions, random actions), cached on
   disk by (env config, seed, controller, feature map, horizon) and run in worker processes;
3. fit the cost (MaxEnt: L-BFGS on the convex likelihood; MMP: subgradient eq. 13.10) over each demo's
   support — with ``crash="infeasible"`` (default) its crash-free candidates only;
4. for ``rounds`` rounds, plan from each demo's start under the current cost (MMP: loss-augmented) with
   beam search, add the plans to the candidate sets and refit (constraint generation).

With ``LearnConfig.policy_candidates`` (agent directories, e.g. SB3 agents trained on an earlier reward), each
policy also drives from every demo's start state and its trajectory joins that demo's candidates: the
reward is refitted to rank what the agents did below what the expert did (policy-in-the-loop constraint
generation, as adversarial IRL does with its policy's samples, here one round at a time).

The result is a :class:`irl_gym.rewards.LinearReward` with reward = -cost, over the learned feature map,
ready for :class:`wrappers.LearnedReward`; with crashes infeasible it carries a ``crash_reward``
(:func:`crash_reward_of`) for ``LearnedReward(terminal="infeasible")``.
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from irl_gym.demos import Demonstrations, DemonstrationError
from irl_gym.parallel import parallel_map
from irl_gym.rewards import LinearReward, NeuralReward, RewardModel
from irl_gym.trajectory import maxent, mmp
from irl_gym.trajectory.rollout import Trajectory, cached_plan, cached_rollout

ALGOS = ("maxent", "mmp")
CRASH_MODES = ("infeasible", "absorbing")


@dataclass
class LearnConfig:
    """Options of :func:`learn`.

    Attributes:
        algo: ``"maxent"`` or ``"mmp"``.
        candidates: proposal trajectories per demo.
        rounds: constraint-generation rounds (plans under the current cost join the candidate sets).
        beam: beam width of the constraint-generation planner.
        reserve: safe nodes the planner keeps beside its beam (dead-end avoidance, see
            :mod:`irl_gym.trajectory.planner`).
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
        policy_candidates: agent directories (SB3 agents, BC policies, ``expert:STYLE``: anything
            :func:`irl_gym.agents.load_policy` loads) that drive from each demo's start state, deterministically,
            in the learner's traffic with the observation they were trained on; each drive joins the demo's
            candidates (replayed from its actions, like every candidate). ``()`` (default): none.
        crash: how a crash (terminal step) counts. ``"infeasible"`` (default): the demonstrators never crash,
            so crashing trajectories are outside the support — crashed candidates leave the MaxEnt
            normaliser and the MMP constraint set (of every demo that did not crash itself: a crashed demo
            keeps them, as the assumption does not hold for it), and the planner returns a crashed plan only when no
            crash-free one completes. ``"absorbing"``: crashed candidates stay in, valued as their absorbing
            state to the horizon (:func:`irl_gym.features.absorbing_features`), and the cost must learn to
            avoid crashes from the demos alone.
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
    crash: str = "infeasible"
    policy_candidates: tuple[str, ...] = ()

    def __post_init__(self):
        if isinstance(self.policy_candidates, (str, bytes)) or not all(isinstance(a, str) for a in self.policy_candidates):
            raise ValueError(f"policy_candidates must be a sequence of agent directories (str), got {self.policy_candidates!r}")
        self.policy_candidates = tuple(self.policy_candidates)
        if self.crash not in CRASH_MODES:
            raise ValueError(f"crash must be one of {CRASH_MODES}, got {self.crash!r}")
        if self.features is not None and not (isinstance(self.features, dict) and "kind" in self.features):
            raise ValueError(f"features must be a feature-map config dict with a 'kind' key, got {self.features!r}")
        if self.reward not in ("linear", "neural"):
            raise ValueError(f"reward must be 'linear' or 'neural', got {self.reward!r}")
        if self.reward == "neural" and self.algo != "maxent":
            raise ValueError("the neural reward is learned with algo='maxent' (MMP's subgradient method is linear)")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.candidates < 1:
            raise ValueError(f"candidates must be ≥ 1, got {self.candidates}")
        if self.reserve < 0:
            raise ValueError(f"reserve must be ≥ 0, got {self.reserve}")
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


def observation_of(demos: Demonstrations) -> dict | None:
    """The observation config the demos were recorded with: the env spec's (the full config the recorder's env
    was made with), else the one :func:`env_config_of` resolves to; ``None`` when the dataset records neither."""
    spec = demos.metadata.get("env_spec")
    if spec:
        try:
            obs = (json.loads(spec).get("kwargs", {}).get("config") or {}).get("observation")
        except (TypeError, json.JSONDecodeError, AttributeError):
            obs = None
        if obs is not None:
            return obs
    if demos.metadata.get("irl_gym", {}).get("env_config") is not None:
        from irl_gym.highway.env import observation_config

        return observation_config(env_config_of(demos))
    return None


def proposal_library(demo_actions: np.ndarray, k: int, rng: np.random.Generator) -> list[dict]:
    """``k`` controller specs: style experts (default and varied), randomised drivers, perturbed replays
    of the demo and random action sequences (roughly 3 : 3 : 3 : 1)."""
    from irl_gym.highway.experts import STYLES, LANE_CHOICES, style_params, vary_params

    specs: list[dict] = []
    for style in STYLES:  # the three default experts, noise-free
        specs.append({"kind": "expert", "style": style, "params": None, "noise": 0.0, "seed": 0})
    n_rest = max(k - len(specs), 0)
    kinds = ["varied", "driver", "perturbed", "varied", "driver", "perturbed", "perturbed", "varied", "driver", "random"]
    for j in range(n_rest):
        kind = kinds[j % len(kinds)]
        s = int(rng.integers(2**31))
        if kind == "varied":
            style = STYLES[j % 3]
            p = vary_params(style_params(style), rng, scale=0.3)
            specs.append({"kind": "expert", "style": style, "params": p.to_dict(), "noise": float(rng.choice([0.0, 0.05, 0.1])), "seed": s})
        elif kind == "driver":  # an IDM/MOBIL-like driver with random speed, headway, gaps and lane preference
            base = style_params(STYLES[int(rng.integers(3))])
            p = vary_params(base, rng, scale=0.5).to_dict() | {"lane_choice": LANE_CHOICES[int(rng.integers(3))]}
            specs.append({"kind": "expert", "style": "custom", "params": p, "noise": 0.05, "seed": s})
        elif kind == "perturbed":
            specs.append({"kind": "perturbed", "actions": [int(a) for a in demo_actions], "p": float(rng.choice([0.1, 0.2, 0.35, 0.5])), "seed": s})
        else:
            specs.append({"kind": "random", "seed": s})
    return specs[:k]


def _dedupe(trajs: list[Trajectory]) -> list[Trajectory]:
    seen, out = set(), []
    for t in trajs:
        key = t.actions.tobytes()
        if key not in seen:
            seen.add(key)
            out.append(t)
    return out


def policy_actions(agent: str, demos: Demonstrations, env_config: dict | None, horizon: int) -> list[tuple[list[int], list[tuple[int, int]]]]:
    """The actions ``agent`` takes, deterministically, from each demo's start state (its reset seed and
    options) in ``env_config``'s traffic, seen through the observation the agent was trained on
    (:func:`irl_gym.agents.agent_env_config`), for up to ``horizon`` steps or its episode's end; with each
    drive the ego's (lane, target-speed index) after every step, to check its replay by.

    Raises:
        ValueError: the agent's observation does not fit its env (:func:`irl_gym.agents.check_agent_observation`).
    """
    from irl_gym.agents import open_agent
    from irl_gym.evaluation import _act
    from irl_gym.trajectory.rollout import ego_signature

    policy, env, _ = open_agent(agent, env_config, use_agent_config=False)
    try:
        out = []
        for ep in demos:
            obs, _ = env.reset(seed=int(ep.seed), options=ep.options)
            acts: list[int] = []
            sig: list[tuple[int, int]] = []
            if hasattr(policy, "reset") and not hasattr(policy, "predict"):
                policy.reset(seed=int(ep.seed))
            for _ in range(horizon):
                a = int(np.asarray(_act(policy, obs, env)).reshape(-1)[0])
                obs, _, term, trunc, _ = env.step(a)
                acts.append(a)
                sig.append(ego_signature(env.unwrapped))
                if term or trunc:
                    break
            out.append((acts, sig))
        return out
    finally:
        env.close()


def learn(demos: Demonstrations, config: LearnConfig | None = None, *, progress: bool = False,
          env_config: dict | None = None) -> tuple[RewardModel, LearnReport]:
    """Learn a linear reward explaining ``demos`` (see the module docstring).

    Args:
        demos: demonstrations recorded with a feature map and reset seeds.
        config: :class:`LearnConfig`.
        progress: progress bars for rollouts and plans.
        env_config: override the env config read from the dataset.

    Raises:
        DemonstrationError: no features, no feature-map config, or episodes without a reset seed.
    """
    cfg = config or LearnConfig()
    if len(demos) == 0:
        raise DemonstrationError("learn: no demonstrations")
    recorded = demos.feature_map_config
    if cfg.features is None and (recorded is None or demos[0].features is None):
        raise DemonstrationError("learn: the demonstrations carry no features / feature-map config; record them with "
                                 "features=... or pass LearnConfig(features=<feature-map config>)")
    fmap = cfg.features if cfg.features is not None else recorded
    if any(ep.seed is None for ep in demos):
        raise DemonstrationError("learn: every episode needs its reset seed to replay its start state")
    env_cfg = env_config if env_config is not None else env_config_of(demos)
    H = max(len(ep) for ep in demos)
    if cfg.features is not None:
        from irl_gym.features import make_feature_map

        names = list(make_feature_map(fmap).names)
    else:
        names = list(demos.feature_names)
    rng = np.random.default_rng(cfg.seed)
    timings: dict[str, float] = {}

    def job(ep, controller):
        return ({"env_config": env_cfg, "seed": int(ep.seed), "options": ep.options, "controller": controller,
                 "features": fmap, "horizon": H}, cfg.cache_dir)

    # 1. replay the demos
    t0 = time.perf_counter()
    replays = parallel_map(cached_rollout, [job(ep, {"kind": "actions", "actions": ep.actions.astype(int).tolist()}) for ep in demos],
                           workers=cfg.workers, progress=progress, desc="replay demos", unit="demo")
    same_map = fmap == recorded and demos[0].features is not None
    diff = max(float(np.max(np.abs(r.features[: len(ep)] - ep.features))) for r, ep in zip(replays, demos)) if same_map else 0.0
    if diff > 1e-6:
        warnings.warn(f"replaying the demos from their seeds differs from the recorded features by {diff:.3g}: "
                      "was the env config the same?", stacklevel=2)
    # 2. proposal candidates
    specs = [proposal_library(ep.actions, cfg.candidates, np.random.default_rng(rng.integers(2**31))) for ep in demos]
    n_lib = [len(ss) for ss in specs]
    signatures: list[list[list[tuple[int, int]]]] = []  # per agent, per demo
    for agent in cfg.policy_candidates:  # after the library's draws: the proposals are the same with or without
        drives = policy_actions(agent, demos, env_cfg, H)
        for ss, (acts, _) in zip(specs, drives):
            ss.append({"kind": "actions", "actions": acts})
        signatures.append([sig for _, sig in drives])
    flat = [job(ep, s) for ep, ss in zip(demos, specs) for s in ss]
    trajs = parallel_map(cached_rollout, flat, workers=cfg.workers, progress=progress, desc="candidates", unit="traj")
    cands: list[list[Trajectory]] = []
    i = 0
    for ss, n in zip(specs, n_lib):
        cands.append(trajs[i : i + len(ss)])
        for k, tr in enumerate(cands[-1][n:]):  # a policy's drive, replayed from its actions, is the drive
            sig = signatures[k][len(cands) - 1]
            replayed = list(zip(tr.lanes[: len(tr.actions)].tolist(), tr.speed_bins[: len(tr.actions)].tolist()))
            if len(tr.actions) != len(sig) or replayed != [tuple(x) for x in sig]:
                raise RuntimeError(f"policy candidate {cfg.policy_candidates[k]!r}: its drive from demo {len(cands) - 1}'s start "
                                   f"replayed otherwise from its actions (the agent's env and the learner's differ in "
                                   f"more than the observation)")
        i += len(ss)
    policy_trajs = [[cs[n + k] for cs, n in zip(cands, n_lib)] for k in range(len(cfg.policy_candidates))]
    timings["rollouts_s"] = time.perf_counter() - t0

    demo_phi = np.stack([r.feature_sum for r in replays])
    report = LearnReport(cfg.algo, names, [], env_config=env_cfg)
    w = None
    neural = NeuralReward(names, hidden=cfg.hidden, feature_map=fmap, seed=cfg.seed) if cfg.reward == "neural" else None
    t1 = time.perf_counter()
    timings["plans_s"] = 0.0
    for rnd in range(cfg.rounds + 1):
        cands = [_dedupe([c for c in cs if not np.array_equal(c.actions, r.actions)]) for cs, r in zip(cands, replays)]
        # crash='infeasible': crashed candidates leave the support of demos that did not crash themselves
        support = [[c for c in cs if not c.terminated] if cfg.crash == "infeasible" and not r.terminated else cs
                   for cs, r in zip(cands, replays)]
        cand_phi = [np.stack([c.feature_sum for c in cs]) if cs else np.zeros((0, len(names))) for cs in support]
        if neural is not None:
            fit = maxent.fit_maxent_neural(np.stack([r.features for r in replays]),
                                           [np.stack([c.features for c in cs]) if cs else np.zeros((0, H, len(names)))
                                            for cs in support], neural,
                                           beta=cfg.beta, seed=cfg.seed)
        elif cfg.algo == "maxent":
            fit = maxent.fit_maxent(demo_phi, cand_phi, beta=cfg.beta, l2=cfg.l2, w0=w)
        else:
            losses = [np.array([mmp.margin_loss(c.lanes, c.speed_bins, r.lanes, r.speed_bins) for c in cs]) for cs, r in zip(support, replays)]
            fit = mmp.fit_mmp(demo_phi, cand_phi, losses, lam=cfg.lam, alpha=cfg.alpha, schedule=cfg.schedule,
                              iterations=cfg.iterations, w0=w, margin_scale=cfg.margin_scale)
        w = fit.cost_weights
        report.curves.append({"round": rnd, "objective": fit.objective, "gap": fit.gap, "converged": fit.converged,
                              "iterations": fit.iterations, "candidates": int(np.mean([len(c) for c in support]))})
        if rnd == cfg.rounds:
            break
        tp = time.perf_counter()
        plan_jobs, planned = [], []
        n_plan = len(demos) if cfg.plan_demos is None else min(cfg.plan_demos, len(demos))
        subset = [(rnd * n_plan + j) % len(demos) for j in range(n_plan)]  # rotate through the demos
        for i in subset:
            ep, r = demos[i], replays[i]
            planned.append(i)
            pj = {"env_config": env_cfg, "seed": int(ep.seed), "options": ep.options, "features": fmap, "horizon": H,
                  "beam": cfg.beam} | ({"reserve": cfg.reserve} if cfg.reserve else {}) \
                | ({"crash": "infeasible"} if cfg.crash == "infeasible" else {})
            pj |= {"reward": neural.to_dict()} if neural is not None else {"cost_weights": w.tolist()}
            if cfg.algo == "mmp":
                pj |= {"demo_lanes": r.lanes.tolist(), "demo_speed_bins": r.speed_bins.tolist(), "margin_scale": cfg.margin_scale}
            plan_jobs.append(pj)
        plans = parallel_map(cached_plan, [(pj, cfg.cache_dir) for pj in plan_jobs], workers=cfg.workers,
                             progress=progress, desc=f"plans round {rnd + 1}", unit="plan")
        for i, p in zip(planned, plans):
            cands[i].append(p)
        timings["plans_s"] += time.perf_counter() - tp
    timings["fit_s"] = time.perf_counter() - t1 - timings["plans_s"]
    report.cost_weights = [] if w is None else [float(x) for x in w]
    report.candidates_per_demo = [len(c) for c in cands]
    report.timings_s = timings
    report.replay_max_abs_diff = diff
    reward = neural if neural is not None else LinearReward.from_cost_weights(w, names, feature_map=fmap)
    for agent, drives in zip(cfg.policy_candidates, policy_trajs):
        ok = [(r, d) for r, d in zip(replays, drives) if not d.terminated]
        gap = float(np.mean([float(np.sum(reward(r.features))) - float(np.sum(reward(d.features))) for r, d in ok])) if ok else None
        report.policy_candidates.append({"agent": agent, "drives": len(drives), "crashed": len(drives) - len(ok),
                                         "demo_margin": gap})
    if cfg.crash == "infeasible":
        reward.crash_reward = crash_reward_of(reward, replays + [c for cs in support for c in cs])
    return reward, report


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
