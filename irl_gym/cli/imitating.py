"""``irl-gym imitate`` (a policy from demonstrations: BC, GAIL, DAgger, SQIL) and the adversarial and preference
learners of ``irl-gym learn`` (``--algo airl``, ``--algo preferences``): any Gymnasium env with Box or Discrete
spaces, an unmodified SB3 agent where one is trained."""

from __future__ import annotations

import os
import pathlib
import shutil
from dataclasses import fields, is_dataclass
from enum import Enum
from typing import Any, Optional

import typer

from irl_gym import demos
from irl_gym.adversarial import AdversarialConfig, train_airl, train_gail
from irl_gym.agents import save_bc_agent
from irl_gym.atomic import write_json_atomic
from irl_gym.bc import BCConfig, train_bc
from irl_gym.bc.dagger import DAggerConfig, train_dagger
from irl_gym.cli.common import app, console, parse_json_option
from irl_gym.envspec import env_config_of, make_env
from irl_gym.preferences import PreferenceConfig, PreferenceDataset, learn_preferences
from irl_gym.sb3 import evaluate, save_sb3_agent
from irl_gym.sqil import SQILConfig, train_sqil


class ImitateAlgo(str, Enum):
    bc = "bc"
    gail = "gail"
    dagger = "dagger"
    sqil = "sqil"


class RLChoice(str, Enum):
    auto = "auto"
    ppo = "ppo"
    sac = "sac"
    dqn = "dqn"


def demos_env(demos_dir: pathlib.Path, env_kwargs: Optional[str] = None):
    """The dataset and the env config it was recorded in (``--env-kwargs`` overrides its ``gymnasium.make`` keywords)."""
    d = demos.load(demos_dir)
    cfg = env_config_of(d)
    if cfg is None:
        raise ValueError(f"{demos_dir}: the dataset names no env it was recorded in (record it with irl-gym record --env)")
    extra = parse_json_option(env_kwargs, "--env-kwargs")
    if extra:
        cfg = {"id": cfg["id"], "kwargs": dict(cfg.get("kwargs") or {}) | extra}
    probe = make_env(cfg)
    d.check_env(probe)
    probe.close()
    return d, cfg


def _jsonable(x: Any) -> Any:
    if is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in fields(x)}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, pathlib.Path):
        return str(x)
    if hasattr(x, "item") and callable(x.item):  # numpy scalars
        return x.item()
    return x


def _config(cls, **kw):
    """``cls(**kw)`` with a bad value as a command-line error (it names the option's field)."""
    try:
        return cls(**{k: v for k, v in kw.items() if v is not None})
    except (ValueError, TypeError) as e:
        raise typer.BadParameter(str(e)) from None


def _print_eval(policy, cfg: dict, what: str, episodes: int = 5) -> dict:
    res = evaluate(policy, cfg, episodes=episodes, seed=100)
    r = res["env_return"]
    console.print(f"{what}: env return {r['mean']:.2f} over {episodes} episodes from seed 100 (irl-gym evaluate for more)")
    return res


@app.command()
def imitate(
    demos_dir: pathlib.Path = typer.Argument(..., help="Expert demonstrations (a Minari dataset, e.g. from irl-gym record --env)."),
    algo: ImitateAlgo = typer.Option(ImitateAlgo.gail, help="bc (behaviour cloning), gail (adversarial imitation, SB3 generator), dagger (interactive, with --expert) or sqil (soft Q imitation, SB3 DQN/SAC)."),
    out: pathlib.Path = typer.Option(..., help="Agent directory to write (agent.json with model.zip or policy.npz); irl-gym evaluate takes it."),
    steps: Optional[int] = typer.Option(None, min=1, help="gail: generator env steps (default 100000); sqil: SB3 steps (default 50000)."),
    rl_algo: RLChoice = typer.Option(RLChoice.auto, help="gail: the generator (auto: ppo for Discrete actions, sac for Box); sqil: dqn or sac (auto by the action space)."),
    n_envs: Optional[int] = typer.Option(None, min=1, help="gail: the generator's parallel envs (default 8)."),
    expert: Optional[str] = typer.Option(None, help="dagger: the expert that labels visited states: a policy spec as irl-gym record --policy takes (an SB3 .zip, an agent directory, module:function, path/to/file.py:function) or manual (a person at the keyboard)."),
    rounds: Optional[int] = typer.Option(None, min=0, help="dagger: rounds after the first BC fit (default 10)."),
    steps_per_round: Optional[int] = typer.Option(None, min=1, help="dagger: env steps labelled per round (default 500)."),
    beta_rampdown: Optional[int] = typer.Option(None, min=1, help="dagger: rounds over which beta, the chance the expert's action is executed, falls linearly from 1 to 0 (default 15)."),
    dataset_out: Optional[pathlib.Path] = typer.Option(None, help="dagger: write the aggregated dataset (visited states, the expert's labels) here as a Minari dataset (default: OUT/dagger-data)."),
    hyperparameters: Optional[str] = typer.Option(None, help='gail, sqil: SB3 keyword arguments of the agent over the defaults, JSON object or file, e.g. \'{"gamma": 0.95}\'.'),
    env_kwargs: Optional[str] = typer.Option(None, help="Keyword arguments of gymnasium.make over the dataset's own (JSON)."),
    seed: int = typer.Option(0, help="Seed of everything the algorithm draws (SB3, the envs, torch)."),
):
    """Learn a policy that imitates the demonstrations (no reward file; irl-gym learn --algo airl learns a reward
    and its generator together)."""
    hyper = parse_json_option(hyperparameters, "--hyperparameters")
    if algo != ImitateAlgo.dagger and expert is not None:
        raise typer.BadParameter("--expert is DAgger's (--algo dagger)", param_hint="--expert")
    d, cfg = demos_env(demos_dir, env_kwargs)
    if algo == ImitateAlgo.bc:
        policy = train_bc(d, BCConfig(seed=seed), progress=True)
        save_bc_agent(policy, out, cfg)
        _print_eval(policy, cfg, "BC")
    elif algo == ImitateAlgo.gail:
        if rl_algo == RLChoice.dqn:
            raise typer.BadParameter("GAIL's generator is ppo or sac", param_hint="--rl-algo")
        conf = _config(AdversarialConfig, steps=steps, algo=rl_algo.value, n_envs=n_envs, seed=seed, hyperparameters=hyper)
        res = train_gail(d, cfg, conf, progress=True, tensorboard_log=str(out / "tb"))
        save_sb3_agent(res.policy, out, cfg, algo=type(res.policy).__name__.lower(), meta={"learner": "gail", "config": _jsonable(conf)})
        write_json_atomic(out / "history.json", _jsonable({"history": res.history, "timings_s": res.timings_s}))
        _print_eval(res.policy, cfg, "GAIL generator")
    elif algo == ImitateAlgo.dagger:
        if expert is None:
            raise typer.BadParameter("DAgger needs an expert to label the states it visits: --expert SPEC or --expert manual", param_hint="--expert")
        conf = _config(DAggerConfig, rounds=rounds, steps_per_round=steps_per_round, beta_rampdown_rounds=beta_rampdown, seed=seed,
                       bc=BCConfig(seed=seed))
        target = dataset_out or out / "dagger-data"
        fresh = target if dataset_out is not None or not target.exists() else out / ".dagger-data.new"
        shutil.rmtree(out / ".dagger-data.new", ignore_errors=True)
        res = train_dagger(d, cfg, expert, conf, dataset_out=fresh, progress=True)
        if fresh != target:  # a rerun into the same agent directory: its own earlier dataset is replaced
            shutil.rmtree(target)
            os.replace(fresh, target)
            res.dataset = target
        save_bc_agent(res.policy, out, cfg)
        write_json_atomic(out / "history.json", _jsonable({"history": res.history, "dataset": res.dataset}))
        console.print(f"aggregated dataset: {res.dataset}")
        _print_eval(res.policy, cfg, "DAgger")
    else:
        if rl_algo == RLChoice.ppo:
            raise typer.BadParameter("SQIL's agent is off-policy: dqn (Discrete actions) or sac (Box)", param_hint="--rl-algo")
        conf = _config(SQILConfig, algo=rl_algo.value, steps=steps, seed=seed, hyperparameters=hyper)
        model = train_sqil(d, cfg, conf, progress=True, tensorboard_log=str(out / "tb"))
        save_sb3_agent(model, out, cfg, algo=type(model).__name__.lower(), meta={"learner": "sqil", "config": _jsonable(conf)})
        _print_eval(model, cfg, "SQIL")
    console.print(f"[green]wrote[/] {out}")


def learn_airl(demos_dir: pathlib.Path, out: pathlib.Path, policy_out: Optional[pathlib.Path], *, steps: Optional[int],
               rl_algo: str, n_envs: Optional[int], hyperparameters: Optional[str], seed: int) -> pathlib.Path:
    """``irl-gym learn --algo airl``: the disentangled reward g(s) to ``out`` (+ a ``.json`` report), the generator to
    ``policy_out``."""
    hyper = parse_json_option(hyperparameters, "--hyperparameters")
    if rl_algo == "dqn":
        raise typer.BadParameter("AIRL's generator is ppo or sac", param_hint="--rl-algo")
    d, cfg = demos_env(demos_dir)
    conf = _config(AdversarialConfig, steps=steps, algo=rl_algo, n_envs=n_envs, seed=seed, hyperparameters=hyper)
    res = train_airl(d, cfg, conf, progress=True,
                     tensorboard_log=str(policy_out / "tb") if policy_out is not None else None)
    res.reward.env = cfg
    path = res.reward.save(out)
    report = {"algo": "airl", "env_config": cfg, "config": _jsonable(conf), "history": _jsonable(res.history),
              "timings_s": _jsonable(res.timings_s)}
    if policy_out is not None:
        save_sb3_agent(res.policy, policy_out, cfg, algo=type(res.policy).__name__.lower(), meta={"learner": "airl"})
        report["policy"] = str(policy_out)
    report["generator_eval"] = _print_eval(res.policy, cfg, "AIRL generator")["env_return"]
    write_json_atomic(path.with_suffix(".json"), report)
    console.print(f"[green]wrote[/] {path} (state-only reward g; irl-gym train {path} --algo ppo trains a fresh agent on it)"
                  + (f" and the generator {policy_out}" if policy_out is not None else ""))
    return path


def learn_prefs(demos_dir: pathlib.Path, out: pathlib.Path, policy_out: Optional[pathlib.Path], *, steps: Optional[int],
                rl_algo: str, n_envs: Optional[int], hyperparameters: Optional[str], seed: int,
                comparisons: Optional[int], preferences: Optional[pathlib.Path], fragment_length: Optional[int] = None) -> pathlib.Path:
    """``irl-gym learn --algo preferences``: a reward net from pairwise preferences (the env's reward as the synthetic
    oracle, or labels from ``preferences``) to ``out``; the gathered comparisons beside it (``.prefs.npz``)."""
    hyper = parse_json_option(hyperparameters, "--hyperparameters")
    if rl_algo == "dqn":
        raise typer.BadParameter("the preference learner's agent is ppo or sac", param_hint="--rl-algo")
    d, cfg = demos_env(demos_dir)
    if preferences is not None:
        PreferenceDataset.load(preferences)  # a malformed file fails here, before any training
    conf = _config(PreferenceConfig, steps=steps, algo=rl_algo, n_envs=n_envs, seed=seed, hyperparameters=hyper,
                   comparisons=comparisons, fragment_length=fragment_length)
    res = learn_preferences(d, cfg, conf, preferences=preferences, progress=True)
    res.reward.env = cfg
    path = res.reward.save(out)
    prefs_path = res.dataset.save(path.with_suffix(".prefs.npz"))
    report = {"algo": "preferences", "env_config": cfg, "config": _jsonable(conf), "history": _jsonable(res.history),
              "preferences": str(prefs_path)}
    if policy_out is not None:
        save_sb3_agent(res.policy, policy_out, cfg, algo=type(res.policy).__name__.lower(), reward_file=path,
                       meta={"learner": "preferences"})
        report["policy"] = str(policy_out)
    report["agent_eval"] = _print_eval(res.policy, cfg, "agent trained in the loop")["env_return"]
    write_json_atomic(path.with_suffix(".json"), report)
    console.print(f"[green]wrote[/] {path}, the comparisons {prefs_path}" + (f" and the agent {policy_out}" if policy_out else ""))
    return path

