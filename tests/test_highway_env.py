"""The shared highway env factory: one action config for every learner."""

import numpy as np
import pytest

from irl_gym.highway import ACTIONS, TARGET_SPEEDS, highway_config, make_highway_env


def test_factory_sets_shared_action_config_and_merges_overrides():
    env = make_highway_env({"duration": 7, "action": {"longitudinal": True}})
    u = env.unwrapped
    env.reset(seed=0)
    assert u.config["duration"] == 7
    # the nested "action" override merged with (not replaced) the shared target speeds
    assert u.config["action"]["target_speeds"] == list(TARGET_SPEEDS)
    np.testing.assert_allclose(u.vehicle.target_speeds, [15, 20, 25, 30, 35])
    assert env.action_space.n == len(ACTIONS) == 5
    assert env.spec.id == "highway-fast-v0"
    env.close()


def test_faster_and_slower_move_one_set_point():
    env = make_highway_env({"duration": 5})
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    assert ego.target_speed == 25.0
    env.step(ACTIONS["FASTER"])
    assert ego.target_speed == 30.0
    env.close()


@pytest.mark.parametrize(
    "config, match",
    [("duration=5", "must be a dict"), ({"action": {"type": "ContinuousAction"}}, "DiscreteMetaAction")],
)
def test_bad_config_is_refused(config, match):
    with pytest.raises(ValueError, match=match):
        highway_config(config)


def test_bad_render_mode_is_refused():
    with pytest.raises(ValueError, match="render_mode"):
        make_highway_env(render_mode="human")


def _observed_rear_gaps(env_config, seeds=(0, 1, 2), steps=30):
    """(gap to the car behind in the ego lane, whether an observation row shows it) over IDLE steps, for gaps
    under 40 m (where ``rear_closeness``, sigma 15 m, matters)."""
    from irl_gym.highway.experts import StyleExpert

    env = make_highway_env(env_config)
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        expert = StyleExpert("aggressive", seed=0)  # overtakes: the cars start ahead of the ego
        for _ in range(steps):
            u = env.unwrapped
            ego = u.vehicle
            _, rear = u.road.neighbour_vehicles(ego, ego.lane_index)
            if rear is not None and 0 < -ego.lane_distance_to(rear) < 40:
                dx = (rear.position[0] - ego.position[0]) / 200.0  # highway-env's x range: +-5 * MAX_SPEED
                seen = bool(np.any((obs[1:, 0] > 0) & (np.abs(obs[1:, 1] - dx) < 1e-3)))
                out.append((-ego.lane_distance_to(rear), seen))
            obs, _, term, trunc, _ = env.step(expert(obs, env))
            if term or trunc:
                break
    env.close()
    return out


def test_see_behind_observation_shows_the_car_behind():
    """With ``see_behind`` the observation lists the car behind in the ego lane; the default (highway-env's own
    ``Kinematics``) drops it once it is more than 10 m back, where the experts' gap acceptance looks."""
    from irl_gym.highway.env import OBSERVATION, observation_config

    assert observation_config(None) == OBSERVATION and make_highway_env().observation_space.shape == (5, 5)
    cfg = {"vehicles_count": 20, "duration": 30}
    behind = _observed_rear_gaps({**cfg, "observation": {"see_behind": True, "vehicles_count": 7}})
    far = [seen for gap, seen in behind if gap > 10]
    assert len(far) >= 5 and all(far), behind  # every rear car within 40 m is in the observation
    default = _observed_rear_gaps(cfg)
    assert [g for g, _ in default] == [g for g, _ in behind]  # the same drive (the expert reads the state)
    assert not any(seen for gap, seen in default if gap > 10)


def test_canonical_observation_fills_highway_env_defaults():
    from irl_gym.highway.env import LEGACY_OBSERVATION, OBSERVATION, canonical_observation

    spelled = {"type": "Kinematics", "vehicles_count": 5, "see_behind": False, "features": ["presence", "x", "y", "vx", "vy"]}
    assert canonical_observation(LEGACY_OBSERVATION) == canonical_observation(spelled)
    assert canonical_observation(OBSERVATION) == canonical_observation(LEGACY_OBSERVATION)  # the default is highway-env's
    assert canonical_observation({"type": "Kinematics", "see_behind": True}) != canonical_observation(OBSERVATION)
    assert canonical_observation({"type": "OccupancyGrid"}) == {"type": "OccupancyGrid"}
