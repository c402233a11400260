"""The CLI: --help on every command, and option validation."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from irl_gym.cli import app

runner = CliRunner()


def _commands():
    import typer.main

    return sorted(typer.main.get_command(app).commands)


def test_top_level_help_lists_commands():
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0
    for name in _commands():
        assert name in res.output


@pytest.mark.parametrize("name", _commands())
def test_every_command_has_help(name):
    res = runner.invoke(app, [name, "--help"])
    assert res.exit_code == 0, res.output
    assert "Usage" in res.output


def test_bad_env_config_is_named(tmp_path):
    res = runner.invoke(app, ["record", "--env-config", "{not json", "--out", str(tmp_path / "x")])
    assert res.exit_code != 0
    assert "--env-config" in res.output


def test_inspect_any_dataset(tmp_path):
    import gymnasium as gym
    import numpy as np

    from tests.conftest import run_episode
    from wrappers import RecordDemonstrations

    run_episode(RecordDemonstrations(gym.make("CartPole-v1"), tmp_path / "ds"), 0, np.random.default_rng(0))
    res = runner.invoke(app, ["inspect", str(tmp_path / "ds")])
    assert res.exit_code == 0, res.output
    assert "episodes" in res.output and "Discrete(2)" in res.output
    res = runner.invoke(app, ["inspect", str(tmp_path / "missing")])
    assert res.exit_code != 0


def test_record_metrics_learn_pipeline(tmp_path):
    import json

    from irl_gym.rewards import load_reward

    out = tmp_path / "demos"
    cfg = '{"duration": 5, "vehicles_count": 6}'
    res = runner.invoke(app, ["record", "--style", "aggressive", "--episodes", "2", "--seed", "3", "--out", str(out), "--env-config", cfg])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["metrics", str(out), "--json"])
    assert res.exit_code == 0, res.output
    m = json.loads(res.output)
    assert {"speed_kph", "collision_rate", "time_behind", "time_in_front", "lane_changes_per_min",
            "mean_clearance_m", "mean_headway_s"} <= set(json.dumps(m).replace('"', " ").split())
    res = runner.invoke(app, ["learn", str(out), "--algo", "mmp", "--out", str(tmp_path / "r.npz"),
                              "--candidates", "4", "--rounds", "0", "--no-cache"])
    assert res.exit_code == 0, res.output
    assert "front_closeness" in res.output and "training curve" in res.output, res.output
    reward = load_reward(tmp_path / "r.npz")
    assert reward.feature_map["kind"] == "highway_style"  # --features auto: the style map for highway demos
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["algo"] == "mmp"
    # the diagnostic (on by default for highway): the style's expert from held-out seeds 100.., the planner, the demos
    diag = rep["diagnostic"]
    assert diag["reference"] == "expert:aggressive" and diag["seeds"] == list(range(100, 110))
    assert {"expert:aggressive", "demos", "planner", "model"} <= set(diag["sources"])
    assert diag["verdict"] in ("ok", "reward_prefers_wrong_behaviour", "planner_cannot_reach", "candidates_miss_behaviour")
    assert "Feature expectations per step" in res.output and "learned return / step" in res.output
    assert reward.crash_reward is not None  # crashes infeasible by default: the file carries the crash value
    res = runner.invoke(app, ["learn", str(out), "--out", str(tmp_path / "s.npz"), "--candidates", "4", "--rounds", "0",
                              "--no-cache", "--features", "recorded", "--crash", "absorbing", "--no-diagnose",
                              "--rounds", "1", "--refine-rounds", "1", "--refine-beam", "3", "--feature-tolerance", "100"])
    assert res.exit_code == 0, res.output
    curves = json.loads((tmp_path / "s.json").read_text())["curves"]
    assert len(curves) == 1 and curves[0]["stopped"] == "feature tolerance"  # any plans are within 100 per step
    plain = load_reward(tmp_path / "s.npz")
    assert plain.feature_map["kind"] == "highway" and "braking" in plain.feature_names and plain.crash_reward is None
    assert "headway_1" in reward.feature_names
    res = runner.invoke(app, ["learn", str(out), "--out", str(tmp_path / "p.npz"), "--candidates", "4", "--rounds", "0",
                              "--no-cache", "--policy-candidates", "expert:tailgating", "--no-diagnose",
                              "--calibrate-rounds", "1", "--refine-beam", "2", "--refine-reserve", "0"])
    assert res.exit_code == 0, res.output
    (cal,) = json.loads((tmp_path / "p.json").read_text())["calibration"]
    assert cal["round"] == 1 and np.isfinite(cal["plan_margin"]) and "planner calibration" in res.output
    assert "policy candidate expert:tailgating: 2 drives" in res.output, res.output
    assert json.loads((tmp_path / "p.json").read_text())["policy_candidates"][0]["drives"] == 2
    assert "diagnostic" not in json.loads((tmp_path / "p.json").read_text())
    for flag, value in (("--features", "highway_fancy"), ("--crash", "sometimes"), ("--policy-candidates", "nowhere"),
                        ("--diagnose-agent", "nowhere-else"), ("--feature-tolerance", "-0.5")):
        res = runner.invoke(app, ["learn", str(out), "--out", str(tmp_path / "x.npz"), "--no-cache", flag, value])
        assert res.exit_code != 0 and value in res.output
        assert not (tmp_path / "x.npz").exists()
    res = runner.invoke(app, ["learn", str(out), "--out", str(tmp_path / "x.npz"), "--no-cache", "--calibrate-margin", "-0.25"])
    assert res.exit_code == 2 and "--calibrate-margin" in res.output and not (tmp_path / "x.npz").exists()
    res = runner.invoke(app, ["learn", str(out), "--out", str(tmp_path / "x.npz"), "--no-cache", "--calibrate-constraints", "some"])
    assert res.exit_code == 2 and "calibrate_constraints" in res.output and not (tmp_path / "x.npz").exists()


def test_cioc_record_and_learn(tmp_path):
    from irl_gym.rewards import load_reward
    from irl_gym.features import make_feature_map

    scenes = tmp_path / "scenes"
    res = runner.invoke(app, ["record", "--continuous", "--style", "tailgating", "--episodes", "2", "--out", str(scenes),
                              "--env-config", '{"duration": 8, "vehicles_count": 6}'])
    assert res.exit_code == 0, res.output
    assert len(list(scenes.glob("*.npz"))) == 2
    res = runner.invoke(app, ["learn", str(scenes), "--algo", "cioc", "--out", str(tmp_path / "r.npz")])
    assert res.exit_code == 0, res.output
    reward = load_reward(tmp_path / "r.npz")  # rebuilds without importing irl_gym.cioc by hand
    assert make_feature_map(reward.feature_map).names == reward.feature_names
    res = runner.invoke(app, ["learn", str(scenes), "--algo", "maxent", "--reward", "gp", "--out", str(tmp_path / "x.npz")])
    assert res.exit_code != 0 and "cioc" in res.output
    # GP with a fixed capacity (the default, selection, is covered in test_cioc_highway.py): β = 0 is the linear reward.
    res = runner.invoke(app, ["learn", str(scenes), "--algo", "cioc", "--reward", "gp", "--gp-beta", "0", "--out", str(tmp_path / "g2.npz")])
    assert res.exit_code == 0, res.output
    cioc = json.loads((tmp_path / "g2.cioc.json").read_text())
    assert cioc["extra"]["beta_mode"] == "fixed" and cioc["extra"]["beta"] == 0.0 and "capacity_selection" not in cioc["extra"]
    assert cioc["gp"]["values"] == [0.0] * len(cioc["gp"]["values"])
    res = runner.invoke(app, ["learn", str(scenes), "--algo", "cioc", "--reward", "gp", "--gp-beta", "big", "--out", str(tmp_path / "g3.npz")])
    assert res.exit_code != 0 and "gp-beta" in res.output
