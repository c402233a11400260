"""The SB3 half of the style bar: an SB3 agent on each learned reward of ``scripts/planner_styles.py``, judged on
held-out seeds as the planner was.

    python scripts/sb3_styles.py --cells docs/experiments/style-size-2026-12-21/results.json \
        --run "10 rounds, every demo; evaluation planner beam 16, reserve 4" \
        --run "aggressive=10 rounds, every demo, 2 refinement rounds at beam 16; evaluation planner beam 16, reserve 4" \
        --steps 100000 --out runs/sb3-styles
    python scripts/sb3_styles.py --rewards runs/ps-grid/rewards --steps 100000 --out runs/sb3-styles

The rewards come from a ``planner_styles.py`` report (``--cells``: each cell's recorded weights over its feature
map, so a committed ``results.json`` is enough on a new machine; ``--run [STYLE=]TEXT`` picks the cells whose
``run`` field is TEXT, for every style or for one) or from its ``OUT/rewards`` folder (``--rewards``: the saved
``STYLE-ALGO-seedS.npz`` files). For each (style, algo, demo seed) the style's expert demos are recorded again at
reset seeds S, S+1, ... (``OUT/demos-STYLE-seedS``; they set the crash's value and are checked against the reward:
their learned return per step is printed beside the one the report recorded, when it did); then an unmodified SB3
DQN is trained on the reward with the flagship's settings (``--steps``, one env per agent, the crash valued at a
25 % risk over the demos, the Huber reward scale, no replay prefill) and driven from the held-out seeds 100–119
beside the three experts.

A row meets the bar when the agent is nearest its own expert, every key metric of the style is within 20 % of the
expert's and the collision rate is at most ``--max-collisions`` (0.05, the planner bar's; the table also says
whether it is within the flagship's 0.10). ``--diagnose`` adds the diagnostic with the agent among its sources
(it also plans, at ``--planner-beam``). Each finished cell is kept in ``OUT/cells`` and each trained agent in ``OUT/agents`` (a killed run resumes);
``OUT/results.json`` has everything. Seeded: a rerun reproduces the numbers.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

from irl_gym import demos as demos_mod
from irl_gym.atomic import write_json_atomic
from irl_gym.features import make_feature_map
from irl_gym.highway.agents import evaluate_agent, horizon_of
from irl_gym.highway.training import TrainConfig, train_agent
from irl_gym.highway.bar import KEY_METRIC_TOLERANCE, MAX_COLLISION_RATE, key_metric_error
from irl_gym.highway.comparison import nearest_expert
from irl_gym.highway.diagnostic import diagnose, format_diagnostic, learned_return
from irl_gym.highway.env import make_highway_env
from irl_gym.highway.experts import STYLES, StyleExpert
from irl_gym.highway.metrics import metrics_to_json, rollout_episodes, style_metrics
from irl_gym.highway.planner_eval import OpenLoop
from irl_gym.highway.recording import record_style
from irl_gym.parallel import parallel_map
from irl_gym.rewards import LinearReward, load_reward

PLANNER_MAX_COLLISIONS = 0.05
"""The planner bar's highest collision rate, the default here."""


def parse_runs(values: list[str]) -> dict[str | None, str]:
    """``["TEXT", "aggressive=TEXT2"]`` -> ``{None: "TEXT", "aggressive": "TEXT2"}``."""
    out: dict[str | None, str] = {}
    for v in values:
        style, sep, text = v.partition("=")
        if sep and style in STYLES:
            out[style] = text
        else:
            out[None] = v
    return out


def rewards_from_cells(path: pathlib.Path, runs: dict[str | None, str], features: dict, algos, styles) -> dict[str, dict]:
    """``{key: {"style", "algo", "demo_seed", "reward": LinearReward, "report": the cell}}`` from a report's cells."""
    cells = json.loads(path.read_text())["cells"]
    cells = cells.values() if isinstance(cells, dict) else cells
    out = {}
    for c in cells:
        want = runs.get(c["style"], runs.get(None))
        if c["style"] not in styles or c["algo"] not in algos or (want is not None and c.get("run") != want):
            continue
        w = c["weights"]
        fmap = (c.get("learn_config") or {}).get("features") or features
        reward = LinearReward.from_cost_weights(list(w.values()), list(w), feature_map=make_feature_map(fmap).config())
        reward.crash_reward = 0.0  # learned with crashes infeasible; the training's crash risk sets its value
        key = f"{c['style']}/{c['algo']}/seed{c['demo_seed']}"
        if key in out:
            raise SystemExit(f"--cells: two cells for {key} (runs {out[key]['report'].get('run')!r} and {c.get('run')!r}); "
                             "pick one with --run")
        out[key] = {"style": c["style"], "algo": c["algo"], "demo_seed": int(c["demo_seed"]), "reward": reward, "report": c}
    return out


def rewards_from_dir(path: pathlib.Path, algos, styles) -> dict[str, dict]:
    """The same from a folder of ``STYLE-ALGO-seedS.npz`` rewards."""
    out = {}
    for f in sorted(path.glob("*-*-seed*.npz")):
        style, algo, seed = f.stem.split("-")
        if style in styles and algo in algos:
            key = f"{style}/{algo}/{seed}"
            out[key] = {"style": style, "algo": algo, "demo_seed": int(seed.removeprefix("seed")), "reward": load_reward(f),
                        "report": {}}
    return out


def demo_return_per_step(reward, d, H: int) -> float:
    """The reward's learned return per step over the demos, replayed from their seeds."""
    env = make_highway_env(None)
    try:
        fm = make_feature_map(reward.feature_map)
        eps = []
        for ep in d:
            eps += rollout_episodes(env, OpenLoop(np.asarray(ep.actions).astype(int).tolist()), [int(ep.seed)], max_steps=H,
                                    features=fm)
        return float(np.mean([reward(e.features).sum() for e in eps]) / H)
    finally:
        env.close()


def _job(job: dict) -> dict:
    agent = pathlib.Path(job["agent"])
    done = agent / "train.json"  # written after the agent: a killed run keeps its finished agents
    if done.is_file() and json.loads(done.read_text()).get("job") == _comparable(job):
        t_train = json.loads(done.read_text())["train_s"]
    else:
        t0 = time.perf_counter()
        evals = ({"keep_best": True, "eval_every": job["eval_every"], "eval_seeds": tuple(job["eval_seeds"])} if job.get("keep_best")
                 else {"eval_every": max(job["steps"] // 4, 1)})
        tc = TrainConfig(algo="dqn", steps=job["steps"], n_envs=1, seed=job["rl_seed"], **evals,
                         checkpoint_every=0, demos=job["demos"], crash_risk=job["crash_risk"], demo_prefill=False,
                         reward_scale="huber", hyperparameters=job.get("hyperparameters"),
                         **({"teacher_episodes": job["teacher_episodes"], "teacher_beam": job["teacher_beam"],
                             "teacher_reserve": job["teacher_reserve"], "cache_dir": job.get("cache_dir"),
                             "teacher_share": job.get("teacher_share", 0.0), "teacher_margin": job.get("teacher_margin", 0.0),
                             "teacher_pretrain": job.get("teacher_pretrain", 0),
                             "teacher_margin_spread": job.get("teacher_margin_spread", 0.0)}
                            if job.get("teacher_episodes") else {}))
        train_agent(job["reward"], agent, tc, progress=False)
        t_train = time.perf_counter() - t0
        write_json_atomic(done, {"job": _comparable(job), "train_s": t_train})
    res = evaluate_agent(job["agent"], episodes=len(job["seeds"]), seed=job["seeds"][0], use_agent_config=False)
    reward = load_reward(agent / "reward.npz")
    rec = json.loads((agent / "agent.json").read_text())
    reward.crash_reward = rec.get("crash_reward")  # as it was trained
    kept = rec.get("kept_prefill")
    H = horizon_of(None)
    env = make_highway_env(None)
    try:
        expert_eps = rollout_episodes(env, StyleExpert(job["style"]), job["seeds"], features=make_feature_map(reward.feature_map))
    finally:
        env.close()
    return {"train_s": t_train, "metrics": {k: float(v) for k, v in res["metrics"].mean.items()},
            "metrics_obj": res["metrics"],
            "learned_return_per_step": float(np.mean([learned_return(reward, e, H) for e in res["episodes"]])) / H,
            "expert_return_per_step": float(np.mean([learned_return(reward, e, H) for e in expert_eps])) / H,
            **({"teacher_margin_used": kept["margin"]} if kept else {})}


def _comparable(job: dict) -> dict:
    """What an agent was trained with (a finished agent is reused only for the same)."""
    return {k: job.get(k) for k in ("steps", "rl_seed", "crash_risk", "hyperparameters")} | (
        {k: job[k] for k in ("keep_best", "eval_every", "eval_seeds")} if job.get("keep_best") else {}) | (
        {k: job[k] for k in ("teacher_episodes", "teacher_beam", "teacher_reserve")} if job.get("teacher_episodes") else {}) | (
        {k: job[k] for k in ("teacher_share", "teacher_margin", "teacher_pretrain", "teacher_margin_spread") if job.get(k)}) | {"weights": load_reward(job["reward"]).to_dict()["arrays"]["weights"].tolist()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--cells", type=pathlib.Path, help="a planner_styles.py results.json (rewards from its cells' weights)")
    src.add_argument("--rewards", type=pathlib.Path, help="a folder of STYLE-ALGO-seedS.npz rewards")
    ap.add_argument("--run", action="append", default=[], metavar="[STYLE=]TEXT",
                    help="with --cells: take the cells whose 'run' is TEXT (for STYLE only, with STYLE=); repeatable")
    ap.add_argument("--styles", nargs="+", default=list(STYLES), choices=STYLES)
    ap.add_argument("--algos", nargs="+", default=["maxent"], choices=["maxent", "mmp"])
    ap.add_argument("--demo-seeds", nargs="+", type=int, default=None, help="only the rewards of these demo seeds")
    ap.add_argument("--features", default="highway_style", help="feature-map kind of cells that do not record one")
    ap.add_argument("--demos", type=int, default=20, help="demos per style (as the rewards were learned from)")
    ap.add_argument("--steps", type=int, default=100_000, help="DQN steps per agent")
    ap.add_argument("--rl-seed", type=int, default=0, help="the first SB3 seed")
    ap.add_argument("--rl-seeds", type=int, default=1, help="SB3 agents per reward, at seeds RL_SEED, RL_SEED+1, ...")
    ap.add_argument("--crash-risk", type=float, default=0.25)
    ap.add_argument("--rl-hyperparameters", default=None, metavar="JSON",
                    help="SB3 DQN arguments over irl-gym's defaults, e.g. '{\"gamma\": 0.95}' (the discount also sets the crash "
                         "value's horizon and the Huber scale)")
    ap.add_argument("--keep-best", action="store_true",
                    help="keep each agent's policy with the best learned return over its evaluations (TrainConfig.keep_best)")
    ap.add_argument("--eval-every", type=int, default=5000, help="with --keep-best: steps between evaluations")
    ap.add_argument("--eval-seeds", nargs=2, type=int, default=[200, 210], metavar=("FIRST", "STOP"),
                    help="with --keep-best: the evaluations' reset seeds (apart from the held-out ones)")
    ap.add_argument("--teacher-episodes", type=int, default=0,
                    help="prefill each DQN's replay buffer with this many planner drives under its reward (TrainConfig.teacher_episodes)")
    ap.add_argument("--teacher-beam", type=int, default=4, help="with --teacher-episodes: the teacher planner's beam")
    ap.add_argument("--teacher-reserve", type=int, default=2, help="with --teacher-episodes: the teacher planner's safe reserve")
    ap.add_argument("--teacher-share", type=float, default=0.0,
                    help="with --teacher-episodes: the fraction of every batch drawn from the teacher's transitions, kept all run (TrainConfig.teacher_share)")
    ap.add_argument("--teacher-margin", type=float, default=0.0,
                    help="with --teacher-episodes: DQfD's large-margin loss on the teacher's transitions (TrainConfig.teacher_margin)")
    ap.add_argument("--teacher-margin-spread", type=float, default=0.0,
                    help="with --teacher-episodes: the margin as this fraction of the spread of the demos' per-step learned "
                         "rewards, in place of --teacher-margin (TrainConfig.teacher_margin_spread; a sixth: 0.1667)")
    ap.add_argument("--teacher-pretrain", type=int, default=0,
                    help="with --teacher-episodes: gradient steps on the teacher's transitions before the agent drives (TrainConfig.teacher_pretrain)")
    ap.add_argument("--max-collisions", type=float, default=PLANNER_MAX_COLLISIONS)
    ap.add_argument("--seeds", nargs=2, type=int, default=[100, 120], metavar=("FIRST", "STOP"), help="held-out seeds")
    ap.add_argument("--diagnose", action="store_true", help="also the diagnostic, with the agent among its sources")
    ap.add_argument("--planner-beam", type=int, default=16)
    ap.add_argument("--planner-reserve", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2, help="agents trained at once (one env each)")
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/sb3-styles"))
    args = ap.parse_args(argv)
    if args.teacher_episodes < 0 or args.teacher_beam < 1 or args.teacher_reserve < 0:
        ap.error("--teacher-episodes and --teacher-reserve must be ≥ 0, --teacher-beam ≥ 1")
    if (not 0 <= args.teacher_share < 1 or args.teacher_margin < 0 or args.teacher_pretrain < 0 or args.teacher_margin_spread < 0
            or ((args.teacher_share or args.teacher_margin or args.teacher_margin_spread or args.teacher_pretrain)
                and not args.teacher_episodes)):
        ap.error("--teacher-share in [0, 1), --teacher-margin ≥ 0, --teacher-margin-spread ≥ 0 and --teacher-pretrain ≥ 0 "
                 "need --teacher-episodes")
    if args.teacher_margin and args.teacher_margin_spread:
        ap.error("give --teacher-margin or --teacher-margin-spread, not both")
    if args.steps < 1 or args.demos < 1 or args.rl_seeds < 1 or args.seeds[1] <= args.seeds[0] or not 0 < args.crash_risk < 1:
        ap.error("--steps, --demos and --rl-seeds must be ≥ 1, --seeds FIRST STOP must have FIRST < STOP, --crash-risk in (0, 1)")
    teacher = {"teacher_episodes": args.teacher_episodes, "teacher_beam": args.teacher_beam, "teacher_reserve": args.teacher_reserve,
               "teacher_share": args.teacher_share, "teacher_margin": args.teacher_margin,
               "teacher_pretrain": args.teacher_pretrain,
               **({"teacher_margin_spread": args.teacher_margin_spread} if args.teacher_margin_spread else {})} if args.teacher_episodes else {}
    if args.cells is not None and not args.cells.is_file():
        ap.error(f"--cells: {args.cells} is not a file")
    if args.rewards is not None and not args.rewards.is_dir():
        ap.error(f"--rewards: {args.rewards} is not a folder")
    try:
        hyper = json.loads(args.rl_hyperparameters) if args.rl_hyperparameters else None
    except json.JSONDecodeError as e:
        ap.error(f"--rl-hyperparameters: not JSON ({e})")
    if hyper is not None and not isinstance(hyper, dict):
        ap.error("--rl-hyperparameters: expected a JSON object of SB3 DQN arguments")
    found = (rewards_from_cells(args.cells, parse_runs(args.run), {"kind": args.features}, args.algos, args.styles)
             if args.cells else rewards_from_dir(args.rewards, args.algos, args.styles))
    if args.demo_seeds is not None:
        found = {k: v for k, v in found.items() if v["demo_seed"] in args.demo_seeds}
    if not found:
        ap.error("no reward matches --styles/--algos (and --run)")
    seeds = list(range(*args.seeds))
    for sub in ("cells", "rewards", "agents"):
        (args.out / sub).mkdir(parents=True, exist_ok=True)

    env = make_highway_env(None)
    experts = {s: style_metrics(rollout_episodes(env, StyleExpert(s), seeds)) for s in STYLES}
    env.close()
    H = horizon_of(None)

    jobs, keys, cells, jobs_of = [], [], {}, {}
    rl_seeds = [args.rl_seed + k for k in range(args.rl_seeds)]
    order = sorted(found.items(), key=lambda kv: (kv[1]["demo_seed"], STYLES.index(kv[1]["style"]), kv[1]["algo"]))
    for rl_seed, (base, item) in [(s, kv) for s in rl_seeds for kv in order]:
        key = base if rl_seed == 0 else f"{base}/rl{rl_seed}"  # SB3 seed 0 keeps the plain name
        name = key.replace("/", "-")
        cpath = args.out / "cells" / f"{name}.json"
        if cpath.is_file():
            cells[key] = json.loads(cpath.read_text())
            print(f"{key:30s} (kept)", flush=True)
            continue
        dpath = args.out / f"demos-{item['style']}-seed{item['demo_seed']}"
        if "demo_return" in item:
            jobs.append(dict(jobs_of[base], agent=str(args.out / "agents" / name), rl_seed=rl_seed))
            keys.append((key, base))
            continue
        if not dpath.exists():
            record_style(item["style"], episodes=args.demos, seed=item["demo_seed"], out=dpath, workers=args.workers, env_config=None)
        d = demos_mod.load(dpath)
        rpath = item["reward"].save(args.out / "rewards" / f"{name}.npz")
        item["demo_return"] = demo_return_per_step(item["reward"], d, max(len(ep) for ep in d))
        print(f"{key:30s} reward on its demos: {item['demo_return']:.4f} per step", flush=True)
        jobs_of[base] = {"reward": str(rpath), "agent": str(args.out / "agents" / name), "steps": args.steps, "rl_seed": rl_seed,
                         "demos": str(dpath), "crash_risk": args.crash_risk, "seeds": seeds, "hyperparameters": hyper,
                         "style": item["style"]} | ({"keep_best": True, "eval_every": args.eval_every, "eval_seeds": list(range(*args.eval_seeds))}
                                                     if args.keep_best else {}) | (
            teacher | {"cache_dir": args.cache_dir} if teacher else {})
        jobs.append(jobs_of[base])
        keys.append((key, base))

    print(f"training {len(jobs)} DQN agents of {args.steps} steps, {args.workers} at a time", flush=True)
    done = parallel_map(_job, jobs, workers=min(args.workers, max(len(jobs), 1)), progress=True, desc="train+evaluate", unit="agent")
    for (key, base), job, res in zip(keys, jobs, done):
        item = found[base]
        style = item["style"]
        m = res.pop("metrics_obj")
        near, dist = nearest_expert(m, experts)
        err = key_metric_error(style, m, experts[style])
        within = near == style and all(e <= KEY_METRIC_TOLERANCE for e in err.values())
        cell = {"style": style, "algo": item["algo"], "demo_seed": item["demo_seed"], "run": item["report"].get("run"),
                "rl_seed": job["rl_seed"], "steps": args.steps, "hyperparameters": hyper, "crash_risk": args.crash_risk,
                **teacher, "nearest": near,
                "correct": near == style, "distances": dist, "key_metric_rel_error": err,
                "collision_rate": res["metrics"]["collision_rate"],
                "meets_bar": bool(within and res["metrics"]["collision_rate"] <= args.max_collisions),
                "meets_flagship_bar": bool(within and res["metrics"]["collision_rate"] <= MAX_COLLISION_RATE),
                "demo_return_per_step": item["demo_return"],
                "planner": {k: item["report"][k] for k in ("nearest", "key_metric_rel_error", "collision_rate", "meets_bar")
                            if k in item["report"]}, **res}
        if args.diagnose:
            d = demos_mod.load(job["demos"])
            cell["diagnostic"] = diagnose(item["reward"], style=style, demos=d, seeds=seeds, horizon=max(len(ep) for ep in d),
                                          agents=[job["agent"]], planner_beam=args.planner_beam,
                                          planner_reserve=args.planner_reserve, workers=args.workers, cache_dir=args.cache_dir)
            print(f"\n### Diagnostic: {key}\n\n{format_diagnostic(cell['diagnostic'])}\n", flush=True)
        write_json_atomic(args.out / "cells" / f"{key.replace('/', '-')}.json", cell)
        cells[key] = cell

    print(f"\n## SB3 DQN ({args.steps} steps, SB3 seeds {', '.join(map(str, rl_seeds))}, crash risk {args.crash_risk}"
          + (f", {json.dumps(hyper)}" if hyper else "")
          + (f", a teacher of {args.teacher_episodes} planner drives (beam {args.teacher_beam}, reserve {args.teacher_reserve}"
             + (f", {args.teacher_share:g} of each batch" if args.teacher_share else "")
             + (f", margin {args.teacher_margin:g}" if args.teacher_margin else "")
             + (f", margin {args.teacher_margin_spread:.3g} of the demos' reward spread" if args.teacher_margin_spread else "")
             + (f", {args.teacher_pretrain} pre-training steps" if args.teacher_pretrain else "") + ")"
             if args.teacher_episodes else "") + ") on the learned rewards, "
          f"held-out seeds {seeds[0]}–{seeds[-1]}\n")
    print("| style | algo | demo seed | SB3 seed | nearest expert | distances (agg / eva / tail) | key metrics vs the expert | collisions "
          "| bar | learned return / step: agent, expert | planner on the same reward | train min |")
    print("|---|---|---:|---:|---|---|---|---:|---|---|---|---:|")
    for c in sorted(cells.values(), key=lambda c: (STYLES.index(c["style"]), c["algo"], c["demo_seed"], c["rl_seed"])):
        err = ", ".join(f"`{k}` {100 * v:+.0f} %" for k, v in signed(c, experts).items())
        p = c.get("planner") or {}
        pl = "—" if not p else (f"{p['nearest']}, " + ", ".join(f"{100 * v:.0f} %" for v in p["key_metric_rel_error"].values())
                                + (", met" if p.get("meets_bar") else ", missed"))
        print(f"| {c['style']} | {c['algo']} | {c['demo_seed']} | {c['rl_seed']} | {c['nearest']} {'✓' if c['correct'] else '✗'} | "
              + " / ".join(f"{c['distances'][s]:.2f}" for s in STYLES)
              + f" | {err} | {c['collision_rate']:.2f} | {'met' if c['meets_bar'] else ('met at ≤ 0.10' if c['meets_flagship_bar'] else 'missed')} "
              f"| {c['learned_return_per_step']:.3f}, {c['expert_return_per_step']:.3f} | {pl} | {c['train_s'] / 60:.0f} |")
    print("\n| style | algo | nearest own | meets the bar | within it at ≤ 0.10 collisions |\n|---|---|---:|---:|---:|")
    for style in args.styles:
        for algo in args.algos:
            got = [c for c in cells.values() if c["style"] == style and c["algo"] == algo]
            if got:
                print(f"| {style} | {algo} | {sum(c['correct'] for c in got)}/{len(got)} | {sum(c['meets_bar'] for c in got)}/{len(got)} "
                      f"| {sum(c['meets_flagship_bar'] for c in got)}/{len(got)} |")
    write_json_atomic(args.out / "results.json", {"args": {k: str(v) for k, v in vars(args).items()}, "cells": cells,
                                                  "experts": metrics_to_json(experts)})
    print(f"\nwrote {args.out / 'results.json'}")
    return 0


def signed(cell: dict, experts) -> dict[str, float]:
    """The key metrics' signed relative errors against the expert."""
    ref = experts[cell["style"]].mean
    return {k: (cell["metrics"][k] - ref[k]) / abs(ref[k]) if ref[k] else 0.0 for k in cell["key_metric_rel_error"]}


if __name__ == "__main__":
    sys.exit(main())
