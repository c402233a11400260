"""Per-step cost of the highway feature maps against the env step itself.

Steps highway-fast-v0 (default irl-gym config) with the aggressive expert and times, per step, the
env step, ``HighwayFeatures`` and ``HighwayMeasurements`` (perf_counter around each call, same run).
The issue's budget is <= 1 ms per step for the features.

Usage:
    python scripts/bench_features.py [--steps 300] [--vehicles 20]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from irl_gym.highway.features import HighwayFeatures, HighwayMeasurements
from irl_gym.highway import make_highway_env
from irl_gym.highway.experts import StyleExpert


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--vehicles", type=int, default=20, help="vehicles_count (highway-fast default 20)")
    args = ap.parse_args(argv)

    env = make_highway_env({"vehicles_count": args.vehicles})
    expert = StyleExpert("aggressive", noise=0.2, seed=0)
    maps = {"HighwayFeatures": HighwayFeatures(), "HighwayMeasurements": HighwayMeasurements()}
    times: dict[str, list[float]] = {"env.step": [], **{k: [] for k in maps}}
    seed, steps = 0, 0
    while steps < args.steps:
        obs, _ = env.reset(seed=seed)
        expert.reset(seed=seed)
        for m in maps.values():
            m.reset(env.unwrapped, obs)
        done = False
        while not done and steps < args.steps:
            a = expert(obs, env)
            t = time.perf_counter()
            nobs, _, term, trunc, _ = env.step(a)
            times["env.step"].append(time.perf_counter() - t)
            for name, m in maps.items():
                t = time.perf_counter()
                m(obs, a, nobs, env.unwrapped)
                times[name].append(time.perf_counter() - t)
            obs, done, steps = nobs, term or trunc, steps + 1
        seed += 1
    step_mean = np.mean(times["env.step"])
    load = os.getloadavg()[0]
    print(f"{args.steps} steps, {args.vehicles} vehicles, load average {load:.1f} on {os.cpu_count()} CPUs\n")
    print("| call | mean [ms] | median [ms] | p95 [ms] | / env.step |")
    print("|---|---:|---:|---:|---:|")
    for name, ts in times.items():
        ms = np.asarray(ts) * 1e3
        print(f"| {name} | {ms.mean():.3f} | {np.median(ms):.3f} | {np.percentile(ms, 95):.3f} | {ms.mean() / (step_mean * 1e3):.3f} |")


if __name__ == "__main__":
    main()
