"""Kept prefilled rows in a DQN's replay buffer, a fixed share of each batch from them, and DQfD's margin loss."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from irl_gym.replay import KeptPrefixReplayBuffer, MarginDQN, margin_loss


def _buffer(size, share, n_envs=1):
    env = gym.make("CartPole-v1")
    buf = KeptPrefixReplayBuffer(size, env.observation_space, env.action_space, device="cpu", n_envs=n_envs, share=share)
    env.close()
    return buf


def _add(buf, reward, n=1):
    for _ in range(n):
        obs = np.full((buf.n_envs, 4), reward, np.float32)
        buf.add(obs, obs, np.zeros((buf.n_envs, 1)), np.full(buf.n_envs, reward, np.float32), np.zeros(buf.n_envs),
                [{}] * buf.n_envs)


def test_kept_rows_survive_the_wrap_and_fill_their_share_of_each_batch():
    np.random.seed(0)
    buf = _buffer(10, 0.25)
    _add(buf, -1.0, 4)  # the prefill
    assert buf.keep() == 4
    assert (buf.sample(8).rewards == -1).all()  # nothing of the agent's own yet: every row is a kept one
    _add(buf, 1.0, 25)  # more than the buffer holds: the wrap skips the kept rows
    assert buf.full and (buf.rewards[:4] == -1).all() and (buf.rewards[4:] == 1).all()
    for _ in range(20):
        r = buf.sample(32).rewards.numpy().ravel()
        assert (r == -1).sum() == 8 and (r == 1).sum() == 24  # round(0.25 · 32) kept rows, exactly
    assert (buf.sample_kept(16).rewards == -1).all()


def test_share_zero_draws_uniformly_but_still_keeps_the_rows():
    np.random.seed(1)
    buf = _buffer(10, 0.0)
    _add(buf, -1.0, 2)
    buf.keep()
    _add(buf, 1.0, 30)
    assert (buf.rewards[:2] == -1).all()
    r = np.concatenate([buf.sample(64).rewards.numpy().ravel() for _ in range(50)])
    assert abs((r == -1).mean() - 0.2) < 0.03  # 2 of 10 rows


def test_bad_share_and_a_full_prefill_are_refused():
    with pytest.raises(ValueError, match=r"share must be in \[0, 1\)"):
        _buffer(10, 1.0)
    buf = _buffer(5, 0.5)
    _add(buf, 0.0, 4)
    with pytest.raises(ValueError, match="leave no room"):
        buf.keep()
    with pytest.raises(ValueError, match="no rows are kept"):
        _buffer(5, 0.5).sample_kept(2)


def test_margin_loss_by_hand():
    q = torch.tensor([[1.0, 2.0, 0.0], [1.0, 2.0, 0.0]])
    # teacher's action 1 leads by 1 ≥ 0.5: no loss; teacher's action 0: max(1, 2.5, 0.5) - 1 = 1.5
    assert margin_loss(q[:1], torch.tensor([1]), 0.5).item() == pytest.approx(0.0)
    assert margin_loss(q[1:], torch.tensor([[0]]), 0.5).item() == pytest.approx(1.5)
    assert margin_loss(q, torch.tensor([1, 0]), 0.5).item() == pytest.approx(0.75)


@pytest.mark.parametrize("margin", [0.0, 1.0])
def test_margin_dqn_imitates_the_prefilled_actions(margin):
    """Prefilled rows all with action 0 and a reward that does not depend on the action: Q-learning alone has no
    reason to prefer 0 on those states; with the margin the greedy policy takes it on every one of them."""
    env = gym.make("CartPole-v1")
    model = MarginDQN("MlpPolicy", env, learning_starts=0, buffer_size=1000, train_freq=1, seed=0, device="cpu",
                      policy_kwargs={"net_arch": [32]}, replay_buffer_class=KeptPrefixReplayBuffer,
                      replay_buffer_kwargs={"share": 0.5}, exploration_fraction=0.01)
    rng = np.random.default_rng(0)
    obs = rng.normal(0, 0.5, (200, 4)).astype(np.float32)
    for o in obs:
        model.replay_buffer.add(o[None], o[None], np.array([[0]]), np.array([1.0], np.float32), np.zeros(1), [{}])
    assert model.replay_buffer.keep() == 200
    model.margin = margin
    model.learn(300)
    agree = (model.predict(obs, deterministic=True)[0] == 0).mean()
    if margin:
        assert agree == 1.0
    else:
        assert agree < 0.9  # the TD loss alone leaves the action open
    env.close()


def _prefilled_model(margin, n=200):
    env = gym.make("CartPole-v1")
    model = MarginDQN("MlpPolicy", env, learning_starts=0, buffer_size=1000, train_freq=1, seed=0, device="cpu",
                      policy_kwargs={"net_arch": [32]}, replay_buffer_class=KeptPrefixReplayBuffer,
                      replay_buffer_kwargs={"share": 0.5}, target_update_interval=50)
    obs = np.random.default_rng(1).normal(0, 0.5, (n, 4)).astype(np.float32)
    for o in obs:
        model.replay_buffer.add(o[None], o[None], np.array([[1]]), np.array([1.0], np.float32), np.zeros(1), [{}])
    model.replay_buffer.keep()
    model.margin = margin
    return env, model, obs


def test_pretrain_imitates_before_the_first_step_and_leaves_learn_its_logger(tmp_path):
    """Pre-training alone (no env step) makes the greedy policy take the prefilled action on its states, copies the
    online net into the target net, and learn() afterwards still writes its own (tensorboard) log."""
    env, model, obs = _prefilled_model(1.0)
    before = (model.predict(obs, deterministic=True)[0] == 1).mean()
    assert model.pretrain(120) == 120
    assert model.num_timesteps == 0 and model.replay_buffer.size() == 200
    assert (model.predict(obs, deterministic=True)[0] == 1).mean() == 1.0 and before < 1.0
    for p, q in zip(model.q_net.parameters(), model.q_net_target.parameters()):
        assert torch.equal(p, q)  # copied after the last chunk
    model.tensorboard_log = str(tmp_path)
    model.learn(20, tb_log_name="dqn")
    assert list(tmp_path.glob("dqn_*/events.*"))
    env.close()


def test_pretrain_refuses_without_kept_rows_or_after_driving():
    env = gym.make("CartPole-v1")
    model = MarginDQN("MlpPolicy", env, learning_starts=0, buffer_size=100, seed=0, device="cpu",
                      replay_buffer_class=KeptPrefixReplayBuffer)
    with pytest.raises(ValueError, match="kept rows"):
        model.pretrain(10)
    assert model.pretrain(0) == 0
    env.close()
    env, model, _ = _prefilled_model(0.5, n=20)
    model.learn(5)
    with pytest.raises(ValueError, match="before the agent's own transitions"):
        model.pretrain(10)
    with pytest.raises(ValueError, match="int ≥ 0"):
        model.pretrain(-1)
    env.close()
