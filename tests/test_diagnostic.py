"""The highway diagnostic: learned returns, feature expectations and style metrics of the expert, the demos and the
planner from the same starts, the likelihood, and the findings."""

import numpy as np
import pytest

from irl_gym import demos as demos_mod
from irl_gym.features import make_feature_map
from irl_gym.highway.diagnostic import diagnose, findings_of, format_diagnostic, learned_return, style_of
from irl_gym.highway.env import make_highway_env
from irl_gym.highway.experts import StyleExpert
from irl_gym.highway.metrics import rollout_episodes, style_metrics
from irl_gym.highway.planner_eval import planner_episodes
from irl_gym.highway.recording import record_style
from irl_gym.rewards import LinearReward
from irl_gym.trajectory.learn import LearnConfig, learn
from irl_gym.trajectory.rollout import Trajectory

ENV = {"duration": 6, "vehicles_count": 8}


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    out = tmp_path_factory.mktemp("diag") / "demos"
    record_style("tailgating", episodes=3, seed=5, out=out, env_config=ENV)
    d = demos_mod.load(out)
    reward, _ = learn(d, LearnConfig(candidates=5, rounds=1, features={"kind": "highway_style"}, crash="infeasible"))
    return d, reward


def test_style_of_reads_the_recorded_dataset_id(learned):
    d, _ = learned
    assert style_of(d) == "tailgating"
    assert style_of(type("D", (), {"metadata": {"dataset_id": "someone/else-v0"}})()) is None


def test_learned_return_values_a_crash_at_the_crash_reward_to_the_horizon():
    r = LinearReward(np.array([1.0, 0.0]), ["a", "b"])
    r.crash_reward = -5.0
    feats = np.array([[1.0, 0], [2.0, 0], [3.0, 0], [3.0, 0]])
    crashed = Trajectory(np.array([0, 1, 2]), feats, np.zeros((4, 2), int), True)
    assert learned_return(r, crashed) == pytest.approx(1.0 + 2.0 + 2 * -5.0)  # crash step and the one after it
    assert learned_return(r, Trajectory(np.array([0, 1, 2, 3]), feats, np.zeros((4, 2), int), False)) == pytest.approx(9.0)
    # an episode that stops at its crash (rollout_episodes): the crash is valued to the given horizon
    stopped = Trajectory(np.array([0, 1, 2]), feats[:3], np.zeros((3, 2), int), True)
    assert learned_return(r, stopped, horizon=4) == pytest.approx(1.0 + 2.0 + 2 * -5.0)
    assert learned_return(r, stopped) == pytest.approx(1.0 + 2.0 - 5.0)


def test_diagnose_matches_independent_rollouts_and_the_planner_evaluation(learned):
    d, reward = learned
    seeds = [100, 101, 102]
    diag = diagnose(reward, style="tailgating", demos=d, seeds=seeds, env_config=ENV, candidates=5)
    src = diag["sources"]
    assert set(src) == {"expert:tailgating", "demos", "planner", "model"}
    # the expert's feature expectations are those of its own drive with the reward's feature map
    env = make_highway_env(ENV)
    eps = rollout_episodes(env, StyleExpert("tailgating"), seeds, features=make_feature_map(reward.feature_map), max_steps=6)
    env.close()
    assert all(not ep.terminated and len(ep.features) == 6 for ep in eps)
    phi = np.mean([ep.features.sum(axis=0) for ep in eps], axis=0) / 6
    np.testing.assert_allclose(src["expert:tailgating"]["feature_expectations"], phi, atol=1e-12)
    ret = np.mean([reward(ep.features).sum() for ep in eps]) / 6
    assert src["expert:tailgating"]["learned_return_per_step"] == pytest.approx(ret, abs=1e-12)
    # the planner row's metrics are the run's planner evaluation from the same seeds
    m = style_metrics(planner_episodes(reward, seeds, env_config=ENV, horizon=6, beam=3, reserve=2, crash="infeasible"))
    for k in ("time_behind", "speed_kph", "mean_headway_s"):
        assert src["planner"]["metrics"][k] == pytest.approx(m.mean[k])
    # the key metric error is against the expert, and the findings follow from the numbers
    tb = src["expert:tailgating"]["metrics"]["time_behind"]
    assert src["planner"]["key_metric_rel_error"]["time_behind"] == pytest.approx(abs(m.mean["time_behind"] - tb) / tb)
    margin = np.array(src["planner"]["learned_return_per_episode"]) - np.array(src["expert:tailgating"]["learned_return_per_episode"])
    assert diag["paired"]["planner_minus_reference_per_step"] == pytest.approx(margin.mean())
    assert diag["findings"] == findings_of(margin.mean(), diag["planner_key_metrics_ok"], diag["likelihood"]["reference"])
    lk = diag["likelihood"]["reference"]
    assert lk["mean_log_likelihood"] < 0 and lk["uniform_log_likelihood"] == pytest.approx(-np.log(lk["mean_candidates"] + 1), abs=0.3)
    text = format_diagnostic(diag, max_features=5)
    assert "expert:tailgating" in text and text.count("\n| ") >= 4 + 5


def test_diagnose_without_a_style_compares_with_the_demos(learned):
    d, reward = learned
    diag = diagnose(reward, demos=d, env_config=ENV, candidates=4)
    assert diag["reference"] == "demos" and diag["seeds"] == [int(ep.seed) for ep in d]
    assert set(diag["key_metrics"]) >= {"time_behind", "speed_kph"}
    with pytest.raises(ValueError, match="style or the demos"):
        diagnose(reward)
    with pytest.raises(ValueError, match="unknown style"):
        diagnose(reward, style="sunday")


def test_findings():
    like = {"mean_log_likelihood": -1.0, "uniform_log_likelihood": -2.0}
    assert findings_of(0.0, True, like) == []
    assert findings_of(0.5, False, like) == ["reward_prefers_wrong_behaviour"]
    assert findings_of(-0.5, False, like) == ["planner_cannot_reach"]
    assert findings_of(0.1, True, {"mean_log_likelihood": -2.5, "uniform_log_likelihood": -2.0}) == ["candidates_miss_behaviour"]
