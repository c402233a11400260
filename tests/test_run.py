"""Integration test of the main job: `irl-gym run --quick` produces the whole report."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from irl_gym.cli import app


def test_run_quick_writes_report(tmp_path, monkeypatch):
    monkeypatch.setenv("IRL_GYM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "report"
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--workers", "1", "--reward-scale", "huber",
                                   "--rl-hyperparameters", '{"gamma": 0.9}', "--rl-demos", "--rl-crash-risk", "0.2",
                                   "--rl-seeds", "2"])
    assert res.exit_code == 0, res.output
    agent = json.loads((out / "work" / "agent-tailgating-maxent" / "agent.json").read_text())
    assert agent["hyperparameters"]["gamma"] == 0.9 and agent["demo_transitions"] > 0
    assert 0 < agent["reward_scale"] < 0.1  # the Huber factor (1 - gamma) / (2 m)
    assert agent["crash_risk"] == 0.2 and agent["crash_reward_learned"] < 0 and agent["crash_rule"] == "risk over the demos"
    for name in ("report.md", "results.json", "weights.png", "style_metrics.png", "training_curves.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    table = results["styles"]["table"]
    assert set(table) == {"tailgating/irl-maxent", "tailgating/irl-maxent-seed1", "tailgating/planner-maxent", "tailgating/bc"}
    seed1 = json.loads((out / "work" / "agent-tailgating-maxent-seed1" / "agent.json").read_text())
    assert agent["seed"] == 0 and seed1["seed"] == 1 and seed1["hyperparameters"] == agent["hyperparameters"]
    summary = results["styles"]["seeds"]["tailgating/irl-maxent"]
    rows = [table["tailgating/irl-maxent"], table["tailgating/irl-maxent-seed1"]]
    assert summary["seeds"] == [0, 1] and summary["n"] == 2
    assert summary["nearest_own"] == sum(r["correct"] for r in rows) and summary["meets_bar"] == sum(r["meets_bar"] for r in rows)
    assert summary["distance_min"] <= summary["distance_mean"] <= summary["distance_max"]
    for row in table.values():
        assert set(row["distances"]) == {"aggressive", "evasive", "tailgating"}
        assert row["nearest_expert"] in row["distances"]
        assert row["meets_bar"] == (row["correct"] and max(row["key_metric_rel_error"].values()) <= 0.2
                                    and row["collision_rate"] <= 0.1)
        for k, (lo, hi) in row["key_metric_rel_diff_ci95"].items():  # the key metrics, each with its interval
            assert k in row["key_metric_rel_error"] and lo is not None and lo <= hi
    assert set(results["shift"]) == {"dense traffic (vehicles_density 1.5)", "4 lanes"}
    gifs = sorted(p.name for p in (out / "gifs").iterdir())
    assert gifs == ["expert-tailgating.gif", "tailgating-bc.gif", "tailgating-irl-maxent-seed1.gif", "tailgating-irl-maxent.gif",
                    "tailgating-planner-maxent.gif"]
    report = (out / "report.md").read_text()
    assert "nearest expert" in report and "tailgating/irl-maxent" in report and "signed 95 % CI, paired over seeds" in report
    assert "the planner agents 2 and 1; 2 SB3 seeds per reward)" in report
    assert "each key metric within 20 % of the expert's, collision rate ≤ 0.10." in report
    # the diagnostic of the reward: the expert, the demos, the planner and both SB3 agents from the planner's seeds
    diag = results["diagnostic"]["tailgating/maxent"]
    assert diag["seeds"] == [100, 101] and {"expert:tailgating", "demos", "planner", "model"} <= set(diag["sources"])
    assert sum(k.startswith("agent:") for k in diag["sources"]) == 2
    planner_row = results["styles"]["agents"]["tailgating/planner-maxent"]
    assert diag["sources"]["planner"]["metrics"]["time_behind"] == pytest.approx(planner_row["metrics"]["time_behind"]["mean"])
    assert "## Diagnostic: the learned rewards against their style" in report and "learned return / step" in report
    assert "### Across SB3 seeds (default traffic)" in report and f"| tailgating/irl-maxent | 0, 1 | {summary['nearest_own']}/2 |" in report
    assert "(reward scale huber; gamma 0.9; demos in the replay buffer; crash risk 0.2)" in report
    assert set(results["weights"]["tailgating"]["maxent"]) >= {"speed", "front_closeness", "collision"}

    # resuming: the finished stages pass the check with the run's own settings and are refused with others
    from irl_gym.highway.resume import StageMismatch, check_agent_reuse
    from irl_gym.highway.run_config import RunConfig, learn_settings
    from irl_gym.rewards import load_reward

    work = out / "work"
    rpath = work / "reward-tailgating-maxent.npz"
    same = RunConfig.quick(workers=1, rl_reward_scale="huber", rl_hyperparameters={"gamma": 0.9}, rl_demos=True,
                          rl_crash_risk=0.2)
    check_agent_reuse(work / "agent-tailgating-maxent", same, load_reward(rpath), rpath)
    check_agent_reuse(work / "agent-tailgating-maxent-seed1", same, load_reward(rpath), rpath, seed=1)
    with pytest.raises(StageMismatch, match="seed=1, this run asks for 0"):
        check_agent_reuse(work / "agent-tailgating-maxent-seed1", same, load_reward(rpath), rpath)
    import shutil

    old = shutil.copytree(work / "agent-tailgating-maxent", tmp_path / "old-agent")  # recorded before the crash rule
    meta = json.loads((old / "agent.json").read_text())
    del meta["crash_rule"]
    (old / "agent.json").write_text(json.dumps(meta))
    with pytest.raises(StageMismatch, match=r"crash_rule=\"risk over the demos, capped at the reward's crash_reward\", "
                                            r"this run asks for 'risk over the demos'"):
        check_agent_reuse(old, same, load_reward(rpath), rpath)
    from irl_gym.highway.env import OBSERVATION

    meta = json.loads((work / "agent-tailgating-maxent" / "agent.json").read_text())
    (old / "agent.json").write_text(json.dumps(meta | {"env_config": meta["env_config"] | {"observation": OBSERVATION}}))
    check_agent_reuse(old, same, load_reward(rpath), rpath)  # the run's env, spelled otherwise
    del meta["observation"]  # an agent from before agent.json recorded it: highway-env's default, as this run's
    (old / "agent.json").write_text(json.dumps(meta))
    check_agent_reuse(old, same, load_reward(rpath), rpath)
    (old / "agent.json").write_text(json.dumps(meta | {"observation": {"type": "Kinematics", "see_behind": True, "vehicles_count": 7}}))
    with pytest.raises(StageMismatch, match=r"observation.see_behind=True, this run asks for False; "
                                            r"observation.vehicles_count=7, this run asks for 5"):
        check_agent_reuse(old, same, load_reward(rpath), rpath)
    assert json.loads(rpath.with_suffix(".json").read_text())["run_learn_config"] == json.loads(json.dumps(learn_settings(same, "maxent")))
    with pytest.raises(StageMismatch, match=r"steps=300, this run asks for 400.*hyperparameters.gamma=0.9, this run asks for 0.8"
                                            r".*crash_risk=0.2, this run asks for None"):
        check_agent_reuse(work / "agent-tailgating-maxent", RunConfig.quick(rl_steps=400, rl_demos=True), load_reward(rpath), rpath)
    with pytest.raises(StageMismatch, match=r"keep_best=False, this run asks for True.*teacher_episodes=0, this run asks for 2"
                                            r".*teacher_share=0.0, this run asks for 0.5.*teacher_pretrain=0, this run asks for 9"):
        check_agent_reuse(work / "agent-tailgating-maxent", RunConfig.quick(
            workers=1, rl_reward_scale="huber", rl_hyperparameters={"gamma": 0.9}, rl_demos=True, rl_crash_risk=0.2,
            rl_keep_best=True, rl_teacher_episodes=2, rl_teacher_share=0.5, rl_teacher_pretrain=9), load_reward(rpath), rpath)
    model = (work / "agent-tailgating-maxent" / "model.zip").read_bytes()
    listing = sorted(p.relative_to(out) for p in out.rglob("*"))
    monkeypatch.setenv("COLUMNS", "1000")  # rich's error box: one line per message
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--workers", "1", "--reward-scale", "huber",
                                   "--rl-hyperparameters", '{"gamma": 0.9}', "--rl-demos", "--rl-crash-risk", "0.2",
                                   "--rl-steps", "400"])
    assert res.exit_code == 2 and "agent-tailgating-maxent was made with steps=300" in res.output, res.output
    assert (work / "agent-tailgating-maxent" / "model.zip").read_bytes() == model  # nothing redone or lost
    res = CliRunner().invoke(app, ["run", "--out", str(out), "--workers", "1"])  # default sizes: 10 demos, not 3
    assert res.exit_code == 2 and "episodes=3, this run asks for 10" in res.output, res.output
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == listing


def test_run_reward_scale_defaults_to_huber_for_dqn_only():
    from irl_gym.highway.run_config import RunConfig, rl_reward_scale

    assert rl_reward_scale(RunConfig()) == "huber"
    assert rl_reward_scale(RunConfig.full()) == "huber"
    assert rl_reward_scale(RunConfig.from_flat(rl_algo="ppo")) is None
    assert rl_reward_scale(RunConfig.from_flat(rl_algo="ppo", rl_reward_scale=0.5)) == 0.5
    assert rl_reward_scale(RunConfig.from_flat(rl_reward_scale=None)) is None


def test_run_refuses_a_crash_risk_outside_0_1(tmp_path, monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(tmp_path / "r"), "--rl-crash-risk", "1.5"])
    assert res.exit_code == 2 and "--rl-crash-risk" in res.output and "must be in (0, 1), got 1.5" in res.output, res.output
    assert not (tmp_path / "r").exists()


def test_training_curves_without_rl_evaluations(tmp_path):
    import warnings

    from irl_gym.highway.report import plot_training_curves

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib warns on a legend without labelled lines
        path = plot_training_curves({"tailgating/maxent": [{"objective": [3.0, 2.0, 1.5]}]}, {"tailgating/irl-maxent": []},
                                    tmp_path / "curves.png")
    assert path.stat().st_size > 0


def test_key_metric_rel_diff_ci95_is_paired_and_seeded():
    import numpy as np
    from types import SimpleNamespace

    from irl_gym.highway.bar import key_metric_rel_diff_ci95

    rng = np.random.default_rng(3)
    e = rng.uniform(5, 30, 20)  # per-episode clearances, spread as the evasive expert's
    expert = SimpleNamespace(per_episode={"mean_clearance_m": e})
    # an agent 10 % above the expert on every seed: paired, the interval is that 10 % exactly, however spread
    lo, hi = key_metric_rel_diff_ci95("evasive", SimpleNamespace(per_episode={"mean_clearance_m": 1.1 * e}), expert)["mean_clearance_m"]
    assert lo == pytest.approx(0.1) and hi == pytest.approx(0.1)
    # a noisy agent: the interval holds its observed difference and the same seed gives the same interval
    a = e * rng.uniform(0.6, 1.2, 20)
    agent = SimpleNamespace(per_episode={"mean_clearance_m": a})
    ci = key_metric_rel_diff_ci95("evasive", agent, expert)["mean_clearance_m"]
    assert ci[0] < (a.mean() - e.mean()) / e.mean() < ci[1]
    assert key_metric_rel_diff_ci95("evasive", agent, expert) == {"mean_clearance_m": ci}
    assert key_metric_rel_diff_ci95("evasive", agent, expert, seed=1) != {"mean_clearance_m": ci}
    # only the seeds both were evaluated on: an expert evaluated on 10 more seeds is cut to the agent's 20
    longer = SimpleNamespace(per_episode={"mean_clearance_m": np.concatenate([e, np.full(10, 1e3)])})
    assert key_metric_rel_diff_ci95("evasive", agent, longer) == {"mean_clearance_m": ci}
    # both of the aggressive style's key metrics
    two = {"speed_kph": e, "lane_changes_per_min": e}
    assert set(key_metric_rel_diff_ci95("aggressive", SimpleNamespace(per_episode=two), SimpleNamespace(per_episode=two))) == \
        {"speed_kph", "lane_changes_per_min"}


def test_resume_refuses_stages_made_with_another_observation(tmp_path):
    """Demos or a BC policy made with another observation than the run's are refused, naming what differs."""
    from irl_gym.highway.recording import record_style
    from irl_gym.highway.resume import StageMismatch, check_work
    from irl_gym.highway.run_config import RunConfig

    work = tmp_path / "work"
    traffic = {"duration": 4, "vehicles_count": 6}
    behind = {"see_behind": True, "vehicles_count": 7}
    record_style("tailgating", episodes=3, seed=0, out=work / "demos-tailgating", env_config={**traffic, "observation": behind},
                 progress=False)
    with pytest.raises(StageMismatch, match=r"demos-tailgating was made with observation.see_behind=True, this run asks for False; "
                                            r"observation.vehicles_count=7, this run asks for 5"):
        check_work(work, RunConfig.quick(env_config=traffic))
    same = RunConfig.quick(env_config={**traffic, "observation": {"type": "Kinematics", **behind, "order": "sorted"}})
    check_work(work, same)  # the same observation, spelled otherwise: accepted
    (work / "bc-tailgating").mkdir()
    (work / "bc-tailgating" / "agent.json").write_text(json.dumps({"kind": "bc", "env_config": None}))  # an old BC: 5 rows
    with pytest.raises(StageMismatch, match=r"bc-tailgating was made with observation.see_behind=False, this run asks for True"):
        check_work(work, same)
    (work / "bc-tailgating" / "agent.json").write_text(json.dumps({"kind": "bc", "env_config": None, "observation": {"type": "Kinematics", **behind}}))
    check_work(work, same)


def test_bar_and_seed_labels():
    import pathlib

    from irl_gym.highway.bar import meets_bar, seed_summary
    from irl_gym.highway.run_config import RunConfig, agent_dir, agent_label, rl_seeds_of

    row = {"correct": True, "key_metric_rel_error": {"speed_kph": 0.05, "lane_changes_per_min": 0.19}, "collision_rate": 0.10}
    assert meets_bar(row)
    assert not meets_bar(row | {"key_metric_rel_error": {"speed_kph": 0.05, "lane_changes_per_min": 0.21}})
    assert not meets_bar(row | {"collision_rate": 0.15}) and not meets_bar(row | {"correct": False})
    cfg = RunConfig(seed=3, rl_seeds=3)
    assert rl_seeds_of(cfg) == [3, 4, 5]
    assert [agent_label("mmp", s, cfg) for s in rl_seeds_of(cfg)] == ["irl-mmp", "irl-mmp-seed4", "irl-mmp-seed5"]
    assert [agent_dir(pathlib.Path("w"), "evasive", "mmp", s, cfg).name for s in (3, 4)] == ["agent-evasive-mmp", "agent-evasive-mmp-seed4"]
    with pytest.raises(ValueError, match="rl_seeds must be ≥ 1, got 0"):
        rl_seeds_of(RunConfig(rl_seeds=0))
    table = {f"tailgating/{agent_label('maxent', s, cfg)}": row | {"correct": s != 4, "meets_bar": s == 3,
                                                                    "distance_to_own_expert": 0.1 * s} for s in (3, 4, 5)}
    summary = seed_summary(table, cfg)["tailgating/irl-maxent"]
    assert summary == {"seeds": [3, 4, 5], "n": 3, "nearest_own": 2, "meets_bar": 1, "distance_mean": pytest.approx(0.4),
                       "distance_min": pytest.approx(0.3), "distance_max": pytest.approx(0.5)}
    assert seed_summary(table, RunConfig(seed=3)) == {}
    del table["tailgating/irl-maxent-seed4"]  # a seed missing from the table is not counted
    assert seed_summary(table, cfg)["tailgating/irl-maxent"]["seeds"] == [3, 5]


def test_agents_trained_side_by_side_equal_those_trained_one_at_a_time(tmp_path):
    """``train_stage`` with two agents at a time (workers 2, one env each) writes the same models as in-process."""
    import zipfile

    from irl_gym.highway.features import HighwayFeatures
    from irl_gym.highway.pipeline import agents_at_once, train_stage
    from irl_gym.highway.run_config import RunConfig
    from irl_gym.highway.training import TrainConfig
    from irl_gym.rewards import LinearReward

    names = HighwayFeatures.names
    w = np.zeros(len(names))
    w[names.index("speed")], w[names.index("collision")] = 1.0, -5.0
    rpath = LinearReward(w, names, HighwayFeatures().config()).save(tmp_path / "r.npz")
    tiny = {"duration": 6, "vehicles_count": 5}
    params = {}
    for workers in (1, 2):
        cfg = RunConfig.quick(workers=workers, n_envs=1)
        assert agents_at_once(cfg) == workers
        jobs = [(str(rpath), str(tmp_path / f"w{workers}" / f"s{s}"),
                 TrainConfig(steps=250, n_envs=1, env_config=tiny, seed=s, eval_every=0, checkpoint_every=0, net_arch=(16,)),
                 f"seed {s}") for s in (0, 1)]
        train_stage(jobs, cfg, progress=False, log=lambda m: None)
        params[workers] = [zipfile.ZipFile(tmp_path / f"w{workers}" / f"s{s}" / "model.zip").read("policy.pth") for s in (0, 1)]
    assert params[1] == params[2]
    assert params[1][0] != params[1][1]  # the seeds differ, so the comparison can fail
    assert agents_at_once(RunConfig()) == 1  # the default: 2 workers, 2 envs per agent


def test_run_learner_and_planner_options_reach_the_config(tmp_path, monkeypatch):
    monkeypatch.setenv("IRL_GYM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "r"
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--plan-demos", "2", "--all-plan-demos"])
    assert res.exit_code == 2 and "choose one of" in res.output and "--all-plan-demos" in res.output
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--candidate-weights", "some"])
    assert res.exit_code == 2 and "--candidate-weights" in res.output and not out.exists()
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--calibrate-constraints", "some"])
    assert res.exit_code == 2 and "--calibrate-constraints" in res.output and not out.exists()
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--feature-tolerance", "0"])
    assert res.exit_code == 2 and "--feature-tolerance" in res.output and not out.exists()
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--features", '{"speed_widht": 2.5}'])
    assert res.exit_code == 2 and "--features" in res.output and "speed_widht" in res.output and not out.exists()
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--workers", "1", "--rounds", "1", "--all-plan-demos",
                                   "--planner-beam", "4", "--planner-reserve", "1", "--no-diagnose", "--refine-rounds", "1",
                                   "--refine-beam", "3", "--refine-reserve", "1", "--features", '{"speed_width": 2.5}',
                                   "--average-rounds", "2", "--calibrate-rounds", "1", "--candidate-weights", "proposal"])
    assert res.exit_code == 0, res.output
    results = json.loads((out / "results.json").read_text())
    cfg = results["config"]
    assert (cfg["learn"]["rounds"], cfg["learn"]["plan_demos"], cfg["planner_beam"], cfg["planner_reserve"]) == (1, None, 4, 1)
    assert (cfg["learn"]["refine_rounds"], cfg["learn"]["refine_beam"], cfg["learn"]["refine_reserve"]) == (1, 3, 1)
    assert results["diagnostic"] == {}
    rep = json.loads((out / "work" / "reward-tailgating-maxent.json").read_text())
    curves = rep["curves"]
    assert len(curves) == 3 and "plan_feature_gap" in curves[1]  # one round and one refinement round, every demo planned
    assert rep["run_learn_config"]["refine_rounds"] == 1
    assert rep["run_learn_config"]["average_rounds"] == cfg["learn"]["average_rounds"] == 2 and curves[-1]["averaged_fits"] == 2
    assert rep["run_learn_config"]["calibrate_rounds"] == cfg["learn"]["calibrate_rounds"] == 1 and len(rep["calibration"]) == 1
    assert rep["run_learn_config"]["candidate_weights"] == cfg["learn"]["candidate_weights"] == "proposal"
    assert cfg["learn"]["features"]["speed_width"] == 2.5 and rep["run_learn_config"]["features"]["speed_width"] == 2.5
    from irl_gym.rewards import load_reward

    assert load_reward(out / "work" / "reward-tailgating-maxent.npz").feature_map["speed_width"] == 2.5


def test_run_keep_best_and_teacher_reach_the_agents(tmp_path, monkeypatch):
    from irl_gym.highway.pipeline import train_config
    from irl_gym.highway.run_config import RunConfig

    monkeypatch.setenv("IRL_GYM_CACHE", str(tmp_path / "cache"))
    cfg = RunConfig.from_flat(rl_keep_best=True, rl_teacher_episodes=3, rl_teacher_share=0.5, rl_teacher_margin=0.2,
                              rl_teacher_pretrain=50)
    tc = train_config(cfg, 0, None)
    assert tc.keep_best and tc.teacher_episodes == 3 and tc.cache_dir == str(tmp_path / "cache")  # the run's plan cache
    assert (tc.teacher_share, tc.teacher_margin, tc.teacher_pretrain) == (0.5, 0.2, 50)
    assert train_config(RunConfig.from_flat(), 0, None).cache_dir is None
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(tmp_path / "r"), "--rl-algo", "ppo", "--rl-teacher-episodes", "2"])
    assert res.exit_code == 2 and "--rl-teacher-episodes" in res.output and not (tmp_path / "r").exists()
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(tmp_path / "r"), "--rl-teacher-margin", "0.2"])
    assert res.exit_code == 2 and "--rl-teacher-margin" in res.output and not (tmp_path / "r").exists()
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(tmp_path / "r"), "--rl-teacher-pretrain", "100"])
    assert res.exit_code == 2 and "--rl-teacher-pretrain" in res.output and not (tmp_path / "r").exists()
    spread = RunConfig.from_flat(rl_teacher_episodes=3, rl_teacher_margin_spread=0.1667, rl_crash_risk=None)
    assert train_config(spread, 0, "DEMOS").teacher_margin_spread == 0.1667
    assert train_config(spread, 0, "DEMOS").demos == "DEMOS"  # the demos' spread sets the margin
    assert train_config(RunConfig.from_flat(rl_teacher_episodes=3, rl_crash_risk=None), 0, "DEMOS").demos is None
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(tmp_path / "r"), "--rl-teacher-episodes", "2",
                                   "--rl-teacher-margin", "0.2", "--rl-teacher-margin-spread", "0.2"])
    assert res.exit_code == 2 and "--rl-teacher-margin-spread" in res.output and not (tmp_path / "r").exists()
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(tmp_path / "r"), "--rl-teacher-margin-spread", "0.2"])
    assert res.exit_code == 2 and "--rl-teacher-margin-spread" in res.output and not (tmp_path / "r").exists()
