"""Does an agent under-optimise a learned reward, or does the reward prefer what the agent does?

    python scripts/learned_return.py REWARD.npz AGENT [AGENT ...] [--episodes 10] [--seed 100] [--env-config JSON]

Each AGENT (an agent directory or ``expert:STYLE``) drives the held-out seeds ``seed, seed+1, ...``; the
table gives its return under the learned reward (the undiscounted sum of ``r(phi_t)`` over the steps it
drove: the objective the trajectory-level IRL learners fit), per step, and its crashes. If the expert the
reward was learned from scores highest, the reward ranks it first and an RL agent below it is short of the
reward's optimum (an optimisation shortfall), not misled by the reward.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from irl_gym.highway.agents import open_agent
from irl_gym.highway.metrics import rollout_episodes
from irl_gym.features import make_feature_map
from irl_gym.rewards import load_reward


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("reward")
    ap.add_argument("agents", nargs="+")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--env-config", default=None, help="highway-env overrides (JSON object)")
    a = ap.parse_args()
    reward = load_reward(a.reward)
    if reward.feature_map is None:
        raise SystemExit(f"{a.reward}: the reward names no feature map to compute its features with")
    cfg = json.loads(a.env_config) if a.env_config else None
    seeds = range(a.seed, a.seed + a.episodes)
    print(f"reward {a.reward}, seeds {a.seed}..{a.seed + a.episodes - 1}")
    print(f"| agent | learned return (mean ± sd) | per step | steps | crashes |\n|---|---:|---:|---:|---:|")
    for agent in a.agents:
        policy, env, _ = open_agent(agent, cfg)  # the observation the agent was trained on, checked
        eps = rollout_episodes(env, policy, seeds, features=make_feature_map(reward.feature_map))
        env.close()
        rets = np.array([float(np.sum(reward(e.features))) for e in eps])
        steps = np.array([len(e) for e in eps])
        crashes = sum(bool(e.terminated) for e in eps)
        print(f"| {agent} | {rets.mean():.2f} ± {rets.std():.2f} | {rets.sum() / steps.sum():.3f} | {steps.mean():.1f} | {crashes}/{len(eps)} |")


if __name__ == "__main__":
    main()
