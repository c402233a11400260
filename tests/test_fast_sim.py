"""The fast highway simulation is bit-identical to highway-env's, per env, through deep copies, with a fallback."""

import copy
import warnings

import gymnasium as gym
import highway_env
import numpy as np
import pytest
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import MDPVehicle

from irl_gym.highway import fastsim
from irl_gym.highway.env import make_highway_env
from irl_gym.highway.fastsim import FastIDMVehicle, FastMDPVehicle, FastRoad, is_accelerated
from irl_gym.highway.fastsim.check import compare, diff
from irl_gym.highway.fastsim import numerics
from irl_gym.highway.fastsim.road import closest_lane, collision_pairs

pytestmark = pytest.mark.skipif(highway_env.__version__ != fastsim.VERIFIED_VERSION,
                                reason="fast simulation not available here (it falls back to stock)")

SHORT = {"duration": 10}
CONFIGS = [SHORT, {**SHORT, "vehicles_density": 1.5}, {**SHORT, "lanes_count": 4}]
KINDS = ["random", "aggressive", "evasive", "tailgating"]


@pytest.mark.parametrize("config", CONFIGS, ids=["default", "dense", "4lanes"])
@pytest.mark.parametrize("kind", KINDS)
def test_fast_env_steps_like_highway_env(config, kind):
    seed = 7 * KINDS.index(kind) + len(config)
    report = compare(config, kind, [seed])
    assert report.mismatch is None, report.mismatch
    assert report.accelerated and report.episodes == 1 and report.steps >= 1


def test_deep_copies_step_like_highway_env_copies():
    report = compare(SHORT, "aggressive", [11, 12], copy_at=3)
    assert report.mismatch is None, report.mismatch
    assert report.copies == 2 and report.steps >= 2 * 10 + 2 * 6


def test_deep_copy_stays_fast_and_independent():
    env = make_highway_env(SHORT)
    env.reset(seed=3)
    env.step(1)
    twin = copy.deepcopy(env.unwrapped)
    assert is_accelerated(twin) and twin.road is not env.unwrapped.road
    assert all(type(v) in (FastIDMVehicle, FastMDPVehicle) for v in twin.road.vehicles)
    assert twin.road._fs_frame is None  # no per-frame table outlives a frame
    before = [v.position.copy() for v in env.unwrapped.road.vehicles]
    twin.step(3)
    assert all(np.array_equal(p, v.position) for p, v in zip(before, env.unwrapped.road.vehicles))
    twin.reset(seed=4)  # the reset hook came along: a copy's new scene is fast too
    assert is_accelerated(twin)


def test_gym_make_envs_with_the_layer_step_like_without():
    for env_id, config in (("highway-fast-v0", {"duration": 6}), ("highway-v0", {"duration": 3})):
        report = compare(config, "random", [5], env_id=env_id)
        assert report.mismatch is None, report.mismatch
        assert report.accelerated and report.steps >= 3


def test_stock_envs_in_the_same_process_are_untouched():
    fast = make_highway_env(SHORT)
    stock = make_highway_env(SHORT, fast_observation=False, fast_simulation=False)
    plain = gym.make("highway-fast-v0")
    for env in (fast, stock, plain):
        env.reset(seed=0)
    assert is_accelerated(fast) and not is_accelerated(stock) and not is_accelerated(plain)
    for env in (stock, plain):
        assert type(env.unwrapped.road) is Road and "_reset" not in env.unwrapped.__dict__
        assert {type(v) for v in env.unwrapped.road.vehicles} == {IDMVehicle, MDPVehicle}
    assert IDMVehicle.act is not FastIDMVehicle.act and Road.neighbour_vehicles is not FastRoad.neighbour_vehicles


def test_version_mismatch_falls_back_to_stock_with_a_warning(monkeypatch):
    monkeypatch.setattr(highway_env, "__version__", "1.99.0")
    with pytest.warns(RuntimeWarning, match="1.99.0"):
        env = make_highway_env(SHORT)
    env.reset(seed=0)
    assert not is_accelerated(env) and type(env.unwrapped.road) is Road


def test_a_numerics_mismatch_calls_numpy_for_that_operation_only(monkeypatch):
    """Where math and numpy differ in a bit (numpy's AVX-512 loops), that operation is numpy's own call, the rest
    stay on floats, and the layer stays on (the bit-identity tests above run with whatever this machine needs)."""
    import math

    numerics.scalar_ops.cache_clear()
    try:
        monkeypatch.setattr(numerics, "check_numerics", lambda: ("arcsin", "dot"))
        ops = numerics.scalar_ops()
        assert ops.fallbacks == ("arcsin", "dot") and ops.sin is math.sin and ops.asin is not math.asin
        x = 0.3
        assert ops.asin(x) == float(np.arcsin(x)) and type(ops.asin(x)) is float
        assert ops.dot2(1.5, -2.0, 0.25, 3.0) == float(np.dot(np.array([1.5, -2.0]), np.array([0.25, 3.0])))
    finally:
        numerics.scalar_ops.cache_clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = fastsim.accelerate(gym.make("highway-fast-v0"))
    env.reset(seed=0)
    assert is_accelerated(env)


def test_fast_simulation_false_warns_nothing(monkeypatch):
    monkeypatch.setattr(highway_env, "__version__", "1.99.0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_highway_env(SHORT, fast_simulation=False).reset(seed=0)


def test_checker_sees_a_one_ulp_difference(monkeypatch):
    orig = FastIDMVehicle.desired_gap

    def off_by_one_ulp(self, ego_vehicle, front_vehicle=None, projected=True):
        return float(np.nextafter(orig(self, ego_vehicle, front_vehicle, projected), np.inf))

    monkeypatch.setattr(FastIDMVehicle, "desired_gap", off_by_one_ulp)
    report = compare(SHORT, "random", [0, 1])
    assert report.mismatch is not None and "vehicle" in report.mismatch
    assert diff(0.0, -0.0) and diff(np.float64(1.0), 1.0) and not diff({"a": [1.5, np.zeros(2)]}, {"a": [1.5, np.zeros(2)]})


def _scene(seed=0, config=None):
    env = make_highway_env({**SHORT, **(config or {})})
    env.reset(seed=seed)
    for _ in range(2):
        env.step(1)
    return env.unwrapped


def test_neighbour_index_matches_highway_env_with_ties():
    u = _scene(seed=2, config={"vehicles_count": 30, "lanes_count": 4})
    road, rng = u.road, np.random.default_rng(0)
    xs = [v.position[0] for v in road.vehicles]
    for v in road.vehicles[5:15]:  # exact ties in x, on the same and on other lanes
        v.position[0] = xs[int(rng.integers(len(xs)))]
    road.vehicles[3].position[:] = road.vehicles[4].position  # two cars on the very same spot
    lanes = road.network.lanes_dict()
    checked = 0
    for frame in ({}, None):  # during act (cached tables) and outside it
        road._fs_frame = frame
        for v in road.vehicles:
            for index in [None, *lanes]:
                assert road.neighbour_vehicles(v, index) == Road.neighbour_vehicles(road, v, index)
                checked += 1
    road._fs_frame = None
    assert checked > 300


def test_closest_lane_matches_highway_env():
    u = _scene(config={"lanes_count": 4})
    net, lanes = u.road.network, u.road._fs_lanes
    rng = np.random.default_rng(1)
    for _ in range(3000):
        pos = np.array([rng.uniform(-50, 10100), rng.choice([rng.uniform(-8, 20), 4.0 * rng.integers(4) + 2.0])])
        heading = float(rng.choice([rng.normal(0, 0.3), rng.uniform(-7, 7), 0.0]))
        index, lane = closest_lane(lanes, *pos.tolist(), heading)
        assert index == net.get_closest_lane_index(pos, np.float64(heading)) and lane is net.get_lane(index)


def test_collision_pass_matches_highway_env():
    u = _scene(seed=1, config={"vehicles_count": 25})
    rng = np.random.default_rng(2)
    for trial in range(30):
        road = copy.deepcopy(u.road)
        for v in road.vehicles:  # a crowded stretch: many contacts and near misses
            v.position[:] = [rng.uniform(0, 60), 4.0 * rng.integers(3) + rng.normal(0, 0.5)]
            v.heading, v.speed = np.float64(rng.normal(0, 0.1)), float(rng.uniform(-5, 35))
            v.check_collisions = bool(rng.random() < 0.5)
        ref = copy.deepcopy(road)
        Road.step(ref, 0.2)
        road.step(0.2)
        assert collision_pairs(road.vehicles, 0.2) is not None
        for a, b in zip(road.vehicles, ref.vehicles):
            assert (a.crashed, a.hit) == (b.crashed, b.hit)
            assert diff(a.impact, b.impact) is None and diff(a.position, b.position) is None
