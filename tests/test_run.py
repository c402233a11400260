"""Integration test of the main job: `irl-gym run --quick` produces the whole report."""

import json

from typer.testing import CliRunner

from irl_gym.cli import app


def test_run_quick_writes_report(tmp_path, monkeypatch):
    monkeypatch.setenv("IRL_GYM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "report"
    res = CliRunner().invoke(app, ["run", "--quick", "--out", str(out), "--workers", "1", "--reward-scale", "huber",
                                   "--rl-hyperparameters", '{"gamma": 0.9}', "--rl-demos"])
    assert res.exit_code == 0, res.output
    agent = json.loads((out / "work" / "agent-tailgating-maxent" / "agent.json").read_text())
    assert agent["hyperparameters"]["gamma"] == 0.9 and agent["demo_transitions"] > 0
    assert 0 < agent["reward_scale"] < 0.1  # the Huber factor (1 - gamma) / (2 m)
    for name in ("report.md", "results.json", "weights.png", "style_metrics.png", "training_curves.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    table = results["styles"]["table"]
    assert set(table) == {"tailgating/irl-maxent", "tailgating/planner-maxent", "tailgating/bc"}
    for row in table.values():
        assert set(row["distances"]) == {"aggressive", "evasive", "tailgating"}
        assert row["nearest_expert"] in row["distances"]
    assert set(results["shift"]) == {"dense traffic (vehicles_density 1.5)", "4 lanes"}
    gifs = sorted(p.name for p in (out / "gifs").iterdir())
    assert gifs == ["expert-tailgating.gif", "tailgating-bc.gif", "tailgating-irl-maxent.gif", "tailgating-planner-maxent.gif"]
    report = (out / "report.md").read_text()
    assert "nearest expert" in report and "tailgating/irl-maxent" in report
    assert "(reward scale huber; gamma 0.9; demos in the replay buffer)" in report
    assert set(results["weights"]["tailgating"]["maxent"]) >= {"speed", "front_closeness", "collision"}


def test_run_reward_scale_defaults_to_huber_for_dqn_only():
    from irl_gym.pipeline import RunConfig, rl_reward_scale

    assert rl_reward_scale(RunConfig()) == "huber"
    assert rl_reward_scale(RunConfig.full()) == "huber"
    assert rl_reward_scale(RunConfig(rl_algo="ppo")) is None
    assert rl_reward_scale(RunConfig(rl_algo="ppo", rl_reward_scale=0.5)) == 0.5
    assert rl_reward_scale(RunConfig(rl_reward_scale=None)) is None
