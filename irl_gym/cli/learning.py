"""``irl-gym learn``: a reward from demonstrations, for highway-env, any Gymnasium env, or a finite model."""

from __future__ import annotations

import json
import pathlib
from enum import Enum
from typing import Optional

import gymnasium as gym
import typer
from rich.table import Table

from irl_gym import demos
from irl_gym.atomic import write_text_atomic
from irl_gym.cli.imitating import RLChoice, learn_airl, learn_prefs
from irl_gym.cli.common import BACKEND_HELP, RAY_ADDRESS_HELP, Backend, app, console, is_highway_env, parse_json_option, sparkline, use_backend
from irl_gym.envspec import env_config_of as generic_env_config_of
from irl_gym.envspec import make_env
from irl_gym.features import ObservationActionFeatures, make_feature_map
from irl_gym.highway.agents import read_agent
from irl_gym.highway.cioc.learn import learn_cioc
from irl_gym.highway.diagnostic import diagnose, format_diagnostic, style_of
from irl_gym.tabular.env_learn import has_finite_model, learn_tabular
from irl_gym.trajectory.learn import LearnConfig, env_id_of
from irl_gym.trajectory.learn import learn as learn_reward
from irl_gym.trajectory.rollout import default_cache_dir


class Algo(str, Enum):
    maxent = "maxent"
    mmp = "mmp"
    cioc = "cioc"
    airl = "airl"
    preferences = "preferences"


class RewardKind(str, Enum):
    linear = "linear"
    neural = "neural"
    gp = "gp"


@app.command()
def learn(
    demos_dir: pathlib.Path = typer.Argument(..., help="Demonstrations (a Minari dataset, e.g. from irl-gym record)."),
    algo: Algo = typer.Option(Algo.maxent, help="maxent (MaxEnt IRL) or mmp (Maximum Margin Planning); cioc for continuous highway scenes; airl (adversarial IRL: a state-only reward and its SB3 generator) or preferences (a reward net from pairwise preferences over trajectory fragments, the env's reward as the synthetic oracle or --preferences labels)."),
    out: pathlib.Path = typer.Option(..., help="Reward file to write (.npz); a .json report is written beside it."),
    candidates: int = typer.Option(32, min=1, help="Proposal trajectories per demo."),
    workers: int = typer.Option(1, min=1, help="Worker processes for candidate rollouts and plans."),
    rounds: int = typer.Option(3, min=0, help="Constraint-generation rounds: plans under the current reward (highway) or an SB3 agent trained on it (other envs) join the candidates."),
    beam: int = typer.Option(2, min=1, help="highway: beam width of the constraint-generation planner."),
    reserve: int = typer.Option(1, min=0, help="highway: safe nodes the planner keeps beside its beam (avoids dead ends that end in a crash)."),
    refine_rounds: int = typer.Option(0, min=0, help="highway: constraint-generation rounds after --rounds with a wider planner (--refine-beam, --refine-reserve)."),
    refine_beam: int = typer.Option(16, min=1, help="highway: beam width of the refinement rounds' planner."),
    refine_reserve: int = typer.Option(4, min=0, help="highway: safe reserve nodes of the refinement rounds' planner."),
    feature_tolerance: Optional[float] = typer.Option(None, help="maxent/mmp: (> 0) stop constraint generation once a round's plans (or policy drives) match the demos' feature expectations per step within this (max over features); --rounds is then the most rounds (default: always --rounds rounds)."),
    average_rounds: int = typer.Option(0, min=0, help="maxent/mmp, linear: the reward is the mean of the last this many fits' weights (the final one included) instead of the final fit (0 or 1: the final fit)."),
    calibrate_rounds: int = typer.Option(0, min=0, help="maxent/mmp, linear, highway: after learning, rounds of planner calibration: plan from every demo's start with the refinement planner (--refine-beam, --refine-reserve) and, while the plans score above the demos, move the weights the least that makes the demos score at least as well as every round's plans (0: none)."),
    calibrate_margin: float = typer.Option(0.0, min=0.0, help="maxent/mmp with --calibrate-rounds: how much more than each round's plans the demos must score, in learned reward per step."),
    calibrate_constraints: str = typer.Option("calibration", help="maxent/mmp with --calibrate-rounds: the planned sets the demos must score at least as well as: calibration (the calibration rounds' plans) or all (every constraint-generation round's plans too)."),
    plan_demos: Optional[int] = typer.Option(None, min=1, help="highway: demos planned per constraint-generation round, a rotating subset (default: all; irl-gym run --full plans 10)."),
    reward: RewardKind = typer.Option(RewardKind.linear, help="linear (default), neural (torch MLP per step; maxent) or gp (cioc)."),
    cache_dir: Optional[pathlib.Path] = typer.Option(None, help="Candidate cache (default: $IRL_GYM_CACHE or ~/.cache/irl-gym)."),
    no_cache: bool = typer.Option(False, "--no-cache", help="Do not read or write the candidate cache."),
    seed: int = typer.Option(0, help="Seed of the proposal library."),
    features: str = typer.Option("auto", help="Feature map to learn over: auto (highway: highway_style for demos recorded with the highway map, else the recorded one; other envs: the recorded one, else observation and action with squares and an absorbing indicator), recorded, a registered kind (e.g. highway_style), a feature-map config as a JSON object, or (other envs) a JSON object without a kind: options of that default map, e.g. '{\"actions\": false}' for a state-only reward."),
    crash: str = typer.Option("auto", help="Episodes that end early: auto (highway: infeasible; other envs: absorbing), infeasible (crashed candidates leave the support; the reward gets a crash_reward) or absorbing (valued as the absorbing state to the horizon)."),
    policy_steps: int = typer.Option(20_000, min=1, help="Other envs: SB3 steps of each round's agent trained on the current reward (policy in the loop; its algorithm --rl-algo, its settings --hyperparameters and --n-envs)."),
    backend: Optional[Backend] = typer.Option(None, help=BACKEND_HELP + " Candidate rollouts and plans (--workers at a time); the candidate cache is read and written here."),
    ray_address: Optional[str] = typer.Option(None, help=RAY_ADDRESS_HELP),
    candidate_weights: str = typer.Option("uniform", help="maxent: importance weights of the candidates by how they were proposed: uniform (each counts once) or proposal (each proposal, e.g. perturbed replays, random actions, BC, a policy round, gets the same total weight)."),
    gp_beta: str = typer.Option("select", help="--algo cioc --reward gp: the GP residual's capacity (kernel scale β): select (by leave-one-scene-out likelihood on the demos; 0 = linear is a candidate), learned (under its prior, no selection) or a fixed β >= 0."),
    steps: Optional[int] = typer.Option(None, min=1, help="airl, preferences: SB3 env steps of the generator / the agent trained in the loop (default 100000)."),
    rl_algo: RLChoice = typer.Option(RLChoice.auto, help="airl, preferences, and maxent/mmp's policy rounds on envs other than highway: the SB3 agent (auto: ppo for Discrete actions, sac for Box)."),
    n_envs: Optional[int] = typer.Option(None, min=1, help="airl, preferences: the agent's parallel envs (default 8 for ppo, 1 for sac); maxent/mmp: the policy rounds' agent's (default 1)."),
    hyperparameters: Optional[str] = typer.Option(None, help='airl, preferences, and maxent/mmp\'s policy rounds: SB3 keyword arguments of the agent over the defaults, JSON object or file.'),
    policy_out: Optional[pathlib.Path] = typer.Option(None, help="airl, preferences: also write the SB3 agent trained with the reward (the generator) as an agent directory here."),
    comparisons: Optional[int] = typer.Option(None, min=0, help="preferences: synthetic oracle queries in total (default 200; 0 with --preferences: learn from those labels alone)."),
    fragment_length: Optional[int] = typer.Option(None, min=1, help="preferences: steps per trajectory fragment (default 50; a --preferences file's own length must match)."),
    preferences: Optional[pathlib.Path] = typer.Option(None, help="preferences: labelled fragment pairs (a .npz in the preferences file format, e.g. from people) to learn from beside the oracle's."),
    diagnose: bool = typer.Option(True, "--diagnose/--no-diagnose", help="highway maxent/mmp: after learning, compare the demonstrated style's expert (held-out seeds; the demos themselves when the dataset names no style), the planner under the learned reward and --diagnose-agent agents: learned return, feature expectations, style metrics, held-out likelihood, and which of three failures shows (JSON key 'diagnostic')."),
    diagnose_episodes: int = typer.Option(10, min=1, help="highway: held-out starts of the diagnostic (seeds --diagnose-seed, +1, ...)."),
    diagnose_seed: int = typer.Option(100, min=0, help="highway: first held-out reset seed of the diagnostic."),
    diagnose_agent: list[pathlib.Path] = typer.Option([], "--diagnose-agent", help="highway: an agent directory (e.g. an SB3 agent trained on this reward; repeatable) that the diagnostic also drives."),
    shaping_gamma: Optional[float] = typer.Option(None, help="Finite-model envs (exact tabular maxent/mmp): add potential-based shaping with the learned reward's own optimal value at this discount, in (0, 1). Give the agent's discount (SB3's default 0.99): its optimal policies stay the same and an SB3 agent learns them much faster. Default: no shaping."),
    policy_candidates: list[pathlib.Path] = typer.Option([], "--policy-candidates", help="An agent directory (SB3 agent or BC policy, e.g. one trained on an earlier reward; repeatable): it drives from every demo's start and each drive joins that demo's candidates, so the reward learns to rank what the agent did below the demo (policy-in-the-loop constraint generation; maxent/mmp)."),
):
    """Learn a reward from demonstrations: trajectory-level MaxEnt or MMP over candidate sets (highway-env and any
    Gymnasium env that replays from its reset seed), exact tabular MaxEnt/MMP for envs with a finite model
    (FrozenLake, Taxi, CliffWalking), or CIOC on continuous highway scenes (`irl-gym record --continuous`)."""
    use_backend(backend, ray_address)
    if algo in (Algo.airl, Algo.preferences):
        common = dict(steps=steps, rl_algo=rl_algo.value, n_envs=n_envs, hyperparameters=hyperparameters, seed=seed)
        if algo == Algo.airl:
            if preferences is not None or comparisons is not None or fragment_length is not None:
                raise typer.BadParameter("--preferences, --comparisons and --fragment-length are the preference learner's (--algo preferences)", param_hint="--algo")
            learn_airl(demos_dir, out, policy_out, **common)
        else:
            learn_prefs(demos_dir, out, policy_out, comparisons=comparisons, preferences=preferences, fragment_length=fragment_length, **common)
        return
    if algo == Algo.cioc:
        _learn_cioc(demos_dir, reward, out, gp_beta)
        return
    if reward == RewardKind.gp:
        raise typer.BadParameter("the GP reward is learned with --algo cioc", param_hint="--reward")
    d = demos.load(demos_dir)
    env_id = env_id_of(d)
    if not is_highway_env(env_id) and env_id is not None:
        env = make_env(generic_env_config_of(d))
        if has_finite_model(env):
            _learn_tabular(d, env, algo.value, out, shaping_gamma)
            return
    if shaping_gamma is not None:
        raise typer.BadParameter("shaping applies to envs with a finite model (exact tabular IRL: FrozenLake, Taxi, "
                                 "CliffWalking)", param_hint="--shaping-gamma")
    for hint, agents in (("--policy-candidates", policy_candidates), ("--diagnose-agent", diagnose_agent)):
        for a in agents:
            try:
                read_agent(a)
            except (OSError, ValueError) as e:
                raise typer.BadParameter(f"{a}: not an agent directory ({e})", param_hint=hint) from None
    if feature_tolerance is not None and not feature_tolerance > 0:
        raise typer.BadParameter(f"must be > 0, got {feature_tolerance}", param_hint="--feature-tolerance")
    policy_algo = rl_algo.value if rl_algo != RLChoice.auto else "sac" if isinstance(d.action_space, gym.spaces.Box) else "ppo"
    try:
        cfg = LearnConfig(algo=algo.value, candidates=candidates, rounds=rounds, beam=beam, reserve=reserve, workers=workers,
                          cache_dir=None if no_cache else str(cache_dir or default_cache_dir()), seed=seed,
                          reward=reward.value, crash=None if crash == "auto" else crash, plan_demos=plan_demos,
                          features=_features_option(features, d, env_id), policy_steps=policy_steps,
                          policy_candidates=tuple(str(a) for a in policy_candidates), candidate_weights=candidate_weights,
                          feature_tolerance=feature_tolerance, refine_rounds=refine_rounds, refine_beam=refine_beam,
                          refine_reserve=refine_reserve, average_rounds=average_rounds, calibrate_rounds=calibrate_rounds,
                          calibrate_margin=calibrate_margin, calibrate_constraints=calibrate_constraints, policy_algo=policy_algo,
                          policy_hyperparameters=parse_json_option(hyperparameters, "--hyperparameters"), policy_n_envs=n_envs or 1)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    model, report = learn_reward(d, cfg, progress=True)
    if not is_highway_env(env_id):
        model.env = report.env_config
    body = json.loads(report.to_json())
    if diagnose and is_highway_env(env_id):
        body["diagnostic"] = _diagnose(model, d, cfg, report, diagnose_episodes, diagnose_seed, diagnose_agent)
    path = model.save(out)
    report_path = write_text_atomic(path.with_suffix(".json"), json.dumps(body, indent=2))
    _print_report(model, report, algo.value)
    if "diagnostic" in body:
        console.print("[bold]diagnostic[/]: where the learned reward's behaviour differs from the demonstrated style")
        console.print(format_diagnostic(body["diagnostic"]), markup=False, highlight=False)
    console.print(f"[green]wrote[/] {path} and {report_path}")


def _diagnose(model, d, cfg: LearnConfig, report, episodes: int, first_seed: int, agents) -> dict:
    """The highway diagnostic of a just-learned reward (:func:`irl_gym.highway.diagnostic.diagnose`) with the
    learner's traffic, candidates and cache, and the run's planner evaluation settings (beam 3, reserve 2)."""
    style = style_of(d)
    console.print(f"diagnostic: the planner under the learned reward against "
                  + (f"the {style} expert from held-out seeds {first_seed}..{first_seed + episodes - 1}" if style
                     else "the demos from their own seeds (the dataset names no style)"))
    return diagnose(model, style=style, demos=d, seeds=range(first_seed, first_seed + episodes) if style else None,
                    env_config=report.env_config, agents=[str(a) for a in agents], crash=cfg.crash or "infeasible",
                    candidates=cfg.candidates, seed=cfg.seed, workers=cfg.workers, cache_dir=cfg.cache_dir, progress=True)


def _features_option(features: str, d, env_id: str | None) -> dict | None:
    """``--features`` as a feature-map config (``None``: the recorded one)."""
    if features == "auto":
        recorded = (d.feature_map_config or {}).get("kind")
        if is_highway_env(env_id) or env_id is None:
            return {"kind": "highway_style"} if recorded == "highway" else None
        if d.feature_map_config is not None and d[0].features is not None:
            return None
        return ObservationActionFeatures.default(d.observation_space, d.action_space).config()
    if features == "recorded":
        return None
    cfg = parse_json_option(features, "--features") if features.lstrip().startswith("{") else {"kind": features}
    if "kind" not in cfg and not is_highway_env(env_id):  # options of the default map, e.g. {"actions": false}
        try:
            return ObservationActionFeatures.default(d.observation_space, d.action_space, **cfg).config()
        except (ValueError, TypeError) as e:
            raise typer.BadParameter(f"options of the default feature map (observation_action): {e}",
                                     param_hint="--features") from None
    try:
        make_feature_map(cfg)
    except (ValueError, TypeError) as e:
        raise typer.BadParameter(str(e), param_hint="--features") from None
    return cfg


def _learn_cioc(demos_dir: pathlib.Path, reward: RewardKind, out: pathlib.Path, gp_beta: str) -> None:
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


def _learn_tabular(d, env, algo: str, out: pathlib.Path, shaping_gamma: float | None = None) -> None:
    if algo not in ("maxent", "mmp"):
        raise typer.BadParameter(f"a finite-model env learns with maxent or mmp, got {algo}", param_hint="--algo")
    if shaping_gamma is not None and not 0 < shaping_gamma < 1:
        raise typer.BadParameter(f"must lie in (0, 1) (the agent's discount), got {shaping_gamma}", param_hint="--shaping-gamma")
    console.print(f"[cyan]{env.spec.id}[/] has a finite model (P table): exact tabular {algo} "
                  f"(FiniteMDP.from_gymnasium), not sampled candidates")
    model, report = learn_tabular(d, env, algo=algo, shaping_gamma=shaping_gamma)
    model.env = generic_env_config_of(d)
    path = model.save(out)
    report_path = write_text_atomic(path.with_suffix(".json"), json.dumps(report | {"env_config": model.env}, indent=2))
    console.print(f"[green]wrote[/] {path} and {report_path} ({report['n_states']} states, horizon {report['horizon']}, "
                  f"{report['iterations']} iterations)")
    if shaping_gamma is None:
        console.print("for an SB3 agent: --shaping-gamma 0.99 (the agent's discount) adds potential-based shaping, "
                      "the same optimal policy learned much faster")
    else:
        console.print(f"shaped with the reward's own optimal value at discount {shaping_gamma}: train the agent with "
                      f"gamma {shaping_gamma}")


def _print_report(model, report, algo: str) -> None:
    if hasattr(model, "weights"):
        t = Table(title=f"learned reward ({algo}): reward = -cost, per step")
        t.add_column("feature")
        t.add_column("reward weight", justify="right")
        for name, w in sorted(zip(model.feature_names, model.weights), key=lambda x: -abs(x[1])):
            t.add_row(name, f"{w:+.4f}")
        console.print(t)
    c = Table(title="training curve (objective: MaxEnt mean NLL / MMP mean hinge; gap: |phi_D - E phi|)")
    for col in ("round", "candidates/demo", "iterations", "objective", "gap", "plans' feature gap", "plans' margin"):
        c.add_column(col)
    for r in report.curves:
        pg, pm = r.get("plan_feature_gap"), r.get("plan_margin")
        c.add_row(str(r["round"]), str(r["candidates"]), str(r["iterations"]), sparkline(r["objective"]), sparkline(r["gap"]),
                  "" if pg is None else f"{pg:.3f}" + (" (stop)" if r.get("stopped") else ""),
                  "" if pm is None else f"{pm:+.3f}")
    console.print(c)
    if report.calibration:
        k = Table(title="planner calibration (plans' margin: their learned return per step above the demos'; "
                        "change: standardised distance of the weights from the learned ones)")
        for col in ("round", "plans' feature gap", "plans' margin", "crashed plans", "constraints (binding)", "change"):
            k.add_column(col)
        for r in report.calibration:
            moved = "constraints" in r
            k.add_row(str(r["round"]), f"{r['plan_feature_gap']:.3f}", f"{r['plan_margin']:+.3f}", str(r["plan_collisions"]),
                      f"{r['constraints']} ({r['active']})" if moved else "(stop)",
                      f"{r['change']:.3f} of {r['start_norm']:.3f}" if moved else "")
        console.print(k)
    for pc in report.policy_candidates:
        margin = "n/a (every drive crashed)" if pc["demo_margin"] is None else f"{pc['demo_margin']:+.3f}"
        console.print(f"policy candidate {pc['agent']}: {pc['drives']} drives, {pc['crashed']} crashed; "
                      f"mean margin of the demo over the agent's drive under the learned reward: {margin}")
    console.print("timings: " + ", ".join(f"{k} {v:.1f}" for k, v in report.timings_s.items()))
