"""The numpy Kinematics observation equals highway-env's pandas one bit for bit, over its options."""

import numpy as np
import pytest
from highway_env.envs.common.observation import KinematicObservation

from irl_gym.highway.env import make_highway_env
from irl_gym.highway.fast_obs import FastKinematicObservation, FastKinematics

OPTIONS = [
    {},
    {"features": ["presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h", "cos_d", "sin_d", "long_off", "lat_off", "ang_off"]},
    {"absolute": True, "normalize": False},
    {"clip": False, "vehicles_count": 3, "see_behind": True},
    {"order": "shuffled", "observe_intentions": True, "vehicles_count": 8},
    {"features_range": {"x": [-50, 50], "vx": [-10, 10]}, "features": ["presence", "x", "vx"]},
]


@pytest.mark.parametrize("obs_config", OPTIONS, ids=lambda c: ",".join(c) or "default")
def test_fast_observation_equals_highway_env(obs_config):
    env = make_highway_env({"observation": {"type": "Kinematics", **obs_config}, "duration": 12, "vehicles_count": 15})
    rng = np.random.default_rng(0)
    steps = 0
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        ot = env.unwrapped.observation_type
        assert type(ot) is FastKinematicObservation  # swapped again after every reset
        done = False
        while not done:
            state = env.unwrapped.np_random.bit_generator.state  # "shuffled" draws from the env's generator
            fast = ot.observe()
            env.unwrapped.np_random.bit_generator.state = state
            ref = KinematicObservation.observe(ot)
            assert fast.dtype == ref.dtype and fast.shape == ref.shape
            np.testing.assert_array_equal(fast, ref)
            _, _, term, trunc, _ = env.step(int(rng.integers(5)))
            done = term or trunc
            steps += 1
    assert steps > 20


def test_fast_and_pandas_envs_step_identically():
    fast, slow = make_highway_env({"duration": 10}), make_highway_env({"duration": 10}, fast_observation=False)
    assert isinstance(fast, FastKinematics) and type(slow.unwrapped.observation_type) is KinematicObservation
    for seed in (3, 4):
        a, _ = fast.reset(seed=seed)
        b, _ = slow.reset(seed=seed)
        np.testing.assert_array_equal(a, b)
        rng, done = np.random.default_rng(seed), False
        while not done:
            act = int(rng.integers(5))
            a, ra, ta, tra, _ = fast.step(act)
            b, rb, tb, trb, _ = slow.step(act)
            np.testing.assert_array_equal(a, b)
            assert (ra, ta, tra) == (rb, tb, trb)
            done = ta or tra


def test_other_observation_types_are_left_alone():
    env = make_highway_env({"observation": {"type": "TimeToCollision"}})
    env.reset(seed=0)
    assert not isinstance(env.unwrapped.observation_type, FastKinematicObservation)
