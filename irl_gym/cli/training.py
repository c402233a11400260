"""``irl-gym train`` and ``irl-gym evaluate``: SB3 agents on learned rewards, and how agents do on the env's reward."""

from __future__ import annotations

import json
import pathlib
from enum import Enum
from typing import Optional

import typer

from irl_gym import agents as generic_agents
from irl_gym.cli.common import BACKEND_HELP, RAY_ADDRESS_HELP, Backend, app, console, is_highway_env, parse_json_option, reward_scale_option, use_backend
from irl_gym.envspec import env_config, make_env
from irl_gym.highway.agents import evaluate_agent
from irl_gym.highway.metrics import format_metrics_table, metrics_to_json
from irl_gym.highway.training import TrainConfig, train_agent
from irl_gym.rewards import load_reward
from irl_gym.sb3 import SB3_ALGOS, SB3Config, evaluate_agent_spec, train_agent_dir

RLAlgo = Enum("RLAlgo", {a: a for a in SB3_ALGOS}, type=str)


def _env_option(env: Optional[str], env_kwargs: Optional[str]) -> dict | None:
    """``--env`` / ``--env-kwargs`` as an env config (``None`` without ``--env``)."""
    if env is None:
        return None
    try:
        return env_config(env, parse_json_option(env_kwargs, "--env-kwargs"))
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--env") from None


@app.command()
def train(
    reward_file: pathlib.Path = typer.Argument(..., help="A learned reward (.npz from irl-gym learn)."),
    algo: RLAlgo = typer.Option(RLAlgo.dqn, help="SB3 algorithm: ppo, a2c, dqn (Discrete actions), sac, td3 (Box actions). highway-env: dqn or ppo."),
    steps: int = typer.Option(20_000, min=1, help="Environment steps (highway-env's DQN reference: 2e4)."),
    out: pathlib.Path = typer.Option(..., help="Agent directory to write (model.zip, agent.json, tb/)."),
    env: Optional[str] = typer.Option(None, "--env", help="Train in this Gymnasium env instead of the reward's own."),
    env_kwargs: Optional[str] = typer.Option(None, help="With --env: keyword arguments of gymnasium.make (JSON)."),
    n_envs: int = typer.Option(1, min=1, help="Parallel envs."),
    env_config: Optional[str] = typer.Option(None, help="highway-env config overrides: JSON object or JSON file (default: the reward's demos' config if recorded beside it)."),
    seed: int = typer.Option(0, help="Seed of SB3 and the envs."),
    terminal: str = typer.Option("auto", help="Valuation of a terminal step: auto (highway: infeasible for rewards learned with crashes infeasible, else absorbing; other envs: absorbing), infeasible, absorbing (the absorbing state persists to the horizon) or plain."),
    eval_every: int = typer.Option(5_000, min=0, help="highway: steps between style evaluations on held-out seeds (0: none)."),
    demos: Optional[str] = typer.Option(None, help="highway DQN: prefill the replay buffer with these demonstrations (Minari dataset), replayed in the training env and relabelled by the learned reward (DQfD-style; needs the demos' env config)."),
    reward_scale: Optional[str] = typer.Option(None, help="highway: factor on the agent's reward (crash value included): a positive number, or huber (DQN: keep every return within the quadratic zone of its Huber TD loss, so a crash risk lowers Q by its expected cost; see irl_gym.highway.crash.huber_reward_scale). Default: 1."),
    crash_risk: Optional[float] = typer.Option(None, help="highway, with --demos and crash valuation infeasible: the crash risk q in (0, 1) never worth a gain; the crash is worth lo - (hi - lo)(1 - q)/q per step (lo, hi: the demos' per-step learned rewards), in place of the reward's crash_reward (default: the reward's crash_reward, which is q = 1/2 over the learner's support)."),
    hyperparameters: Optional[str] = typer.Option(None, help='SB3 keyword arguments over the defaults (highway: highway-env\'s reference), JSON object or file, e.g. \'{"gamma": 0.95}\'.'),
    overlap: bool = typer.Option(False, "--overlap", help="highway DQN with --n-envs ≥ 2: run each gradient step while the envs step (more steps/s; each gradient step samples the buffer one transition earlier than SB3's own loop)."),
    keep_best: bool = typer.Option(False, "--keep-best", help="highway: keep the policy of the --eval-every evaluation with the highest learned return (a crash valued as in training) instead of the last one; agent.json records which."),
    teacher_episodes: int = typer.Option(0, min=0, help="highway DQN: prefill the replay buffer with this many drives of the beam-search planner under the learned reward (reset seeds from --teacher-seed), relabelled as the agent's own transitions (a buffer_size in --hyperparameters above the steps keeps them throughout). 0: none."),
    teacher_seed: int = typer.Option(10_000, help="With --teacher-episodes: the first reset seed of the planner's drives."),
    teacher_beam: int = typer.Option(4, min=1, help="With --teacher-episodes: the planner's beam width."),
    teacher_reserve: int = typer.Option(2, min=0, help="With --teacher-episodes: the planner's safe nodes kept beside the beam."),
    cache_dir: Optional[str] = typer.Option(None, help="With --teacher-episodes: read and write the planner's plans in this cache (e.g. runs/cache)."),
    teacher_share: float = typer.Option(0.0, min=0.0, max=0.99, help="highway DQN with --teacher-episodes or --demos: keep the prefilled transitions in the replay buffer for the whole run and draw this fraction of every batch from them (0.5: symmetric sampling). 0: the buffer as SB3 has it."),
    teacher_margin: float = typer.Option(0.0, min=0.0, help="highway DQN with --teacher-episodes or --demos: after each gradient step, one more on DQfD's large-margin loss over the prefilled transitions: their action must beat every other by this margin, in learned reward per step. 0: none."),
    teacher_margin_spread: float = typer.Option(0.0, min=0.0, help="highway DQN with --teacher-episodes or --demos: the margin as this fraction of the spread of the per-step learned rewards of --demos (else of the teacher's drives), in place of --teacher-margin; 0.1667 (a sixth) is what the style experiments used. 0: --teacher-margin as given."),
    teacher_pretrain: int = typer.Option(0, min=0, help="highway DQN with --teacher-episodes or --demos: this many gradient steps on the prefilled transitions alone before the agent drives (DQfD's pre-training; pair with a low exploration_initial_eps in --hyperparameters). 0: none."),
):
    """Train an unmodified SB3 agent on a learned reward: in the env the reward was learned in (any Gymnasium env,
    or highway-env), or in --env."""
    hyper = parse_json_option(hyperparameters, "--hyperparameters")
    reward = load_reward(reward_file)
    target = _env_option(env, env_kwargs) or reward.env
    if target is not None and not is_highway_env(target["id"]):
        if terminal not in ("auto", "absorbing", "plain"):
            raise typer.BadParameter("other envs than highway-env value a terminal step as absorbing or plain", param_hint="--terminal")
        if teacher_episodes:
            raise typer.BadParameter("the teacher is highway-env's planner: other envs have none", param_hint="--teacher-episodes")
        cfg = SB3Config(algo=algo.value, steps=steps, seed=seed, n_envs=n_envs, hyperparameters=hyper,
                        terminal="absorbing" if terminal == "auto" else terminal)
        path = train_agent_dir(reward_file, out, target, cfg, progress=True)
        console.print(f"[green]trained[/] {algo.value} for {steps} steps in {target['id']}: {path}")
        return
    if algo.value not in ("dqn", "ppo"):
        raise typer.BadParameter(f"highway-env agents are dqn or ppo, got {algo.value}", param_hint="--algo")
    if overlap and (algo.value != "dqn" or n_envs < 2):
        raise typer.BadParameter("--overlap overlaps DQN's gradient steps with --n-envs ≥ 2 envs", param_hint="--overlap")
    if teacher_episodes and algo.value != "dqn":
        raise typer.BadParameter("the teacher's plans prefill an off-policy replay buffer: use --algo dqn", param_hint="--teacher-episodes")
    if (teacher_share or teacher_margin or teacher_margin_spread or teacher_pretrain) and (algo.value != "dqn" or not (teacher_episodes or demos)):
        raise typer.BadParameter("acts on a DQN's prefilled transitions: use --algo dqn with --teacher-episodes or --demos",
                                 param_hint="--teacher-share" if teacher_share else "--teacher-margin" if teacher_margin
                                 else "--teacher-margin-spread" if teacher_margin_spread else "--teacher-pretrain")
    if teacher_margin and teacher_margin_spread:
        raise typer.BadParameter("give --teacher-margin or --teacher-margin-spread, not both", param_hint="--teacher-margin-spread")
    if keep_best and eval_every < 1:
        raise typer.BadParameter("--keep-best picks among the --eval-every evaluations: give --eval-every ≥ 1", param_hint="--keep-best")
    cfg = parse_json_option(env_config, "--env-config")
    if cfg is None:
        report = reward_file.with_suffix(".json")
        if report.is_file():
            cfg = json.loads(report.read_text()).get("env_config")
    path = train_agent(reward_file, out, TrainConfig(algo=algo.value, steps=steps, n_envs=n_envs, env_config=cfg, seed=seed,
                                                     terminal=terminal, eval_every=eval_every, demos=demos,
                                                     crash_risk=crash_risk, reward_scale=reward_scale_option(reward_scale),
                                                     hyperparameters=hyper, overlap=overlap, keep_best=keep_best,
                                                     teacher_episodes=teacher_episodes, teacher_seed=teacher_seed,
                                                     teacher_beam=teacher_beam, teacher_reserve=teacher_reserve,
                                                     cache_dir=cache_dir, teacher_share=teacher_share,
                                                     teacher_margin=teacher_margin, teacher_pretrain=teacher_pretrain,
                                                     teacher_margin_spread=teacher_margin_spread),
                       progress=True)
    console.print(f"[green]trained[/] {algo.value} for {steps} steps: {path}")


def _generic_target(agent: str, env: Optional[str], env_kwargs: Optional[str]) -> tuple[dict, object | None] | None:
    """The env config and learned reward to evaluate ``agent`` with, when it is not a highway agent (else ``None``)."""
    given = _env_option(env, env_kwargs)
    if generic_agents.is_agent_dir(agent):
        meta = generic_agents.read_agent(agent)
        own = meta.get("env")
        if own is None and given is None:
            return None  # a highway agent directory
        reward = load_reward(pathlib.Path(agent) / meta["reward"]) if meta.get("reward") else None
        return given or own, reward
    if agent.startswith("expert:"):
        return None
    if given is None:
        raise typer.BadParameter(f"{agent!r} is not an agent directory: name the env with --env", param_hint="--env")
    return given, None


@app.command("evaluate")
def evaluate_command(
    agent: str = typer.Argument(..., help="An agent directory (irl-gym train / bc), expert:STYLE (highway), or with --env: random, an SB3 .zip, module:function or path/to/file.py:function."),
    episodes: int = typer.Option(10, min=1, help="Episodes (seeds SEED ... SEED+N-1)."),
    seed: int = typer.Option(100, help="First reset seed (held-out seeds by convention start at 100)."),
    env: Optional[str] = typer.Option(None, "--env", help="Evaluate in this Gymnasium env (default: the agent's own)."),
    env_kwargs: Optional[str] = typer.Option(None, help="With --env: keyword arguments of gymnasium.make (JSON)."),
    env_config: Optional[str] = typer.Option(None, help="highway-env overrides on top of the agent's own config (e.g. a shifted traffic)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON: n_episodes, env_return (mean, ci95, per_episode), learned_return, ..."),
    workers: int = typer.Option(1, min=1, help="Other envs than highway: episodes evaluated in parallel (each loads the agent seeded with its reset seed, so the numbers do not depend on this)."),
    backend: Optional[Backend] = typer.Option(None, help=BACKEND_HELP),
    ray_address: Optional[str] = typer.Option(None, help=RAY_ADDRESS_HELP),
):
    """The env's return (and the learned return, for an agent trained on a learned reward) over held-out seeds; for
    highway-env also the style metrics."""
    use_backend(backend, ray_address)
    target = _generic_target(agent, env, env_kwargs)
    if target is not None:
        cfg, reward = target
        probe = make_env(cfg)
        generic_agents.load_agent(agent, probe, seed=seed)  # a spec that does not fit the env fails here, before any work
        probe.close()
        res = evaluate_agent_spec(agent, cfg, episodes=episodes, seed=seed, reward=reward, workers=workers,
                                  progress=not as_json) | {"agent": agent, "env": cfg}
        if as_json:
            typer.echo(json.dumps(res, indent=2))
            return
        r = res["env_return"]
        ci = "" if r["ci95"][0] is None else f" (95 % CI {r['ci95'][0]:.3f}, {r['ci95'][1]:.3f})"
        console.print(f"{agent} in {cfg['id']}, {episodes} episodes from seed {seed}: env return {r['mean']:.3f}{ci}")
        if res["learned_return"] is not None:
            console.print(f"learned return {res['learned_return']['mean']:.3f}")
        return
    _evaluate_highway(agent, episodes, seed, parse_json_option(env_config, "--env-config"), as_json)


def _evaluate_highway(agent: str, episodes: int, seed: int, cfg: dict | None, as_json: bool) -> None:
    try:
        res = evaluate_agent(agent, episodes=episodes, seed=seed, env_config=cfg)
    except (FileNotFoundError, ValueError) as e:
        raise typer.BadParameter(str(e), param_hint="AGENT") from None
    per_episode = [float(ep.rewards.sum()) for ep in res["episodes"]]
    if as_json:
        out = {"agent": res["agent"], "kind": res["kind"], "seeds": res["seeds"], "n_episodes": len(res["seeds"]),
               "metrics": metrics_to_json(res["metrics"]),
               "env_return": dict(zip(("mean", "ci95_low", "ci95_high"), res["env_return"]))
               | {"ci95": list(res["env_return"][1:]), "per_episode": per_episode}}
        if res["learned_return"] is not None:
            out["learned_return"] = dict(zip(("mean", "ci95_low", "ci95_high"), res["learned_return"])) | {"ci95": list(res["learned_return"][1:])}
        typer.echo(json.dumps(out, indent=2))
        return
    console.print(format_metrics_table(res["metrics"], title=f"{agent} ({res['kind']})"))
    m, lo, hi = res["env_return"]
    console.print(f"env return: {m:.3f} [{lo:.3f}, {hi:.3f}]")
    if res["learned_return"] is not None:
        m, lo, hi = res["learned_return"]
        console.print(f"learned return: {m:.3f} [{lo:.3f}, {hi:.3f}]")
