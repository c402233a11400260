"""Benchmark: learned rewards on Gymnasium's classic envs, re-optimised by SB3, against BC and SB3 on the true reward.

usage: python scripts/bench_any_env.py [--envs CartPole-v1 MountainCar-v0 Pendulum-v1 FrozenLake-v1 LunarLander-v3]
                                       [--demos 20] [--seeds 3] [--episodes 20] [--out runs/bench-any-env]
                                       [--steps N] [--learn JSON] [--rows maxent mmp bc true]

Per env: scripted experts where a short rule solves the env (CartPole, MountainCar, Pendulum; FrozenLake 8x8
slippery: the optimal policy of its exact model; LunarLander: Gymnasium's heuristic lander)
record ``--demos`` demonstrations (seeds 0..), written to ``OUT/ENV/demos`` and never committed. Then:

- MaxEnt and MMP (``irl_gym.trajectory.learn``; the exact tabular solvers for FrozenLake, shaped with the
  reward's own optimal value at the agent's discount) learn a reward,
  (16 proposals per demo; an env's ``rounds`` of policy in the loop and other ``learn`` options in ``SETTINGS``),
- an SB3 agent trains on it (``irl_gym.sb3.train_on_reward``; the per-env algorithm and steps of ``SETTINGS``),
- BC clones the demos, and the same SB3 agent trains on the env's true reward for the same steps,

and each is evaluated on 20 held-out episodes (seeds 1000..; FrozenLake: 300, a success rate) on the env's own
reward, for ``--seeds`` SB3 (and BC)
seeds. The table gives the normalised return ``(agent - random) / (expert - random)``, mean and range over the
seeds, and the wall time of learn + one SB3 training per env. Each env's result is written to
``OUT/ENV/result.json`` when it finishes (each learned reward to ``OUT/ENV/reward-ALGO.npz``, the trajectory
learners' reports to ``learn-ALGO.json``); a rerun with the same settings reuses it (resume after an interruption).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys
import time

import numpy as np

from irl_gym import demos as demos_mod
from irl_gym.atomic import write_json_atomic
from irl_gym.bc import BCConfig, train_bc
from irl_gym.envs.experts import cartpole, frozenlake_8x8, lunarlander, mountaincar, pendulum
from irl_gym.envspec import env_config, make_env
from irl_gym.features import ObservationActionFeatures
from irl_gym.recording import record_demos
from irl_gym.sb3 import SB3Config, evaluate, train_on_reward
from irl_gym.tabular.env_learn import learn_tabular
from irl_gym.trajectory.learn import LearnConfig, learn

LUNAR_PPO = {"n_steps": 1024, "batch_size": 64, "gae_lambda": 0.98, "gamma": 0.999, "n_epochs": 4, "ent_coef": 0.01}
"""rl-baselines3-zoo's PPO for LunarLander (with 16 envs)."""

SETTINGS = {
    "CartPole-v1": {"algo": "ppo", "steps": 60_000},
    "MountainCar-v0": {"algo": "dqn", "steps": 100_000, "rounds": 1, "policy_steps": 30_000,
                       "hyper": {"learning_rate": 4e-3, "batch_size": 128, "buffer_size": 10_000, "learning_starts": 1000,
                                 "gamma": 0.98, "target_update_interval": 600, "train_freq": 16, "gradient_steps": 8,
                                 "exploration_fraction": 0.2, "exploration_final_eps": 0.07}},
    "Pendulum-v1": {"algo": "sac", "steps": 20_000, "rounds": 1, "policy_steps": 20_000},
    "FrozenLake-v1": {"algo": "dqn", "steps": 50_000, "kwargs": {"map_name": "8x8", "is_slippery": True}, "tabular": True,
                      "shaping": True, "episodes": 300,
                      "hyper": {"learning_rate": 1e-3, "buffer_size": 50_000, "learning_starts": 1000, "exploration_fraction": 0.3,
                                "exploration_final_eps": 0.05, "target_update_interval": 1000, "train_freq": 4, "gamma": 0.99}},
    "LunarLander-v3": {"algo": "ppo", "steps": 1_000_000, "n_envs": 16, "hyper": LUNAR_PPO, "rounds": 4,
                       "policy_steps": 300_000,  # a state-only reward, corrected by four rounds of the zoo's PPO
                       "learn": {"features": {"actions": False}, "policy_hyperparameters": LUNAR_PPO, "policy_n_envs": 16}},
}


def expert_for(env_id: str, cfg: dict, out: pathlib.Path):
    if env_id == "CartPole-v1":
        return cartpole
    if env_id == "MountainCar-v0":
        return mountaincar
    if env_id == "Pendulum-v1":
        return pendulum
    if env_id == "FrozenLake-v1":
        return frozenlake_8x8  # SETTINGS: the 8x8 slippery map
    if env_id == "LunarLander-v3":
        return lunarlander  # Gymnasium's heuristic lander
    raise ValueError(f"no expert for {env_id}")


def norm(x, rnd, exp):
    return (x - rnd) / (exp - rnd) if exp != rnd else float("nan")


ROWS = ("maxent", "mmp", "bc", "true")


def effective_settings(env_id: str, args) -> dict:
    """``SETTINGS[env_id]`` with the command line's ``--steps`` and ``--learn`` over it."""
    cfg = json.loads(json.dumps(SETTINGS[env_id]))
    if args.steps is not None:
        cfg["steps"] = args.steps
    if args.learn:
        cfg["learn"] = cfg.get("learn", {}) | args.learn
    return cfg


def learn_options(cfg: dict, d) -> dict:
    """The env's ``learn`` options for :class:`LearnConfig`; ``"features"`` without a ``"kind"`` is keyword arguments of
    the default map (``ObservationActionFeatures`` with squares and the absorbing indicator), e.g. ``{"actions": false}``."""
    opts = dict(cfg.get("learn", {}))
    opts.setdefault("rounds", cfg.get("rounds", 0))
    opts.setdefault("policy_steps", cfg.get("policy_steps", 20_000))
    feats = opts.get("features")
    if isinstance(feats, dict) and "kind" not in feats:
        opts["features"] = ObservationActionFeatures.default(d.observation_space, d.action_space, **feats).config()
    return opts


def run_env(env_id: str, cfg: dict, args, out: pathlib.Path) -> dict:
    episodes = cfg.get("episodes", args.episodes)  # FrozenLake: a success rate needs more than 20 episodes
    ecfg = env_config(env_id, cfg.get("kwargs"))
    expert = expert_for(env_id, cfg, out)
    ds = out / "demos"
    shutil.rmtree(ds, ignore_errors=True)
    path = record_demos(env_id, _Spec(expert), episodes=args.demos, seed=0, out=ds, env_kwargs=ecfg["kwargs"])
    d = demos_mod.load(path)
    space = make_env(ecfg).action_space
    space.seed(0)
    ev = {"expert": evaluate(expert, ecfg, episodes=episodes, seed=1000)["env_return"]["mean"],
          "random": evaluate(lambda o: space.sample(), ecfg, episodes=episodes, seed=1000)["env_return"]["mean"]}
    seeds = list(range(args.seeds))
    rows, times = {}, {}

    def sb3(seed):
        return SB3Config(algo=cfg["algo"], steps=cfg["steps"], hyperparameters=cfg.get("hyper"), seed=seed, n_envs=cfg.get("n_envs", 1))

    def trained(reward, name, t_learn):
        per_seed = []
        for s in seeds:
            t0 = time.perf_counter()
            model = train_on_reward(reward, ecfg, sb3(s))
            model.save(out / f"agent-{name.replace(' ', '-')}-seed{s}.zip")  # to look into what it learned
            times.setdefault(name, []).append(t_learn + time.perf_counter() - t0)
            per_seed.append(evaluate(model, ecfg, episodes=episodes, seed=1000)["env_return"]["mean"])
            print(f"   {name} seed {s}: {per_seed[-1]:.1f}", flush=True)
        rows[name] = per_seed

    for algo in [a for a in ("maxent", "mmp") if a in args.rows]:
        t0 = time.perf_counter()
        if cfg.get("tabular"):
            gamma = (cfg.get("hyper") or {}).get("gamma", 0.99)  # shaped for the agent's own discount
            reward, _ = learn_tabular(d, make_env(ecfg), algo=algo, shaping_gamma=gamma if cfg.get("shaping") else None)
        else:
            opts = {"candidates": 16, "policy_algo": cfg["algo"], "workers": args.workers, "cache_dir": str(out / "cache")}
            reward, report = learn(d, LearnConfig(algo=algo, **(opts | learn_options(cfg, d))))
            write_json_atomic(out / f"learn-{algo}.json", json.loads(report.to_json()))
        reward.save(out / f"reward-{algo}.npz")  # to look into what the agent was trained on
        trained(reward, algo, time.perf_counter() - t0)
    if "bc" in args.rows:
        rows["bc"] = []
        for s in seeds:
            t0 = time.perf_counter()
            rows["bc"].append(evaluate(train_bc(d, BCConfig(seed=s)), ecfg, episodes=episodes, seed=1000)["env_return"]["mean"])
            times.setdefault("bc", []).append(time.perf_counter() - t0)
    if "true" in args.rows:
        trained(None, "true reward", 0.0)
    normalised = {k: [norm(v, ev["random"], ev["expert"]) for v in vs] for k, vs in rows.items()}
    return {"env": env_id, "algo": cfg["algo"], "steps": cfg["steps"], "rounds": learn_options(cfg, d)["rounds"], "demos": args.demos,
            "seeds": seeds, "episodes": episodes, "expert": ev["expert"], "random": ev["random"], "returns": rows,
            "normalised": normalised, "normalised_mean": {k: float(np.mean(v)) for k, v in normalised.items()},
            "wall_s": {k: float(np.mean(v)) for k, v in times.items()}}


class _Spec:
    """A plain ``obs -> action`` function as :func:`irl_gym.recording.record_demos`' policy object."""

    def __init__(self, fn):
        self.fn = fn

    def __call__(self, obs, env=None):
        return self.fn(obs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=list(SETTINGS))
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=3, help="SB3 (and BC) seeds per row: the table gives the mean and range")
    ap.add_argument("--episodes", type=int, default=20, help="held-out episodes per evaluation (seeds 1000..)")
    ap.add_argument("--workers", type=int, default=2, help="rollout worker processes of the learner")
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/bench-any-env"))
    ap.add_argument("--steps", type=int, default=None, help="SB3 steps of every row (default: the env's SETTINGS)")
    ap.add_argument("--learn", type=json.loads, default=None,
                    help='LearnConfig options over the env\'s SETTINGS, a JSON object, e.g. \'{"rounds": 1, "policy_steps": 200000}\' '
                         'or \'{"features": {"actions": false}}\' (keyword arguments of the default feature map)')
    ap.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS), help="which rows to measure (default: all)")
    args = ap.parse_args(argv)
    if args.learn is not None and not isinstance(args.learn, dict):
        ap.error(f"--learn must be a JSON object, got {args.learn!r}")
    if args.steps is not None and args.steps < 1:
        ap.error(f"--steps must be >= 1, got {args.steps}")
    results = []
    for env_id in args.envs:
        if env_id not in SETTINGS:
            print(f"unknown env {env_id!r}; expected one of {list(SETTINGS)}", file=sys.stderr)
            return 2
        print(f"== {env_id}", flush=True)
        env_out = args.out / env_id.replace("/", "_")
        done = env_out / "result.json"
        cfg = effective_settings(env_id, args)
        settings = {"settings": cfg, "demos": args.demos, "seeds": args.seeds, "episodes": args.episodes} \
            | ({} if list(args.rows) == list(ROWS) else {"rows": sorted(args.rows)})
        if done.is_file() and json.loads(done.read_text()).get("run") == settings:
            print(f"   finished earlier with the same settings: {done}", flush=True)
            results.append(json.loads(done.read_text())["result"])
            continue
        results.append(run_env(env_id, cfg, args, env_out))
        write_json_atomic(done, {"run": settings, "result": results[-1]})
        print(json.dumps(results[-1]), flush=True)
    print(f"\nnormalised return (agent - random) / (expert - random), mean [min, max] over {args.seeds} SB3/BC seeds;"
          f" wall time: learn + one SB3 training")
    print("| env | SB3 | steps | MaxEnt | MMP | BC | SB3 on the true reward | MaxEnt learn + train | MMP learn + train |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        n, w = r["normalised"], r["wall_s"]
        cell = lambda k: f"{np.mean(n[k]):.2f} [{min(n[k]):.2f}, {max(n[k]):.2f}]" if k in n else "—"
        wall = lambda k: f"{w[k]:.0f} s" if k in w else "—"
        print(f"| {r['env']} | {r['algo'].upper()} | {r['steps']:,} | {cell('maxent')} | {cell('mmp')} | {cell('bc')} | "
              f"{cell('true reward')} | {wall('maxent')} | {wall('mmp')} |")
    write_json_atomic(args.out / "results.json", results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
