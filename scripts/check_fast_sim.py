"""Full equality check of irl-gym's fast highway simulation against highway-env's own.

usage: python scripts/check_fast_sim.py [--episodes 100] [--copy-at 5] [--jobs 2] [--env-id highway-v0]

For each traffic config (default, ``{"vehicles_density": 1.5}``, ``{"lanes_count": 4}``) and each controller
(seeded random actions and the aggressive, evasive and tailgating experts), runs ``--episodes`` seeded
episodes of ``make_highway_env(config)`` (fast) and ``make_highway_env(config, fast_observation=False,
fast_simulation=False)`` (stock) in lockstep, and requires after every step the same bits and types of the
observation, reward, terminated, truncated, info and of every vehicle's state
(:mod:`irl_gym.highway.fastsim.check`). At step ``--copy-at`` of every episode both envs are also deep-copied
and the copies run to the end of the episode in lockstep. Prints, per case, the episodes and steps compared
and the first mismatch, if any; exits 1 on a mismatch.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor

CONFIGS = (None, {"vehicles_density": 1.5}, {"lanes_count": 4})
KINDS = ("random", "aggressive", "evasive", "tailgating")


def run_case(args: tuple) -> tuple:
    """One (config, controller) case: ``(config, kind, report, seconds)``."""
    config, kind, seeds, copy_at, env_id = args
    from irl_gym.highway.fastsim.check import compare

    t0 = time.perf_counter()
    report = compare(config, kind, seeds, copy_at=copy_at, env_id=env_id)
    return config, kind, report, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100, help="episodes per (config, controller) case")
    ap.add_argument("--seed", type=int, default=0, help="first reset seed")
    ap.add_argument("--copy-at", type=int, default=5, help="deep-copy both envs at this step (-1: never)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--env-id", default=None, help="compare gym.make(ENV_ID) with highway-env's default config "
                                                   "instead (the configs are then applied on top of it)")
    a = ap.parse_args()
    seeds = range(a.seed, a.seed + a.episodes)
    copy_at = None if a.copy_at < 0 else a.copy_at
    cases = [(c, k, seeds, copy_at, a.env_id) for c in CONFIGS for k in KINDS]
    print(f"{a.episodes} episodes per case, seeds {seeds.start}..{seeds.stop - 1}, deep copies at step {copy_at}, "
          f"env {a.env_id or 'make_highway_env'}\n")
    print("| config | controller | episodes | steps compared | deep copies | accelerated | first mismatch | s |")
    print("|---|---|---:|---:|---:|---|---|---:|")
    total_e = total_s = 0
    failed = False
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        for config, kind, r, sec in pool.map(run_case, cases):
            total_e, total_s = total_e + r.episodes, total_s + r.steps
            failed |= r.mismatch is not None or not r.accelerated
            print(f"| {config or 'default'} | {kind} | {r.episodes} | {r.steps} | {r.copies} | {r.accelerated} | "
                  f"{r.mismatch or 'none'} | {sec:.0f} |", flush=True)
    print(f"\n{total_e} episodes, {total_s} steps compared: {'MISMATCH' if failed else 'all bit-identical'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
