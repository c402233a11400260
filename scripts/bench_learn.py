"""Benchmark `irl-gym learn`: candidate rollouts on 1 vs 2 workers, and a cold vs warm-cache learn.

    python scripts/bench_learn.py                       # 20 demos x 32 candidates (the issue's size)
    python scripts/bench_learn.py --demos 4 --candidates 8

Prints one table: the rollout speed-up of 2 workers over 1 (same jobs, no cache, measured back to back),
and the wall time of a full learn with an empty cache and again with the cache warm.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--candidates", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--style", default="tailgating")
    ap.add_argument("--features", default="highway_style", help="feature map learned over ('recorded': HighwayFeatures)")
    ap.add_argument("--speedup-jobs", type=int, default=24, help="rollouts timed for the 1-vs-2-worker ratio")
    args = ap.parse_args()

    import numpy as np

    from irl_gym import demos
    from irl_gym.highway.recording import record_style
    from irl_gym.parallel import parallel_map
    from irl_gym.highway.domain import HIGHWAY, proposal_library
    from irl_gym.trajectory.learn import LearnConfig, env_config_of, learn
    from irl_gym.trajectory.rollout import rollout

    tmp = tempfile.mkdtemp(prefix="bench-learn-")
    ds = os.path.join(tmp, "demos")
    record_style(args.style, episodes=args.demos, seed=0, out=ds, workers=2, progress=False)
    d = demos.load(ds)

    # 1 vs 2 workers on the same rollout jobs
    specs = proposal_library(d[0].actions, args.speedup_jobs, np.random.default_rng(0))
    jobs = [{"domain": HIGHWAY.name, "env_config": env_config_of(d), "seed": int(d[i % len(d)].seed), "options": None, "controller": s,
             "features": d.feature_map_config, "horizon": len(d[0])} for i, s in enumerate(specs)]
    parallel_map(rollout, jobs[:2], workers=2)  # warm-up (imports, env construction in this process)
    times = {}
    for w in (1, 2, 1, 2):
        t0 = time.perf_counter()
        parallel_map(rollout, jobs, workers=w)
        times.setdefault(w, []).append(time.perf_counter() - t0)
    t1, t2 = min(times[1]), min(times[2])

    cache = os.path.join(tmp, "cache")
    cfg = LearnConfig(algo="maxent", candidates=args.candidates, rounds=args.rounds, workers=2, cache_dir=cache,
                      features=None if args.features == "recorded" else {"kind": args.features})
    t0 = time.perf_counter()
    learn(d, cfg)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    learn(d, cfg)  # the same call again: candidates and plans come from the cache
    warm = time.perf_counter() - t0
    shutil.rmtree(tmp, ignore_errors=True)

    print(f"\nload average at the end: {os.getloadavg()[0]:.2f} (2 cores)\n")
    print("| measurement | value |")
    print("|---|---:|")
    print(f"| {len(jobs)} candidate rollouts, 1 worker | {t1:.1f} s |")
    print(f"| same, 2 workers | {t2:.1f} s |")
    print(f"| speed-up 2 vs 1 workers | {t1 / t2:.2f}x |")
    print(f"| learn {args.demos} demos x {args.candidates} candidates, {args.rounds} round(s), cold cache, 2 workers | {cold:.1f} s |")
    print(f"| the same learn again, warm cache | {warm:.1f} s |")


if __name__ == "__main__":
    main()
