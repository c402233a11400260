"""The ``irl-gym`` command line: record demonstrations, inspect datasets, learn and evaluate rewards.

Each command is a thin layer over the library: it parses and validates options, then calls one
library function. Run ``irl-gym COMMAND --help`` for the options of each.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
from enum import Enum
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from irl_gym.atomic import write_text_atomic
from irl_gym.highway.experts import STYLES
from irl_gym.highway.recording import record_style
from irl_gym.highway.cioc.learn import record_cioc_demos
from irl_gym import demos
from irl_gym.highway.metrics import format_metrics_table, metrics_to_json, style_metrics
from irl_gym.trajectory.learn import LearnConfig, learn as learn_reward
from irl_gym.trajectory.rollout import default_cache_dir
from irl_gym.highway.agents import read_agent
from irl_gym.highway.cioc.learn import learn_cioc
from irl_gym.features import make_feature_map
from irl_gym.highway.training import TrainConfig, train_agent
from irl_gym.highway.agents import save_bc_agent
from irl_gym.bc import BCConfig, train_bc
from irl_gym.highway.agents import observation_of
from irl_gym.trajectory.learn import env_config_of
from irl_gym.highway.agents import evaluate_agent
from irl_gym.highway.metrics import format_metrics_table, metrics_to_json
from irl_gym.highway.pipeline import run as run_pipeline
from irl_gym.highway.resume import StageMismatch
from irl_gym.highway.run_config import RunConfig

app = typer.Typer(
    name="irl-gym",
    help="Inverse reinforcement learning for Gymnasium: record demos, learn rewards, train agents on them.",
    no_args_is_help=True,
    add_completion=False,
)
console = Console()


Style = Enum("Style", {s: s for s in STYLES}, type=str)
"""The expert styles (:data:`irl_gym.highway.experts.STYLES`)."""


def parse_json_option(value: Optional[str], name: str) -> Optional[dict]:
    """Parse a ``--env-config`` style option: inline JSON or a path to a JSON file."""
    if value is None:
        return None
    text = value
    p = pathlib.Path(value)
    if not value.lstrip().startswith("{") and p.is_file():
        text = p.read_text()
    try:
        out = json.loads(text)
    except json.JSONDecodeError as e:
        raise typer.BadParameter(f"{name} must be a JSON object or a JSON file, got {value!r} ({e})") from None
    if not isinstance(out, dict):
        raise typer.BadParameter(f"{name} must be a JSON object, got {type(out).__name__}")
    return out


@app.command()
def record(
    style: Style = typer.Option(Style.tailgating, help="Driving style of the scripted expert."),
    episodes: int = typer.Option(4, min=1, help="Number of episodes to record."),
    seed: int = typer.Option(0, help="Episode i is reset with seed SEED+i."),
    out: pathlib.Path = typer.Option(pathlib.Path("runs/demos"), help="Dataset directory to create (Minari format)."),
    noise: float = typer.Option(0.0, min=0.0, max=1.0, help="Probability of a random (suboptimal) action per step."),
    workers: int = typer.Option(1, min=1, help="Parallel worker processes."),
    env_config: Optional[str] = typer.Option(None, help="highway-env config overrides: JSON object or JSON file."),
    video: Optional[pathlib.Path] = typer.Option(None, help="Write a GIF of the first episode here."),
    continuous: bool = typer.Option(False, "--continuous", help="Record continuous (acceleration, steering) sub-step scenes for --algo cioc instead of a Minari dataset."),
):
    """Record scripted highway-env expert demonstrations into a Minari dataset."""
    cfg = parse_json_option(env_config, "--env-config")
    if continuous:

        paths = record_cioc_demos(style.value, range(seed, seed + episodes), out, config=cfg, noise=noise)
        console.print(f"[green]recorded[/] {len(paths)} continuous {style.value} scenes into {out}")
        return

    path = record_style(style.value, episodes=episodes, seed=seed, out=out, noise=noise, workers=workers,
                        env_config=cfg, video=video, progress=True)
    console.print(f"[green]recorded[/] {episodes} {style.value} episodes into {path}")
    if video:
        console.print(f"video: {video}")


@app.command()
def metrics(
    demos_dir: pathlib.Path = typer.Argument(..., help="A dataset recorded with highway measurements."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
):
    """Style metrics (speed, collisions, time behind/in front, lane changes, clearance, headway) of a dataset."""

    m = style_metrics(demos.load(demos_dir))
    if as_json:
        typer.echo(json.dumps(metrics_to_json(m), indent=2))
    else:
        console.print(format_metrics_table(m, title=str(demos_dir)))


class Algo(str, Enum):
    maxent = "maxent"
    mmp = "mmp"
    cioc = "cioc"


class RewardKind(str, Enum):
    linear = "linear"
    neural = "neural"
    gp = "gp"


def _sparkline(values, width: int = 12) -> str:
    """A few evenly spaced values of a curve, for the terminal."""
    if not values:
        return "-"
    idx = sorted(set(int(round(i)) for i in np.linspace(0, len(values) - 1, min(width, len(values)))))
    return " ".join(f"{values[i]:.4g}" for i in idx)


@app.command()
def learn(
    demos_dir: pathlib.Path = typer.Argument(..., help="Demonstrations recorded with a feature map (e.g. irl-gym record)."),
    algo: Algo = typer.Option(Algo.maxent, help="maxent (trajectory-level MaxEnt IRL) or mmp (Maximum Margin Planning)."),
    out: pathlib.Path = typer.Option(..., help="Reward file to write (.npz); a .json report is written beside it."),
    candidates: int = typer.Option(32, min=1, help="Proposal trajectories per demo."),
    workers: int = typer.Option(1, min=1, help="Worker processes for candidate rollouts and plans."),
    rounds: int = typer.Option(3, min=0, help="Constraint-generation rounds (plans under the current reward join the candidates)."),
    beam: int = typer.Option(2, min=1, help="Beam width of the constraint-generation planner."),
    reserve: int = typer.Option(1, min=0, help="Safe nodes the planner keeps beside its beam (avoids dead ends that end in a crash)."),
    plan_demos: Optional[int] = typer.Option(None, min=1, help="Demos planned per constraint-generation round, a rotating subset (default: all; irl-gym run --full plans 10)."),
    reward: RewardKind = typer.Option(RewardKind.linear, help="linear (default), neural (torch MLP per step; maxent) or gp (cioc)."),
    cache_dir: Optional[pathlib.Path] = typer.Option(None, help="Candidate cache (default: $IRL_GYM_CACHE or ~/.cache/irl-gym)."),
    no_cache: bool = typer.Option(False, "--no-cache", help="Do not read or write the candidate cache."),
    seed: int = typer.Option(0, help="Seed of the proposal library."),
    features: str = typer.Option("auto", help="Feature map to learn over: auto (highway_style for demos recorded with the highway map, else the recorded one), recorded (the demos' own) or a registered kind, e.g. highway_style (highway features plus speed and headway bumps; the demos are replayed with it)."),
    crash: str = typer.Option("infeasible", help="Crashes: infeasible (crashed candidates leave the support; the reward gets a crash_reward) or absorbing (valued as the stopped crash state)."),
    gp_beta: str = typer.Option("select", help="--algo cioc --reward gp: the GP residual's capacity (kernel scale β): select (by leave-one-scene-out likelihood on the demos; 0 = linear is a candidate), learned (under its prior, no selection) or a fixed β >= 0."),
    policy_candidates: list[pathlib.Path] = typer.Option([], "--policy-candidates", help="An agent directory (SB3 agent or BC policy, e.g. one trained on an earlier reward; repeatable): it drives from every demo's start and each drive joins that demo's candidates, so the reward learns to rank what the agent did below the demo (policy-in-the-loop constraint generation; maxent/mmp)."),
):
    """Learn a reward from demonstrations (trajectory-level MaxEnt or MMP over candidate sets, or CIOC on
    continuous scenes recorded with `irl-gym record --continuous`)."""
    if algo == Algo.cioc:
        if reward == RewardKind.neural:
            raise typer.BadParameter("--algo cioc learns --reward linear or gp", param_hint="--reward")

        if gp_beta in ("select", "learned"):
            beta = None if gp_beta == "learned" else "select"
        else:
            try:
                beta = float(gp_beta)
            except ValueError:
                raise typer.BadParameter(f"select, learned or a number >= 0, got {gp_beta!r}", param_hint="--gp-beta") from None
            if not beta >= 0:
                raise typer.BadParameter(f"a kernel scale >= 0, got {gp_beta!r}", param_hint="--gp-beta")
        path = learn_cioc(demos_dir, reward_kind=reward.value, out=out, gp_beta=beta)
        console.print(f"[green]wrote[/] {path} (+ {pathlib.Path(path).with_suffix('.cioc.json').name})")
        return
    if reward == RewardKind.gp:
        raise typer.BadParameter("the GP reward is learned with --algo cioc", param_hint="--reward")

    d = demos.load(demos_dir)
    if features == "auto":
        recorded = (d.feature_map_config or {}).get("kind")
        features = "highway_style" if recorded == "highway" else "recorded"
    cache = None if no_cache else str(cache_dir or default_cache_dir())

    for a in policy_candidates:
        try:
            read_agent(a)
        except (OSError, ValueError) as e:
            raise typer.BadParameter(f"{a}: not an agent directory ({e})", param_hint="--policy-candidates") from None
    try:
        cfg = LearnConfig(algo=algo.value, candidates=candidates, rounds=rounds, beam=beam, reserve=reserve, workers=workers,
                          cache_dir=cache, seed=seed, reward=reward.value, crash=crash, plan_demos=plan_demos,
                          features=None if features == "recorded" else {"kind": features},
                          policy_candidates=tuple(str(a) for a in policy_candidates))
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    if cfg.features is not None:

        try:
            make_feature_map(cfg.features)
        except ValueError as e:
            raise typer.BadParameter(str(e), param_hint="--features") from None
    model, report = learn_reward(d, cfg, progress=True)
    path = model.save(out)
    report_path = write_text_atomic(path.with_suffix(".json"), report.to_json())
    if hasattr(model, "weights"):
        t = Table(title=f"learned reward ({algo.value}): reward = -cost, per step")
        t.add_column("feature")
        t.add_column("reward weight", justify="right")
        for name, w in sorted(zip(model.feature_names, model.weights), key=lambda x: -abs(x[1])):
            t.add_row(name, f"{w:+.4f}")
        console.print(t)
    c = Table(title="training curve (objective: MaxEnt mean NLL / MMP mean hinge; gap: |phi_D - E phi|)")
    for col in ("round", "candidates/demo", "iterations", "objective", "gap"):
        c.add_column(col)
    for r in report.curves:
        c.add_row(str(r["round"]), str(r["candidates"]), str(r["iterations"]), _sparkline(r["objective"]), _sparkline(r["gap"]))
    console.print(c)
    for pc in report.policy_candidates:
        margin = "n/a (every drive crashed)" if pc["demo_margin"] is None else f"{pc['demo_margin']:+.3f}"
        console.print(f"policy candidate {pc['agent']}: {pc['drives']} drives, {pc['crashed']} crashed; "
                      f"mean margin of the demo over the agent's drive under the learned reward: {margin}")
    console.print(f"timings: " + ", ".join(f"{k} {v:.1f}" for k, v in report.timings_s.items()))
    console.print(f"[green]wrote[/] {path} and {report_path}")


class RLAlgo(str, Enum):
    dqn = "dqn"
    ppo = "ppo"


def _reward_scale_option(value: str | None):
    if value is None or value == "huber":
        return value
    try:
        return float(value)
    except ValueError:
        raise typer.BadParameter(f"--reward-scale must be 'huber' or a positive number, got {value!r}") from None


@app.command()
def train(
    reward_file: pathlib.Path = typer.Argument(..., help="A learned reward (.npz from irl-gym learn)."),
    algo: RLAlgo = typer.Option(RLAlgo.dqn, help="SB3 algorithm."),
    steps: int = typer.Option(20_000, min=1, help="Environment steps (highway-env's DQN reference: 2e4)."),
    out: pathlib.Path = typer.Option(..., help="Agent directory to write (model.zip, agent.json, tb/, checkpoints/)."),
    n_envs: int = typer.Option(1, min=1, help="Parallel subprocess envs."),
    env_config: Optional[str] = typer.Option(None, help="highway-env config overrides: JSON object or JSON file (default: the reward's demos' config if recorded beside it)."),
    seed: int = typer.Option(0, help="Seed of SB3 and the envs."),
    terminal: str = typer.Option("auto", help="Crash valuation: auto (infeasible for rewards learned with crashes infeasible, else absorbing), infeasible (crash worth the reward's crash_reward to the horizon), absorbing (the stopped crash state persists to the horizon) or plain."),
    eval_every: int = typer.Option(5_000, min=0, help="Steps between style evaluations on held-out seeds (0: none)."),
    demos: Optional[str] = typer.Option(None, help="DQN only: prefill the replay buffer with these demonstrations (Minari dataset), replayed in the training env and relabelled by the learned reward (DQfD-style; needs the demos' env config)."),
    reward_scale: Optional[str] = typer.Option(None, help="Factor on the agent's reward (crash value included): a positive number, or huber (DQN: keep every return within the quadratic zone of its Huber TD loss, so a crash risk lowers Q by its expected cost; see irl_gym.highway.agents.huber_reward_scale). Default: 1."),
    crash_risk: Optional[float] = typer.Option(None, help="With --demos and crash valuation infeasible: the crash risk q in (0, 1) never worth a gain; the crash is worth lo - (hi - lo)(1 - q)/q per step (lo, hi: the demos' per-step learned rewards), in place of the reward's crash_reward (default: the reward's crash_reward, which is q = 1/2 over the learner's support)."),
    hyperparameters: Optional[str] = typer.Option(None, help='SB3 keyword arguments over the defaults (highway-env\'s reference), JSON object or file, e.g. \'{"gamma": 0.95}\'.'),
):
    """Train an SB3 agent (DQN/PPO) on LearnedReward(highway-fast-v0)."""

    cfg = parse_json_option(env_config, "--env-config")
    if cfg is None:
        report = reward_file.with_suffix(".json")
        if report.is_file():
            cfg = json.loads(report.read_text()).get("env_config")
    path = train_agent(reward_file, out, TrainConfig(algo=algo.value, steps=steps, n_envs=n_envs, env_config=cfg, seed=seed,
                                                     terminal=terminal, eval_every=eval_every, demos=demos,
                                                     crash_risk=crash_risk, reward_scale=_reward_scale_option(reward_scale),
                                                     hyperparameters=parse_json_option(hyperparameters, "--hyperparameters")),
                           progress=True)
    console.print(f"[green]trained[/] {algo.value} for {steps} steps: {path}")


@app.command()
def bc(
    demos_dir: pathlib.Path = typer.Argument(..., help="Any Minari dataset with Box/Discrete spaces."),
    out: pathlib.Path = typer.Option(..., help="Agent directory to write (policy.npz, agent.json)."),
    epochs: int = typer.Option(300, min=1, help="Maximum epochs (early stopping on held-out episodes)."),
    patience: int = typer.Option(15, min=1, help="Epochs without held-out improvement before stopping."),
    val_fraction: float = typer.Option(0.2, min=0.0, max=0.9, help="Fraction of episodes held out."),
    seed: int = typer.Option(0, help="Seed of the split, initialisation and minibatches."),
):
    """Behaviour cloning: a torch policy observation -> action, fitted to the recorded episodes."""

    d = demos.load(demos_dir)
    policy = train_bc(d, BCConfig(max_epochs=epochs, patience=patience, val_fraction=val_fraction, seed=seed), progress=True)
    save_bc_agent(policy, out, env_config_of(d), observation_of(d))
    h = policy.history
    acc = h.val_accuracy[h.best_epoch] if h.val_accuracy else float("nan")
    console.print(f"[green]BC[/] best epoch {h.best_epoch} of {len(h.val_loss)}: held-out loss {h.val_loss[h.best_epoch]:.4f}, accuracy {acc:.3f} -> {out}")


@app.command()
def evaluate(
    agent_dir: str = typer.Argument(..., help="Agent directory (irl-gym train / bc) or expert:STYLE."),
    episodes: int = typer.Option(10, min=1, help="Episodes (seeds SEED ... SEED+N-1)."),
    seed: int = typer.Option(100, help="First reset seed (held-out seeds by convention start at 100)."),
    env_config: Optional[str] = typer.Option(None, help="highway-env overrides on top of the agent's own config (e.g. a shifted traffic)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Style metrics and env return of an SB3 agent, a BC policy or a scripted expert."""

    cfg = parse_json_option(env_config, "--env-config")
    try:
        res = evaluate_agent(agent_dir, episodes=episodes, seed=seed, env_config=cfg)
    except (FileNotFoundError, ValueError) as e:
        raise typer.BadParameter(str(e), param_hint="AGENT_DIR") from None
    if as_json:
        out = {"agent": res["agent"], "kind": res["kind"], "seeds": res["seeds"], "metrics": metrics_to_json(res["metrics"]),
               "env_return": dict(zip(("mean", "ci95_low", "ci95_high"), res["env_return"]))}
        if res["learned_return"] is not None:
            out["learned_return"] = dict(zip(("mean", "ci95_low", "ci95_high"), res["learned_return"]))
        typer.echo(json.dumps(out, indent=2))
        return
    console.print(format_metrics_table(res["metrics"], title=f"{agent_dir} ({res['kind']})"))
    m, lo, hi = res["env_return"]
    console.print(f"env return: {m:.3f} [{lo:.3f}, {hi:.3f}]")
    if res["learned_return"] is not None:
        m, lo, hi = res["learned_return"]
        console.print(f"learned return: {m:.3f} [{lo:.3f}, {hi:.3f}]")


StyleOrAll = Enum("StyleOrAll", {s: s for s in (*STYLES, "all")}, type=str)


class AlgoOrAll(str, Enum):
    maxent = "maxent"
    mmp = "mmp"
    all = "all"


@app.command()
def run(
    style: StyleOrAll = typer.Option(StyleOrAll.tailgating, help="Style(s) to learn."),
    algo: AlgoOrAll = typer.Option(AlgoOrAll.maxent, help="IRL algorithm(s)."),
    quick: bool = typer.Option(False, "--quick", help="Tiny sizes (≈2 min): a smoke run of the whole pipeline."),
    full: bool = typer.Option(False, "--full", help="Flagship sizes (20 demos per style, 16 candidates per demo, 3 rounds, 20 held-out episodes; DQN 5e4 steps with --reward-scale huber)."),
    out: pathlib.Path = typer.Option(pathlib.Path("runs/report"), help="Report folder (report.md, results.json, PNGs, GIFs; work/ holds datasets, rewards, agents)."),
    workers: int = typer.Option(2, min=1, help="Worker processes."),
    rl_steps: Optional[int] = typer.Option(None, min=1, help="Override the SB3 steps per agent."),
    rl_algo: Optional[RLAlgo] = typer.Option(None, help="Override the SB3 algorithm (default dqn)."),
    reward_scale: Optional[str] = typer.Option(None, help="The SB3 agents' reward factor: huber, a positive number, or 1 (see irl-gym train --help). Default: huber for DQN (its Huber loss), 1 for PPO."),
    rl_hyperparameters: Optional[str] = typer.Option(None, help="Override the SB3 keyword arguments (JSON object or file), e.g. '{\"gamma\": 0.95}'."),
    rl_demos: Optional[bool] = typer.Option(None, "--rl-demos/--no-rl-demos", help="Prefill each DQN's replay buffer with its style's demos."),
    rl_crash_risk: Optional[float] = typer.Option(None, help="The SB3 agents' crash value from their style's demos: a crash risk q in (0, 1) is never worth a gain (see irl-gym train --crash-risk). Default: the reward's crash_reward (q = 1/2)."),
    planner: bool = typer.Option(True, "--planner/--no-planner", help="Also evaluate the beam-search planner driving with each learned reward (IRL without RL; the slowest evaluation)."),
    seed: int = typer.Option(0, help="Seed of demos, proposals, SB3 and BC."),
    rl_seeds: int = typer.Option(1, min=1, help="SB3 agents per learned reward, at seeds SEED, SEED+1, ...: each gets its own table row (irl-ALGO-seedN) and the report counts how many meet the bar."),
):
    """The main job: record demos -> learn rewards -> train SB3 agents -> BC -> evaluate -> report."""

    if quick and full:
        raise typer.BadParameter("choose one of --quick and --full")
    styles = STYLES if style == StyleOrAll.all else (style.value,)
    algos = ("maxent", "mmp") if algo == AlgoOrAll.all else (algo.value,)
    kw = dict(styles=styles, algos=algos, workers=workers, seed=seed, planner_agents=planner, rl_seeds=rl_seeds)
    if rl_steps is not None:
        kw["rl_steps"] = rl_steps
    if rl_algo is not None:
        kw["rl_algo"] = rl_algo.value
    if reward_scale is not None:
        kw["rl_reward_scale"] = _reward_scale_option(reward_scale)
    if rl_hyperparameters is not None:
        kw["rl_hyperparameters"] = parse_json_option(rl_hyperparameters, "--rl-hyperparameters")
    if rl_demos is not None:
        kw["rl_demos"] = rl_demos
    if rl_crash_risk is not None:
        if not 0 < rl_crash_risk < 1:
            raise typer.BadParameter(f"must be in (0, 1), got {rl_crash_risk}", param_hint="--rl-crash-risk")
        kw["rl_crash_risk"] = rl_crash_risk
    cfg = RunConfig.quick(**kw) if quick else RunConfig.full(**kw) if full else RunConfig.from_flat(**kw)
    try:
        results = run_pipeline(out, cfg, progress=True, log=lambda m: console.print(f"[bold cyan]run[/] {m}"))
    except StageMismatch as e:
        raise typer.BadParameter(str(e), param_hint="--out") from None
    t = Table(title="held-out seeds, default traffic: nearest expert")
    for col in ("agent", "nearest expert", "own-style distance", "collision rate", "bar"):
        t.add_column(col)
    for name, r in results["styles"]["table"].items():
        t.add_row(name, r["nearest_expert"] + (" ✓" if r["correct"] else " ✗"), f"{r['distance_to_own_expert']:.2f}",
                  f"{r['collision_rate']:.2f}", "✓" if r["meets_bar"] else "✗")
    console.print(t)
    console.print(f"[green]report[/] {out / 'report.md'} ({results['timings_s']['total']:.0f} s)")


@app.command()
def inspect(demos_dir: pathlib.Path = typer.Argument(..., help="Any Minari dataset (path or dataset id).")):
    """Summarise a Minari dataset: spaces, episodes, steps, features."""

    d = demos.load(demos_dir)
    t = Table(title=str(demos_dir), show_header=False)
    t.add_row("episodes", str(len(d)))
    t.add_row("steps", str(sum(len(e) for e in d)))
    t.add_row("observation space", str(d.observation_space))
    t.add_row("action space", str(d.action_space))
    t.add_row("terminated / truncated", f"{sum(e.terminated for e in d)} / {sum(e.truncated for e in d)}")
    t.add_row("features", ", ".join(d.feature_names) or "-")
    console.print(t)


USER_ERRORS = (FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError, ValueError)
"""Errors that come from what the user asked for (a wrong path, a bad reward file or env config, a dataset of
another env): one line and exit code 2 instead of a traceback, unless ``--debug`` or ``IRL_GYM_DEBUG=1``."""


def debug_enabled() -> bool:
    """Whether tracebacks are shown (``--debug`` or ``IRL_GYM_DEBUG=1``)."""
    return os.environ.get("IRL_GYM_DEBUG", "") not in ("", "0")


@app.callback()
def _options(debug: bool = typer.Option(False, "--debug", help="Show the full traceback of an error (also IRL_GYM_DEBUG=1).")):
    """Inverse reinforcement learning for Gymnasium: record demos, learn rewards, train agents on them."""
    if debug:
        os.environ["IRL_GYM_DEBUG"] = "1"


def main() -> None:
    """The ``irl-gym`` entry point: the Typer app, with user errors as one line and exit code 2."""
    try:
        app()  # usage errors: Typer's own message, exit code 2
    except USER_ERRORS as e:
        if debug_enabled():
            raise
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"irl-gym: error: {msg} (--debug shows the traceback)", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":  # pragma: no cover
    main()
