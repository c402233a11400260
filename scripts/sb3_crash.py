"""Issue #6 experiments: train one SB3 DQN agent (2 envs) on a learned highway reward and score it on
held-out seeds 100-119 (default traffic) against the three scripted experts.

usage: python scripts/sb3_crash.py STYLE ALGO LABEL STEPS ['{"TrainConfig field": value, ...}']

The rewards and demos are read from $IRL_GYM_WORK (default runs/flagship3/work: reward-STYLE-ALGO.npz,
demos-STYLE/); ``"demos": "own"`` stands for the style's demos. Agents go to runs/sb3_crash/STYLE-ALGO-LABEL-STEPS,
one JSON row per (style, algo, label, steps) is kept in runs/sb3_crash/results.jsonl (a rerun replaces its row;
expert metrics are cached in experts.json). The agents are trained as `irl-gym run` trains its own (2 envs,
periodic evaluations every steps/4, no checkpoints), so a run's work folder can take them as agent-STYLE-ALGO.
Example: python scripts/sb3_crash.py tailgating maxent huber 6000 '{"reward_scale": "huber"}'
"""
import fcntl
import json
import os
import pathlib
import sys
import time
from types import SimpleNamespace

from irl_gym.highway.agents import evaluate_agent
from irl_gym.highway.training import TrainConfig, train_agent
from irl_gym.highway.comparison import nearest_expert
from irl_gym.highway.bar import key_metric_error
from irl_gym.highway.experts import STYLES


def main():
    style, algo, label, steps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    extra = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}
    W = pathlib.Path(os.environ.get("IRL_GYM_WORK", "runs/flagship3/work"))
    root = pathlib.Path(os.environ.get("IRL_GYM_OUT", "runs/sb3_crash"))
    root.mkdir(parents=True, exist_ok=True)
    ef = root / "experts.json"
    if not ef.is_file():
        ef.write_text(json.dumps({s: evaluate_agent(f"expert:{s}", episodes=20, seed=100)["metrics"].mean for s in STYLES}))
    experts = json.loads(ef.read_text())
    out = root / f"{style}-{algo}-{label}-{steps}"
    if isinstance(extra.get("demos"), str) and extra["demos"] == "own":
        extra["demos"] = str(W / f"demos-{style}")
    t0 = time.perf_counter()
    train_agent(W / f"reward-{style}-{algo}.npz", out, TrainConfig(**({"steps": steps, "n_envs": 2, "eval_every": max(steps // 4, 1), "checkpoint_every": 0} | extra)), progress=False)
    train_s = time.perf_counter() - t0
    m = evaluate_agent(out, episodes=20, seed=100)["metrics"]
    near, dist = nearest_expert(m.mean, experts)
    row = dict(style=style, algo=algo, fix=label, steps=steps, extra=extra, nearest=near, correct=near == style,
               distances={k: round(v, 3) for k, v in dist.items()},
               key_err={k: round(v, 3) for k, v in key_metric_error(style, m, SimpleNamespace(mean=experts[style])).items()},
               collision_rate=m.mean["collision_rate"], speed_kph=round(m.mean["speed_kph"], 1),
               time_behind=round(m.mean["time_behind"], 3), lc_per_min=round(m.mean["lane_changes_per_min"], 2),
               clearance=round(m.mean["mean_clearance_m"], 2), train_s=round(train_s), cmd=" ".join(sys.argv))
    print(json.dumps(row))
    res = root / "results.jsonl"  # one row per (style, algo, label, steps): a rerun replaces its row
    key = lambda r: (r["style"], r["algo"], r["fix"], r["steps"])  # noqa: E731
    with open(root / ".results.lock", "w") as lock:  # runs two at a time finish together: one writer at a time
        fcntl.flock(lock, fcntl.LOCK_EX)
        rows = [json.loads(x) for x in res.read_text().splitlines() if x.strip()] if res.is_file() else []
        rows = [r for r in rows if key(r) != key(row)] + [row]
        tmp = res.with_suffix(f".jsonl.{os.getpid()}.tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
        tmp.replace(res)


if __name__ == '__main__':
    main()
