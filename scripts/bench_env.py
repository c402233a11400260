"""Benchmark: highway-fast-v0 step time with the numpy Kinematics observation vs highway-env's pandas one.

usage: python scripts/bench_env.py [--episodes 6] [--repeats 3]

Both envs replay the same seeded random action sequences, interleaved (fast, pandas, fast, ...) so that the
machine's load hits both alike; the table gives ms per step (median over repeats) and the ratio. Also the
share of the pandas env's step spent in ``observe``.
"""
import argparse
import time

import numpy as np
from highway_env.envs.common.observation import KinematicObservation

from irl_gym.highway.env import make_highway_env


def episodes(env, n, seed):
    steps, t_obs = 0, 0.0
    t0 = time.perf_counter()
    for ep in range(n):
        env.reset(seed=seed + ep)
        rng, done = np.random.default_rng(seed + ep), False
        while not done:
            _, _, term, trunc, _ = env.step(int(rng.choice([1, 1, 1, 3, 4, 0, 2])))
            done = term or trunc
            steps += 1
    return (time.perf_counter() - t0) / steps * 1e3, steps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    envs = {"numpy (irl-gym)": make_highway_env(), "pandas (highway-env)": make_highway_env(fast_observation=False)}
    times = {k: [] for k in envs}
    for r in range(a.repeats):
        for k, env in envs.items():
            ms, steps = episodes(env, a.episodes, seed=1000)
            times[k].append(ms)
    # share of observe in the pandas env
    orig, spent = KinematicObservation.observe, [0.0]

    def timed(self):
        t = time.perf_counter()
        o = orig(self)
        spent[0] += time.perf_counter() - t
        return o

    KinematicObservation.observe = timed
    ms, steps = episodes(envs["pandas (highway-env)"], a.episodes, seed=1000)
    KinematicObservation.observe = orig
    share = spent[0] / (ms * steps / 1e3)
    base = float(np.median(times["pandas (highway-env)"]))
    print(f"{a.episodes} episodes x {a.repeats} repeats, {steps} steps each; observe = {share:.0%} of the pandas env's step\n")
    print("| observation | ms / env step (median) | speed-up |")
    print("|---|---:|---:|")
    for k, v in times.items():
        print(f"| {k} | {np.median(v):.2f} | {base / np.median(v):.2f}× |")


if __name__ == "__main__":
    main()
