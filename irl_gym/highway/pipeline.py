"""The main job, ``irl-gym run``: demos -> learned rewards -> SB3 agents -> BC -> evaluation -> report.

For each style: record expert demonstrations (seeds ``0..demos-1``), learn a reward per algorithm, train
an SB3 agent on each learned reward, clone the demos with BC, then evaluate the three experts, the IRL
agents and BC on held-out seeds (``100..``) in the default traffic and in shifted configs (denser traffic,
four lanes). Each agent's style distance to every expert is computed with
:func:`irl_gym.highway.comparison.nearest_expert`. The report folder gets ``report.md``, ``results.json``, PNG
plots and one GIF per agent; the working files (datasets, rewards, agents) live under ``OUT/work``.
"""

from __future__ import annotations

import json
import os
import pathlib
import time
from dataclasses import asdict, dataclass, field
from typing import Any

from irl_gym.atomic import write_json_atomic
from irl_gym.highway.comparison import STYLE_KEYS, nearest_expert
from irl_gym.highway.experts import STYLES
from irl_gym.parallel import parallel_map

SHIFTS: dict[str, dict] = {"dense traffic (vehicles_density 1.5)": {"vehicles_density": 1.5}, "4 lanes": {"lanes_count": 4}}


@dataclass
class RunConfig:
    """Sizes of a run. :meth:`default` (one style, MaxEnt, ≤ 10 min here), :meth:`quick` (≤ 2 min, for
    the integration test) and :meth:`full` (the flagship table)."""

    styles: tuple[str, ...] = ("tailgating",)
    algos: tuple[str, ...] = ("maxent",)
    demos: int = 10
    candidates: int = 16
    rounds: int = 3
    beam: int = 2
    planner_beam: int = 3
    planner_reserve: int = 2
    reserve: int = 1
    planner_agents: bool = True
    planner_episodes: int | None = None  # default: eval_episodes / shift_episodes
    planner_shift_episodes: int | None = None
    plan_demos: int | None = 5
    features: str | None = "highway_style"  # the feature map learned over (None: the recorded HighwayFeatures)
    crash: str = "infeasible"
    rl_algo: str = "dqn"
    rl_steps: int = 6_000
    rl_eval_every: int | None = None  # default: rl_steps // 4
    rl_reward_scale: float | str | None = "auto"  # TrainConfig.reward_scale; "auto": "huber" for DQN, None for PPO
    rl_hyperparameters: dict | None = None  # TrainConfig.hyperparameters (SB3 arguments over highway-env's reference)
    rl_demos: bool = False  # prefill the DQN replay buffer with the style's demos (TrainConfig.demos)
    rl_crash_risk: float | None = None  # TrainConfig.crash_risk, the crash value set from the style's demos
    rl_seeds: int = 1  # SB3 agents per learned reward, seeds seed, seed+1, ... (see agent_label)
    n_envs: int = 2
    eval_episodes: int = 10
    shift_episodes: int = 5
    eval_seed: int = 100
    env_config: dict | None = None
    workers: int = 2
    gifs: bool = True
    seed: int = 0
    extra: dict = field(default_factory=dict)

    @classmethod
    def quick(cls, **kw) -> "RunConfig":
        return cls(**({"demos": 3, "candidates": 4, "rounds": 0, "beam": 2, "rl_steps": 300, "n_envs": 1, "eval_episodes": 2,
                       "shift_episodes": 1, "env_config": {"duration": 8, "vehicles_count": 8}, "gifs": True,
                       "rl_eval_every": 300} | kw))

    @classmethod
    def full(cls, **kw) -> "RunConfig":
        return cls(**({"styles": STYLES, "algos": ("maxent", "mmp"), "demos": 20, "candidates": 16, "rounds": 3,
                       "plan_demos": 10, "rl_steps": 50_000, "eval_episodes": 20, "shift_episodes": 8,
                       "planner_episodes": 10, "planner_shift_episodes": 5} | kw))


def _json_default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


def run(out: str | os.PathLike, config: RunConfig | None = None, *, progress: bool = True, log=print) -> dict:
    """Run the pipeline into ``out``; returns the results dict (also written to ``out/results.json``)."""
    from irl_gym import demos as demos_mod
    from irl_gym.highway.agents import TrainConfig, agent_env_config, evaluate_agent, load_policy, save_bc_agent, train_agent
    from irl_gym.bc import BCConfig, train_bc
    from irl_gym.highway.metrics import _none_if_nan, metrics_to_json
    from irl_gym.highway.recording import record_style
    from irl_gym.highway.report import write_gif
    from irl_gym.rewards import load_reward
    from irl_gym.highway.agents import observation_of
    from irl_gym.trajectory.learn import LearnConfig, learn
    from irl_gym.trajectory.rollout import default_cache_dir

    cfg = config or RunConfig()
    out = pathlib.Path(out)
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    cache = str(default_cache_dir())
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    results: dict[str, Any] = {"config": asdict(cfg), "styles": {}, "shift": {}}
    agents: dict[str, dict[str, pathlib.Path | str]] = {}
    weights: dict[str, dict[str, dict[str, float]]] = {}
    irl_curves: dict[str, list] = {}
    rewards: dict[str, Any] = {}

    def tick(name: str, t0: float) -> None:
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0

    check_work(work, cfg)  # before any work: a resumed run reuses only stages made with its own settings

    for style in cfg.styles:
        agents[style] = {}
        t0 = time.perf_counter()
        ds = work / f"demos-{style}"
        if not ds.exists():
            log(f"[{style}] recording {cfg.demos} expert demonstrations")
            record_style(style, episodes=cfg.demos, seed=cfg.seed, out=ds, workers=cfg.workers, env_config=cfg.env_config, progress=progress)
        d = demos_mod.load(ds)
        tick("record", t0)
        weights[style] = {}
        for algo in cfg.algos:
            t0 = time.perf_counter()
            rpath = work / f"reward-{style}-{algo}.npz"
            learn_cfg = learn_settings(cfg, algo)
            learned_now = not (rpath.is_file() and rpath.with_suffix(".json").is_file())
            if learned_now:  # a run resumes where it stopped: finished stages are kept in work/
                # (the report .json is renamed into place last, so a reward without it is unfinished)
                log(f"[{style}] learning the reward with {algo}")
                reward, rep = learn(d, LearnConfig(algo=algo, candidates=cfg.candidates, rounds=cfg.rounds, beam=cfg.beam, reserve=cfg.reserve,
                                                   workers=cfg.workers, cache_dir=cache, seed=cfg.seed,
                                                   plan_demos=cfg.plan_demos, crash=cfg.crash,
                                                   features=None if cfg.features is None else {"kind": cfg.features}),
                                   progress=progress)
                reward.save(rpath)  # the report .json last: a reward without it is unfinished
                write_json_atomic(rpath.with_suffix(".json"), json.loads(rep.to_json()) | {"run_learn_config": learn_cfg})
            rep_json = json.loads(rpath.with_suffix(".json").read_text())
            reward = load_reward(rpath)
            curves = rep_json["curves"]
            weights[style][algo] = dict(zip(reward.feature_names, map(float, reward.weights)))
            irl_curves[f"{style}/{algo}"] = curves
            rewards[f"{style}/{algo}"] = reward
            tick("learn", t0)
            t0 = time.perf_counter()
            for rl_seed in rl_seeds_of(cfg):
                label, adir = agent_label(algo, rl_seed, cfg), agent_dir(work, style, algo, rl_seed, cfg)
                if (adir / "agent.json").is_file():
                    if learned_now:  # checked up front against the old reward; a reward learned anew needs a new agent
                        check_agent_reuse(adir, cfg, reward, rpath, seed=rl_seed)
                else:
                    log(f"[{style}] training {cfg.rl_algo} (seed {rl_seed}) on the {algo} reward for {cfg.rl_steps} steps")
                    train_agent(rpath, adir, TrainConfig(
                        algo=cfg.rl_algo, steps=cfg.rl_steps, n_envs=cfg.n_envs, env_config=cfg.env_config, seed=rl_seed,
                        eval_every=cfg.rl_eval_every or max(cfg.rl_steps // 4, 1), checkpoint_every=0,
                        reward_scale=rl_reward_scale(cfg), hyperparameters=cfg.rl_hyperparameters,
                        demos=d if cfg.rl_demos or cfg.rl_crash_risk is not None else None, demo_prefill=cfg.rl_demos,
                        crash_risk=cfg.rl_crash_risk), progress=progress)
                agents[style][label] = adir
            tick("train", t0)
        t0 = time.perf_counter()
        log(f"[{style}] behaviour cloning")
        if not (work / f"bc-{style}" / "agent.json").is_file():
            save_bc_agent(train_bc(d, BCConfig(seed=cfg.seed)), work / f"bc-{style}", cfg.env_config, observation_of(d))
        agents[style]["bc"] = work / f"bc-{style}"
        tick("bc", t0)

    # ---- evaluation: experts, IRL agents and BC on held-out seeds, default and shifted traffic
    t0 = time.perf_counter()
    configs = {"default": (cfg.env_config or {}, cfg.eval_episodes)}
    configs |= {name: ({**(cfg.env_config or {}), **shift}, cfg.shift_episodes) for name, shift in SHIFTS.items()}
    jobs = []
    for cname, (ecfg, n_ep) in configs.items():
        for s in STYLES:
            jobs.append((cname, f"expert:{s}", f"expert:{s}", n_ep, cfg.eval_seed, ecfg))
        for style, ags in agents.items():
            for label, adir in ags.items():
                jobs.append((cname, f"{style}/{label}", str(adir), n_ep, cfg.eval_seed, ecfg))
    log(f"evaluating {len(jobs)} (agent, traffic) pairs on held-out seeds from {cfg.eval_seed}")
    done = parallel_map(_evaluate_job, jobs, workers=cfg.workers, progress=progress, desc="evaluate", unit="agent")
    evals: dict[str, dict[str, dict[str, Any]]] = {c: {} for c in configs}
    for (cname, key, *_), res in zip(jobs, done):
        evals[cname][key] = res
    tick("evaluate", t0)
    if cfg.planner_agents:  # the learned reward driven by the beam-search planner: IRL without RL
        t0 = time.perf_counter()
        from irl_gym.highway.agents import horizon_of
        from irl_gym.highway.metrics import style_metrics
        from irl_gym.highway.planner_eval import planner_episodes

        for cname, (ecfg, n_ep) in configs.items():
            n_plan = cfg.planner_episodes if cname == "default" else cfg.planner_shift_episodes
            n_ep = n_plan or n_ep
            for key, reward in rewards.items():
                style, algo = key.split("/")
                log(f"[{style}] planner under the {algo} reward, {cname} traffic ({n_ep} seeds)")
                eps = planner_episodes(reward, range(cfg.eval_seed, cfg.eval_seed + n_ep), env_config=ecfg,
                                       horizon=horizon_of(ecfg), beam=cfg.planner_beam, reserve=cfg.planner_reserve, crash=cfg.crash,
                                       workers=cfg.workers, progress=progress)
                evals[cname][f"{style}/planner-{algo}"] = {"metrics": style_metrics(eps),
                                                         "env_return": (float(sum(e.rewards.sum() for e in eps) / len(eps)),)}
            for key in rewards:
                style, algo = key.split("/")
                agents[style].setdefault(f"planner-{algo}", None)
        tick("planner", t0)

    # ---- tables
    for cname, ev in evals.items():
        expert_metrics = {s: ev[f"expert:{s}"]["metrics"] for s in STYLES}
        table = {}
        for style, ags in agents.items():
            for label in ags:
                m = ev[f"{style}/{label}"]["metrics"]
                near, dist = nearest_expert(m, expert_metrics)
                table[f"{style}/{label}"] = {
                    "style": style, "agent": label, "nearest_expert": near, "correct": near == style,
                    "distance_to_own_expert": dist[style], "distances": dist, "collision_rate": m.mean["collision_rate"],
                    "key_metric_rel_error": _key_metric_error(style, m, expert_metrics[style]),
                    "key_metric_rel_diff_ci95": {k: [_none_if_nan(x) for x in v] for k, v in
                                                 key_metric_rel_diff_ci95(style, m, expert_metrics[style]).items()},
                    "env_return": ev[f"{style}/{label}"]["env_return"][0],
                }
                table[f"{style}/{label}"]["meets_bar"] = meets_bar(table[f"{style}/{label}"])
        block = {"experts": metrics_to_json(expert_metrics),
                 "agents": {k: metrics_to_json(ev[k]["metrics"]) for k in table}, "table": table,
                 "seeds": seed_summary(table, cfg)}
        if cname == "default":
            results["styles"] = block
        else:
            results["shift"][cname] = block

    # ---- pictures
    t0 = time.perf_counter()
    from irl_gym.highway.report import plot_style_metrics, plot_training_curves, plot_weights

    plot_weights(weights, out / "weights.png")
    per_style = {s: {"expert": evals["default"][f"expert:{s}"]["metrics"]} | {lab: evals["default"][f"{s}/{lab}"]["metrics"] for lab in agents[s]} for s in agents}
    plot_style_metrics(per_style, out / "style_metrics.png", ("collision_rate",) + STYLE_KEYS)
    rl_hist = {}
    for style, ags in agents.items():
        for label, adir in ags.items():
            h = pathlib.Path(adir) / "eval_history.json" if adir is not None else None
            if h is not None and h.is_file():
                rl_hist[f"{style}/{label}"] = json.loads(h.read_text())["history"]
    plot_training_curves(irl_curves, rl_hist, out / "training_curves.png")
    gifs = {}
    if cfg.gifs:
        for s in cfg.styles:
            gifs[f"expert:{s}"] = str(write_gif(load_policy(f"expert:{s}"), cfg.eval_seed, cfg.env_config, out / "gifs" / f"expert-{s}.gif"))
        for style, ags in agents.items():
            for label, adir in ags.items():
                if adir is None:  # planner agents: an open-loop plan of the first held-out seed
                    from irl_gym.highway.agents import horizon_of
                    from irl_gym.highway.planner_eval import _OpenLoop, plan_actions

                    acts = plan_actions(rewards[f"{style}/{label.split('-', 1)[1]}"], [cfg.eval_seed], env_config=cfg.env_config,
                                        horizon=horizon_of(cfg.env_config), beam=cfg.planner_beam, reserve=cfg.planner_reserve)[0]
                    policy, ecfg = _OpenLoop(acts), cfg.env_config
                else:  # the traffic of the run, the observation the agent was trained on
                    policy, ecfg = load_policy(adir), agent_env_config(adir, cfg.env_config, use_agent_config=False)
                gifs[f"{style}/{label}"] = str(write_gif(policy, cfg.eval_seed, ecfg, out / "gifs" / f"{style}-{label}.gif",
                                                         name=str(adir) if adir is not None else None))
    tick("report", t0)
    timings["total"] = time.perf_counter() - t_start
    results |= {"weights": weights, "gifs": gifs, "timings_s": timings}
    write_json_atomic(out / "results.json", results, default=_json_default)
    from irl_gym.highway.report_md import write_report

    write_report(out, results, evals, agents)
    return results


def rl_reward_scale(cfg: RunConfig) -> float | str | None:
    """The :class:`~irl_gym.highway.agents.TrainConfig` ``reward_scale`` of a run's SB3 agents.

    ``"auto"`` (the default) is ``"huber"`` for DQN, whose Huber TD loss otherwise hides the crash's cost (see
    :func:`irl_gym.highway.agents.huber_reward_scale`), and ``None`` (no scale) for PPO, whose value loss is squared.
    """
    return resolve_rl_reward_scale(cfg.rl_reward_scale, cfg.rl_algo)


def resolve_rl_reward_scale(scale: float | str | None, rl_algo: str) -> float | str | None:
    """``scale`` with ``"auto"`` resolved for ``rl_algo`` (see :func:`rl_reward_scale`)."""
    if scale == "auto":
        return "huber" if rl_algo == "dqn" else None
    return scale


def learn_settings(cfg: RunConfig, algo: str) -> dict:
    """The settings that shape a run's learned reward (recorded with it, compared when a run resumes)."""
    return {"algo": algo, "demos": cfg.demos, "candidates": cfg.candidates, "rounds": cfg.rounds, "beam": cfg.beam,
            "reserve": cfg.reserve, "seed": cfg.seed, "plan_demos": cfg.plan_demos, "crash": cfg.crash, "features": cfg.features}


class StageMismatch(ValueError):
    """A finished stage in a run's work folder was made with other settings than the resuming run's."""


def check_reuse(path: pathlib.Path, expected: dict, recorded: dict) -> None:
    """Refuse to resume from a finished stage made with other settings than this run's.

    Raises:
        StageMismatch: naming the stage's path, each setting that differs (recorded and asked for), and the way out.
    """
    diff = {}
    for k, v in expected.items():
        old = recorded.get(k)
        if _norm(old) == _norm(v):
            continue
        if isinstance(old, dict) and isinstance(v, dict):  # name the entries that differ, not the whole dict
            for kk in sorted(set(old) | set(v), key=str):
                if _norm(old.get(kk)) != _norm(v.get(kk)):
                    diff[f"{k}.{kk}"] = (old.get(kk), v.get(kk))
        else:
            diff[k] = (old, v)
    if diff:
        what = "; ".join(f"{k}={old!r}, this run asks for {new!r}" for k, (old, new) in diff.items())
        raise StageMismatch(f"{path} was made with {what}. A run resumes only from its own settings: "
                            f"remove {path} to redo it, or pass another --out")


def check_work(work: pathlib.Path, cfg: RunConfig) -> None:
    """Check every finished stage in ``work`` against ``cfg`` (:func:`check_reuse`): the demos' episode count
    and observation, each BC policy's observation, each reward's learner settings (rewards from before runs
    recorded them are taken as they are) and each SB3 agent (:func:`check_agent_reuse`). Raises
    :class:`StageMismatch` on the first difference."""
    from irl_gym import demos as demos_mod
    from irl_gym.highway.agents import agent_observation, read_agent
    from irl_gym.highway.env import canonical_observation as canon, observation_config
    from irl_gym.rewards import load_reward
    from irl_gym.highway.agents import observation_of

    obs = canon(observation_config(cfg.env_config))  # what this run's demos and agents see
    for style in cfg.styles:
        ds = work / f"demos-{style}"
        if ds.exists():
            d = demos_mod.load(ds)
            check_reuse(ds, {"episodes": cfg.demos, "observation": obs}, {"episodes": len(d), "observation": canon(observation_of(d))})
        bc = work / f"bc-{style}"
        if (bc / "agent.json").is_file():
            check_reuse(bc, {"observation": obs}, {"observation": canon(agent_observation(read_agent(bc)))})
        for algo in cfg.algos:
            rpath = work / f"reward-{style}-{algo}.npz"
            if not rpath.is_file():
                continue
            rep = rpath.with_suffix(".json")
            if not rep.is_file():  # a reward saved without its report is unfinished: the run learns it again
                continue
            rec = json.loads(rep.read_text()).get("run_learn_config")
            if rec is not None:
                check_reuse(rpath, learn_settings(cfg, algo), rec)
            for rl_seed in rl_seeds_of(cfg):
                adir = agent_dir(work, style, algo, rl_seed, cfg)
                if (adir / "agent.json").is_file():
                    check_agent_reuse(adir, cfg, load_reward(rpath), rpath, seed=rl_seed)


def _norm(v):
    return json.loads(json.dumps(v)) if v is not None else None  # tuples vs lists, as stored in JSON


def _traffic(env_config: dict | None) -> dict:
    """The highway config an env config resolves to, less the observation (compared on its own): configs
    spelled otherwise that make the same env compare equal."""
    from irl_gym.highway.env import highway_config

    return {k: v for k, v in highway_config(env_config).items() if k != "observation"}


def check_agent_reuse(adir: pathlib.Path, cfg: RunConfig, reward, reward_file: pathlib.Path, *, seed: int | None = None) -> None:
    """Check that the SB3 agent in ``adir`` was trained with this run's settings (see :func:`check_reuse`);
    ``seed``: the SB3 seed it should have (default: the run's ``seed``; see :func:`rl_seeds_of`).

    Compared: the algorithm, steps, envs, seed, env config (as resolved: spelled otherwise, the same env
    passes), the observation the policy sees, SB3 hyper-parameters (highway-env's reference with
    ``rl_hyperparameters`` on top), the reward scale (the Huber factor recomputed for ``"huber"``, unless demos
    are in the buffer or set the crash value: their rewards enter the bound, so only its presence is checked),
    the demos, the crash risk and the rule that set the crash value from it, and that the agent's copy of the
    reward is the run's ``reward_file`` byte for byte.
    """
    from irl_gym.highway.agents import (CRASH_RULE, CRASH_RULE_CAPPED, agent_observation, read_agent, resolve_reward_scale,
                                resolve_terminal, rollout_per_env, sb3_hyperparameters)
    from irl_gym.highway.env import canonical_observation, observation_config

    rec = read_agent(adir)
    hyper = rollout_per_env(cfg.rl_algo, sb3_hyperparameters(cfg.rl_algo, cfg.rl_hyperparameters), cfg.n_envs)
    expected = {"algo": cfg.rl_algo, "steps": cfg.rl_steps, "n_envs": cfg.n_envs, "seed": cfg.seed if seed is None else seed,
                "env_config": _traffic(cfg.env_config), "observation": canonical_observation(observation_config(cfg.env_config)),
                "hyperparameters": hyper, "demos": cfg.rl_demos, "crash_risk": cfg.rl_crash_risk}
    recorded = dict(rec, demos=rec.get("demo_transitions", 0) > 0, env_config=_traffic(rec.get("env_config")),
                    observation=canonical_observation(agent_observation(rec)))
    if cfg.rl_crash_risk is not None:  # how the crash risk set the crash value
        expected["crash_rule"] = CRASH_RULE
        recorded["crash_rule"] = rec.get("crash_rule", CRASH_RULE_CAPPED if rec.get("crash_risk") is not None else None)
    expected["reward"] = f"the same as {reward_file.name}"
    same = (adir / rec.get("reward", "reward.npz")).is_file() and \
        (adir / rec.get("reward", "reward.npz")).read_bytes() == reward_file.read_bytes()
    recorded["reward"] = expected["reward"] if same else f"another than {reward_file.name}"
    scale = rl_reward_scale(cfg)
    if scale is None:
        expected["reward_scale"], recorded["reward_scale"] = 1.0, rec.get("reward_scale", 1.0)
    elif scale != "huber" or not (cfg.rl_demos or cfg.rl_crash_risk is not None):
        terminal = resolve_terminal("auto", reward)
        expected["reward_scale"] = resolve_reward_scale(scale, cfg.rl_algo, reward, terminal, hyper["gamma"])
    elif "reward_scale" not in rec:
        expected["reward_scale"] = "huber"
    if isinstance(recorded.get("reward_scale"), float) and isinstance(expected.get("reward_scale"), float) \
            and abs(recorded["reward_scale"] - expected["reward_scale"]) <= 1e-9 * abs(expected["reward_scale"]):
        recorded["reward_scale"] = expected["reward_scale"]
    check_reuse(adir, expected, recorded)


def _evaluate_job(job: tuple) -> dict:
    from irl_gym.highway.agents import evaluate_agent

    _, _, agent, n_ep, seed, ecfg = job
    res = evaluate_agent(agent, episodes=n_ep, seed=seed, env_config=ecfg, use_agent_config=False)
    res.pop("episodes")  # keep what crosses the process boundary small
    return res


KEY_METRICS = {"tailgating": ("time_behind",), "aggressive": ("speed_kph", "lane_changes_per_min"), "evasive": ("mean_clearance_m",)}


KEY_METRIC_TOLERANCE = 0.20
"""The flagship bar (issue #6): each key metric within 20 % of the own expert's (see :func:`meets_bar`)."""
MAX_COLLISION_RATE = 0.10
"""The flagship bar's highest collision rate (crashed episodes per episode)."""


def meets_bar(row: dict) -> bool:
    """Whether a table row meets the flagship bar: nearest its own expert, every key metric within
    :data:`KEY_METRIC_TOLERANCE` of the expert's, collision rate ≤ :data:`MAX_COLLISION_RATE`."""
    return bool(row["correct"] and all(e <= KEY_METRIC_TOLERANCE for e in row["key_metric_rel_error"].values())
                and row["collision_rate"] <= MAX_COLLISION_RATE)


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


def seed_summary(table: dict[str, dict], cfg: RunConfig) -> dict[str, dict]:
    """Per ``STYLE/irl-ALGO``, over the run's SB3 seeds: how many are nearest their own expert and meet the bar,
    and the own-style distance's mean, min and max. Empty for a one-seed run."""
    if cfg.rl_seeds < 2:
        return {}
    out = {}
    for style in cfg.styles:
        for algo in cfg.algos:
            present = [(s, table[k]) for s in rl_seeds_of(cfg) if (k := f"{style}/{agent_label(algo, s, cfg)}") in table]
            if not present:
                continue
            rows = [r for _, r in present]
            d = [r["distance_to_own_expert"] for r in rows]
            out[f"{style}/irl-{algo}"] = {"seeds": [s for s, _ in present], "n": len(rows),
                                         "nearest_own": sum(r["correct"] for r in rows),
                                         "meets_bar": sum(r["meets_bar"] for r in rows),
                                         "distance_mean": sum(d) / len(d), "distance_min": min(d), "distance_max": max(d)}
    return out


def _key_metric_error(style: str, m, expert) -> dict[str, float]:
    """Relative error of the style's key metric(s) against its expert."""
    out = {}
    for k in KEY_METRICS[style]:
        e = float(expert.mean[k])
        out[k] = abs(float(m.mean[k]) - e) / abs(e) if abs(e) > 1e-9 else float("inf")
    return out


def key_metric_rel_diff_ci95(style: str, m, expert, n_boot: int = 2000, seed: int = 0) -> dict[str, tuple[float, float]]:
    """95 % bootstrap interval of the signed relative difference ``(agent − expert) / |expert|`` of each key metric.

    Paired over reset seeds: the agent and the expert were evaluated from the same reset seeds (the run's
    ``eval_seed, eval_seed+1, ...``), so one resample draws the same episodes for both (the first ``min`` of their
    episode counts). The percentile interval of ``n_boot`` resamples from a generator seeded with ``seed``: a rerun
    gives the same interval. It says whether a key metric's error is larger than the evaluation's resolution (over
    20 episodes the evasive expert's own mean clearance has a 95 % interval of about ±25 %). Resamples in which the
    expert's mean is 0 are dropped; ``(nan, nan)`` when none is left or a metric has no episodes.
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    out = {}
    for k in KEY_METRICS[style]:
        a, e = np.asarray(m.per_episode[k], float), np.asarray(expert.per_episode[k], float)
        n = min(len(a), len(e))
        if n == 0:
            out[k] = (float("nan"), float("nan"))
            continue
        idx = rng.integers(0, n, size=(n_boot, n))
        with np.errstate(invalid="ignore", divide="ignore"):
            ea, ee = np.nanmean(a[:n][idx], axis=1), np.nanmean(e[:n][idx], axis=1)
            d = (ea - ee) / np.abs(ee)
        d = d[np.isfinite(d)]
        out[k] = (float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))) if len(d) else (float("nan"), float("nan"))
    return out
