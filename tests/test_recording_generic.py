"""record_demos: any Gymnasium env, policy specs, seeds, the env spec in the dataset, and the errors."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from irl_gym import demos
from irl_gym.demos import DemonstrationError
from irl_gym.features import ObservationActionFeatures
from irl_gym.recording import make_env, make_recorded_env, record_demos


def _load(path):
    return demos.load(path)


def test_random_cartpole_is_seeded_and_records_episode_seeds(tmp_path):
    a = _load(record_demos("CartPole-v1", "random", episodes=3, seed=7, out=tmp_path / "a"))
    b = _load(record_demos("CartPole-v1", "random", episodes=3, seed=7, out=tmp_path / "b"))
    c = _load(record_demos("CartPole-v1", "random", episodes=3, seed=8, out=tmp_path / "c"))
    assert len(a.episodes) == 3
    assert [ep.seed for ep in a.episodes] == [7, 8, 9]
    for ea, eb in zip(a.episodes, b.episodes):
        np.testing.assert_array_equal(ea.actions, eb.actions)
        np.testing.assert_array_equal(ea.observations, eb.observations)
    # another base seed: other resets (and other random actions)
    assert not np.array_equal(a.episodes[0].observations[0], c.episodes[0].observations[0])
    assert any(len(ea.actions) != len(ec.actions) or not np.array_equal(ea.actions, ec.actions)
               for ea, ec in zip(a.episodes, c.episodes))
    # the same seed's reset observation as a plain env's
    env = gym.make("CartPole-v1")
    np.testing.assert_array_equal(env.reset(seed=8)[0], a.episodes[1].observations[0])
    # episodes end as the env ends them, and the auto features are phi(s') ++ one-hot(a) ++ phi(s')^2 ++ [absorbing]
    ep = a.episodes[0]
    assert ep.terminated or ep.truncated
    np.testing.assert_allclose(ep.features[:, :4], ep.observations[1:])
    np.testing.assert_array_equal(ep.features[:, 4:6].argmax(1), ep.actions)
    np.testing.assert_allclose(ep.features[:, 6:10], ep.observations[1:] ** 2)
    np.testing.assert_array_equal(ep.features[:, 10], 0.0)


def test_random_policy_replays_exactly(tmp_path):
    """The recorded actions are the ones executed: replaying them from the seed gives the same observations."""
    d = _load(record_demos("CartPole-v1", "random", episodes=2, seed=3, out=tmp_path / "d"))
    env = gym.make("CartPole-v1")
    for ep in d.episodes:
        obs = [env.reset(seed=ep.seed)[0]]
        for a in ep.actions:
            obs.append(env.step(int(a))[0])
        np.testing.assert_array_equal(np.asarray(obs), ep.observations)


def test_file_function_policy(tmp_path):
    file = tmp_path / "my_policy.py"
    file.write_text("def lean(obs):\n    return int(obs[2] > 0)\n")
    d = _load(record_demos("CartPole-v1", f"{file}:lean", episodes=2, seed=0, out=tmp_path / "demo"))
    assert len(d.episodes) == 2
    for ep in d.episodes:
        np.testing.assert_array_equal(ep.actions, (ep.observations[:-1, 2] > 0).astype(int))
    # the balancing rule lasts far longer than random pushes
    assert min(len(ep.actions) for ep in d.episodes) > 30


def test_module_function_policy(tmp_path, monkeypatch):
    (tmp_path / "push_pkg.py").write_text("def right(obs):\n    return 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    d = _load(record_demos("CartPole-v1", "push_pkg:right", episodes=1, seed=0, out=tmp_path / "demo"))
    assert d.episodes[0].actions.tolist() == [1] * len(d.episodes[0].actions)


def test_frozenlake_discrete_observations(tmp_path):
    kwargs = {"is_slippery": False, "map_name": "4x4"}
    d = _load(record_demos("FrozenLake-v1", "random", episodes=3, seed=1, out=tmp_path / "fl", env_kwargs=kwargs,
                           max_steps=20))
    assert isinstance(d.observation_space, gym.spaces.Discrete) and d.observation_space.n == 16
    assert [ep.seed for ep in d.episodes] == [1, 2, 3]
    for ep in d.episodes:
        assert ep.observations[0] == 0  # the start cell
        assert len(ep.actions) <= 20
        # one-hot next state (16) ++ one-hot action (4) ++ [absorbing] (no squares of a Discrete observation)
        assert ep.features.shape == (len(ep.actions), 21)
        np.testing.assert_array_equal(ep.features[:, :16].argmax(1), ep.observations[1:])
        np.testing.assert_array_equal(ep.features[:, 16:20].argmax(1), ep.actions)
        np.testing.assert_array_equal(ep.features[:, 20], 0.0)
        # deterministic lake: the next cell follows from the action
        env = gym.make("FrozenLake-v1", **kwargs)
        env.reset(seed=ep.seed)
        assert [env.step(int(a))[0] for a in ep.actions] == ep.observations[1:].tolist()


def test_max_steps_truncates(tmp_path):
    d = _load(record_demos("CartPole-v1", "random", episodes=2, seed=0, out=tmp_path / "d", max_steps=5))
    assert [len(ep.actions) for ep in d.episodes] == [5, 5]
    assert all(ep.truncated and not ep.terminated for ep in d.episodes)


def test_env_spec_is_recorded_and_rebuilds_the_env(tmp_path):
    kwargs = {"is_slippery": False, "map_name": "4x4", "max_episode_steps": 12}
    out = record_demos("FrozenLake-v1", "random", episodes=1, seed=0, out=tmp_path / "fl", env_kwargs=kwargs,
                       render_mode="rgb_array")
    d = _load(out)
    spec = json.loads(d.metadata["env_spec"])
    assert spec["id"] == "FrozenLake-v1"
    assert spec["kwargs"] == {"is_slippery": False, "map_name": "4x4"}  # render_mode is not part of the env
    assert spec["max_episode_steps"] == 12
    env = make_recorded_env(out)
    assert env.spec.id == "FrozenLake-v1" and env.spec.max_episode_steps == 12
    assert len(env.unwrapped.P[0][2]) == 1  # not slippery: one outcome per action
    assert make_recorded_env(d).spec.kwargs == spec["kwargs"]
    # and through gymnasium alone
    again = gym.make(spec["id"], max_episode_steps=spec["max_episode_steps"], **spec["kwargs"])
    ep = d.episodes[0]
    assert again.reset(seed=ep.seed)[0] == ep.observations[0]


def test_entry_point_env_ids(tmp_path):
    d = _load(record_demos("irl_gym.envs.point_mass:PointMassEnv", "random", episodes=1, seed=0,
                           out=tmp_path / "pm", max_steps=4))
    assert len(d.episodes[0].actions) == 4
    assert json.loads(d.metadata["env_spec"])["id"] == "irl_gym.envs.point_mass:PointMassEnv"
    assert make_recorded_env(d).spec.entry_point == "irl_gym.envs.point_mass:PointMassEnv"
    # module:env-id: the module is imported (and registers the id), then the id made
    assert make_env("gymnasium.envs:CartPole-v1").spec.id == "CartPole-v1"


def test_appends_to_a_dataset_of_the_same_env(tmp_path):
    out = tmp_path / "d"
    record_demos("CartPole-v1", "random", episodes=2, seed=0, out=out)
    record_demos("CartPole-v1", "random", episodes=1, seed=10, out=out)
    assert [ep.seed for ep in _load(out).episodes] == [0, 1, 10]


MULTI_DISCRETE_ENV = """
import gymnasium as gym
import numpy as np


class Counters(gym.Env):
    observation_space = gym.spaces.MultiDiscrete([4, 4])
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.zeros(2, dtype=np.int64)
        return self.state.copy(), {}

    def step(self, action):
        self.state[int(action)] += 1
        return self.state.copy(), 0.0, bool(self.state.max() >= 3), False, {}
"""


def test_features_none_and_unsupported_spaces(tmp_path, monkeypatch):
    d = _load(record_demos("CartPole-v1", "random", episodes=1, seed=0, out=tmp_path / "a", features=None))
    assert d.episodes[0].features is None
    # MultiDiscrete observations: ObservationActionFeatures does not encode them, so "auto" records none
    (tmp_path / "counters_env.py").write_text(MULTI_DISCRETE_ENV)
    monkeypatch.syspath_prepend(str(tmp_path))
    d = _load(record_demos("counters_env:Counters", "random", episodes=2, seed=0, out=tmp_path / "b"))
    assert d.episodes[0].features is None and len(d.episodes) == 2
    assert d.episodes[0].observations.max() == 3
    # a feature map's config dict
    env = gym.make("CartPole-v1")
    cfg = ObservationActionFeatures(env.observation_space, env.action_space, use_next_obs=False).config()
    d = _load(record_demos("CartPole-v1", "random", episodes=1, seed=0, out=tmp_path / "c", features=cfg))
    np.testing.assert_allclose(d.episodes[0].features[:, :4], d.episodes[0].observations[:-1])


@pytest.mark.parametrize("env_id, message", [
    ("NoSuchEnv-v0", "doesn't exist"),
    ("no_such_module_xyz:Env-v0", "No module named 'no_such_module_xyz'"),
    ("gymnasium.envs:NoSuchEnv-v0", "doesn't exist"),
])
def test_unknown_env_id(tmp_path, env_id, message):
    with pytest.raises(ValueError, match=f"env id '{env_id}'.*{message}"):
        record_demos(env_id, "random", episodes=1, seed=0, out=tmp_path / "d")
    assert not (tmp_path / "d").exists()


def test_env_kwargs_the_env_refuses(tmp_path):
    with pytest.raises(ValueError, match="CartPole-v1.*refused env_kwargs.*no_such_option"):
        record_demos("CartPole-v1", "random", episodes=1, seed=0, out=tmp_path / "d", env_kwargs={"no_such_option": 1})
    with pytest.raises(ValueError, match="JSON-able"):
        record_demos("CartPole-v1", "random", episodes=1, seed=0, out=tmp_path / "d", env_kwargs={"x": object()})


def test_bad_policy_spec(tmp_path):
    with pytest.raises(ValueError, match="policy spec 'no-such-policy'"):
        record_demos("CartPole-v1", "no-such-policy", episodes=1, seed=0, out=tmp_path / "d")
    with pytest.raises(ValueError, match="has no attribute 'missing'"):
        (tmp_path / "p.py").write_text("def f(obs):\n    return 0\n")
        record_demos("CartPole-v1", f"{tmp_path / 'p.py'}:missing", episodes=1, seed=0, out=tmp_path / "d")
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("kwargs, message", [
    ({"episodes": 0}, "episodes must be an int >= 1, got 0"),
    ({"episodes": 2.5}, "episodes must be an int >= 1, got 2.5"),
    ({"seed": "1"}, "seed must be an int, got '1'"),
    ({"max_steps": 0}, "max_steps must be an int >= 1 or None, got 0"),
    ({"features": "phi"}, "features must be 'auto'"),
    ({"key_map": {"left": 0}}, "key_map and step_timeout_s are for manual recording"),
])
def test_bad_arguments(tmp_path, kwargs, message):
    args = {"episodes": 1, "seed": 0, "out": tmp_path / "d"} | kwargs
    with pytest.raises(ValueError, match=message):
        record_demos("CartPole-v1", "random", **args)
    assert not (tmp_path / "d").exists()


@pytest.mark.filterwarnings("ignore:.*CartPole-v0 is out of date")
def test_dataset_of_another_env_is_refused(tmp_path):
    out = tmp_path / "d"
    record_demos("CartPole-v1", "random", episodes=1, seed=0, out=out)
    # other spaces
    with pytest.raises(DemonstrationError, match="FrozenLake-v1"):
        record_demos("FrozenLake-v1", "random", episodes=1, seed=0, out=out)
    # the same spaces, another env id
    with pytest.raises(ValueError, match="CartPole-v0"):
        record_demos("CartPole-v0", "random", episodes=1, seed=0, out=out)
    # the same env with other kwargs
    with pytest.raises(ValueError, match="kwargs"):
        record_demos("CartPole-v1", "random", episodes=1, seed=0, out=out, env_kwargs={"sutton_barto_reward": True})
    assert len(_load(out).episodes) == 1


def test_progress_bar(tmp_path, capsys):
    record_demos("CartPole-v1", "random", episodes=2, seed=0, out=tmp_path / "d", progress=True)
    assert "2/2" in capsys.readouterr().err


def test_generic_modules_import_without_highway_env_nor_pygame():
    code = ("import sys; sys.modules['highway_env'] = None\n"
            "import irl_gym.recording, irl_gym.manual\n"
            "assert 'irl_gym.highway' not in sys.modules\n"
            "assert 'pygame' not in sys.modules, 'pygame imported before a keyboard policy is made'\n"
            "print('ok')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]
