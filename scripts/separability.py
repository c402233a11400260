"""Separability of the scripted driving styles: style metrics of 20 seeded episodes per style.

Checks: the tailgater's ``time_behind`` >= 0.5 and >= 3x every other style's; the aggressive
expert has the highest ``speed_kph`` and ``lane_changes_per_min``; the evasive expert the highest
``mean_clearance_m``; every ``collision_rate`` <= 0.05. Prints a Markdown table and the checks.

Usage:
    python scripts/separability.py                       # seeds 0-19, default env config, in memory
    python scripts/separability.py --episodes 5 --workers 2 --noise 0.1
    python scripts/separability.py --datasets runs/sep    # record with record_style, then demos.load
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from irl_gym.highway.metrics import metrics_to_markdown, rollout_episodes, style_metrics
from irl_gym.highway import make_highway_env
from irl_gym.highway.experts import STYLES, StyleExpert
from irl_gym.parallel import parallel_map


def _rollouts(job: dict):
    env = make_highway_env(job["env_config"])
    eps = rollout_episodes(env, StyleExpert(job["style"], noise=job["noise"]), job["seeds"])
    env.close()
    return eps


def checks(m: dict) -> list[tuple[str, bool]]:
    """The issue's separability criteria as ``(description, passed)``."""
    mean = {s: m[s].mean for s in STYLES}
    agg, eva, tail = mean["aggressive"], mean["evasive"], mean["tailgating"]
    others = lambda key, s: max(mean[o][key] for o in STYLES if o != s)  # noqa: E731
    return [
        (f"tailgating time_behind {tail['time_behind']:.2f} >= 0.5", tail["time_behind"] >= 0.5),
        (
            f"tailgating time_behind >= 3x others ({tail['time_behind']:.2f} vs {others('time_behind', 'tailgating'):.2f})",
            tail["time_behind"] >= 3 * others("time_behind", "tailgating"),
        ),
        ("aggressive has the highest speed_kph", agg["speed_kph"] > others("speed_kph", "aggressive")),
        ("aggressive has the most lane_changes_per_min", agg["lane_changes_per_min"] > others("lane_changes_per_min", "aggressive")),
        ("evasive has the highest mean_clearance_m", eva["mean_clearance_m"] > others("mean_clearance_m", "evasive")),
        ("every collision_rate <= 0.05", all(mean[s]["collision_rate"] <= 0.05 for s in STYLES)),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED+i")
    ap.add_argument("--noise", type=float, default=0.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--env-config", type=json.loads, default=None, help="JSON highway-env overrides")
    ap.add_argument("--datasets", type=pathlib.Path, default=None, help="record datasets here (record_style) and load them")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    seeds = list(range(args.seed, args.seed + args.episodes))
    if args.datasets is not None:
        from irl_gym import demos
        from irl_gym.highway.recording import record_style

        results = {}
        for s in STYLES:
            out = args.datasets / s
            if not out.exists():
                record_style(s, args.episodes, args.seed, out, noise=args.noise, workers=args.workers,
                             env_config=args.env_config, progress=False)
            results[s] = style_metrics(demos.load(out))
    else:
        half = (len(seeds) + 1) // 2  # two jobs per style, so two workers stay busy
        jobs = [
            {"style": s, "seeds": chunk, "noise": args.noise, "env_config": args.env_config}
            for s in STYLES
            for chunk in (seeds[:half], seeds[half:])
            if chunk
        ]
        parts = parallel_map(_rollouts, jobs, workers=args.workers, progress=True, desc="rollouts", unit="job")
        results = {s: style_metrics([ep for job, eps in zip(jobs, parts) if job["style"] == s for ep in eps]) for s in STYLES}

    print(f"Style metrics, seeds {seeds[0]}-{seeds[-1]}, noise {args.noise}, env config {args.env_config or 'default'} "
          f"(mean ± 95 % CI half-width; collision_rate: mean [Wilson 95 % CI])\n")
    print(metrics_to_markdown(results))
    print()
    ok = True
    for text, passed in checks(results):
        ok &= passed
        print(f"- [{'x' if passed else ' '}] {text}")
    print(f"\n{'all checks pass' if ok else 'SOME CHECKS FAIL'} ({time.perf_counter() - t0:.0f} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
