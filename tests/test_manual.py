"""KeyboardPolicy: posted key events become the recorded (and executed) actions; highway-env and CartPole.

pygame runs headless here (``SDL_VIDEODRIVER=dummy``, set per test); a key press is simulated by posting a
``KEYDOWN`` event while the policy listens.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest

from irl_gym import demos
from irl_gym.episodes import run_episode
from irl_gym.manual import (
    HIGHWAY_DEFAULT_ACTION,
    HIGHWAY_KEYS,
    KeyboardPolicy,
    ManualStop,
    default_key_map,
    step_period_s,
)
from irl_gym.recording import make_recorded_env, record_demos
from wrappers import RecordDemonstrations

pygame = pytest.importorskip("pygame")

SMALL = {"vehicles_count": 5, "duration": 5}


@pytest.fixture(autouse=True)
def headless_pygame(monkeypatch):
    """A dummy video driver for this test only (set before pygame's display starts), and a clean pygame after."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    pygame.display.quit()
    yield
    if pygame.display.get_init():
        pygame.event.set_allowed(None)
    pygame.display.quit()


class Person:
    """Presses the next scripted key (``None``: none) while the policy listens; ``stray`` keys while the env steps."""

    def __init__(self, policy, keys, stray=()):
        self.policy, self.keys, self.stray, self.t = policy, list(keys), list(stray), 0
        self.stray_delivered = []

    def reset(self, seed=None):
        self.policy.reset(seed=seed)

    def __call__(self, obs, env):
        key = self.keys[self.t] if self.t < len(self.keys) else None
        stray = self.stray[self.t] if self.t < len(self.stray) else None
        self.t += 1
        if key is not None:
            pygame.event.set_allowed([pygame.KEYDOWN, pygame.KEYUP])  # the policy listens from here on
            assert pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=key))
        action = self.policy(obs, env)
        if stray is not None:  # pressed after the decision, while the env steps
            self.stray_delivered.append(pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=stray)))
        return action


def _replay(env, ep):
    """The observations of the recorded actions replayed from the episode's seed."""
    obs = [env.reset(seed=ep.seed)[0]]
    for a in ep.actions:
        obs.append(env.step(int(a))[0])
    return np.asarray(obs)


# ---------------------------------------------------------------------------------------------- CartPole
@pytest.mark.parametrize("render_mode", [None, "rgb_array", "human"])
def test_cartpole_keys_are_the_recorded_actions(tmp_path, render_mode):
    keys = [pygame.K_LEFT, pygame.K_RIGHT, pygame.K_RIGHT, None, pygame.K_LEFT, pygame.K_1, pygame.K_0, pygame.K_RIGHT]
    expected = [0, 1, 1, 0, 0, 1, 0, 1]  # no key: the default action 0
    person = Person(KeyboardPolicy(step_timeout_s=0.01), keys)
    out = record_demos("CartPole-v1", person, episodes=1, seed=4, out=tmp_path / "d", manual=True,
                       render_mode=render_mode, max_steps=len(keys))
    (ep,) = demos.load(out).episodes
    assert ep.actions.tolist() == expected
    assert ep.seed == 4 and ep.truncated
    # the recorded actions are the executed ones
    np.testing.assert_array_equal(_replay(gym.make("CartPole-v1"), ep), ep.observations)
    person.policy.close()


def test_manual_spec_makes_the_keyboard_policy(tmp_path):
    """policy "manual": record_demos makes the KeyboardPolicy; with no key pressed every action is the default."""
    out = record_demos("CartPole-v1", "manual", episodes=2, seed=0, out=tmp_path / "d", render_mode=None,
                       step_timeout_s=0.0, max_steps=3, key_map={"a": 0, "d": 1}, )
    d = demos.load(out)
    assert [ep.actions.tolist() for ep in d.episodes] == [[0, 0, 0], [0, 0, 0]]
    assert [ep.seed for ep in d.episodes] == [0, 1]
    assert not pygame.event.get_blocked(pygame.KEYDOWN)  # closed: key events flow again
    assert "keyboard" in d.metadata["description"]


def test_manual_makes_a_human_window_unless_told(tmp_path, monkeypatch):
    made = {}
    real_make = gym.make

    def spy(env_id, **kwargs):
        made.update(kwargs)
        return real_make(env_id, **kwargs)

    monkeypatch.setattr(gym, "make", spy)
    out = record_demos("CartPole-v1", "manual", episodes=1, seed=0, out=tmp_path / "d", step_timeout_s=0.0,
                       max_steps=2)
    assert made["render_mode"] == "human"
    assert "render_mode" not in make_recorded_env(out).spec.kwargs  # the dataset's env spec has none


def test_custom_key_map_codes_and_names():
    env = gym.make("CartPole-v1")
    policy = KeyboardPolicy({pygame.K_a: 0, "d": 1}, default_action=1, step_timeout_s=0.0)
    env.reset(seed=0)
    got = []
    for key in (pygame.K_a, pygame.K_d, None, pygame.K_x, pygame.K_a):  # x is unmapped: ignored
        if key is not None:
            pygame.event.set_allowed([pygame.KEYDOWN])
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=key))
        got.append(policy(None, env))
    assert got == [0, 1, 1, 1, 0]
    policy.close()


def test_one_key_per_step_and_keys_pressed_while_the_env_steps_are_dropped():
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    policy = KeyboardPolicy(step_timeout_s=0.0)
    pygame.event.set_allowed([pygame.KEYDOWN])
    for key in (pygame.K_RIGHT, pygame.K_RIGHT):
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=key))
    assert policy(None, env) == 1
    # between decisions key events are blocked: the second press is gone, and new ones are not queued
    assert not pygame.event.peek(pygame.KEYDOWN)
    assert not pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RIGHT))
    assert policy(None, env) == 0
    policy.close()


def test_a_held_key_repeats(monkeypatch):
    env = gym.make("CartPole-v1")
    env.reset(seed=0)

    class Pressed:
        def __getitem__(self, code):
            return code == pygame.K_RIGHT

    monkeypatch.setattr(pygame.key, "get_pressed", lambda: Pressed())
    assert KeyboardPolicy(step_timeout_s=0.0)(None, env) == 1
    assert KeyboardPolicy(step_timeout_s=0.0, repeat_held=False)(None, env) == 0


def test_waits_up_to_the_timeout():
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    policy = KeyboardPolicy(step_timeout_s=0.2)
    t0 = time.monotonic()
    assert policy(None, env) == 0
    assert time.monotonic() - t0 >= 0.2
    slow = KeyboardPolicy(step_timeout_s=5.0)
    pygame.event.set_allowed([pygame.KEYDOWN])
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RIGHT))
    t0 = time.monotonic()
    assert slow(None, env) == 1
    assert time.monotonic() - t0 < 2.0  # a key ends the wait at once
    slow.close()


@pytest.mark.parametrize("event", [
    pygame.event.Event(pygame.KEYDOWN, key=pygame.K_ESCAPE),
    pygame.event.Event(pygame.QUIT),
])
def test_escape_or_closing_the_window_stops_and_keeps_the_steps(tmp_path, event):
    policy = KeyboardPolicy(step_timeout_s=0.0)
    pygame.event.set_allowed([pygame.KEYDOWN])
    pygame.event.post(event)
    with pytest.raises(ManualStop):
        policy(None, _stepped_cartpole())

    class StopAfterTwo(Person):
        def __call__(self, obs, env):
            if self.t == 2:
                pygame.event.set_allowed([pygame.KEYDOWN])
                pygame.event.post(event)
            return super().__call__(obs, env)

    person = StopAfterTwo(KeyboardPolicy(step_timeout_s=0.0), [pygame.K_RIGHT, pygame.K_LEFT])
    out = record_demos("CartPole-v1", person, episodes=3, seed=0, out=tmp_path / "d", manual=True, render_mode=None)
    (ep,) = demos.load(out).episodes  # the later episodes were never started
    assert ep.actions.tolist() == [1, 0] and ep.truncated and not ep.terminated
    person.policy.close()


def test_a_display_shut_down_by_the_env_stops():
    """highway-env's viewer quits pygame when its window is closed during a step: the next decision stops."""
    env = _stepped_cartpole()
    policy = KeyboardPolicy(step_timeout_s=0.0)
    assert policy(None, env) == 0
    pygame.display.quit()
    with pytest.raises(ManualStop, match="closed"):
        policy(None, env)
    policy.close()  # nothing to let through: no error


def test_manual_with_another_policy_spec_is_refused(tmp_path):
    with pytest.raises(ValueError, match="policy must be 'manual' \\(or None\\), got 'random'"):
        record_demos("CartPole-v1", "random", episodes=1, seed=0, out=tmp_path / "d", manual=True, render_mode=None)
    assert not (tmp_path / "d").exists()


def _stepped_cartpole():
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    return env


def test_default_key_maps():
    assert default_key_map(gym.make("CartPole-v1")) == ({"left": 0, "right": 1, "0": 0, "1": 1}, 0)
    keys, default = default_key_map(gym.make("MountainCar-v0"))  # push left, none, right
    assert (keys["left"], keys["right"], default) == (0, 2, 1)
    assert step_period_s(gym.make("CartPole-v1")) == pytest.approx(0.02)
    with pytest.raises(ValueError, match="no default keys for the action space Box"):
        default_key_map(gym.make("MountainCarContinuous-v0"))


def test_bad_key_maps():
    env = _stepped_cartpole()
    with pytest.raises(ValueError, match="unknown key name 'nokey'"):
        KeyboardPolicy({"nokey": 0})
    with pytest.raises(ValueError, match="key 'left' maps to 5, not an action of Discrete\\(2\\)"):
        KeyboardPolicy({"left": 5})(None, env)
    with pytest.raises(ValueError, match="default_action 7"):
        KeyboardPolicy({"left": 0}, default_action=7)(None, env)
    with pytest.raises(ValueError, match="step_timeout_s must be >= 0"):
        KeyboardPolicy(step_timeout_s=-1)
    with pytest.raises(ValueError, match="needs the env"):
        KeyboardPolicy()(None)
    box = gym.make("MountainCarContinuous-v0")
    box.reset(seed=0)
    policy = KeyboardPolicy({"left": [-1.0], "right": [1.0]}, default_action=[0.0], step_timeout_s=0.0)
    np.testing.assert_array_equal(policy(None, box), np.array([0.0], dtype=np.float32))


# ---------------------------------------------------------------------------------------------- highway-env
def test_highway_keys_are_the_recorded_and_executed_meta_actions(tmp_path):
    from irl_gym.highway.env import make_highway_env

    env = make_highway_env(SMALL)
    assert default_key_map(env) == (HIGHWAY_KEYS, HIGHWAY_DEFAULT_ACTION)
    assert step_period_s(env) == 1.0  # highway's policy period
    keys = [pygame.K_UP, None, pygame.K_RIGHT, pygame.K_DOWN, pygame.K_LEFT]
    expected = [0, 1, 3, 2, 4]  # LANE_LEFT, IDLE, FASTER, LANE_RIGHT, SLOWER
    rec = RecordDemonstrations(env, tmp_path / "d")
    person = Person(KeyboardPolicy(step_timeout_s=0.01), keys)
    end = run_episode(rec, person, seed=4)  # a seed whose 5 steps end without a crash
    rec.close()
    person.policy.close()
    (ep,) = demos.load(tmp_path / "d").episodes
    assert end.steps == 5 and ep.actions.tolist() == expected
    np.testing.assert_array_equal(_replay(make_highway_env(SMALL), ep), ep.observations)


@pytest.mark.parametrize("block", [True, False])
def test_highway_human_render_ignores_keys_pressed_while_it_steps(tmp_path, block):
    """highway-env's viewer applies every key event it reads to the ego vehicle (even with manual_control off):
    blocked outside the policy's window, a stray press changes nothing; unblocked (the control), it does."""
    import irl_gym.highway  # noqa: F401  (registers highway-env's ids)
    from irl_gym.highway.env import highway_config

    keys = [pygame.K_RIGHT, None, pygame.K_UP, None, None]
    stray = [pygame.K_DOWN, pygame.K_RIGHT, pygame.K_RIGHT, pygame.K_DOWN, None]
    person = Person(KeyboardPolicy(step_timeout_s=0.0, block_during_step=block), keys, stray)
    out = record_demos("highway-fast-v0", person, episodes=1, seed=4, out=tmp_path / "d", manual=True,
                       env_kwargs={"config": highway_config(SMALL)})  # render_mode "human" (dummy driver)
    person.policy.close()
    (ep,) = demos.load(out).episodes
    assert ep.actions.tolist() == [3, 1, 0, 1, 1]
    replayed = _replay(make_recorded_env(out), ep)
    if block:
        assert not any(person.stray_delivered)
        np.testing.assert_array_equal(replayed, ep.observations)
    else:
        assert all(person.stray_delivered)
        assert not np.array_equal(replayed, ep.observations)


def test_highway_meta_actions_without_lateral_control():
    import irl_gym.highway  # noqa: F401  (registers highway-env's ids)

    env = gym.make("highway-fast-v0", config={"action": {"type": "DiscreteMetaAction", "lateral": False}})
    assert default_key_map(env) == ({"right": 2, "left": 0}, 1)  # SLOWER 0, IDLE 1, FASTER 2


def test_highway_manual_control_is_refused(tmp_path):
    import irl_gym.highway  # noqa: F401  (registers highway-env's ids)

    with pytest.raises(ValueError, match="manual_control=True.*ignores the action"):
        record_demos("highway-fast-v0", "manual", episodes=1, seed=0, out=tmp_path / "d", render_mode=None,
                     env_kwargs={"config": {"manual_control": True, **SMALL}})
    assert not (tmp_path / "d").exists()
