"""SQIL: the replay buffer's half-expert (reward 1) half-agent (reward 0) batches and its dones, CartPole beats random
on a small DQN budget, Pendulum with SAC, seeds, bad configs."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

from irl_gym import demos
from irl_gym.envspec import env_config_of
from irl_gym.policies import RandomPolicy
from irl_gym.recording import record_demos
from irl_gym.sb3 import evaluate
from irl_gym.sqil import SQILConfig, SQILReplayBuffer, train_sqil

EXPERT = "irl_gym.envs.experts:cartpole"
CARTPOLE = {"id": "CartPole-v1", "kwargs": {}}
# A small DQN budget. Measured with 4 expert episodes, seeds 0, 1, 2 (10 episodes from seed 100): 500, 500, 500 in
# about 4 s each (a random policy: ~22).
SMALL = SQILConfig(steps=2000, net_arch=(64, 64), hyperparameters={
    "learning_starts": 500, "train_freq": 64, "gradient_steps": 32, "exploration_fraction": 0.1})


@pytest.fixture(scope="module")
def cartpole_demos(tmp_path_factory):
    return demos.load(record_demos("CartPole-v1", EXPERT, episodes=4, seed=0, out=tmp_path_factory.mktemp("d") / "cp"))


@pytest.fixture(scope="module")
def mixed_demos(tmp_path_factory):
    """Random episodes (they terminate: the pole falls) and expert episodes cut short (truncated)."""
    out = tmp_path_factory.mktemp("m") / "mixed"
    record_demos("CartPole-v1", "random", episodes=3, seed=0, out=out)
    record_demos("CartPole-v1", EXPERT, episodes=2, seed=10, out=out, max_steps=20)
    return demos.load(out)


def test_buffer_batches_are_half_expert_reward_1_half_agent_reward_0(mixed_demos):
    d = mixed_demos
    tr = d.transitions()
    assert [ep.terminated for ep in d] == [True] * 3 + [False] * 2
    buf = SQILReplayBuffer(100, d.observation_space, d.action_space, device="cpu", demonstrations=d)
    assert buf.n_expert == len(tr)
    rng = np.random.default_rng(0)
    agent_obs = rng.normal(10.0, 1.0, size=(30, 1, 4)).astype(np.float32)  # far from any CartPole state
    for i, o in enumerate(agent_obs):
        timeout = i % 10 == 9
        buf.add(o, o + 1, np.array([i % 2]), np.array([5.0]), np.array([i % 10 == 4 or timeout]),
                [{"TimeLimit.truncated": timeout}])
    np.random.seed(0)
    b = buf.sample(64)
    agent, expert = slice(0, 32), slice(32, 64)
    assert b.observations.shape == (64, 4) and b.rewards.shape == (64, 1)
    assert torch.all(b.rewards[agent] == 0) and torch.all(b.rewards[expert] == 1)  # the agent's 5.0 is not kept
    assert torch.all(b.observations[agent] > 5) and torch.all(b.observations[expert].abs() < 5)
    # the agent's dones: SB3's time-limit handling (a truncation is not a done); step 4 of each ten is terminal
    for o, done in zip(b.observations[agent], b.dones[agent, 0]):
        i = int(np.argmin(np.abs(agent_obs[:, 0] - o.numpy()).sum(axis=1)))
        assert done == float(i % 10 == 4)
    # the expert's dones: 1 exactly on the last step of a terminated episode, never on a truncated one
    for o, a, nxt, done in zip(b.observations[expert], b.actions[expert], b.next_observations[expert], b.dones[expert, 0]):
        j = int(np.argmin(np.abs(tr.obs - o.numpy()).sum(axis=1)))
        assert int(a) == int(tr.acts[j]) and np.allclose(nxt.numpy(), tr.next_obs[j])
        assert done == float(tr.terminated[j])
    assert tr.terminated.sum() == 3
    b = buf.sample(7)
    assert b.rewards[:, 0].tolist() == [0.0] * 3 + [1.0] * 4  # an odd batch: the extra one is the expert's


def test_box_actions_are_scaled_as_sb3_stores_them(tmp_path):
    d = demos.load(record_demos("Pendulum-v1", "irl_gym.envs.experts:pendulum", episodes=2, seed=0, out=tmp_path / "p",
                                max_steps=30))
    buf = SQILReplayBuffer(10, d.observation_space, d.action_space, device="cpu", demonstrations=d)
    acts = d.transitions().acts.reshape(-1)
    np.testing.assert_allclose(buf.expert_buffer.actions[:, 0, 0], acts / 2.0, rtol=1e-6)  # Pendulum's bounds: ±2
    assert buf.expert_buffer.dones.sum() == 0  # Pendulum never terminates


def test_cartpole_sqil_beats_random(cartpole_demos):
    model = train_sqil(cartpole_demos, env_config_of(cartpole_demos), SMALL)
    ret = evaluate(model, CARTPOLE, episodes=10)["env_return"]["mean"]
    random = evaluate(RandomPolicy(gym.spaces.Discrete(2), seed=0), CARTPOLE, episodes=10)["env_return"]["mean"]
    assert ret > 200 and ret > random + 150, (ret, random)
    assert type(model).__name__ == "DQN" and isinstance(model.replay_buffer, SQILReplayBuffer)


def test_seeded_runs_reproduce(cartpole_demos):
    cfg = SQILConfig(steps=700, seed=3, net_arch=(16,), hyperparameters={
        "learning_starts": 300, "train_freq": 50, "gradient_steps": 10, "batch_size": 32})
    params = []
    for c in (cfg, cfg, SQILConfig(**{**cfg.__dict__, "seed": 4})):
        model = train_sqil(cartpole_demos, CARTPOLE, c)
        params.append(torch.cat([p.detach().flatten() for p in model.q_net.parameters()]))
    assert torch.equal(params[0], params[1]) and not torch.equal(params[0], params[2])


def test_pendulum_with_sac_runs(tmp_path):
    d = demos.load(record_demos("Pendulum-v1", "irl_gym.envs.experts:pendulum", episodes=2, seed=0, out=tmp_path / "p",
                                max_steps=100))
    cfg = SQILConfig(steps=300, net_arch=(32, 32), hyperparameters={"learning_starts": 100, "batch_size": 64})
    model = train_sqil(d, env_config_of(d), cfg)
    assert type(model).__name__ == "SAC" and model.num_timesteps == 300
    a, _ = model.predict(np.array([1.0, 0.0, 0.0], np.float32), deterministic=True)
    assert a.shape == (1,) and -2 <= a[0] <= 2


def test_bad_config_and_inputs_are_refused(cartpole_demos, tmp_path):
    for bad, what in ((dict(algo="ppo"), "algo"), (dict(steps=0), "steps"), (dict(seed=1.5), "seed"),
                      (dict(hyperparameters={"replay_buffer_class": None}), "replay_buffer_class"),
                      (dict(hyperparameters=[1]), "hyperparameters"), (dict(net_arch=(0,)), "net_arch")):
        with pytest.raises(ValueError, match=what):
            SQILConfig(**bad)
    with pytest.raises(ValueError, match="dqn needs a Discrete action space"):
        train_sqil(cartpole_demos, {"id": "Pendulum-v1", "kwargs": {}}, SQILConfig(algo="dqn"))
    with pytest.raises(ValueError, match="sac needs a Box action space"):
        train_sqil(cartpole_demos, CARTPOLE, SQILConfig(algo="sac"))
    with pytest.raises(ValueError, match="observation_space"):  # demos of another env
        train_sqil(cartpole_demos, {"id": "MountainCar-v0", "kwargs": {}})
    with pytest.raises(ValueError, match="refused by SB3's DQN"):
        train_sqil(cartpole_demos, CARTPOLE, SQILConfig(steps=10, hyperparameters={"no_such_argument": 1}))
    with pytest.raises(ValueError, match="demos must be"):
        train_sqil(tmp_path, CARTPOLE)


def test_module_imports_without_sb3():
    code = ("import sys; sys.modules['stable_baselines3'] = None\nimport irl_gym.sqil\n"
            "try:\n    irl_gym.sqil.SQILReplayBuffer\nexcept ImportError:\n    print('ok')")
    res = subprocess.run([sys.executable, "-c", code], cwd=pathlib.Path(__file__).resolve().parents[1],
                         capture_output=True, text=True)
    assert res.stdout.strip() == "ok", res.stderr[-2000:]
