"""Shared settings of the irl-gym vs imitation 1.0.1 imitation-learning benchmark (BC, DAgger, GAIL, AIRL, SQIL,
preference comparisons on CartPole-v1, MountainCar-v0 and Pendulum-v1).

Plain Python (no numpy, no irl_gym): irl-gym's venv and imitation's venv both load this file by path, so the two
sides train on the same demonstrations, with the same budgets and hyperparameters, and are evaluated alike.

Papers: BC (Pomerleau 1991), DAgger (Ross et al. 2011, arXiv:1011.0686), GAIL (Ho & Ermon 2016,
arXiv:1606.03476), AIRL (Fu et al. 2018, arXiv:1710.11248), SQIL (Reddy et al. 2020, arXiv:1905.11108), deep RL from
preferences (Christiano et al. 2017, arXiv:1706.03741). imitation: Gleave et al. 2022, arXiv:2211.11972.

Where the numbers come from (``SOURCES`` repeats this per key):

- BC (and DAgger's BC): imitation's ``scripts/ingredients/bc.py`` defaults (batch 32, Adam lr 4e-4,
  l2_weight 3e-5, ent_weight 1e-3 from ``BC.__init__``, the ``FeedForward32Policy`` [32, 32] net) and
  ``l2_weight=0`` on MountainCar from its ``mountain_car`` named config. Ours: 20_000 batches (128 epochs of
  CartPole's 5000 demo steps) instead of ``scripts/train_imitation.py``'s 50_000, which take ~4 min on this CPU.
- DAgger: 4 BC epochs per round (``DAggerTrainer.DEFAULT_N_EPOCHS``), rounds of at least 500 env steps
  (``SimpleDAggerTrainer.train``'s default). Ours, for the 5000-step budget: 1 episode minimum per round (imitation:
  3, which with 500-step CartPole episodes leaves 3 or 4 rounds) and beta ramped from 1 to 0 over 5 rounds
  (imitation: ``LinearBetaSchedule(15)``, which would keep beta >= 0.8 for the whole budget).
- GAIL / AIRL with PPO: ``docs/algorithms/gail.rst`` and ``airl.rst`` (PPO batch 64, lr 4e-4 / 5e-4, gamma 0.95,
  5 epochs, AIRL clip 0.1 and vf_coef 0.1; demo_batch_size 1024 / 2048, generator buffer 512, 8 / 16 discriminator
  updates per round; reward nets ``BasicRewardNet`` / ``BasicShapedRewardNet`` with ``RunningNorm`` inputs; 8 envs).
  Ours: ``n_steps=256`` per env (2048 per round, ``scripts/ingredients/rl.py``'s batch) instead of SB3's 2048 per env
  (16_384 per round: 6 rounds in 100_000 steps), and ``demo_batch_size`` capped below the demo count where the
  demos are shorter (MountainCar's 10 episodes hold ~1200 steps, Pendulum's 2000).
- SQIL: DQN hyperparameters from rl-baselines3-zoo ``hyperparams/dqn.yml`` (CartPole-v1, MountainCar-v0; imitation's
  docs use SB3's defaults for 1e6 steps) with SB3's default [64, 64] Q-net instead of the zoo's [256, 256] (CPU
  time); SAC for Pendulum from the zoo's ``sac.yml`` (lr 1e-3).
- Preference comparisons: ``docs/tutorials/5_train_preference_comparisons.ipynb`` (PPO with [32, 32] nets and
  ``RunningNorm`` features, lr 2e-3, gamma 0.97, clip 0.1, 10 epochs, ent 0.01; reward epochs 3, initial epoch
  multiplier 4, exploration 0.05, 200 comparisons, 5 iterations, hyperbolic schedule) with 50-step fragments (theirs
  100) and our budgets. Pendulum: SAC agent.
- Pendulum uses SAC (zoo settings, [64, 64] nets) as generator / agent for GAIL, AIRL, SQIL and preferences: 10_000
  steps (the zoo trains 20_000), since SAC is slow on CPU (~12 ms per update here with [64, 64], ~30 with
  [256, 256]). GAIL/AIRL with SAC need ``gen_train_timesteps`` (imitation's default for off-policy generators is
  ``n_envs`` steps per round, one step): 1000 steps per round.

Caveat: CartPole-v1 (+1 per step) and MountainCar-v0 (-1 per step) give every fixed-length fragment the same
return, so synthetic preferences there are coin flips on both sides (reward-model accuracy ~0.5); only Pendulum's
preference cells measure preference learning.

Keys shared by both sides (names are ours; each side maps them onto its own API):

- ``demos``: number of expert episodes (reset seeds ``demo_seed .. demo_seed + demos - 1``), recorded with the
  scripted expert ``irl_gym.envs.experts:<expert>``.
- ``eval``: ``episodes`` on reset seeds ``seed .. seed + episodes - 1``, ``deterministic`` actions, env return.
- ``bc``: ``net_arch``, ``batch_size``, ``lr`` (Adam), ``l2_weight`` (0.5 * sum of squared weights, times this),
  ``ent_weight`` (entropy bonus), ``n_batches`` (gradient steps).
- ``dagger``: ``expert_steps`` (total env steps), each round collects whole episodes until both ``round_min_steps``
  and ``round_min_episodes`` are reached, with expert-action probability beta = max(0, 1 - round /
  ``beta_rampdown_rounds``) per step (``round`` from 0), the expert's label recorded every step; then
  ``bc_epochs_per_round`` passes of BC over all data so far; ``use_demos``: seed the data with the demos.
- ``gail`` / ``airl``: ``gen`` ("ppo" or "sac") with its kwargs, ``steps`` (env steps of the generator),
  ``n_envs``, ``gen_train_timesteps`` (steps per round; ppo: ``n_envs * n_steps``), ``demo_batch_size`` expert and
  as many generator samples per discriminator step, ``gen_replay_buffer_capacity`` (the latest generator
  transitions kept), ``n_disc_updates_per_round``, ``disc_lr`` (Adam), ``reward_net``; AIRL: ``retrain_steps`` of a
  fresh agent of the same kind on the learned (unshaped) reward, its reward normalised if
  ``retrain_normalize_reward``.
- ``sqil``: ``algo`` ("dqn" or "sac"), ``steps``, the algorithm's kwargs (SB3 names).
- ``preferences``: ``steps`` (agent training steps; sampling fragments adds env steps), ``comparisons``,
  ``fragment_length``, ``iterations``, ``initial_comparison_frac``, ``initial_epoch_multiplier``, ``reward_epochs``,
  ``reward_batch_size``, ``reward_lr``, ``exploration_frac``, ``query_schedule``, ``agent`` with its kwargs.

``variable_horizon``: the env ends episodes early (imitation's ``allow_variable_horizon`` must be True).
"""

from __future__ import annotations

import copy

ENVS = ("CartPole-v1", "MountainCar-v0", "Pendulum-v1")
ALGOS = ("bc", "dagger", "gail", "airl", "sqil", "preferences")
SEEDS = (0, 1, 2)
DEMOS = {"episodes": 10, "seed": 0}
EVAL = {"episodes": 10, "seed": 100, "deterministic": True}

_BC = {"net_arch": [32, 32], "batch_size": 32, "lr": 4e-4, "l2_weight": 3e-5, "ent_weight": 1e-3, "n_batches": 20_000}
_DAGGER = {"expert_steps": 5000, "round_min_steps": 500, "round_min_episodes": 1, "beta_rampdown_rounds": 5,
           "bc_epochs_per_round": 4, "use_demos": False}
_GAIL_PPO = {"n_steps": 256, "batch_size": 64, "n_epochs": 5, "learning_rate": 4e-4, "gamma": 0.95, "ent_coef": 0.0,
             "net_arch": [64, 64]}
_AIRL_PPO = {"n_steps": 256, "batch_size": 64, "n_epochs": 5, "learning_rate": 5e-4, "gamma": 0.95, "ent_coef": 0.0,
             "clip_range": 0.1, "vf_coef": 0.1, "net_arch": [64, 64]}
_GAIL_NET = {"kind": "basic", "hid_sizes": [32, 32], "normalize_input": True}
_AIRL_NET = {"kind": "shaped", "reward_hid_sizes": [32], "potential_hid_sizes": [32, 32], "discount_factor": 0.99,
             "normalize_input": True}
# SB3 SAC defaults written out (so the other side needs no SB3 version's defaults), lr from the zoo's Pendulum-v1,
# [64, 64] nets instead of SB3's [256, 256] (3x cheaper on CPU; 10_000 steps still reach about -165 on the true
# reward, seed 0).
_SAC = {"learning_rate": 1e-3, "buffer_size": 1_000_000, "learning_starts": 100, "batch_size": 256, "tau": 0.005,
        "gamma": 0.99, "train_freq": 1, "gradient_steps": 1, "ent_coef": "auto", "net_arch": [64, 64]}
_SAC_STEPS = 10_000
_PREF = {"steps": 100_000, "comparisons": 200, "fragment_length": 50, "iterations": 5, "initial_comparison_frac": 0.1,
         "initial_epoch_multiplier": 4, "reward_epochs": 3, "reward_batch_size": 32, "reward_lr": 1e-3,
         "exploration_frac": 0.05, "query_schedule": "hyperbolic", "transition_oversampling": 1,
         "gatherer": {"temperature": 1.0, "discount_factor": 1.0, "sample": True},
         "reward_net": {"kind": "basic", "hid_sizes": [32, 32], "normalize_input": True},
         "agent": "ppo", "n_envs": 8,
         "ppo": {"n_steps": 256, "batch_size": 64, "n_epochs": 10, "learning_rate": 2e-3, "gamma": 0.97,
                 "gae_lambda": 0.95, "clip_range": 0.1, "ent_coef": 0.01, "net_arch": [32, 32],
                 "normalize_obs": True}}


def _ppo_adversarial(ppo: dict, net: dict, demo_batch_size: int, n_disc: int) -> dict:
    return {"gen": "ppo", "steps": 100_000, "n_envs": 8, "gen_train_timesteps": 8 * ppo["n_steps"], "ppo": dict(ppo),
            "reward_net": dict(net), "demo_batch_size": demo_batch_size, "gen_replay_buffer_capacity": 512,
            "n_disc_updates_per_round": n_disc, "disc_lr": 1e-3}


def _sac_adversarial(net: dict, n_disc: int) -> dict:
    return {"gen": "sac", "steps": _SAC_STEPS, "n_envs": 1, "gen_train_timesteps": 1000, "sac": dict(_SAC),
            "reward_net": dict(net), "demo_batch_size": 1024, "gen_replay_buffer_capacity": 1000,
            "n_disc_updates_per_round": n_disc, "disc_lr": 1e-3}


SETTINGS: dict[str, dict] = {
    "CartPole-v1": {
        "expert": "cartpole", "demos": DEMOS["episodes"], "demo_seed": DEMOS["seed"], "eval": dict(EVAL),
        "variable_horizon": True,
        "bc": dict(_BC),
        "dagger": {**_DAGGER, "bc": dict(_BC)},
        "gail": _ppo_adversarial(_GAIL_PPO, _GAIL_NET, 1024, 8),
        "airl": {**_ppo_adversarial(_AIRL_PPO, _AIRL_NET, 2048, 16), "retrain_steps": 100_000,
                 "retrain_normalize_reward": True},
        "sqil": {"algo": "dqn", "steps": 50_000, "n_envs": 1,
                 "dqn": {"learning_rate": 2.3e-3, "batch_size": 64, "buffer_size": 100_000, "learning_starts": 1000,
                         "gamma": 0.99, "target_update_interval": 10, "train_freq": 256, "gradient_steps": 128,
                         "exploration_fraction": 0.16, "exploration_initial_eps": 1.0,
                         "exploration_final_eps": 0.04, "tau": 1.0, "max_grad_norm": 10.0, "net_arch": [64, 64]}},
        "preferences": copy.deepcopy(_PREF),
    },
    "MountainCar-v0": {
        "expert": "mountaincar", "demos": DEMOS["episodes"], "demo_seed": DEMOS["seed"], "eval": dict(EVAL),
        "variable_horizon": True,
        "bc": {**_BC, "l2_weight": 0.0},
        "dagger": {**_DAGGER, "bc": {**_BC, "l2_weight": 0.0}},
        "gail": _ppo_adversarial(_GAIL_PPO, _GAIL_NET, 1024, 8),
        "airl": {**_ppo_adversarial(_AIRL_PPO, _AIRL_NET, 1024, 16), "retrain_steps": 100_000,
                 "retrain_normalize_reward": True},
        "sqil": {"algo": "dqn", "steps": 50_000, "n_envs": 1,
                 "dqn": {"learning_rate": 4e-3, "batch_size": 128, "buffer_size": 10_000, "learning_starts": 1000,
                         "gamma": 0.98, "target_update_interval": 600, "train_freq": 16, "gradient_steps": 8,
                         "exploration_fraction": 0.2, "exploration_initial_eps": 1.0,
                         "exploration_final_eps": 0.07, "tau": 1.0, "max_grad_norm": 10.0, "net_arch": [64, 64]}},
        "preferences": copy.deepcopy(_PREF),
    },
    "Pendulum-v1": {
        "expert": "pendulum", "demos": DEMOS["episodes"], "demo_seed": DEMOS["seed"], "eval": dict(EVAL),
        "variable_horizon": False,
        "bc": dict(_BC),
        "dagger": {**_DAGGER, "bc": dict(_BC)},
        "gail": _sac_adversarial(_GAIL_NET, 8),
        "airl": {**_sac_adversarial(_AIRL_NET, 16), "retrain_steps": _SAC_STEPS,
                 "retrain_normalize_reward": True},
        "sqil": {"algo": "sac", "steps": _SAC_STEPS, "n_envs": 1, "sac": dict(_SAC)},
        "preferences": {**copy.deepcopy(_PREF), "steps": _SAC_STEPS, "agent": "sac", "n_envs": 1, "ppo": None,
                        "sac": dict(_SAC)},
    },
}

# Where each value comes from: "imitation-docs", "imitation-scripts" (its sacred configs / class defaults),
# "rl-zoo" (rl-baselines3-zoo tuned hyperparameters), "benchmark" (our budget or a deliberate change).
SOURCES = {
    "bc": "imitation-scripts (ingredients/bc.py; MountainCar l2 0); benchmark (20_000 batches, theirs 50_000)",
    "dagger": "imitation-scripts (4 BC epochs/round, 500-step rounds); benchmark (5000 steps, 1 episode/round, "
              "beta over 5 rounds)",
    "gail": "imitation-docs (gail.rst); benchmark (100_000 / 10_000 steps, n_steps 256, SAC on Pendulum with "
            "1000-step rounds)",
    "airl": "imitation-docs (airl.rst); benchmark (budgets, n_steps 256, demo_batch_size <= demo count, retraining)",
    "sqil": "rl-zoo (dqn.yml CartPole-v1 / MountainCar-v0, sac.yml Pendulum-v1); benchmark (50_000 / 10_000 steps, "
            "[64, 64] nets)",
    "preferences": "imitation-docs (tutorial 5); benchmark (50-step fragments, 100_000 / 10_000 steps, SAC on "
                   "Pendulum)",
}

# --quick: the same settings with budgets cut to a few thousand steps (smoke runs, not measurements).
QUICK = {
    "bc": {"n_batches": 500},
    "dagger": {"expert_steps": 1000},
    "gail": {"ppo": {"steps": 4096}, "sac": {"steps": 2000}},
    "airl": {"ppo": {"steps": 4096, "retrain_steps": 4096}, "sac": {"steps": 2000, "retrain_steps": 2000}},
    "sqil": {"dqn": {"steps": 3000}, "sac": {"steps": 1000}},
    "preferences": {"ppo": {"steps": 4096, "comparisons": 20, "fragment_length": 20, "iterations": 2},
                    "sac": {"steps": 2000, "comparisons": 20, "fragment_length": 20, "iterations": 2}},
}


def settings_for(env_id: str, algo: str | None = None, *, quick: bool = False) -> dict:
    """A deep copy of ``SETTINGS[env_id]`` (or of its ``algo`` entry), with ``QUICK``'s budgets if ``quick``.

    Raises:
        ValueError: an unknown env id or algorithm.
    """
    if env_id not in SETTINGS:
        raise ValueError(f"env_id: expected one of {sorted(SETTINGS)}, got {env_id!r}")
    if algo is not None and algo not in ALGOS:
        raise ValueError(f"algo: expected one of {list(ALGOS)}, got {algo!r}")
    s = copy.deepcopy(SETTINGS[env_id])
    if quick:
        for name, over in QUICK.items():
            cfg = s[name]
            kind = cfg.get("gen") or cfg.get("algo") or cfg.get("agent")
            cfg.update(copy.deepcopy(over.get(kind, over) if kind else over))
    return s if algo is None else s[algo]
