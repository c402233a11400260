"""Benchmark SB3 training throughput on LearnedReward(highway-fast-v0): n_envs=2 vs n_envs=1.

    python scripts/bench_train.py --steps 3000 --repeats 2

Trains DQN (highway-env's reference hyper-parameters, ``irl_gym.agents.DQN_DEFAULTS``) on a fixed linear
reward through :func:`irl_gym.agents.train_agent` (what ``irl-gym train`` runs) for the same number of steps
with 1 env (``DummyVecEnv``) and 2 envs (``SubprocVecEnv``), alternating within each repeat, and prints a table
of steps/s and the ratio to 1 env. ``learn`` is timed on its own (``steady`` column: the vec env and its
worker processes already started, as in a long run) and so is the whole ``train_agent`` call (``total``:
process start-up, model construction and saving included). The envs are irl-gym's default, i.e. with the
fast simulation; ``--stock`` adds a 1-env row on highway-env's own simulation and observation for reference.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from contextlib import contextmanager


@contextmanager
def timed_learn(spent: list[float]):
    """Record the wall time of each SB3 ``learn`` call (DQN and PPO) into ``spent`` while active."""
    from stable_baselines3 import DQN, PPO

    originals = {cls: cls.learn for cls in (DQN, PPO)}

    def wrap(orig):
        def learn(self, *args, **kwargs):
            t0 = time.perf_counter()
            try:
                return orig(self, *args, **kwargs)
            finally:
                spent.append(time.perf_counter() - t0)
        return learn

    for cls, orig in originals.items():
        cls.learn = wrap(orig)
    try:
        yield spent
    finally:
        for cls, orig in originals.items():
            cls.learn = orig


@contextmanager
def stock_env():
    """Make irl-gym's envs highway-env's own (no fast simulation, pandas observation) in this process."""
    import irl_gym.highway.env as env_mod

    orig = env_mod.make_highway_env

    def make(config=None, render_mode=None, **_):
        return orig(config, render_mode, fast_observation=False, fast_simulation=False)

    env_mod.make_highway_env = make
    try:
        yield
    finally:
        env_mod.make_highway_env = orig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--algo", default="dqn")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--stock", action="store_true", help="also time 1 env on highway-env's own simulation")
    args = ap.parse_args()

    import numpy as np

    from irl_gym.agents import TrainConfig, train_agent
    from irl_gym.features.highway import HighwayFeatures
    from irl_gym.rewards import LinearReward

    tmp = tempfile.mkdtemp(prefix="bench-train-")
    names = HighwayFeatures.names
    w = np.zeros(len(names))
    w[names.index("speed")], w[names.index("collision")] = 1.0, -5.0
    rpath = LinearReward(w, names, HighwayFeatures().config()).save(os.path.join(tmp, "r.npz"))
    rows = [("1 env", 1, False), ("2 envs", 2, False)] + ([("1 env, stock highway-env", 1, True)] if args.stock else [])
    steady: dict[str, list[float]] = {r[0]: [] for r in rows}
    total: dict[str, list[float]] = {r[0]: [] for r in rows}
    for rep in range(args.repeats):
        for label, n, stock in rows if rep % 2 == 0 else rows[::-1]:
            spent: list[float] = []
            cfg = TrainConfig(algo=args.algo, steps=args.steps, n_envs=n, eval_every=0, checkpoint_every=0)
            t0 = time.perf_counter()
            with timed_learn(spent):
                if stock:
                    with stock_env():
                        train_agent(rpath, os.path.join(tmp, f"a{n}-{rep}-s"), cfg, progress=False)
                else:
                    train_agent(rpath, os.path.join(tmp, f"a{n}-{rep}"), cfg, progress=False)
            total[label].append(args.steps / (time.perf_counter() - t0))
            steady[label].append(args.steps / sum(spent))
    best = {k: max(v) for k, v in steady.items()}
    best_total = {k: max(v) for k, v in total.items()}
    print(f"\n{args.algo.upper()}, {args.steps} steps, best of {args.repeats}; load average at the end "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")
    print("| run | steady steps/s (learn) | ratio | total steps/s (train_agent) | ratio |")
    print("|---|---:|---:|---:|---:|")
    for label in steady:
        print(f"| {label} | {best[label]:.1f} | {best[label] / best['1 env']:.2f} | {best_total[label]:.1f} | "
              f"{best_total[label] / best_total['1 env']:.2f} |")


if __name__ == "__main__":
    main()
