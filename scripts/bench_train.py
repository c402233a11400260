"""Benchmark SB3 training throughput on LearnedReward(highway-fast-v0): n_envs=2 vs n_envs=1.

    python scripts/bench_train.py --steps 3000 --repeats 2

Trains DQN (highway-env's reference hyper-parameters, ``irl_gym.highway.training.DQN_DEFAULTS``) on a fixed linear
reward through :func:`irl_gym.highway.training.train_agent` (what ``irl-gym train`` runs) for the same number of steps
with 1 env (``DummyVecEnv``), 2 envs (``SubprocVecEnv``) and, for DQN, 2 envs with ``--overlap`` (the gradient
steps run while the envs step), alternating within each repeat, and prints a table
of steps/s and the ratio to 1 env. ``learn`` is timed on its own (``steady`` column: the vec env and its
worker processes already started, as in a long run) and so is the whole ``train_agent`` call (``total``:
process start-up, model construction and saving included). The envs are irl-gym's default, i.e. with the
fast simulation; ``--stock`` adds a 1-env row on highway-env's own simulation and observation for reference.

2 envs can only gain where two cores are free: the script also measures, before and after, how many cores
this process actually gets (``parallelism``: two concurrent CPU-bound processes' throughput over one's; 2.0 on
an idle 2-core machine) and, in-process, what one env step and one DQN gradient step cost, from which the
2-env ratio that two free cores would give follows (``SubprocVecEnv``: the two envs step in parallel while
the learner waits, then one gradient step per vec-env step, i.e. per two transitions).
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


def _busy(n: int) -> float:
    """Seconds for a CPU-bound pure-Python loop of ``n`` iterations."""
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i % 7
    return time.perf_counter() - t0


def parallelism(n: int = 3_000_000) -> float:
    """Throughput of two concurrent CPU-bound processes over one's (2.0: two free cores)."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2) as pool:
        list(pool.map(_busy, [1000, 1000]))  # start the workers
        t0 = time.perf_counter()
        list(pool.map(_busy, [n]))
        one = time.perf_counter() - t0
        t0 = time.perf_counter()
        list(pool.map(_busy, [n, n]))
        two = time.perf_counter() - t0
    return 2 * one / two


def component_costs(rpath: str, steps: int = 300) -> dict[str, float]:
    """Seconds per training-env step (``LearnedReward`` included), per DQN gradient step and per policy
    action, measured in this process."""
    import numpy as np
    from stable_baselines3 import DQN

    from irl_gym.highway.agents import horizon_of
    from irl_gym.highway.training import DQN_DEFAULTS, make_env_fn
    from irl_gym.rewards import load_reward

    reward = load_reward(rpath)
    env = make_env_fn(None, reward.to_dict(), DQN_DEFAULTS["gamma"], horizon_of(None), "absorbing", 0)()
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(5)))
        if term or trunc:
            env.reset()
    env_s = (time.perf_counter() - t0) / steps
    model = DQN("MlpPolicy", env, policy_kwargs=dict(net_arch=[256, 256]), device="cpu", **DQN_DEFAULTS)
    model.learn(DQN_DEFAULTS["learning_starts"] + 10)
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    model.train(gradient_steps=steps, batch_size=DQN_DEFAULTS["batch_size"])
    grad_s = (time.perf_counter() - t0) / steps
    obs = env.reset()[0]
    t0 = time.perf_counter()
    for _ in range(steps):
        model.predict(obs, deterministic=False)
    return {"env": env_s, "grad": grad_s, "act": (time.perf_counter() - t0) / steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--algo", default="dqn")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--stock", action="store_true", help="also time 1 env on highway-env's own simulation")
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
    par_before = parallelism()
    costs = component_costs(rpath)
    rows = [("1 env", 1, False, False), ("2 envs", 2, False, False)] \
        + ([("2 envs, --overlap", 2, False, True)] if args.algo == "dqn" else []) \
        + ([("1 env, stock highway-env", 1, True, False)] if args.stock else [])
    steady: dict[str, list[float]] = {r[0]: [] for r in rows}
    total: dict[str, list[float]] = {r[0]: [] for r in rows}
    for rep in range(args.repeats):
        for label, n, stock, overlap in rows if rep % 2 == 0 else rows[::-1]:
            spent: list[float] = []
            cfg = TrainConfig(algo=args.algo, steps=args.steps, n_envs=n, eval_every=0, checkpoint_every=0, overlap=overlap)
            t0 = time.perf_counter()
            with timed_learn(spent):
                if stock:
                    with stock_env():
                        train_agent(rpath, os.path.join(tmp, f"a{n}-{rep}-s"), cfg, progress=False)
                else:
                    train_agent(rpath, os.path.join(tmp, f"a{n}-{rep}-{overlap}"), cfg, progress=False)
            total[label].append(args.steps / (time.perf_counter() - t0))
            steady[label].append(args.steps / sum(spent))
    par_after = parallelism()
    best = {k: max(v) for k, v in steady.items()}
    best_total = {k: max(v) for k, v in total.items()}
    print(f"\n{args.algo.upper()}, {args.steps} steps, best of {args.repeats}; load average at the end "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")
    e, g, p = costs["env"], costs["grad"], costs["act"]
    print(f"parallelism (cores this process gets): {par_before:.2f} before, {par_after:.2f} after")
    print(f"in-process costs: env step {e * 1e3:.2f} ms, DQN gradient step {g * 1e3:.2f} ms, action {p * 1e3:.2f} ms;"
          f" with two free cores 2 SubprocVecEnv envs would give 2(e+g+a)/(e+g+a+ipc) ~ "
          f"{2 * (e + g + p) / (e + g + p + 0.3e-3):.2f}x (0.3 ms IPC), 2 DummyVecEnv envs 2(e+g+a)/(2e+g+a) = "
          f"{2 * (e + g + p) / (2 * e + g + p):.2f}x\n")
    print("| run | steady steps/s (learn) | ratio | total steps/s (train_agent) | ratio |")
    print("|---|---:|---:|---:|---:|")
    for label in steady:
        print(f"| {label} | {best[label]:.1f} | {best[label] / best['1 env']:.2f} | {best_total[label]:.1f} | "
              f"{best_total[label] / best_total['1 env']:.2f} |")


if __name__ == "__main__":
    main()
