"""SB3 on a CIOC reward: continuous demos of a style -> linear CIOC reward -> SAC/PPO -> style metrics.

For each ``--style``: record ``--demos`` sub-step scenes of the scripted expert (seeds ``seed..``),
learn the linear CIOC reward (:func:`irl_gym.highway.cioc.learn.learn_cioc`), train SB3 SAC (or PPO)
on ``wrappers.LearnedReward`` over highway-fast with ``ContinuousAction``
(:func:`irl_gym.highway.cioc.dynamics.make_continuous_env`, the demos' env config otherwise), then drive the
agent deterministically from held-out seeds and compare its :func:`irl_gym.highway.metrics.style_metrics`
with the three experts' (same seeds, their own DiscreteMetaAction env) by
:func:`irl_gym.highway.comparison.nearest_expert`. Prints one table row per style.

The agent acts at ``--policy-frequency`` (default 5 Hz: the 0.2 s sub-step at which the demos' low-level
(acceleration, steering) were recorded and the CIOC stage reward was learned; highway-fast's own 1 Hz
holds one steering angle for a whole second). ``--normalize-reward`` divides the learned reward by a
running std of the discounted return (SB3 ``VecNormalize``; a positive rescaling) — the learned
rewards are in the hundreds per step under random exploration (the steering cost).

    python scripts/cioc_sb3.py --style tailgating --steps 3000           # one style, a few minutes
    python scripts/cioc_sb3.py --steps 3000 --json runs/cioc_sb3.json    # all three styles
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

from irl_gym.highway.experts import STYLES
from irl_gym.atomic import write_json_atomic


def expert_metrics(seeds, env_config=None) -> dict:
    """Style metrics of the three scripted experts from ``seeds`` (their DiscreteMetaAction env)."""
    from irl_gym.highway.metrics import rollout_episodes, style_metrics
    from irl_gym.highway import make_highway_env
    from irl_gym.highway.experts import StyleExpert

    out = {}
    for style in STYLES:
        env = make_highway_env(env_config)
        out[style] = style_metrics(rollout_episodes(env, StyleExpert(style), seeds))
        env.close()
    return out


def make_agent(algo: str, env, seed: int):
    from stable_baselines3 import PPO, SAC

    if algo not in ("sac", "ppo"):
        raise ValueError(f"--algo must be 'sac' or 'ppo', got {algo!r}")
    if algo == "sac":
        return SAC("MlpPolicy", env, learning_starts=200, batch_size=128, train_freq=1, gradient_steps=1,
                   gamma=0.9, seed=seed, device="cpu", verbose=0)
    return PPO("MlpPolicy", env, n_steps=256, batch_size=64, gamma=0.9, seed=seed, device="cpu", verbose=0)


def run_style(style: str, args, experts: dict, work: pathlib.Path) -> dict:
    """Record, learn, train and evaluate one style; returns the table row."""
    from irl_gym.highway.cioc.dynamics import make_continuous_env
    from irl_gym.highway.cioc.features import SmoothHighwayFeatures
    from irl_gym.highway.cioc.learn import learn_cioc, record_cioc_demos
    from irl_gym.highway.comparison import nearest_expert
    from irl_gym.highway.metrics import rollout_episodes, style_metrics
    from irl_gym.rewards import load_reward
    from wrappers import LearnedReward

    t0 = time.perf_counter()
    demos = work / style
    record_cioc_demos(style, range(args.seed, args.seed + args.demos), demos, config=args.env_config)
    path = learn_cioc(demos, "linear", out=work / f"{style}_reward.npz", style=style)
    reward = load_reward(path)
    t_learn = time.perf_counter() - t0

    agent_config = {**(args.env_config or {}), "policy_frequency": args.policy_frequency}
    env = LearnedReward(make_continuous_env(agent_config), reward, features=SmoothHighwayFeatures())
    env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    train_env = env
    if args.normalize_reward:
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        train_env = VecNormalize(DummyVecEnv([lambda: env]), norm_obs=False, norm_reward=True, gamma=0.9)
        train_env.seed(args.seed)
    agent = make_agent(args.algo, train_env, args.seed)
    t1 = time.perf_counter()
    agent.learn(total_timesteps=args.steps)
    t_train = time.perf_counter() - t1
    env.close()

    eval_env = LearnedReward(make_continuous_env(agent_config), reward, features=SmoothHighwayFeatures())
    episodes = rollout_episodes(eval_env, agent, args.eval_seeds)
    learned_return = float(np.mean([ep.rewards.sum() for ep in episodes]))
    eval_env.close()
    metrics = style_metrics(episodes)
    nearest, dist = nearest_expert(metrics, experts)
    return {
        "style": style, "nearest": nearest, "distances": dist, "collision_rate": metrics.mean["collision_rate"],
        "speed_kph": metrics.mean["speed_kph"], "mean_headway_s": metrics.mean["mean_headway_s"],
        "lane_changes_per_min": metrics.mean["lane_changes_per_min"],
        "expert": {k: experts[style].mean[k] for k in ("collision_rate", "speed_kph", "mean_headway_s", "lane_changes_per_min")},
        "learned_return": learned_return, "learn_s": t_learn, "train_s": t_train, "steps": args.steps, "algo": args.algo,
        "policy_frequency": args.policy_frequency, "normalize_reward": args.normalize_reward,
        "metrics": dict(metrics.mean), "expert_metrics": {s: dict(m.mean) for s, m in experts.items()},
    }


def print_table(rows: list[dict]) -> None:
    head = ("style", "nearest", *(f"d({s})" for s in STYLES), "collisions", "speed km/h (expert)", "headway s (expert)",
            "lane ch./min (expert)", "train s")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        e = r["expert"]
        cells = (r["style"], r["nearest"], *(f"{r['distances'][s]:.2f}" for s in STYLES), f"{r['collision_rate']:.2f} ({e['collision_rate']:.2f})",
                 f"{r['speed_kph']:.1f} ({e['speed_kph']:.1f})", f"{r['mean_headway_s']:.2f} ({e['mean_headway_s']:.2f})",
                 f"{r['lane_changes_per_min']:.1f} ({e['lane_changes_per_min']:.1f})", f"{r['train_s']:.0f}")
        print("| " + " | ".join(cells) + " |")


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--style", choices=STYLES, action="append", help="style(s) to run (repeatable; default: all three)")
    p.add_argument("--algo", choices=("sac", "ppo"), default="sac")
    p.add_argument("--steps", type=int, default=3000, help="SB3 training steps (policy steps)")
    p.add_argument("--policy-frequency", type=int, default=5, help="agent decisions per second (5: the demos' sub-step; 1: highway-fast's)")
    p.add_argument("--normalize-reward", action=argparse.BooleanOptionalAction, default=True, help="VecNormalize the learned reward for training")
    p.add_argument("--demos", type=int, default=4, help="expert scenes recorded per style (seeds seed..seed+demos-1)")
    p.add_argument("--seed", type=int, default=0, help="seeds the demos, the agent and its env")
    p.add_argument("--eval-seeds", type=int, nargs="+", default=[100, 101, 102, 103, 104, 105], help="held-out evaluation seeds")
    p.add_argument("--env-config", type=json.loads, default=None, help="highway-env overrides (JSON), demos and agent alike")
    p.add_argument("--json", type=pathlib.Path, default=None, help="also write the rows here (JSON)")
    args = p.parse_args(argv)
    if args.steps < 1 or args.demos < 1 or args.policy_frequency < 1:
        p.error(f"--steps, --demos and --policy-frequency must be >= 1, got {args.steps}, {args.demos}, {args.policy_frequency}")
    if args.env_config is not None and not isinstance(args.env_config, dict):
        p.error(f"--env-config must be a JSON object, got {args.env_config!r}")
    torch.set_num_threads(1)
    experts = expert_metrics(args.eval_seeds, args.env_config)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for style in args.style or STYLES:
            rows.append(run_style(style, args, experts, pathlib.Path(tmp)))
            print(f"{style}: done ({rows[-1]['learn_s']:.0f} s demos+CIOC, {rows[-1]['train_s']:.0f} s {args.algo} x {args.steps} steps)", flush=True)
    print_table(rows)
    if args.json is not None:
        write_json_atomic(args.json, rows, indent=1)
    return rows


if __name__ == "__main__":
    main()
