"""``irl-gym run``: the highway main job (demos -> rewards -> SB3 agents and BC -> evaluation -> report)."""

from __future__ import annotations

import pathlib
from enum import Enum
from typing import Optional

import typer
from rich.table import Table

from irl_gym.cli.common import BACKEND_HELP, RAY_ADDRESS_HELP, Backend, StyleOrAll, app, console, parse_json_option, reward_scale_option, use_backend
from irl_gym.features import make_feature_map
from irl_gym.highway.experts import STYLES
from irl_gym.highway.pipeline import run as run_pipeline
from irl_gym.highway.resume import StageMismatch
from irl_gym.highway.run_config import RunConfig
from irl_gym.trajectory.learn import CALIBRATE_CONSTRAINTS, CANDIDATE_WEIGHTS


class RLAlgo(str, Enum):
    dqn = "dqn"
    ppo = "ppo"


class AlgoOrAll(str, Enum):
    maxent = "maxent"
    mmp = "mmp"
    all = "all"


def features_option(text: str) -> dict:
    """``--features``: a JSON object of :class:`~irl_gym.highway.features.HighwayStyleFeatures` options, or a whole
    feature-map config (with ``kind``); checked by building the map."""
    opts = parse_json_option(text, "--features")
    if not isinstance(opts, dict):
        raise typer.BadParameter("expected a JSON object of feature-map options", param_hint="--features")
    config = opts if "kind" in opts else {"kind": "highway_style", **opts}
    try:
        return make_feature_map(config).config()
    except (TypeError, ValueError) as e:
        raise typer.BadParameter(f"{config}: {e}", param_hint="--features") from None


@app.command()
def run(
    style: StyleOrAll = typer.Option(StyleOrAll.tailgating, help="Style(s) to learn."),
    algo: AlgoOrAll = typer.Option(AlgoOrAll.maxent, help="IRL algorithm(s)."),
    quick: bool = typer.Option(False, "--quick", help="Tiny sizes (≈2 min): a smoke run of the whole pipeline."),
    full: bool = typer.Option(False, "--full", help="Flagship sizes (20 demos per style, 16 candidates per demo, 3 rounds, 20 held-out episodes; DQN 5e4 steps with --reward-scale huber)."),
    out: pathlib.Path = typer.Option(pathlib.Path("runs/report"), help="Report folder (report.md, results.json, PNGs, GIFs; work/ holds datasets, rewards, agents)."),
    workers: int = typer.Option(2, min=1, help="Worker processes."),
    rl_steps: Optional[int] = typer.Option(None, min=1, help="Override the SB3 steps per agent (default 3e4; --quick 300, --full 5e4)."),
    rl_algo: Optional[RLAlgo] = typer.Option(None, help="Override the SB3 algorithm (default dqn)."),
    rl_overlap: bool = typer.Option(False, "--rl-overlap", help="DQN on 2 or more envs per agent: run each gradient step while the envs step (see irl-gym train --overlap)."),
    n_envs: Optional[int] = typer.Option(None, min=1, help="Envs per SB3 agent (default 2; --quick 1). The run trains WORKERS // N_ENVS agents at a time: with --n-envs 1 and 2 workers, two agents train side by side, which gives more steps/s in all than one agent on two envs."),
    reward_scale: Optional[str] = typer.Option(None, help="The SB3 agents' reward factor: huber, a positive number, or 1 (see irl-gym train --help). Default: huber for DQN (its Huber loss), 1 for PPO."),
    rl_hyperparameters: Optional[str] = typer.Option(None, help="Override the SB3 keyword arguments (JSON object or file), e.g. '{\"gamma\": 0.95}'."),
    rl_demos: Optional[bool] = typer.Option(None, "--rl-demos/--no-rl-demos", help="Prefill each DQN's replay buffer with its style's demos."),
    rl_keep_best: bool = typer.Option(False, "--rl-keep-best", help="Each SB3 agent keeps the policy of its periodic evaluations with the highest learned return (see irl-gym train --keep-best)."),
    rl_teacher_episodes: Optional[int] = typer.Option(None, min=0, help="DQN: prefill each agent's replay buffer with this many drives of the planner under its reward (see irl-gym train --teacher-episodes; a buffer_size in --rl-hyperparameters above the steps keeps them throughout). Default 0."),
    rl_teacher_share: Optional[float] = typer.Option(None, min=0.0, max=0.99, help="DQN with --rl-teacher-episodes or --rl-demos: the fraction of every batch drawn from the prefilled transitions, kept for the whole run (see irl-gym train --teacher-share). Default 0."),
    rl_teacher_margin: Optional[float] = typer.Option(None, min=0.0, help="DQN with --rl-teacher-episodes or --rl-demos: DQfD's large-margin loss on the prefilled transitions, in learned reward per step (see irl-gym train --teacher-margin). Default 0."),
    rl_teacher_margin_spread: Optional[float] = typer.Option(None, min=0.0, help="DQN with --rl-teacher-episodes: the margin as this fraction of the spread of the style's demos' per-step learned rewards, in place of --rl-teacher-margin (see irl-gym train --teacher-margin-spread). Default 0."),
    rl_teacher_pretrain: Optional[int] = typer.Option(None, min=0, help="DQN with --rl-teacher-episodes or --rl-demos: gradient steps on the prefilled transitions alone before each agent drives (see irl-gym train --teacher-pretrain). Default 0."),
    rl_crash_risk: Optional[float] = typer.Option(None, help="The SB3 agents' crash value from their style's demos: a crash risk q in (0, 1) is never worth a gain (see irl-gym train --crash-risk). Default: 0.25 for the default sizes; the reward's crash_reward (q = 1/2) with --quick and --full."),
    planner: bool = typer.Option(True, "--planner/--no-planner", help="Also evaluate the beam-search planner driving with each learned reward (IRL without RL; the slowest evaluation)."),
    rounds: Optional[int] = typer.Option(None, min=0, help="Override the constraint-generation rounds of each learned reward (default 3)."),
    plan_demos: Optional[int] = typer.Option(None, min=1, help="Override the demos planned per constraint-generation round (default 5; --full 10)."),
    all_plan_demos: bool = typer.Option(False, "--all-plan-demos", help="Plan every demo in every constraint-generation round."),
    refine_rounds: Optional[int] = typer.Option(None, min=0, help="Constraint-generation rounds after --rounds with a wider planner (--refine-beam, --refine-reserve; see irl-gym learn). Default 0."),
    refine_beam: Optional[int] = typer.Option(None, min=1, help="Beam width of the refinement rounds' planner (default 16)."),
    refine_reserve: Optional[int] = typer.Option(None, min=0, help="Safe reserve nodes of the refinement rounds' planner (default 4)."),
    feature_tolerance: Optional[float] = typer.Option(None, help="(> 0) stop constraint generation once a round's plans match the demos' feature expectations per step within this (see irl-gym learn). Default: always --rounds rounds."),
    average_rounds: Optional[int] = typer.Option(None, min=0, help="Each learned reward is the mean of its last this many fits' weights (see irl-gym learn). Default 0: the final fit."),
    candidate_weights: Optional[str] = typer.Option(None, help="MaxEnt's importance weights of the candidates: uniform (default) or proposal (each proposal, e.g. the perturbed replays, the plans, each expert family, weighs one trajectory; see irl-gym learn)."),
    calibrate_rounds: Optional[int] = typer.Option(None, min=0, help="Rounds of planner calibration after learning each reward (see irl-gym learn). Default 0."),
    calibrate_margin: Optional[float] = typer.Option(None, min=0.0, help="With --calibrate-rounds: how much more than each round's plans the demos must score, per step (see irl-gym learn). Default 0."),
    calibrate_constraints: Optional[str] = typer.Option(None, help="With --calibrate-rounds: calibration (default) or all (see irl-gym learn)."),
    planner_beam: Optional[int] = typer.Option(None, min=1, help="Beam width of the planner agents and the diagnostic's planner (default 3)."),
    planner_reserve: Optional[int] = typer.Option(None, min=0, help="Safe nodes the evaluation planner keeps beside its beam (default 2)."),
    diagnose: bool = typer.Option(True, "--diagnose/--no-diagnose", help="With the planner: the report's diagnostic of each learned reward (the expert, the demos, the planner and the SB3 agents side by side: learned return, feature expectations, style metrics, held-out likelihood)."),
    seed: int = typer.Option(0, help="Seed of demos, proposals, SB3 and BC."),
    backend: Optional[Backend] = typer.Option(None, help=BACKEND_HELP + " The SB3 agents train as tasks of N_ENVS CPUs each, rollouts, plans and evaluations as tasks of one; the report is written here."),
    ray_address: Optional[str] = typer.Option(None, help=RAY_ADDRESS_HELP),
    features: Optional[str] = typer.Option(None, help="The style features' options as a JSON object, e.g. '{\"speed_width\": 2.5, \"headway_width\": 0.5}' (wider speed and headway bumps) or '{\"lane_change_gain\": true}'; a JSON object with a kind: that feature map (default: highway_style with its defaults)."),
    rl_seeds: int = typer.Option(1, min=1, help="SB3 agents per learned reward, at seeds SEED, SEED+1, ...: each gets its own table row (irl-ALGO-seedN) and the report counts how many meet the bar."),
):
    """The main job: record demos -> learn rewards -> train SB3 agents -> BC -> evaluate -> report."""

    if quick and full:
        raise typer.BadParameter("choose one of --quick and --full")
    use_backend(backend, ray_address)
    styles = STYLES if style == StyleOrAll.all else (style.value,)
    algos = ("maxent", "mmp") if algo == AlgoOrAll.all else (algo.value,)
    kw = dict(styles=styles, algos=algos, workers=workers, seed=seed, planner_agents=planner, rl_seeds=rl_seeds, diagnose=diagnose)
    if rl_steps is not None:
        kw["rl_steps"] = rl_steps
    if plan_demos is not None and all_plan_demos:
        raise typer.BadParameter("choose one of --plan-demos and --all-plan-demos", param_hint="--plan-demos")
    if feature_tolerance is not None and not feature_tolerance > 0:
        raise typer.BadParameter(f"must be > 0, got {feature_tolerance}", param_hint="--feature-tolerance")
    if candidate_weights is not None and candidate_weights not in CANDIDATE_WEIGHTS:
        raise typer.BadParameter(f"must be one of {', '.join(CANDIDATE_WEIGHTS)}, got {candidate_weights!r}",
                                 param_hint="--candidate-weights")
    if calibrate_constraints is not None and calibrate_constraints not in CALIBRATE_CONSTRAINTS:
        raise typer.BadParameter(f"must be one of {', '.join(CALIBRATE_CONSTRAINTS)}, got {calibrate_constraints!r}",
                                 param_hint="--calibrate-constraints")
    for name, value in (("rounds", rounds), ("plan_demos", plan_demos), ("planner_beam", planner_beam),
                        ("planner_reserve", planner_reserve), ("refine_rounds", refine_rounds), ("refine_beam", refine_beam),
                        ("refine_reserve", refine_reserve), ("feature_tolerance", feature_tolerance),
                        ("average_rounds", average_rounds), ("calibrate_rounds", calibrate_rounds),
                        ("calibrate_margin", calibrate_margin), ("calibrate_constraints", calibrate_constraints),
                        ("candidate_weights", candidate_weights)):
        if value is not None:
            kw[name] = value
    if all_plan_demos:
        kw["plan_demos"] = None
    if rl_algo is not None:
        kw["rl_algo"] = rl_algo.value
    if n_envs is not None:
        kw["n_envs"] = n_envs
    if rl_overlap:
        if (rl_algo is not None and rl_algo.value != "dqn") or (n_envs is not None and n_envs < 2) or (quick and n_envs is None):
            raise typer.BadParameter("--rl-overlap overlaps DQN's gradient steps with 2 or more envs per agent (--n-envs)", param_hint="--rl-overlap")
        kw["rl_overlap"] = True
    if rl_keep_best:
        kw["rl_keep_best"] = True
    if rl_teacher_episodes is not None:
        if rl_teacher_episodes and rl_algo is not None and rl_algo.value != "dqn":
            raise typer.BadParameter("the teacher's plans prefill an off-policy replay buffer: use --rl-algo dqn", param_hint="--rl-teacher-episodes")
        kw["rl_teacher_episodes"] = rl_teacher_episodes
    if rl_teacher_margin and rl_teacher_margin_spread:
        raise typer.BadParameter("give --rl-teacher-margin or --rl-teacher-margin-spread, not both", param_hint="--rl-teacher-margin-spread")
    for name, value in (("rl_teacher_share", rl_teacher_share), ("rl_teacher_margin", rl_teacher_margin),
                        ("rl_teacher_margin_spread", rl_teacher_margin_spread), ("rl_teacher_pretrain", rl_teacher_pretrain)):
        if value:
            if (rl_algo is not None and rl_algo.value != "dqn") or not (rl_teacher_episodes or rl_demos):
                raise typer.BadParameter("acts on a DQN's prefilled transitions: use it with --rl-teacher-episodes or --rl-demos",
                                         param_hint="--" + name.replace("_", "-"))
            kw[name] = value
    if reward_scale is not None:
        kw["rl_reward_scale"] = reward_scale_option(reward_scale)
    if rl_hyperparameters is not None:
        kw["rl_hyperparameters"] = parse_json_option(rl_hyperparameters, "--rl-hyperparameters")
    if rl_demos is not None:
        kw["rl_demos"] = rl_demos
    if rl_crash_risk is not None:
        if not 0 < rl_crash_risk < 1:
            raise typer.BadParameter(f"must be in (0, 1), got {rl_crash_risk}", param_hint="--rl-crash-risk")
        kw["rl_crash_risk"] = rl_crash_risk
    if features is not None:
        kw["features"] = features_option(features)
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
