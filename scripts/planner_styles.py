"""Issue 5's quality check: learn each style's reward (MaxEnt / MMP) and drive the loss-free planner under it.

    python scripts/planner_styles.py --demos-root runs/flagship2/work [--algos maxent mmp]
        [--features highway_style] [--crash infeasible] [--seeds 100 110] [--out runs/planner_styles.json]

For each style, the demos in ``DEMOS_ROOT/demos-<style>`` (as ``irl-gym run`` writes them; or any folder
``irl-gym record`` wrote) are learned from with :func:`irl_gym.trajectory.learn.learn`, then the beam-search
planner (:func:`irl_gym.highway.planner_eval.planner_episodes`) drives under the learned reward from the
held-out seeds, and the three scripted experts drive the same seeds. The table gives, per (style, algo),
the nearest expert by normalised style-metric distance (:mod:`irl_gym.highway.comparison`), the distances, the key
metric's relative error and the collision rate; then the learned weights by feature name. Results (and the
style metrics) go to ``--out`` as JSON. Everything is seeded: a rerun reproduces the numbers.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

from irl_gym import demos as demos_mod
from irl_gym.atomic import write_json_atomic
from irl_gym.highway.comparison import nearest_expert
from irl_gym.highway.metrics import metrics_to_json, rollout_episodes, style_metrics
from irl_gym.highway.env import make_highway_env
from irl_gym.highway.experts import STYLES, StyleExpert
from irl_gym.highway.bar import key_metric_error
from irl_gym.highway.planner_eval import planner_episodes
from irl_gym.trajectory.learn import LearnConfig, env_config_of, learn


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos-root", required=True, type=pathlib.Path)
    ap.add_argument("--styles", nargs="+", default=list(STYLES), choices=STYLES)
    ap.add_argument("--algos", nargs="+", default=["maxent", "mmp"], choices=["maxent", "mmp"])
    ap.add_argument("--features", default="highway_style", help="feature-map kind to learn over ('recorded': the demos' own)")
    ap.add_argument("--crash", default="infeasible", choices=["infeasible", "absorbing"])
    ap.add_argument("--demos", type=int, default=20, help="demos per style (the first N)")
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--beam", type=int, default=2)
    ap.add_argument("--reserve", type=int, default=1)
    ap.add_argument("--plan-demos", type=int, default=10)
    ap.add_argument("--l2", type=float, default=1e-3)
    ap.add_argument("--planner-beam", type=int, default=3)
    ap.add_argument("--planner-reserve", type=int, default=2)
    ap.add_argument("--seeds", nargs=2, type=int, default=[100, 110], metavar=("FIRST", "STOP"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/planner_styles.json"))
    args = ap.parse_args(argv)

    seeds = list(range(*args.seeds))
    fmap = None if args.features == "recorded" else {"kind": args.features}
    loaded = {}
    for style in args.styles:
        loaded[style] = demos_mod.load(args.demos_root / f"demos-{style}")[: args.demos]
    env_cfg = env_config_of(next(iter(loaded.values())))
    horizon = max(len(ep) for ep in next(iter(loaded.values())))

    env = make_highway_env(env_cfg)
    experts = {s: style_metrics(rollout_episodes(env, StyleExpert(s), seeds)) for s in STYLES}
    env.close()

    rows, weights, metrics = {}, {}, {}
    for style in args.styles:
        for algo in args.algos:
            t0 = time.perf_counter()
            cfg = LearnConfig(algo=algo, candidates=args.candidates, rounds=args.rounds, beam=args.beam,
                              reserve=args.reserve, plan_demos=args.plan_demos, workers=args.workers, l2=args.l2,
                              cache_dir=args.cache_dir, features=fmap, crash=args.crash)
            reward, report = learn(loaded[style], cfg, progress=False)
            t_learn = time.perf_counter() - t0
            eps = planner_episodes(reward, seeds, env_config=env_cfg, horizon=horizon, beam=args.planner_beam,
                                   reserve=args.planner_reserve, crash=args.crash, workers=args.workers)
            m = style_metrics(eps)
            near, dist = nearest_expert(m, experts)
            key = f"{style}/{algo}"
            rows[key] = {"nearest": near, "correct": near == style, "distances": dist,
                         "key_metric_rel_error": key_metric_error(style, m, experts[style]),
                         "collision_rate": m.mean["collision_rate"], "learn_s": t_learn}
            weights[key] = dict(zip(report.feature_names, report.cost_weights))
            metrics[key] = m
            print(f"{key:24s} nearest {near:10s} {'ok' if near == style else '--'}  "
                  + " / ".join(f"{dist[s]:.2f}" for s in STYLES)
                  + f"  collisions {m.mean['collision_rate']:.2f}  learn {t_learn:.0f} s", flush=True)

    print(f"\n## Planner under the learned reward, held-out seeds {seeds[0]}-{seeds[-1]} "
          f"(features {args.features}, crash {args.crash})\n")
    print("| reward | nearest expert | distances (agg / eva / tail) | key metric rel. error | collision rate |")
    print("|---|---|---|---|---:|")
    for key, r in rows.items():
        style = key.split("/")[0]
        err = ", ".join(f"{k} {100 * v:.0f} %" for k, v in r["key_metric_rel_error"].items())
        print(f"| {key} | {r['nearest']} {'✓' if r['correct'] else '✗'} | "
              + " / ".join(f"{r['distances'][s]:.2f}" for s in STYLES) + f" | {err} | {r['collision_rate']:.2f} |")
    for algo in args.algos:
        n_ok = sum(r["correct"] for k, r in rows.items() if k.endswith("/" + algo))
        print(f"{algo}: {n_ok}/{len(args.styles)} styles nearest their own expert")
    print("\n## Cost weights (cost = w.phi; reward = -cost)\n")
    keys = list(weights)
    names = list(next(iter(weights.values())))
    print("| feature | " + " | ".join(keys) + " |")
    print("|---|" + "---:|" * len(keys))
    for n in names:
        print(f"| {n} | " + " | ".join(f"{weights[k][n]:+.3f}" for k in keys) + " |")
    write_json_atomic(args.out, {"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows, "weights": weights,
                                 "metrics": metrics_to_json(metrics), "experts": metrics_to_json(experts)})
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
