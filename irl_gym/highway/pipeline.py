"""The main job, ``irl-gym run``: demos -> learned rewards -> SB3 agents -> BC -> evaluation -> report.

For each style: record expert demonstrations (seeds ``0..demos-1``), learn a reward per algorithm, train
an SB3 agent on each learned reward, clone the demos with BC, then evaluate the three experts, the IRL
agents and BC on held-out seeds (``100..``) in the default traffic and in shifted configs (denser traffic,
four lanes). Each agent's style distance to every expert is computed with
:func:`irl_gym.highway.comparison.nearest_expert`. The report folder gets ``report.md``, ``results.json``, PNG
plots and one GIF per agent; the working files (datasets, rewards, agents) live under ``OUT/work``.

The stages, in order: :func:`style_stage` (record, learn, train (:func:`train_stage`), clone for one style), :func:`evaluate_stage`,
:func:`planner_stage`, :func:`tables_stage`, :func:`pictures_stage`; :func:`run` strings them together and
writes ``results.json`` and ``report.md``. A run resumes where it stopped: finished stages are kept in
``OUT/work`` and checked against the run's settings first (:func:`irl_gym.highway.resume.check_work`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from irl_gym import demos as demos_mod
from irl_gym.atomic import write_json_atomic
from irl_gym.bc import BCConfig, train_bc
from irl_gym.highway.agents import agent_env_config, evaluate_agent, horizon_of, load_policy, observation_of, save_bc_agent
from irl_gym.highway.bar import key_metric_error, key_metric_rel_diff_ci95, meets_bar, seed_summary
from irl_gym.highway.comparison import STYLE_KEYS, nearest_expert
from irl_gym.highway.diagnostic import diagnose
from irl_gym.highway.experts import STYLES
from irl_gym.highway.metrics import metrics_to_json, none_if_nan, style_metrics
from irl_gym.highway.planner_eval import OpenLoop, plan_actions, planner_episodes
from irl_gym.highway.recording import record_style
from irl_gym.highway.report import plot_style_metrics, plot_training_curves, plot_weights, write_gif
from irl_gym.highway.report_md import write_report
from irl_gym.highway.resume import check_agent_reuse, check_work
from irl_gym.highway.training import train_agent
from irl_gym.highway.run_config import RunConfig, agent_dir, agent_label, learn_settings, rl_reward_scale, rl_seeds_of
from irl_gym.parallel import current_backend, parallel_map
from irl_gym.rewards import load_reward
from irl_gym.trajectory.learn import learn
from irl_gym.trajectory.rollout import default_cache_dir

SHIFTS: dict[str, dict] = {"dense traffic (vehicles_density 1.5)": {"vehicles_density": 1.5}, "4 lanes": {"lanes_count": 4}}
"""The shifted traffic every agent is also evaluated in (name -> env-config overrides)."""


@dataclass
class RunState:
    """What the stages of one run hand each other: agents per style (label -> agent dir, ``None`` for a planner
    agent), learned weights, IRL training curves, rewards, evaluations and timings."""

    agents: dict[str, dict[str, pathlib.Path | None]] = field(default_factory=dict)
    weights: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    irl_curves: dict[str, list] = field(default_factory=dict)
    rewards: dict[str, Any] = field(default_factory=dict)
    evals: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    def tick(self, name: str, t0: float) -> None:
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


def run(out: str | os.PathLike, config: RunConfig | None = None, *, progress: bool = True, log=print) -> dict:
    """Run the pipeline into ``out``; returns the results dict (also written to ``out/results.json``)."""
    cfg = config or RunConfig()
    out = pathlib.Path(out)
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    state = RunState()
    check_work(work, cfg)  # before any work: a resumed run reuses only stages made with its own settings
    jobs = []
    for style in cfg.styles:
        jobs += style_stage(style, cfg, work, state, progress=progress, log=log)
    t0 = time.perf_counter()
    train_stage(jobs, cfg, progress=progress, log=log)
    state.tick("train", t0)
    configs = eval_configs(cfg)
    evaluate_stage(cfg, configs, state, progress=progress, log=log)
    if cfg.planner_agents:
        planner_stage(cfg, configs, state, progress=progress, log=log)
    diagnostics = diagnostic_stage(cfg, work, state, log=log) if cfg.planner_agents and cfg.diagnose else {}
    results: dict[str, Any] = {"config": asdict(cfg), "styles": {}, "shift": {}}
    for cname, block in tables_stage(cfg, state).items():
        if cname == "default":
            results["styles"] = block
        else:
            results["shift"][cname] = block
    t0 = time.perf_counter()
    gifs = pictures_stage(cfg, out, state)
    state.tick("report", t0)
    state.timings["total"] = time.perf_counter() - t_start
    results |= {"weights": state.weights, "gifs": gifs, "timings_s": state.timings, "diagnostic": diagnostics}
    write_json_atomic(out / "results.json", results, default=_json_default)
    write_report(out, results, state.evals, state.agents)
    return results


def style_stage(style: str, cfg: RunConfig, work: pathlib.Path, state: RunState, *, progress: bool, log) -> list[tuple]:
    """Record ``style``'s demos, learn a reward per algorithm, clone the demos; returns the SB3 agents still to train
    on the rewards (:func:`train_stage`'s jobs: all styles' agents train together, side by side where the cores or
    the Ray cluster allow)."""
    state.agents[style] = {}
    t0 = time.perf_counter()
    ds = work / f"demos-{style}"
    if not ds.exists():
        log(f"[{style}] recording {cfg.demos} expert demonstrations")
        record_style(style, episodes=cfg.demos, seed=cfg.seed, out=ds, workers=cfg.workers, env_config=cfg.env_config, progress=progress)
    d = demos_mod.load(ds)
    state.tick("record", t0)
    state.weights[style] = {}
    jobs = []
    for algo in cfg.algos:
        t0 = time.perf_counter()
        rpath, learned_now = learn_stage(style, algo, d, cfg, work, progress=progress, log=log)
        reward = load_reward(rpath)
        state.weights[style][algo] = dict(zip(reward.feature_names, map(float, reward.weights)))
        state.irl_curves[f"{style}/{algo}"] = json.loads(rpath.with_suffix(".json").read_text())["curves"]
        state.rewards[f"{style}/{algo}"] = reward
        state.tick("learn", t0)
        for rl_seed in rl_seeds_of(cfg):
            label, adir = agent_label(algo, rl_seed, cfg), agent_dir(work, style, algo, rl_seed, cfg)
            if (adir / "agent.json").is_file():
                if learned_now:  # checked up front against the old reward; a reward learned anew needs a new agent
                    check_agent_reuse(adir, cfg, reward, rpath, seed=rl_seed)
            else:
                jobs.append((str(rpath), str(adir), train_config(cfg, rl_seed, d), f"{style} {algo} reward, seed {rl_seed}"))
            state.agents[style][label] = adir
    t0 = time.perf_counter()
    log(f"[{style}] behaviour cloning")
    if not (work / f"bc-{style}" / "agent.json").is_file():
        save_bc_agent(train_bc(d, BCConfig(seed=cfg.seed)), work / f"bc-{style}", cfg.env_config, observation_of(d))
    state.agents[style]["bc"] = work / f"bc-{style}"
    state.tick("bc", t0)
    return jobs


def agents_at_once(cfg: RunConfig) -> int:
    """How many SB3 agents a run trains at the same time: ``workers // n_envs`` (at least 1), so that the agents'
    env processes together use the run's workers. The default (2 workers, 2 envs per agent) trains one at a
    time; ``--n-envs 1`` trains two at a time on two cores, which gives more steps/s in all than one agent on
    two envs (its learner waits for both envs, then steps alone)."""
    return max(1, cfg.workers // max(cfg.train.n_envs, 1))


def train_stage(jobs: list[tuple], cfg: RunConfig, *, progress: bool, log) -> None:
    """Train the SB3 agents of ``jobs`` (``(reward path, agent dir, TrainConfig, label)``), :func:`agents_at_once`
    at a time (with the Ray backend: as Ray tasks of ``n_envs`` CPUs each). Each agent's result depends only on its
    own config and seed, not on which process trains it."""
    if not jobs:
        return
    at_once = min(agents_at_once(cfg), len(jobs))
    for *_, what in jobs:
        log(f"training {cfg.train.algo} on the {what} for {cfg.train.steps} steps")
    if at_once == 1 and current_backend()[0] == "local":
        for rpath, adir, tc, _ in jobs:
            train_agent(rpath, adir, tc, progress=progress)
        return
    log(f"{len(jobs)} agents, {at_once} at a time")
    parallel_map(_train_job, [j[:3] for j in jobs], workers=at_once, progress=progress, desc="train", unit="agent",
                 cpus=cfg.train.n_envs)


def _train_job(job: tuple) -> str:
    rpath, adir, tc = job
    train_agent(rpath, adir, tc, progress=False)
    return adir


def learn_stage(style: str, algo: str, d, cfg: RunConfig, work: pathlib.Path, *, progress: bool, log) -> tuple[pathlib.Path, bool]:
    """``style``'s ``algo`` reward file (learned now unless a finished one is in ``work``) and whether it was."""
    rpath = work / f"reward-{style}-{algo}.npz"
    learned_now = not (rpath.is_file() and rpath.with_suffix(".json").is_file())
    if learned_now:  # the report .json is renamed into place last, so a reward without it is unfinished
        log(f"[{style}] learning the reward with {algo}")
        lc = dataclasses.replace(cfg.learn, algo=algo, workers=cfg.workers, cache_dir=str(default_cache_dir()), seed=cfg.seed)
        reward, rep = learn(d, lc, progress=progress)
        reward.save(rpath)
        write_json_atomic(rpath.with_suffix(".json"), json.loads(rep.to_json()) | {"run_learn_config": learn_settings(cfg, algo)})
    return rpath, learned_now


def train_config(cfg: RunConfig, rl_seed: int, d) -> Any:
    """The :class:`~irl_gym.highway.agents.TrainConfig` of the SB3 agent at ``rl_seed``: the run's ``train`` with
    the run's traffic, the seed, the evaluation interval and reward scale resolved, and the demos when they
    prefill the buffer or set the crash value or the teacher's margin."""
    tc = cfg.train
    return dataclasses.replace(
        tc, env_config=cfg.env_config, seed=rl_seed, eval_every=tc.eval_every or max(tc.steps // 4, 1),
        reward_scale=rl_reward_scale(cfg), demos=d if cfg.rl_demos or tc.crash_risk is not None or tc.teacher_margin_spread else None,
        demo_prefill=cfg.rl_demos, cache_dir=tc.cache_dir or (str(default_cache_dir()) if tc.teacher_episodes else None))


def eval_configs(cfg: RunConfig) -> dict[str, tuple[dict, int]]:
    """The evaluation traffic: ``{"default": (env config, episodes), shift name: (...)}``."""
    configs = {"default": (cfg.env_config or {}, cfg.eval_episodes)}
    return configs | {name: ({**(cfg.env_config or {}), **shift}, cfg.shift_episodes) for name, shift in SHIFTS.items()}


def evaluate_stage(cfg: RunConfig, configs: dict, state: RunState, *, progress: bool, log) -> None:
    """Experts, IRL agents and BC on held-out seeds, in every evaluation traffic (in worker processes)."""
    t0 = time.perf_counter()
    jobs = []
    for cname, (ecfg, n_ep) in configs.items():
        for s in STYLES:
            jobs.append((cname, f"expert:{s}", f"expert:{s}", n_ep, cfg.eval_seed, ecfg))
        for style, ags in state.agents.items():
            for label, adir in ags.items():
                jobs.append((cname, f"{style}/{label}", str(adir), n_ep, cfg.eval_seed, ecfg))
    log(f"evaluating {len(jobs)} (agent, traffic) pairs on held-out seeds from {cfg.eval_seed}")
    done = parallel_map(_evaluate_job, jobs, workers=cfg.workers, progress=progress, desc="evaluate", unit="agent")
    state.evals = {c: {} for c in configs}
    for (cname, key, *_), res in zip(jobs, done):
        state.evals[cname][key] = res
    state.tick("evaluate", t0)


def planner_stage(cfg: RunConfig, configs: dict, state: RunState, *, progress: bool, log) -> None:
    """The learned rewards driven by the beam-search planner (IRL without RL), in every evaluation traffic."""
    t0 = time.perf_counter()
    for cname, (ecfg, n_ep) in configs.items():
        n_plan = cfg.planner_episodes if cname == "default" else cfg.planner_shift_episodes
        n_ep = n_plan or n_ep
        for key, reward in state.rewards.items():
            style, algo = key.split("/")
            log(f"[{style}] planner under the {algo} reward, {cname} traffic ({n_ep} seeds)")
            eps = planner_episodes(reward, range(cfg.eval_seed, cfg.eval_seed + n_ep), env_config=ecfg,
                                   horizon=horizon_of(ecfg), beam=cfg.planner_beam, reserve=cfg.planner_reserve,
                                   crash=cfg.learn.crash, workers=cfg.workers, progress=progress,
                                   cache_dir=str(default_cache_dir()))
            state.evals[cname][f"{style}/planner-{algo}"] = {"metrics": style_metrics(eps),
                                                           "env_return": (float(sum(e.rewards.sum() for e in eps) / len(eps)),)}
    for key in state.rewards:
        style, algo = key.split("/")
        state.agents[style].setdefault(f"planner-{algo}", None)
    state.tick("planner", t0)


def diagnostic_stage(cfg: RunConfig, work: pathlib.Path, state: RunState, *, log) -> dict[str, dict]:
    """Per learned reward, :func:`irl_gym.highway.diagnostic.diagnose` in the default traffic: the style's expert,
    the planner under the reward (its plans from the planner stage, through the cache) and the SB3 agents trained
    on it, from the planner's held-out seeds; the training demos in-sample."""
    t0 = time.perf_counter()
    out = {}
    n_ep = cfg.planner_episodes or cfg.eval_episodes
    for key, reward in state.rewards.items():
        style, algo = key.split("/")
        log(f"[{style}] diagnostic of the {algo} reward ({n_ep} held-out seeds)")
        agents = [str(adir) for label, adir in state.agents[style].items()
                  if adir is not None and label.startswith(f"irl-{algo}")]
        out[key] = diagnose(reward, style=style, demos=demos_mod.load(work / f"demos-{style}"),
                            seeds=range(cfg.eval_seed, cfg.eval_seed + n_ep), env_config=cfg.env_config,
                            horizon=horizon_of(cfg.env_config), agents=agents, planner_beam=cfg.planner_beam,
                            planner_reserve=cfg.planner_reserve, crash=cfg.learn.crash or "infeasible",
                            candidates=cfg.learn.candidates, seed=cfg.seed, workers=cfg.workers,
                            cache_dir=str(default_cache_dir()))
    state.tick("diagnostic", t0)
    return out


def tables_stage(cfg: RunConfig, state: RunState) -> dict[str, dict]:
    """Per evaluation traffic: the experts' and agents' metrics, the table of nearest experts and the bar."""
    blocks = {}
    for cname, ev in state.evals.items():
        expert_metrics = {s: ev[f"expert:{s}"]["metrics"] for s in STYLES}
        table = {}
        for style, ags in state.agents.items():
            for label in ags:
                m = ev[f"{style}/{label}"]["metrics"]
                near, dist = nearest_expert(m, expert_metrics)
                row = {
                    "style": style, "agent": label, "nearest_expert": near, "correct": near == style,
                    "distance_to_own_expert": dist[style], "distances": dist, "collision_rate": m.mean["collision_rate"],
                    "key_metric_rel_error": key_metric_error(style, m, expert_metrics[style]),
                    "key_metric_rel_diff_ci95": {k: [none_if_nan(x) for x in v] for k, v in
                                                 key_metric_rel_diff_ci95(style, m, expert_metrics[style]).items()},
                    "env_return": ev[f"{style}/{label}"]["env_return"][0],
                }
                row["meets_bar"] = meets_bar(row)
                table[f"{style}/{label}"] = row
        blocks[cname] = {"experts": metrics_to_json(expert_metrics), "agents": {k: metrics_to_json(ev[k]["metrics"]) for k in table},
                         "table": table, "seeds": seed_summary(table, cfg)}
    return blocks


def pictures_stage(cfg: RunConfig, out: pathlib.Path, state: RunState) -> dict[str, str]:
    """Weights, style metrics and training curves as PNGs; a GIF per expert and agent (returns the GIF paths)."""
    agents, evals = state.agents, state.evals
    plot_weights(state.weights, out / "weights.png")
    per_style = {s: {"expert": evals["default"][f"expert:{s}"]["metrics"]} | {lab: evals["default"][f"{s}/{lab}"]["metrics"] for lab in agents[s]} for s in agents}
    plot_style_metrics(per_style, out / "style_metrics.png", ("collision_rate",) + STYLE_KEYS)
    rl_hist = {}
    for style, ags in agents.items():
        for label, adir in ags.items():
            h = pathlib.Path(adir) / "eval_history.json" if adir is not None else None
            if h is not None and h.is_file():
                rl_hist[f"{style}/{label}"] = json.loads(h.read_text())["history"]
    plot_training_curves(state.irl_curves, rl_hist, out / "training_curves.png")
    gifs = {}
    if not cfg.gifs:
        return gifs
    for s in cfg.styles:
        gifs[f"expert:{s}"] = str(write_gif(load_policy(f"expert:{s}"), cfg.eval_seed, cfg.env_config, out / "gifs" / f"expert-{s}.gif"))
    for style, ags in agents.items():
        for label, adir in ags.items():
            if adir is None:  # planner agents: an open-loop plan of the first held-out seed
                acts = plan_actions(state.rewards[f"{style}/{label.split('-', 1)[1]}"], [cfg.eval_seed], env_config=cfg.env_config,
                                    horizon=horizon_of(cfg.env_config), beam=cfg.planner_beam, reserve=cfg.planner_reserve)[0]
                policy, ecfg = OpenLoop(acts), cfg.env_config
            else:  # the traffic of the run, the observation the agent was trained on
                policy, ecfg = load_policy(adir), agent_env_config(adir, cfg.env_config, use_agent_config=False)
            gifs[f"{style}/{label}"] = str(write_gif(policy, cfg.eval_seed, ecfg, out / "gifs" / f"{style}-{label}.gif",
                                                     name=str(adir) if adir is not None else None))
    return gifs


def _evaluate_job(job: tuple) -> dict:
    _, _, agent, n_ep, seed, ecfg = job
    res = evaluate_agent(agent, episodes=n_ep, seed=seed, env_config=ecfg, use_agent_config=False)
    res.pop("episodes")  # keep what crosses the process boundary small
    return res
