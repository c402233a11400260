"""Scripted style experts: deterministic, seeded noise, picklable, and separable by their style metrics."""

import dataclasses
import pickle

import numpy as np
import pytest

from irl_gym.highway.metrics import rollout_episodes, style_metrics
from irl_gym.highway import ACTIONS, make_highway_env
from irl_gym.highway.experts import STYLES, StyleExpert, StyleParams, random_params, style_params, vary_params

SHORT = {"duration": 10, "vehicles_count": 10}


@pytest.fixture(scope="module")
def env():
    e = make_highway_env(SHORT)
    yield e
    e.close()


def _actions(env, expert, seed):
    return rollout_episodes(env, expert, [seed])[0].actions.tolist()


def test_deterministic_given_seed_and_noise_is_seeded(env):
    clean = _actions(env, StyleExpert("aggressive"), 3)
    assert clean == _actions(env, StyleExpert("aggressive"), 3)
    noisy = _actions(env, StyleExpert("aggressive", noise=0.5), 3)
    assert noisy == _actions(env, StyleExpert("aggressive", noise=0.5), 3)  # reset(seed) re-seeds the noise
    assert noisy != clean


def test_noise_one_draws_only_safe_actions(env):
    expert = StyleExpert("tailgating", noise=1.0, seed=0)
    obs, _ = env.reset(seed=0)
    expert.reset(seed=0)
    seen = set()
    for _ in range(8):
        safe = expert.safe_actions(env.unwrapped)
        a = expert(obs, env)
        assert a in safe and ACTIONS["SLOWER"] in safe
        seen.add(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    assert len(seen) >= 2  # random, not the rule


def test_pickled_expert_acts_the_same(env):
    expert = StyleExpert("evasive", noise=0.2, seed=5)
    clone = pickle.loads(pickle.dumps(expert))
    assert _actions(env, expert, 7) == _actions(env, clone, 7)


def test_unknown_style_and_bad_params_are_refused():
    with pytest.raises(ValueError, match="aggressive, evasive, tailgating"):
        StyleExpert("reckless")
    with pytest.raises(ValueError, match="noise"):
        StyleExpert("evasive", noise=1.5)
    with pytest.raises(ValueError, match="lane_choice"):
        dataclasses.replace(style_params("evasive"), lane_choice="zigzag")
    with pytest.raises(ValueError, match="time_headway"):
        dataclasses.replace(style_params("evasive"), time_headway=-1.0)


def test_vary_params_is_seeded_and_keeps_the_lane_choice():
    base = style_params("tailgating")
    a = vary_params(base, np.random.default_rng(0), scale=0.2)
    b = vary_params(base, np.random.default_rng(0), scale=0.2)
    assert a == b and a != base and a.lane_choice == base.lane_choice
    assert isinstance(a, StyleParams) and vary_params(base, np.random.default_rng(1), scale=0.0) == base


def test_random_params_are_seeded_valid_drivers(env):
    a, b = random_params(np.random.default_rng(3)), random_params(np.random.default_rng(3))
    assert a == b and a != random_params(np.random.default_rng(4))
    ep = rollout_episodes(env, StyleExpert(a), [0])[0]
    assert len(ep) > 0 and set(ep.actions.tolist()) <= set(ACTIONS.values())


def test_styles_separate_on_a_small_sample():
    """The separability orderings of scripts/separability.py, on 3 short episodes per style."""
    env = make_highway_env({"duration": 15})
    m = {s: style_metrics(rollout_episodes(env, StyleExpert(s), range(3))).mean for s in STYLES}
    env.close()
    agg, eva, tail = m["aggressive"], m["evasive"], m["tailgating"]
    assert tail["time_behind"] >= 0.5
    assert tail["time_behind"] > max(agg["time_behind"], eva["time_behind"])
    assert agg["speed_kph"] > max(eva["speed_kph"], tail["speed_kph"])
    assert agg["lane_changes_per_min"] > max(eva["lane_changes_per_min"], tail["lane_changes_per_min"])
    assert eva["mean_clearance_m"] > max(agg["mean_clearance_m"], tail["mean_clearance_m"])
    assert all(v["collision_rate"] == 0.0 for v in m.values())
