"""Time plain SB3 DQN / SAC (no imitation learner) with the imitation benchmark's SQIL settings, in whichever venv
runs it: ``scripts/bench_sb3_versions.py`` runs it in this venv and in imitation's (SB3 2.2) and prints the ratio,
which is the SB3 versions' own share of a SQIL wall-time gap.

    python scripts/crosscheck/sb3_plain.py --env CartPole-v1 [--steps 50000] [--seed 0]   # prints one JSON line
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from imitation_settings import settings_for  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", required=True)
    ap.add_argument("--steps", type=int, default=None, help="default: the SQIL setting's steps")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    import gymnasium as gym
    import stable_baselines3 as sb3
    import torch

    torch.set_num_threads(1)
    s = settings_for(args.env)["sqil"]
    algo = s["algo"]
    kw = dict(s[algo])
    net = kw.pop("net_arch", None)
    steps = args.steps or int(s["steps"])
    cls = {"dqn": sb3.DQN, "sac": sb3.SAC}[algo]
    model = cls("MlpPolicy", gym.make(args.env), seed=args.seed, verbose=0,
                policy_kwargs={"net_arch": list(net)} if net else None, **kw)
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(steps)
    print(json.dumps({"env": args.env, "algo": algo, "steps": steps, "sb3": sb3.__version__, "gymnasium": gym.__version__,
                      "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
