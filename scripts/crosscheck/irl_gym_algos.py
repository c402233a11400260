"""irl-gym's side of the imitation benchmark: one (env, algo, seed) cell, trained with irl-gym's own learners on the
shared settings of ``imitation_settings.py``, evaluated on the shared evaluation seeds, written as JSON.

    python scripts/crosscheck/irl_gym_algos.py --demos DATASET_DIR --env ENV --algo ALGO --seed S --out RESULT.json [--quick]

The same command line and JSON as ``imitation_algos.py`` (imitation's side, in its own venv): ``{"toolkit":
"irl-gym", "env", "algo", "seed", "returns": [per evaluation episode], "retrain_returns" (AIRL: a fresh agent of the
generator's kind trained on the saved state-only reward), "wall_s" (training, not evaluation), "retrain_wall_s",
"settings", "config"}``. ``scripts/bench_imitation.py`` runs it once per cell.

Where a shared setting has no counterpart here it is said beside the mapping below (e.g. BC stops early on
held-out episodes instead of a fixed number of batches).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from dataclasses import asdict

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from imitation_settings import settings_for  # noqa: E402

from irl_gym import demos as demos_mod  # noqa: E402
from irl_gym.adversarial import AdversarialConfig, train_airl, train_gail  # noqa: E402
from irl_gym.atomic import write_json_atomic  # noqa: E402
from irl_gym.bc import BCConfig, train_bc  # noqa: E402
from irl_gym.bc.dagger import DAggerConfig, train_dagger  # noqa: E402
from irl_gym.preferences import PreferenceConfig, learn_preferences  # noqa: E402
from irl_gym.sb3 import SB3Config, evaluate, train_on_reward  # noqa: E402
from irl_gym.sqil import SQILConfig, train_sqil  # noqa: E402


def _split(kwargs: dict | None) -> tuple[dict, tuple[int, ...] | None]:
    """SB3 keyword arguments and the net_arch apart (the shared settings keep them together)."""
    kw = dict(kwargs or {})
    arch = kw.pop("net_arch", None)
    kw.pop("normalize_obs", None)  # imitation's RunningNorm features extractor: no counterpart here (see the docs)
    return kw, (tuple(arch) if arch is not None else None)


def bc_config(s: dict, seed: int) -> BCConfig:
    # n_batches, l2_weight and ent_weight have no counterpart: irl-gym's BC stops early on held-out episodes and uses
    # Adam's weight decay; the net, batch and learning rate are shared.
    return BCConfig(hidden=tuple(s["net_arch"]), batch_size=int(s["batch_size"]), lr=float(s["lr"]), seed=seed)


def adversarial_config(s: dict, seed: int, airl: bool) -> AdversarialConfig:
    gen = s["gen"]
    hyper, arch = _split(s[gen])
    net = s["reward_net"]
    kw = dict(steps=int(s["steps"]), algo=gen, n_envs=int(s["n_envs"]), seed=seed, demo_batch_size=int(s["demo_batch_size"]),
              n_disc_updates_per_round=int(s["n_disc_updates_per_round"]),
              gen_replay_buffer_capacity=int(s["gen_replay_buffer_capacity"]),
              gen_train_timesteps=int(s["gen_train_timesteps"]), disc_lr=float(s["disc_lr"]),
              hyperparameters=hyper, net_arch=arch)
    if airl:
        kw |= dict(hidden=tuple(net["reward_hid_sizes"]), potential_hidden=tuple(net["potential_hid_sizes"]),
                   gamma=float(net["discount_factor"]))
    else:
        kw |= dict(hidden=tuple(net["hid_sizes"]))
    return AdversarialConfig(**kw)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demos", type=pathlib.Path, required=True, help="the Minari dataset of the expert demos")
    p.add_argument("--env", required=True)
    p.add_argument("--algo", required=True, choices=["bc", "dagger", "gail", "airl", "sqil", "preferences"])
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--out", type=pathlib.Path, required=True)
    p.add_argument("--quick", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(1)
    s_all = settings_for(args.env, quick=args.quick)
    s = s_all[args.algo]
    ev = s_all["eval"]
    env_config = {"id": args.env, "kwargs": {}}
    d = demos_mod.load(args.demos)
    out: dict = {"toolkit": "irl-gym", "env": args.env, "algo": args.algo, "seed": args.seed, "settings": s}
    t0, c0 = time.perf_counter(), time.process_time()
    if args.algo == "bc":
        cfg = bc_config(s, args.seed)
        policy = train_bc(d, cfg)
    elif args.algo == "dagger":
        steps_per_round = int(s["round_min_steps"])
        # as imitation's DAgger: each round goes on training the same policy for bc_epochs_per_round epochs over all
        # data so far (irl-gym's default refits from scratch with early stopping, which costs more per round)
        bc = bc_config(s["bc"], args.seed)
        bc.max_epochs = int(s["bc_epochs_per_round"])
        cfg = DAggerConfig(rounds=max(0, int(s["expert_steps"]) // steps_per_round - 1), steps_per_round=steps_per_round,
                           beta_rampdown_rounds=int(s["beta_rampdown_rounds"]), bc=bc, seed=args.seed, warm_start=True)
        res = train_dagger(d if s.get("use_demos") else None, env_config, f"irl_gym.envs.experts:{s_all['expert']}", cfg)
        policy = res.policy
        out["history"] = res.history
    elif args.algo in ("gail", "airl"):
        cfg = adversarial_config(s, args.seed, args.algo == "airl")
        res = (train_airl if args.algo == "airl" else train_gail)(d, env_config, cfg)
        policy = res.policy
        out["history"] = res.history
    elif args.algo == "sqil":
        hyper, arch = _split(s[s["algo"]])
        cfg = SQILConfig(algo=s["algo"], steps=int(s["steps"]), seed=args.seed, hyperparameters=hyper, net_arch=arch)
        policy = train_sqil(d, env_config, cfg)
    else:
        agent = s["agent"]
        hyper, arch = _split(s[agent])
        cfg = PreferenceConfig(steps=int(s["steps"]), comparisons=int(s["comparisons"]), fragment_length=int(s["fragment_length"]),
                               iterations=int(s["iterations"]), initial_comparison_frac=float(s["initial_comparison_frac"]),
                               # reward_epochs, initial_epoch_multiplier: irl-gym's defaults (20, 10), not imitation's (3, 200):
                               # with those a refit on 200 pairs is about 20 optimiser steps (docs/algorithms/preferences.md)
                               reward_batch_size=int(s["reward_batch_size"]), reward_lr=float(s["reward_lr"]),
                               query_schedule=s["query_schedule"], transition_oversampling=float(s["transition_oversampling"]),
                               algo=agent, n_envs=int(s["n_envs"]), hyperparameters=hyper, net_arch=arch,
                               hidden=tuple(s["reward_net"]["hid_sizes"]), oracle_temperature=float(s["gatherer"]["temperature"]),
                               oracle_sample=bool(s["gatherer"]["sample"]), seed=args.seed)
        res = learn_preferences(d, env_config, cfg)
        policy = res.policy
        out["history"] = res.history
    out["wall_s"], out["cpu_s"] = time.perf_counter() - t0, time.process_time() - c0
    out["config"] = json.loads(json.dumps(asdict(cfg), default=str))
    out["returns"] = evaluate(policy, env_config, episodes=int(ev["episodes"]), seed=int(ev["seed"]))["env_return"]["per_episode"]
    if args.algo == "airl":
        gen = s["gen"]
        hyper, arch = _split(s[gen])
        rcfg = SB3Config(algo=gen, steps=int(s["retrain_steps"]), seed=args.seed, hyperparameters=hyper, n_envs=int(s["n_envs"]),
                         net_arch=arch or (64, 64), normalize_reward=bool(s["retrain_normalize_reward"]))
        t1, c1 = time.perf_counter(), time.process_time()
        fresh = train_on_reward(res.reward, env_config, rcfg)
        out["retrain_wall_s"], out["retrain_cpu_s"] = time.perf_counter() - t1, time.process_time() - c1
        out["retrain_returns"] = evaluate(fresh, env_config, episodes=int(ev["episodes"]), seed=int(ev["seed"]))["env_return"]["per_episode"]
    write_json_atomic(args.out, json.loads(json.dumps(out, default=str)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
