"""imitation 1.0.1's side of the imitation-learning benchmark: train one (env, algorithm, seed) cell, evaluate it.

Runs inside imitation's venv (``/tmp/imitation-venv``: gymnasium 0.29, SB3 2.2.1), not irl-gym's. It reads expert
demonstrations from the npz written by ``demos_npz.export_npz`` (format in that module's docstring: ``obs_{i}``
``(T+1, ...)``, ``acts_{i}``, ``rews_{i}``, ``terminated_{i}``, ``truncated_{i}``, ``seed_{i}``, ``n_episodes``),
builds imitation ``TrajectoryWithRew``s (``terminal`` = the episode's ``terminated``), trains imitation's algorithm
with the shared settings of ``imitation_settings.py``, evaluates the policy on the evaluation seeds (deterministic
actions, environment return) and writes a JSON result atomically::

    {"toolkit": "imitation", "env", "algo", "seed", "returns": [10 floats], "wall_s": training seconds,
     "cpu_s": its process CPU seconds, "env_steps": env steps taken while training, "settings": {...},
     "versions": {...}, "retrain_returns", "retrain_wall_s", "retrain_cpu_s", "retrain_env_steps" (AIRL only),
     "rounds" (DAgger), "agent_steps", "reward_accuracy", "reward_loss" (preferences)}

If imitation itself stops with an error (preference comparisons raise when no trajectory is as long as a fragment,
as on CartPole-v1 once the agent falls within 50 steps), the JSON has ``"returns": null`` and ``"error"`` instead
and the exit status is 1; bad inputs (demos file, env, algorithm) raise as usual.

AIRL also trains a fresh agent of the generator's kind on ``reward_test`` (the unshaped reward, the one that is meant
to transfer) for ``retrain_steps`` and evaluates it (``retrain_returns``).

Algorithms: BC (Pomerleau 1991), DAgger (Ross et al. 2011), GAIL (Ho & Ermon 2016), AIRL (Fu et al. 2018),
SQIL (Reddy et al. 2020), preference comparisons (Christiano et al. 2017), as implemented by imitation
(Gleave et al. 2022, arXiv:2211.11972). DAgger's expert is irl-gym's scripted expert
(``irl_gym.envs.experts.<name>``, imported from the repository) wrapped as an SB3 policy.

Usage (run it niced, like irl-gym's side)::

    OMP_NUM_THREADS=1 nice -n 10 /tmp/imitation-venv/bin/python scripts/crosscheck/imitation_algos.py \\
        --demos /tmp/bench-demos/CartPole-v1.npz --env CartPole-v1 --algo gail --seed 0 --out gail-0.json
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import types as pytypes  # noqa: E402

import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parents[1]


def load_by_path(name: str, path: pathlib.Path):
    """Import the module file ``path`` as ``name`` (the crosscheck helpers are shared between two venvs)."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


settings_mod = load_by_path("imitation_settings", HERE / "imitation_settings.py")
demos_npz = load_by_path("demos_npz", HERE / "demos_npz.py")


# ----------------------------------------------------------------------------------------------- expert, demos

def scripted_expert(name: str):
    """irl-gym's scripted expert function ``name`` (``cartpole``, ``mountaincar``, ``pendulum``).

    Imports ``irl_gym.envs.experts`` from the repository (it needs gymnasium, numpy and scipy, all in imitation's
    venv); if irl_gym's package import fails in this venv, loads the experts file alone, with its
    ``irl_gym.tabular`` dependency (used by the FrozenLake expert only) replaced by a module that raises on use.
    """
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    try:
        import irl_gym.envs.experts as experts
    except Exception as err:  # irl_gym's package import pulls something this venv lacks
        experts = load_experts_file(err)
    fn = getattr(experts, name, None)
    if not callable(fn):
        raise ValueError(f"expert: irl_gym.envs.experts has no expert {name!r}")
    return fn


def load_experts_file(reason: BaseException):
    """``irl_gym/envs/experts.py`` loaded alone, without irl_gym's package ``__init__``: ``irl_gym`` and
    ``irl_gym.tabular`` (which only the FrozenLake expert uses) are provided as bare modules, the latter raising
    ``RuntimeError`` on use."""
    for mod in [m for m in sys.modules if m == "irl_gym" or m.startswith("irl_gym.")]:
        del sys.modules[mod]

    def unavailable(*_a, **_k):
        raise RuntimeError(f"irl_gym.tabular is unavailable in this venv ({reason})")

    package = pytypes.ModuleType("irl_gym")
    package.__path__ = []
    tabular = pytypes.ModuleType("irl_gym.tabular")
    tabular.FiniteMDP = pytypes.SimpleNamespace(from_gymnasium=unavailable)
    tabular.gymnasium_reward = tabular.hard_value_iteration = unavailable
    package.tabular = tabular
    sys.modules.update({"irl_gym": package, "irl_gym.tabular": tabular})
    return load_by_path("irl_gym_experts", REPO / "irl_gym" / "envs" / "experts.py")


def make_expert_policy(fn, observation_space, action_space):
    """An SB3 ``BasePolicy`` that acts with ``fn(obs)`` row by row (imitation's DAgger needs a ``BasePolicy``: it
    rolls the expert out with ``deterministic_policy=True``, which plain callables refuse)."""
    import torch as th
    from stable_baselines3.common.policies import BasePolicy

    class ScriptedPolicy(BasePolicy):
        def __init__(self):
            super().__init__(observation_space, action_space)
            self.expert_fn = fn

        def forward(self, *args, **kwargs):
            raise NotImplementedError("ScriptedPolicy only predicts")

        def _predict(self, observation, deterministic: bool = False):
            obs = observation.detach().cpu().numpy()
            return th.as_tensor(np.stack([np.asarray(self.expert_fn(o)) for o in obs]))

    return ScriptedPolicy()


def load_trajectories(path: str, env):
    """The npz's episodes as imitation ``TrajectoryWithRew``s, checked against ``env``'s spaces.

    Raises:
        ValueError: an observation or action outside ``env``'s spaces (the demos are from another env).
    """
    from imitation.data.types import TrajectoryWithRew

    episodes, meta = demos_npz.load_npz(path)
    env_id = env.spec.id if env.spec is not None else ""
    if meta["env_id"] and env_id and meta["env_id"] != env_id:
        raise ValueError(f"demos {path!r}: recorded on {meta['env_id']!r}, not on {env_id!r}")
    obs_space, act_space = env.observation_space, env.action_space
    trajs = []
    for i, ep in enumerate(episodes):
        obs = ep["obs"].astype(obs_space.dtype)
        acts = ep["acts"].astype(act_space.dtype)
        if obs.shape[1:] != obs_space.shape or acts.shape[1:] != act_space.shape:
            raise ValueError(f"demos {path!r}: episode {i} has observations {obs.shape[1:]} and actions "
                             f"{acts.shape[1:]}, the env expects {obs_space.shape} and {act_space.shape}")
        if not all(act_space.contains(a) for a in acts):
            raise ValueError(f"demos {path!r}: episode {i} has actions outside {act_space}")
        trajs.append(TrajectoryWithRew(obs=obs, acts=acts, infos=None, terminal=bool(ep["terminated"]),
                                       rews=ep["rews"].astype(np.float32)))
    return trajs


# ------------------------------------------------------------------------------------------------- plumbing

def clock() -> tuple[float, float]:
    """(wall, process CPU) seconds now."""
    return time.perf_counter(), time.process_time()


def elapsed(t0: tuple[float, float], prefix: str) -> dict[str, float]:
    """``{prefix}wall_s`` and ``{prefix}cpu_s`` since ``t0`` (CPU time is the fairer figure on a shared machine)."""
    wall, cpu = clock()
    return {f"{prefix}wall_s": wall - t0[0], f"{prefix}cpu_s": cpu - t0[1]}


def step_counter(venv):
    """``venv`` wrapped to count the env steps taken through it (``.steps``)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class StepCounter(VecEnvWrapper):
        def __init__(self, inner):
            super().__init__(inner)
            self.steps = 0

        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            self.steps += self.num_envs
            return self.venv.step_wait()

    return StepCounter(venv)


def make_venv(env_id: str, n_envs: int, seed: int):
    """imitation's ``make_vec_env`` (each env seeded from ``seed``, ``RolloutInfoWrapper`` as its docs do),
    counting steps."""
    from imitation.data.wrappers import RolloutInfoWrapper
    from imitation.util.util import make_vec_env

    venv = make_vec_env(env_id, rng=np.random.default_rng(seed), n_envs=n_envs,
                        post_wrappers=[lambda env, _: RolloutInfoWrapper(env)])
    return step_counter(venv)


def _net_kwargs(cfg: dict) -> tuple[dict, dict]:
    kw = dict(cfg)
    policy_kwargs = {"net_arch": list(kw.pop("net_arch"))}
    return kw, policy_kwargs


def make_ppo(venv, cfg: dict, seed: int):
    from stable_baselines3 import PPO

    kw, policy_kwargs = _net_kwargs(cfg)
    if kw.pop("normalize_obs", False):
        from imitation.policies.base import NormalizeFeaturesExtractor
        from imitation.util.networks import RunningNorm

        policy_kwargs.update(features_extractor_class=NormalizeFeaturesExtractor,
                             features_extractor_kwargs={"normalize_class": RunningNorm})
    return PPO("MlpPolicy", venv, policy_kwargs=policy_kwargs, seed=seed, verbose=0, device="cpu", **kw)


def make_sac(venv, cfg: dict, seed: int):
    from stable_baselines3 import SAC

    kw, policy_kwargs = _net_kwargs(cfg)
    return SAC("MlpPolicy", venv, policy_kwargs=policy_kwargs, seed=seed, verbose=0, device="cpu", **kw)


def make_agent(kind: str, venv, cfg: dict, seed: int):
    if kind == "ppo":
        return make_ppo(venv, cfg, seed)
    if kind == "sac":
        return make_sac(venv, cfg, seed)
    raise ValueError(f"agent kind: expected 'ppo' or 'sac', got {kind!r}")


def make_reward_net(venv, cfg: dict):
    from imitation.rewards.reward_nets import BasicRewardNet, BasicShapedRewardNet
    from imitation.util.networks import RunningNorm

    norm = {"normalize_input_layer": RunningNorm} if cfg.get("normalize_input") else {}
    if cfg["kind"] == "basic":
        return BasicRewardNet(venv.observation_space, venv.action_space, hid_sizes=list(cfg["hid_sizes"]), **norm)
    if cfg["kind"] == "shaped":
        return BasicShapedRewardNet(venv.observation_space, venv.action_space,
                                    reward_hid_sizes=list(cfg["reward_hid_sizes"]),
                                    potential_hid_sizes=list(cfg["potential_hid_sizes"]),
                                    discount_factor=cfg["discount_factor"], **norm)
    raise ValueError(f"reward_net kind: expected 'basic' or 'shaped', got {cfg['kind']!r}")


def make_bc(venv, cfg: dict, seed: int, logger, demonstrations=None):
    import torch as th
    from imitation.algorithms import bc
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    # imitation's default BC policy is FeedForward32Policy, i.e. this with net_arch [32, 32].
    policy = ActorCriticPolicy(venv.observation_space, venv.action_space,
                               lr_schedule=lambda _: th.finfo(th.float32).max, net_arch=list(cfg["net_arch"]),
                               features_extractor_class=FlattenExtractor)
    return bc.BC(observation_space=venv.observation_space, action_space=venv.action_space, policy=policy,
                 demonstrations=demonstrations, rng=np.random.default_rng(seed), batch_size=cfg["batch_size"],
                 optimizer_kwargs={"lr": cfg["lr"]}, ent_weight=cfg["ent_weight"], l2_weight=cfg["l2_weight"],
                 device="cpu", custom_logger=logger)


def evaluate(policy, env_id: str, eval_cfg: dict) -> list[float]:
    """Env returns of ``policy`` (an SB3 policy or algorithm) on reset seeds ``seed .. seed + episodes - 1``."""
    import gymnasium as gym

    env = gym.make(env_id)
    returns = []
    for k in range(eval_cfg["episodes"]):
        obs, _ = env.reset(seed=eval_cfg["seed"] + k)
        total, done = 0.0, False
        while not done:
            act, _ = policy.predict(obs, deterministic=eval_cfg["deterministic"])
            obs, rew, terminated, truncated, _ = env.step(act)
            total += float(rew)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return returns


# ----------------------------------------------------------------------------------------------- algorithms

def run_bc(env_id, s, seed, trajs, logger, tmp, progress):
    cfg = s["bc"]
    venv = make_venv(env_id, 1, seed)
    trainer = make_bc(venv, cfg, seed, logger, demonstrations=trajs)
    t0 = clock()
    trainer.train(n_batches=cfg["n_batches"], log_interval=10 ** 9, progress_bar=progress)
    return {"policy": trainer.policy, **elapsed(t0, ""), "env_steps": 0}


def run_dagger(env_id, s, seed, trajs, logger, tmp, progress):
    from imitation.algorithms.dagger import LinearBetaSchedule, SimpleDAggerTrainer

    cfg = s["dagger"]
    venv = make_venv(env_id, 1, seed)
    expert = make_expert_policy(scripted_expert(s["expert"]), venv.observation_space, venv.action_space)
    t0 = clock()
    bc_trainer = make_bc(venv, cfg["bc"], seed, logger)
    trainer = SimpleDAggerTrainer(venv=venv, scratch_dir=tmp / "dagger", expert_policy=expert,
                                  rng=np.random.default_rng(seed), bc_trainer=bc_trainer,
                                  beta_schedule=LinearBetaSchedule(cfg["beta_rampdown_rounds"]),
                                  expert_trajs=trajs if cfg["use_demos"] else None, custom_logger=logger)
    # log_rollouts_venv=None: by default DAgger's BC rolls out 5 extra logging episodes per round in the
    # training env, steps no budget counts.
    trainer.train(cfg["expert_steps"], rollout_round_min_episodes=cfg["round_min_episodes"],
                  rollout_round_min_timesteps=cfg["round_min_steps"],
                  bc_train_kwargs={"n_epochs": cfg["bc_epochs_per_round"], "log_rollouts_venv": None,
                                   "log_interval": 10 ** 9, "progress_bar": progress})
    return {"policy": trainer.policy, **elapsed(t0, ""), "env_steps": venv.steps,
            "rounds": trainer.round_num}


def _adversarial(cls_name, env_id, s, seed, trajs, logger, tmp, progress):
    from imitation.algorithms.adversarial.airl import AIRL
    from imitation.algorithms.adversarial.gail import GAIL

    cfg = s[cls_name]
    venv = make_venv(env_id, cfg["n_envs"], seed)
    t0 = clock()
    gen = make_agent(cfg["gen"], venv, cfg[cfg["gen"]], seed)
    reward_net = make_reward_net(venv, cfg["reward_net"])
    cls = {"gail": GAIL, "airl": AIRL}[cls_name]
    trainer = cls(demonstrations=trajs, demo_batch_size=cfg["demo_batch_size"],
                  gen_replay_buffer_capacity=cfg["gen_replay_buffer_capacity"],
                  n_disc_updates_per_round=cfg["n_disc_updates_per_round"], venv=venv, gen_algo=gen,
                  reward_net=reward_net, gen_train_timesteps=cfg["gen_train_timesteps"],
                  disc_opt_kwargs={"lr": cfg["disc_lr"]}, allow_variable_horizon=s["variable_horizon"],
                  log_dir=tmp / "adversarial", custom_logger=logger)
    trainer.train(cfg["steps"])
    return {"policy": gen, **elapsed(t0, ""), "env_steps": venv.steps, "trainer": trainer}


def run_gail(env_id, s, seed, trajs, logger, tmp, progress):
    out = _adversarial("gail", env_id, s, seed, trajs, logger, tmp, progress)
    del out["trainer"]
    return out


def run_airl(env_id, s, seed, trajs, logger, tmp, progress):
    from imitation.rewards.reward_wrapper import RewardVecEnvWrapper
    from stable_baselines3.common.vec_env import VecNormalize

    out = _adversarial("airl", env_id, s, seed, trajs, logger, tmp, progress)
    cfg = s["airl"]
    reward_test = out.pop("trainer").reward_test
    venv = make_venv(env_id, cfg["n_envs"], seed + 10_000)
    t0 = clock()
    train_env = RewardVecEnvWrapper(venv, reward_fn=reward_test.predict_processed)
    if cfg["retrain_normalize_reward"]:
        train_env = VecNormalize(train_env, norm_obs=False, norm_reward=True, gamma=cfg[cfg["gen"]]["gamma"])
    agent = make_agent(cfg["gen"], train_env, cfg[cfg["gen"]], seed)
    agent.learn(cfg["retrain_steps"], progress_bar=progress)
    out.update(retrain_policy=agent, **elapsed(t0, "retrain_"), retrain_env_steps=venv.steps)
    return out


def run_sqil(env_id, s, seed, trajs, logger, tmp, progress):
    from imitation.algorithms.sqil import SQIL
    from stable_baselines3 import DQN, SAC

    cfg = s["sqil"]
    venv = make_venv(env_id, cfg["n_envs"], seed)
    t0 = clock()
    kw, policy_kwargs = _net_kwargs(cfg[cfg["algo"]])
    algo_cls = {"dqn": DQN, "sac": SAC}[cfg["algo"]]
    trainer = SQIL(venv=venv, demonstrations=trajs, policy="MlpPolicy", rl_algo_class=algo_cls,
                   rl_kwargs={**kw, "policy_kwargs": policy_kwargs, "seed": seed, "verbose": 0, "device": "cpu"},
                   custom_logger=logger)
    trainer.train(total_timesteps=cfg["steps"], progress_bar=progress)
    return {"policy": trainer.policy, **elapsed(t0, ""), "env_steps": venv.steps}


def run_preferences(env_id, s, seed, trajs, logger, tmp, progress):
    from imitation.algorithms import preference_comparisons as pc

    cfg = s["preferences"]
    rng = np.random.default_rng(seed)
    venv = make_venv(env_id, cfg["n_envs"], seed)
    t0 = clock()
    reward_net = make_reward_net(venv, cfg["reward_net"])
    agent = make_agent(cfg["agent"], venv, cfg[cfg["agent"]], seed)
    generator = pc.AgentTrainer(algorithm=agent, reward_fn=reward_net, venv=venv, rng=rng,
                                exploration_frac=cfg["exploration_frac"], custom_logger=logger)
    g = cfg["gatherer"]
    trainer = pc.PreferenceComparisons(
        generator, reward_net, num_iterations=cfg["iterations"],
        fragmenter=pc.RandomFragmenter(rng=rng, warning_threshold=0, custom_logger=logger),
        preference_gatherer=pc.SyntheticGatherer(rng=rng, temperature=g["temperature"],
                                                 discount_factor=g["discount_factor"], sample=g["sample"],
                                                 custom_logger=logger),
        reward_trainer=pc.BasicRewardTrainer(preference_model=pc.PreferenceModel(reward_net),
                                             loss=pc.CrossEntropyRewardLoss(), rng=rng,
                                             epochs=cfg["reward_epochs"], batch_size=cfg["reward_batch_size"],
                                             lr=cfg["reward_lr"], custom_logger=logger),
        fragment_length=cfg["fragment_length"], transition_oversampling=cfg["transition_oversampling"],
        initial_comparison_frac=cfg["initial_comparison_frac"],
        initial_epoch_multiplier=cfg["initial_epoch_multiplier"], query_schedule=cfg["query_schedule"],
        allow_variable_horizon=s["variable_horizon"], custom_logger=logger)
    # imitation 1.0.1 trains the agent once per entry of its query schedule, which has iterations + 1 entries
    # (the initial comparisons, then one per iteration), each for total_timesteps // iterations steps: asking for
    # about steps * iterations / (iterations + 1) makes the agent train for ``steps`` in all, the shared budget.
    # PPO learns in whole rollouts (n_envs * n_steps), so each phase is rounded down to whole rollouts.
    phase = cfg["steps"] // (cfg["iterations"] + 1)
    if cfg["agent"] == "ppo":
        rollout = cfg["n_envs"] * cfg["ppo"]["n_steps"]
        phase = max(rollout, phase // rollout * rollout)
    total = phase * cfg["iterations"]
    metrics = trainer.train(total_timesteps=total, total_comparisons=cfg["comparisons"])
    return {"policy": agent, **elapsed(t0, ""), "env_steps": venv.steps, "agent_steps": int(agent.num_timesteps),
            "imitation_total_timesteps": total, "reward_accuracy": float(metrics["reward_accuracy"]),
            "reward_loss": float(metrics["reward_loss"])}


RUNNERS = {"bc": run_bc, "dagger": run_dagger, "gail": run_gail, "airl": run_airl, "sqil": run_sqil,
           "preferences": run_preferences}


# --------------------------------------------------------------------------------------------------- driver

class TrainingFailed(Exception):
    """imitation's training stopped with an error (the inputs were fine): recorded as a failed cell."""

    def __init__(self, message: str, times: dict[str, float]):
        super().__init__(message)
        self.times = times


def write_json_atomic(path: pathlib.Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def run_cell(demos: str, env_id: str, algo: str, seed: int, *, settings_env: str | None = None, quick: bool = False,
             progress: bool = False, verbose: bool = False) -> dict:
    """Train and evaluate one cell; the result dict (see the module docstring)."""
    import gymnasium as gym
    import imitation
    import stable_baselines3
    import torch as th
    from imitation.util import logger as imit_logger
    from stable_baselines3.common.utils import set_random_seed

    if algo not in RUNNERS:
        raise ValueError(f"algo: expected one of {sorted(RUNNERS)}, got {algo!r}")
    s = settings_mod.settings_for(settings_env or env_id, quick=quick)
    th.set_num_threads(1)
    set_random_seed(seed)  # python, numpy and torch global RNGs (network inits, BC's data loader shuffling)
    probe = gym.make(env_id)
    trajs = load_trajectories(demos, probe)
    probe.close()
    if len(trajs) != s["demos"]:
        print(f"warning: {demos} holds {len(trajs)} episodes, the settings say {s['demos']}", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix=f"imitation-{algo}-") as tmpdir:
        tmp = pathlib.Path(tmpdir)
        logger = imit_logger.configure(tmp / "log", ["stdout", "csv"] if verbose else ["csv"])
        t0 = clock()
        try:
            out = RUNNERS[algo](env_id, s, seed, trajs, logger, tmp, progress)
        except (ValueError, RuntimeError, AssertionError) as err:
            raise TrainingFailed(f"{type(err).__name__}: {err}", elapsed(t0, "")) from err
        result = {"toolkit": "imitation", "env": env_id, "algo": algo, "seed": seed,
                  "returns": evaluate(out.pop("policy"), env_id, s["eval"]),
                  "wall_s": round(out.pop("wall_s"), 3), "cpu_s": round(out.pop("cpu_s"), 3),
                  "env_steps": int(out.pop("env_steps"))}
        if "retrain_policy" in out:
            result["retrain_returns"] = evaluate(out.pop("retrain_policy"), env_id, s["eval"])
            result["retrain_wall_s"] = round(out.pop("retrain_wall_s"), 3)
            result["retrain_cpu_s"] = round(out.pop("retrain_cpu_s"), 3)
            result["retrain_env_steps"] = int(out.pop("retrain_env_steps"))
    result.update(out)
    result.update(demos=str(demos), n_demos=len(trajs), demo_steps=int(sum(len(t) for t in trajs)), quick=quick,
                  settings_env=settings_env or env_id,
                  settings={"eval": s["eval"], "expert": s["expert"], "variable_horizon": s["variable_horizon"],
                            algo: s[algo]},
                  versions={"imitation": imitation.__version__, "stable_baselines3": stable_baselines3.__version__,
                            "gymnasium": gym.__version__, "torch": th.__version__, "numpy": np.__version__})
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--demos", required=True, help="demos npz (demos_npz.export_npz)")
    p.add_argument("--env", required=True, help="Gymnasium env id")
    p.add_argument("--algo", required=True, choices=sorted(RUNNERS))
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--out", required=True, help="result JSON (written atomically)")
    p.add_argument("--settings-env", default=None, help="take the settings of this env id (default: --env)")
    p.add_argument("--quick", action="store_true", help="budgets cut to a few thousand steps (smoke runs)")
    p.add_argument("--progress", action="store_true", help="progress bars")
    p.add_argument("--verbose", action="store_true", help="imitation's training log on stdout")
    a = p.parse_args(argv)
    try:
        result = run_cell(a.demos, a.env, a.algo, a.seed, settings_env=a.settings_env, quick=a.quick,
                          progress=a.progress, verbose=a.verbose)
    except TrainingFailed as failure:
        # imitation refused to go on (e.g. preference comparisons with no trajectory as long as a fragment):
        # a result, recorded as such, exit status 1.
        import traceback

        traceback.print_exception(failure.__cause__)
        s = settings_mod.settings_for(a.settings_env or a.env, quick=a.quick)
        write_json_atomic(pathlib.Path(a.out), {
            "toolkit": "imitation", "env": a.env, "algo": a.algo, "seed": a.seed, "returns": None,
            "error": str(failure), **{k: round(v, 3) for k, v in failure.times.items()}, "quick": a.quick,
            "settings_env": a.settings_env or a.env,
            "settings": {"eval": s["eval"], a.algo: s[a.algo]}})
        print(f"imitation {a.algo} {a.env} seed {a.seed}: FAILED ({failure}) -> {a.out}")
        return 1
    write_json_atomic(pathlib.Path(a.out), result)
    r = np.asarray(result["returns"])
    extra = ""
    if "retrain_returns" in result:
        extra = f", retrain {np.mean(result['retrain_returns']):.1f}"
    print(f"imitation {a.algo} {a.env} seed {a.seed}: return {r.mean():.1f} +- {r.std():.1f}{extra}, "
          f"train {result['wall_s']:.1f} s ({result['cpu_s']:.1f} s CPU), {result['env_steps']} env steps -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
