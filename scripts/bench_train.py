"""Benchmark SB3 training throughput on LearnedReward(highway-fast-v0): n_envs=2 vs n_envs=1.

    python scripts/bench_train.py --steps 2000

Trains DQN (highway-env's reference hyper-parameters) on a fixed linear reward for the same number of
steps with 1 and 2 subprocess envs, alternating, and prints steps/s and the ratio.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--algo", default="dqn")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()

    import numpy as np

    from irl_gym.highway.training import TrainConfig, train_agent
    from irl_gym.highway.features import HighwayFeatures
    from irl_gym.rewards import LinearReward

    tmp = tempfile.mkdtemp(prefix="bench-train-")
    names = HighwayFeatures.names
    w = np.zeros(len(names))
    w[names.index("speed")], w[names.index("collision")] = 1.0, -5.0
    rpath = LinearReward(w, names, HighwayFeatures().config()).save(os.path.join(tmp, "r.npz"))
    rates: dict[int, list[float]] = {1: [], 2: []}
    for r in range(args.repeats):
        for n in (1, 2):
            t0 = time.perf_counter()
            train_agent(rpath, os.path.join(tmp, f"a{n}-{r}"), TrainConfig(algo=args.algo, steps=args.steps, n_envs=n, eval_every=0, checkpoint_every=0), progress=False)
            rates[n].append(args.steps / (time.perf_counter() - t0))
    r1, r2 = max(rates[1]), max(rates[2])
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f} (2 cores)\n")
    print("| n_envs | steps/s | ratio |")
    print("|---:|---:|---:|")
    print(f"| 1 | {r1:.1f} | 1.00 |")
    print(f"| 2 | {r2:.1f} | {r2 / r1:.2f} |")


if __name__ == "__main__":
    main()
