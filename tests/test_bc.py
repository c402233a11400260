"""Behaviour cloning: learns a simple expert, held-out split, early stopping, save/load, any dataset."""

import gymnasium as gym
import numpy as np
import pytest

from irl_gym import demos
from irl_gym.bc import BCConfig, BCPolicy, train_bc
from wrappers import RecordDemonstrations


def expert(obs):  # a decent CartPole controller: push towards where the pole falls
    return int(obs[2] + 0.5 * obs[3] > 0)


def _record(path, n=8):
    env = RecordDemonstrations(gym.make("CartPole-v1", max_episode_steps=100), path)
    for s in range(n):
        obs, _ = env.reset(seed=s)
        done = False
        while not done:
            obs, _, te, tr, _ = env.step(expert(obs))
            done = te or tr
    return demos.load(path)


def test_bc_clones_expert_and_round_trips(tmp_path):
    d = _record(tmp_path / "ds")
    pol = train_bc(d, BCConfig(hidden=(32,), max_epochs=60, patience=8, seed=0))
    h = pol.history
    assert h.best_epoch >= 0 and len(h.val_loss) <= 60
    assert h.val_accuracy[h.best_epoch] > 0.8
    # it drives: the clone balances much longer than a random policy (~20 steps)
    env = gym.make("CartPole-v1", max_episode_steps=100)
    obs, _ = env.reset(seed=123)
    steps = 0
    for steps in range(1, 101):
        obs, _, te, tr, _ = env.step(int(pol.predict(obs)[0]))
        if te or tr:
            break
    assert steps >= 80
    pol.save(tmp_path / "bc")
    again = BCPolicy.load(tmp_path / "bc")
    x = d.transitions().obs
    np.testing.assert_array_equal(again.predict(x)[0], pol.predict(x)[0])
    assert again.history.best_epoch == h.best_epoch


def test_bc_is_seeded(tmp_path):
    d = _record(tmp_path / "ds", n=4)
    a = train_bc(d, BCConfig(hidden=(16,), max_epochs=5, seed=3))
    b = train_bc(d, BCConfig(hidden=(16,), max_epochs=5, seed=3))
    assert a.history.val_loss == b.history.val_loss


def test_bc_continuous_actions(tmp_path):
    env = RecordDemonstrations(gym.make("Pendulum-v1", max_episode_steps=40), tmp_path / "p")
    for s in range(4):
        obs, _ = env.reset(seed=s)
        done = False
        while not done:
            obs, _, te, tr, _ = env.step(np.clip(-2.0 * obs[1:2], -2, 2).astype(np.float32))
            done = te or tr
    pol = train_bc(demos.load(tmp_path / "p"), BCConfig(hidden=(32,), max_epochs=80, seed=0))
    a, _ = pol.predict(np.array([0.0, 0.5, 0.0], np.float32))
    assert a.shape == (1,) and -2 <= a[0] <= 2
    assert a[0] == pytest.approx(-1.0, abs=0.4)


def test_bc_rejects_empty():
    with pytest.raises(ValueError, match="at least one episode"):
        train_bc(demos.Demonstrations((), gym.spaces.Discrete(2), gym.spaces.Discrete(2)))


def test_a_box_policy_acts_in_the_action_space_shape(tmp_path):
    """Pendulum's actions are (1,) arrays: a predicted size-1 action must keep that shape (not become a scalar)."""
    import numpy as np

    from irl_gym import demos as demos_mod
    from irl_gym.bc import BCConfig, train_bc
    from irl_gym.recording import record_demos
    from irl_gym.sb3 import evaluate

    record_demos("Pendulum-v1", "irl_gym.envs.experts:pendulum", episodes=2, seed=0, out=tmp_path / "d")
    policy = train_bc(demos_mod.load(tmp_path / "d"), BCConfig(hidden=(16,), max_epochs=2))
    res = evaluate(policy, {"id": "Pendulum-v1", "kwargs": {}}, episodes=1, seed=100)
    assert res["episode_length"]["per_episode"] == [200.0] and np.isfinite(res["env_return"]["mean"])
