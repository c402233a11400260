"""Benchmark: env steps/s of highway-env with irl-gym's accelerated simulation and observation vs stock.

usage: python scripts/bench_env.py [--steps 300] [--repeats 5] [--profile-steps 300] [--only irl-gym]

Three envs, each in three variants built side by side in one process:

- ``irl-gym``: ``make_highway_env()`` (highway-fast-v0 with irl-gym's action config);
- ``highway-fast-v0`` and ``highway-v0``: ``gym.make(id)`` with highway-env's default config;

variants ``stock`` (``make_highway_env(fast_observation=False, fast_simulation=False)`` / plain ``gym.make``),
``sim`` (only :func:`irl_gym.highway.fastsim.accelerate`) and ``sim+obs`` (also the numpy ``Kinematics``
observation: what ``make_highway_env()`` gives). Every variant replays the same seeded random actions for the
same number of steps (episodes reset as they end; reset time counts), and the variants of one env are timed
in turn within each repeat, so that the machine's load hits them alike. The table gives steps/s (median over
repeats) and the speed-ups as the median over repeats of the ratio to the same repeat's stock run.

Then a cProfile of the accelerated irl-gym env: where the remaining time goes.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import time

import gymnasium as gym
import numpy as np

from irl_gym.highway.env import make_highway_env
from irl_gym.highway.fast_obs import FastKinematics
from irl_gym.highway.fastsim import accelerate, is_accelerated

ACTIONS = (1, 1, 1, 3, 4, 0, 2)  # mostly IDLE, as a driving policy would
ENVS = ("irl-gym", "highway-fast-v0", "highway-v0")
VARIANTS = ("stock", "sim", "sim+obs")
STEP_SCALE = {"irl-gym": 1.0, "highway-fast-v0": 1.0, "highway-v0": 0.2}  # highway-v0 steps 3x the frames, 2.5x cars


def make(name: str, variant: str) -> gym.Env:
    """The env ``name`` (see module docstring) in ``variant`` (``stock``, ``sim`` or ``sim+obs``)."""
    if name == "irl-gym":
        return make_highway_env(fast_observation=variant == "sim+obs", fast_simulation=variant != "stock")
    env = gym.make(name)
    if variant != "stock":
        env = accelerate(env)
    return FastKinematics(env) if variant == "sim+obs" else env


def run(env: gym.Env, steps: int, seed: int) -> float:
    """Seconds for ``steps`` env steps of seeded random actions (resets included)."""
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    env.reset(seed=seed)
    episode = 0
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.choice(ACTIONS)))
        if term or trunc:
            episode += 1
            env.reset(seed=seed + episode)
    return time.perf_counter() - t0


def bench(names, steps: int, repeats: int) -> dict:
    """``{env: {variant: [steps/s per repeat]}}`` with the variants of each env interleaved per repeat."""
    rates = {n: {v: [] for v in VARIANTS} for n in names}
    envs = {n: {v: make(n, v) for v in VARIANTS} for n in names}
    for n in names:
        for v, env in envs[n].items():
            env.reset(seed=0)
            if is_accelerated(env) != (v != "stock"):
                raise RuntimeError(f"{n} {v}: accelerated={is_accelerated(env)} (highway-env version or numerics?)")
    for r in range(repeats):
        for n in names:
            k = max(10, int(steps * STEP_SCALE[n]))
            order = VARIANTS if r % 2 == 0 else VARIANTS[::-1]
            for v in order:
                rates[n][v].append(k / run(envs[n][v], k, seed=1000 + r))
    return rates


def table(rates: dict) -> str:
    """Markdown table of steps/s and paired speed-ups."""
    lines = ["| env | stock steps/s | fast sim steps/s | speed-up | fast sim + numpy obs steps/s | speed-up |",
             "|---|---:|---:|---:|---:|---:|"]
    for n, rv in rates.items():
        base = np.array(rv["stock"])
        cells = [f"{np.median(base):.1f}"]
        for v in ("sim", "sim+obs"):
            x = np.array(rv[v])
            cells += [f"{np.median(x):.1f}", f"**{np.median(x / base):.2f}×**"]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def profile(steps: int, top: int = 18) -> str:
    """cProfile's top entries (by own time) for ``steps`` steps of the accelerated irl-gym env."""
    env = make_highway_env()
    run(env, 20, seed=1)
    prof = cProfile.Profile()
    prof.enable()
    run(env, steps, seed=2)
    prof.disable()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.sort_stats("tottime").print_stats(top)
    out2 = io.StringIO()
    pstats.Stats(prof, stream=out2).sort_stats("cumulative").print_stats(r"abstract.py|fast_obs.py|fastsim|highway_env.py", 14)
    return out.getvalue() + "\nby cumulative time (env phases):\n" + out2.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="steps per timed run (highway-v0: a fifth)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile-steps", type=int, default=300, help="0: no profile")
    ap.add_argument("--only", choices=ENVS, action="append", help="bench only these envs (repeatable)")
    a = ap.parse_args()
    names = tuple(a.only or ENVS)
    rates = bench(names, a.steps, a.repeats)
    print(f"{a.repeats} repeats x {a.steps} steps of seeded random actions per variant (highway-v0: "
          f"{max(10, int(a.steps * STEP_SCALE['highway-v0']))}); load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} cores\n")
    print(table(rates))
    if a.profile_steps:
        print(f"\ncProfile of make_highway_env() (accelerated), {a.profile_steps} steps:\n")
        print(profile(a.profile_steps))


if __name__ == "__main__":
    main()
