"""HighwayFeatures / HighwayMeasurements read the simulator state, not the Kinematics observation."""

import json

import numpy as np
import pytest

from irl_gym.features import make_feature_map
from irl_gym.highway.features import HighwayFeatures, HighwayMeasurements
from irl_gym.highway import ACTIONS, make_highway_env
from irl_gym.highway.experts import StyleExpert

SMALL = {"duration": 12, "vehicles_count": 10}
RANGES = {  # documented ranges of every feature
    "speed": (0, 1), "lane_position": (-0.2, 1.2), "lane_change": (0, 1), "collision": (0, 1), "off_road": (0, 1),
    "front_closeness": (0, 1), "rear_closeness": (0, 1), "left_closeness": (0, 1), "right_closeness": (0, 1),
    "nearest_closeness": (0, 1), "front_headway": (0, 1), "accelerating": (0, 1), "braking": (0, 1),
}


@pytest.fixture
def env():
    e = make_highway_env(SMALL)
    yield e
    e.close()


def _place(env, dx, lane_offset=0):
    """Put one other car ``dx`` metres ahead (negative: behind) of the ego, and all others far away."""
    u = env.unwrapped
    ego = u.vehicle
    others = [v for v in u.road.vehicles if v is not ego]
    lane = u.road.network.get_lane((ego.lane_index[0], ego.lane_index[1], ego.lane_index[2] + lane_offset))
    s_ego = lane.local_coordinates(ego.position)[0]
    for i, v in enumerate(others):
        v.position = lane.position(s_ego + 1000.0 + 50 * i, 0.0)
    others[0].position = lane.position(s_ego + dx, 0.0)
    others[0].heading = lane.heading_at(s_ego + dx)
    for v in others:
        v.on_state_update()
    return others[0]


@pytest.mark.parametrize("cls", [HighwayFeatures, HighwayMeasurements])
def test_config_round_trip_and_names(cls):
    fmap = cls() if cls is HighwayMeasurements else cls(sigma=10.0)
    cfg = fmap.config()
    json.dumps(cfg)
    again = make_feature_map(cfg)
    assert type(again) is cls and again.config() == cfg
    assert fmap.dim == len(fmap.names) == len(set(fmap.names))


def test_car_behind_is_seen_although_the_observation_drops_it(env):
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    follower = _place(env, dx=-20.0)
    phi, meas = HighwayFeatures(sigma=15.0), HighwayMeasurements()
    phi.reset(u, obs)
    meas.reset(u, obs)
    f = dict(zip(phi.names, phi(obs, ACTIONS["IDLE"], obs, u)))
    m = dict(zip(meas.names, meas(obs, ACTIONS["IDLE"], obs, u)))
    gap = 20.0 - 5.0  # centre distance minus one car length
    assert m["rear_gap_m"] == pytest.approx(gap)
    assert m["rear_headway_s"] == pytest.approx(gap / follower.speed)
    assert f["rear_closeness"] == pytest.approx(np.exp(-0.5 * (gap / 15.0) ** 2))
    assert f["front_closeness"] == 0.0 and f["front_headway"] == 1.0  # nobody ahead within range
    # Kinematics lists only cars ahead of (or within two lengths behind) the ego: this one is absent.
    rel_x = env.unwrapped.observation_type.observe()[1:, 1]
    assert not np.any(np.isclose(rel_x * 5 * 40, -20.0, atol=1.0))


def test_leader_gap_headway_and_side_lane(env):
    obs, _ = env.reset(seed=1)
    u = env.unwrapped
    offset = 1 if u.vehicle.lane_index[2] == 0 else -1
    _place(env, dx=30.0)
    phi, meas = HighwayFeatures(), HighwayMeasurements()
    m = dict(zip(meas.names, meas(obs, 1, obs, u)))
    f = dict(zip(phi.names, phi(obs, 1, obs, u)))
    v = u.vehicle.speed
    assert m["front_gap_m"] == pytest.approx(25.0)
    assert m["front_headway_s"] == pytest.approx(25.0 / v)
    assert f["front_headway"] == pytest.approx(min(25.0 / v, 5.0) / 5.0)
    assert m["clearance_m"] == pytest.approx(30.0)
    # a car in the side lane, alongside: side closeness 1, own lane empty
    _place(env, dx=2.0, lane_offset=offset)
    f = dict(zip(phi.names, phi(obs, 1, obs, u)))
    side = "right_closeness" if offset == 1 else "left_closeness"
    assert f[side] == pytest.approx(1.0) and f["front_closeness"] == 0.0


def test_features_stay_in_documented_ranges_and_lane_change_matches_lane_index(env):
    phi, meas = HighwayFeatures(), HighwayMeasurements()
    for seed, policy in ((0, StyleExpert("aggressive")), (1, StyleExpert("evasive", noise=0.5, seed=1))):
        obs, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        phi.reset(env.unwrapped, obs)
        meas.reset(env.unwrapped, obs)
        lane = env.unwrapped.vehicle.lane_index[2]
        done = False
        while not done:
            a = policy(obs, env)
            nobs, _, term, trunc, _ = env.step(a)
            f = phi(obs, a, nobs, env.unwrapped)
            m = dict(zip(meas.names, meas(obs, a, nobs, env.unwrapped)))
            assert f.dtype == np.float64 and f.shape == (phi.dim,)
            for name, x in zip(phi.names, f):
                lo, hi = RANGES[name]
                assert lo <= x <= hi, (name, x)
            new_lane = env.unwrapped.vehicle.lane_index[2]
            assert f[phi.names.index("lane_change")] == m["lane_change"] == float(new_lane != lane)
            lane, obs, done = new_lane, nobs, term or trunc


def test_crash_sets_collision_and_braking(env):
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    _place(env, dx=12.0)
    for v in u.road.vehicles:
        if v is not u.vehicle:
            v.target_speed = v.speed = 5.0
    phi = HighwayFeatures()
    phi.reset(u, obs)
    for _ in range(5):
        obs, _, term, _, _ = env.step(ACTIONS["FASTER"])
        f = dict(zip(phi.names, phi(None, 3, obs, u)))
        if term:
            break
    assert term and f["collision"] == 1.0 and f["braking"] > 0


def test_needs_the_env():
    with pytest.raises(ValueError, match="simulator state"):
        HighwayFeatures()(None, 1, None, env=None)
    with pytest.raises(ValueError, match="sigma"):
        HighwayFeatures(sigma=0.0)


def test_style_features_extend_the_base_map_with_speed_and_headway_bumps():
    from irl_gym.features import make_feature_map
    from irl_gym.highway.features import HEADWAY_CENTRES_S, SPEED_CENTRES_MPS, STYLE_BASE_NAMES, HighwayStyleFeatures

    env = make_highway_env({"duration": 5, "vehicles_count": 8})
    obs, _ = env.reset(seed=3)
    base, style = HighwayFeatures(), HighwayStyleFeatures()
    base.reset(env.unwrapped, obs)
    style.reset(env.unwrapped, obs)
    for a in (3, 1, 4, 1):
        nobs, *_ = env.step(a)
        x, y = base(obs, a, nobs, env.unwrapped), style(obs, a, nobs, env.unwrapped)
        obs = nobs
        nb = len(STYLE_BASE_NAMES)
        assert y.shape == (len(HighwayStyleFeatures.names),) == (11 + len(SPEED_CENTRES_MPS) + len(HEADWAY_CENTRES_S),)
        assert "braking" not in style.names and "accelerating" not in style.names
        np.testing.assert_array_equal(y[:nb], [x[base.names.index(n)] for n in STYLE_BASE_NAMES])  # base values kept
        speed = x[0] * base.speed_scale
        bumps = y[nb : nb + len(SPEED_CENTRES_MPS)]
        # the largest speed bump is the centre nearest the speed
        assert np.argmax(bumps) == np.argmin(np.abs(np.asarray(SPEED_CENTRES_MPS) - speed))
        assert np.all((y >= 0) & (y <= 1 + 1e-12))
        headway = x[base.names.index("front_headway")] * 5.0
        hb = y[nb + len(SPEED_CENTRES_MPS):]
        assert np.argmax(hb) == np.argmin(np.abs(np.asarray(HEADWAY_CENTRES_S) - headway))
    env.close()
    assert make_feature_map(style.config()).config() == style.config()
    stopped = style.absorbing(y)
    assert np.all(stopped[nb : nb + len(SPEED_CENTRES_MPS)] == 0) and stopped[0] == 0 and stopped[style.names.index("collision")] == y[style.names.index("collision")]
    with pytest.raises(ValueError, match="speed_width"):
        HighwayStyleFeatures(speed_width=0)


def test_lane_change_gain_is_the_front_headway_a_lane_change_bought():
    from irl_gym.highway.features import HighwayStyleFeatures

    plain, gain = HighwayStyleFeatures(), HighwayStyleFeatures(lane_change_gain=True)
    assert gain.names == plain.names + ("lane_change_gain",) and gain.dim == plain.dim + 1
    assert make_feature_map(gain.config()).names == gain.names and "lane_change_gain" not in plain.config()
    env = make_highway_env({"duration": 15, "vehicles_count": 12})
    change, hw = plain.names.index("lane_change"), plain.names.index("front_headway")
    gains = []
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        u = env.unwrapped
        expert = StyleExpert("aggressive")
        expert.reset(seed)
        plain.reset(u, obs)
        gain.reset(u, obs)
        prev, done = gain._prev_headway, False
        while not done:
            a = expert(obs, u)
            obs, _, term, trunc, _ = env.step(a)
            x, y = plain(None, a, obs, u), gain(None, a, obs, u)
            done = term or trunc
            np.testing.assert_array_equal(y[:-1], x)  # the 24 features unchanged
            assert y[-1] == (min(max(x[hw] - prev, 0.0), 1.0) if x[change] else 0.0)
            if x[change]:
                gains.append(y[-1])
            prev = x[hw]
        assert gain.absorbing(y)[-1] == 0.0
    env.close()
    assert len(gains) >= 2 and np.mean(gains) > 0.05  # the passing driver's lane changes buy headway
    with pytest.raises(ValueError, match="lane_change_gain"):
        HighwayStyleFeatures(lane_change_gain="yes")


def test_style_profiles_read_the_reward_over_speed_and_headway():
    from irl_gym.highway.features import HighwayStyleFeatures, style_profiles

    fm, names = HighwayStyleFeatures().config(), HighwayStyleFeatures.names
    w = np.zeros(len(names))
    w[names.index("headway_1")] = 2.0
    w[names.index("front_headway")] = -1.0  # free road costs 1 per step
    w[names.index("speed")] = 40.0  # 1 per m/s
    prof = style_profiles(w, names, fm)
    speeds, headways = dict(map(tuple, prof["speed"])), dict(map(tuple, prof["headway"]))
    assert speeds[20.0] == pytest.approx(20.0) and speeds[30.0] - speeds[20.0] == pytest.approx(10.0)
    assert max(headways, key=headways.get) == 1.0 and headways[5.0] == pytest.approx(-1.0)
    wide = style_profiles(w, names, HighwayStyleFeatures(headway_width=0.6).config())
    assert dict(map(tuple, wide["headway"]))[1.5] > headways[1.5]  # a wider bump reaches further
    assert style_profiles(w[:13], HighwayFeatures.names, HighwayFeatures().config()) is None
