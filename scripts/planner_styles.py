"""The planner's style bar: learn each style's reward (MaxEnt / MMP) from demos at chosen seeds and drive the
loss-free planner under it from held-out seeds, with the diagnostic of where a style's size is lost.

    python scripts/planner_styles.py --demo-seeds 1000 2000 3000 [--styles ...] [--algos maxent mmp]
        [--demos 20] [--seeds 100 120] [--diagnose] [--out runs/planner-styles] [--learn-json '{...}']
    python scripts/planner_styles.py --demos-root runs/flagship-6e3/work     # demos an irl-gym run recorded

For each demo seed ``S`` and style, ``--demos`` expert demonstrations are recorded at reset seeds ``S, S+1, ...``
(``OUT/demos-STYLE-seedS``; kept, so a rerun reuses them) or read from ``DEMOS_ROOT/demos-STYLE``; the reward is
learned with :func:`irl_gym.trajectory.learn.learn` at the ``irl-gym run --full`` sizes (16 candidates per demo,
3 constraint-generation rounds over a rotating 10 demos, beam 2 with one safe reserve node, crashes infeasible,
the style features; ``--learn-json`` overrides any :class:`~irl_gym.trajectory.learn.LearnConfig` field); then
the beam-search planner (beam 3, reserve 2, as the run's planner evaluation) drives under it from the held-out
seeds, and the three scripted experts drive the same seeds.

A row meets the planner bar when the planner is nearest its own expert (normalised style-metric distance,
:mod:`irl_gym.highway.comparison`), every key metric of the style is within 20 % of its expert's and the collision
rate is at most 0.05. The table gives, per (style, algo, demo seed), the nearest expert, the key metrics' relative
errors, the collision rate and the bar; then the count per (style, algo) over the demo seeds. ``--diagnose`` adds
:func:`irl_gym.highway.diagnostic.diagnose` per learned reward (printed, and kept in the JSON). Each finished
(style, algo, demo seed) cell is kept in ``OUT/cells`` so a killed run resumes; ``OUT/results.json`` has
everything. Seeded throughout: a rerun reproduces the numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

from irl_gym import demos as demos_mod
from irl_gym.atomic import write_json_atomic
from irl_gym.highway.bar import KEY_METRIC_TOLERANCE, key_metric_error
from irl_gym.highway.comparison import nearest_expert
from irl_gym.highway.diagnostic import diagnose, format_diagnostic
from irl_gym.highway.env import make_highway_env
from irl_gym.highway.experts import STYLES, StyleExpert
from irl_gym.highway.metrics import metrics_to_json, rollout_episodes, style_metrics
from irl_gym.highway.planner_eval import planner_episodes
from irl_gym.highway.recording import record_style
from irl_gym.trajectory.learn import LearnConfig, env_config_of, learn

MAX_PLANNER_COLLISIONS = 0.05
"""The planner bar's highest collision rate."""


def learn_config(args, algo: str) -> LearnConfig:
    base = LearnConfig(algo=algo, candidates=16, rounds=3, beam=2, reserve=1, plan_demos=10, workers=args.workers,
                       cache_dir=args.cache_dir, features={"kind": args.features} if args.features != "recorded" else None,
                       crash=args.crash)
    extra = json.loads(args.learn_json) if args.learn_json else {}
    bad = sorted(set(extra) - {f.name for f in dataclasses.fields(LearnConfig)})
    if bad:
        raise SystemExit(f"--learn-json: LearnConfig has no field(s) {bad}")
    return dataclasses.replace(base, **extra)


def load_demos(args, style: str, demo_seed: int | None):
    if demo_seed is None:
        return demos_mod.load(args.demos_root / f"demos-{style}")[: args.demos]
    path = args.out / f"demos-{style}-seed{demo_seed}"
    if not path.exists():
        record_style(style, episodes=args.demos, seed=demo_seed, out=path, workers=args.workers, env_config=None)
    return demos_mod.load(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--demos-root", type=pathlib.Path, help="a folder with demos-STYLE datasets (as irl-gym run writes)")
    src.add_argument("--demo-seeds", nargs="+", type=int, help="record the demos at reset seeds S, S+1, ... per S")
    ap.add_argument("--styles", nargs="+", default=list(STYLES), choices=STYLES)
    ap.add_argument("--algos", nargs="+", default=["maxent", "mmp"], choices=["maxent", "mmp"])
    ap.add_argument("--features", default="highway_style", help="feature-map kind to learn over ('recorded': the demos' own)")
    ap.add_argument("--crash", default="infeasible", choices=["infeasible", "absorbing"])
    ap.add_argument("--demos", type=int, default=20, help="demos per style")
    ap.add_argument("--learn-json", default=None, help="LearnConfig fields over the defaults, a JSON object")
    ap.add_argument("--planner-beam", type=int, default=3)
    ap.add_argument("--planner-reserve", type=int, default=2)
    ap.add_argument("--seeds", nargs=2, type=int, default=[100, 120], metavar=("FIRST", "STOP"), help="held-out seeds")
    ap.add_argument("--diagnose", action="store_true", help="also run the diagnostic per learned reward")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/planner-styles"))
    args = ap.parse_args(argv)
    if args.demos < 1 or args.seeds[1] <= args.seeds[0]:
        ap.error("--demos must be ≥ 1 and --seeds FIRST STOP must have FIRST < STOP")

    seeds = list(range(*args.seeds))
    demo_seeds = args.demo_seeds or [None]
    (args.out / "cells").mkdir(parents=True, exist_ok=True)
    (args.out / "rewards").mkdir(parents=True, exist_ok=True)
    env_cfg = None
    if args.demos_root is not None:
        env_cfg = env_config_of(demos_mod.load(args.demos_root / f"demos-{args.styles[0]}"))
    env = make_highway_env(env_cfg)
    experts = {s: style_metrics(rollout_episodes(env, StyleExpert(s), seeds)) for s in STYLES}
    env.close()

    cells: dict[str, dict] = {}
    for ds in demo_seeds:
        for style in args.styles:
            d = None
            for algo in args.algos:
                key = f"{style}/{algo}" + ("" if ds is None else f"/seed{ds}")
                path = args.out / "cells" / (key.replace("/", "-") + ".json")
                if path.is_file():
                    cells[key] = json.loads(path.read_text())
                    print(f"{key:32s} (kept)", flush=True)
                    continue
                d = d if d is not None else load_demos(args, style, ds)
                cfg = learn_config(args, algo)
                t0 = time.perf_counter()
                reward, report = learn(d, cfg, progress=False)
                t_learn = time.perf_counter() - t0
                reward.save(args.out / "rewards" / (key.replace("/", "-") + ".npz"))
                horizon = max(len(ep) for ep in d)
                eps = planner_episodes(reward, seeds, env_config=env_cfg, horizon=horizon, beam=args.planner_beam,
                                       reserve=args.planner_reserve, crash=cfg.crash or "infeasible",
                                       workers=args.workers, cache_dir=args.cache_dir)
                m = style_metrics(eps)
                near, dist = nearest_expert(m, experts)
                err = key_metric_error(style, m, experts[style])
                cell = {"style": style, "algo": algo, "demo_seed": ds, "nearest": near, "correct": near == style,
                        "distances": dist, "key_metric_rel_error": err, "collision_rate": m.mean["collision_rate"],
                        "meets_bar": bool(near == style and all(e <= KEY_METRIC_TOLERANCE for e in err.values())
                                          and m.mean["collision_rate"] <= MAX_PLANNER_COLLISIONS),
                        "metrics": {k: float(v) for k, v in m.mean.items()}, "learn_s": t_learn,
                        "weights": dict(zip(report.feature_names, report.cost_weights)), "curves": report.curves,
                        "calibration": report.calibration, "learn_config": dataclasses.asdict(cfg)}
                if args.diagnose:
                    t1 = time.perf_counter()
                    cell["diagnostic"] = diagnose(reward, style=style, demos=d, seeds=seeds, env_config=env_cfg,
                                                  horizon=horizon, planner_beam=args.planner_beam,
                                                  planner_reserve=args.planner_reserve, crash=cfg.crash or "infeasible",
                                                  candidates=cfg.candidates, workers=args.workers,
                                                  cache_dir=args.cache_dir)
                    cell["diagnose_s"] = time.perf_counter() - t1
                    print(f"\n### Diagnostic: {key}\n\n{format_diagnostic(cell['diagnostic'])}\n", flush=True)
                write_json_atomic(path, cell)
                cells[key] = cell
                e = ", ".join(f"{k} {100 * v:.0f} %" for k, v in err.items())
                print(f"{key:32s} nearest {near:10s} {'ok' if near == style else '--'}  {e}  collisions "
                      f"{m.mean['collision_rate']:.2f}  {'MEETS' if cell['meets_bar'] else 'misses'}  learn {t_learn:.0f} s",
                      flush=True)

    print(f"\n## Planner under the learned reward, held-out seeds {seeds[0]}–{seeds[-1]} "
          f"(features {args.features}, crash {args.crash})\n")
    print("| style | algo | demo seed | nearest expert | distances (agg / eva / tail) | key metric rel. error | collision rate | bar |")
    print("|---|---|---:|---|---|---|---:|---|")
    for c in cells.values():
        err = ", ".join(f"{k} {100 * v:.0f} %" for k, v in c["key_metric_rel_error"].items())
        print(f"| {c['style']} | {c['algo']} | {c['demo_seed'] if c['demo_seed'] is not None else '—'} | {c['nearest']} "
              f"{'✓' if c['correct'] else '✗'} | " + " / ".join(f"{c['distances'][s]:.2f}" for s in STYLES)
              + f" | {err} | {c['collision_rate']:.2f} | {'met' if c['meets_bar'] else 'missed'} |")
    print("\n| style | algo | nearest own | meets the bar |\n|---|---|---:|---:|")
    for style in args.styles:
        for algo in args.algos:
            got = [c for c in cells.values() if c["style"] == style and c["algo"] == algo]
            print(f"| {style} | {algo} | {sum(c['correct'] for c in got)}/{len(got)} | {sum(c['meets_bar'] for c in got)}/{len(got)} |")
    write_json_atomic(args.out / "results.json", {"args": {k: str(v) for k, v in vars(args).items()}, "cells": cells,
                                                  "experts": metrics_to_json(experts)})
    print(f"\nwrote {args.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
