"""LearnedReward and its vector forms: env checkers, batched rewards, terminal observations, SB3."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from irl_gym.features import ObservationActionFeatures
from irl_gym.rewards import LinearReward, NeuralReward
from tests.conftest import SMALL_HIGHWAY
from wrappers import ComputeFeatures, LearnedReward, LearnedRewardVecEnv, LearnedRewardVectorEnv


def _cartpole_reward(env):
    phi = ObservationActionFeatures(env.observation_space, env.action_space)
    w = np.array([0.0, 0.0, -5.0, 0.0, 0.1, -0.1])  # reward: upright pole, tiny action preference
    return LinearReward(w, phi.names, phi.config(), offset=1.0), phi


def test_reward_replaced_and_env_reward_kept(cartpole):
    reward, phi = _cartpole_reward(cartpole)
    env = LearnedReward(cartpole, reward)
    obs, _ = env.reset(seed=0)
    nxt, r, term, trunc, info = env.step(1)
    assert info["env_reward"] == 1.0
    assert r == pytest.approx(1.0 + 0.1 * 0 - 0.1 * 1 - 5.0 * nxt[2])
    np.testing.assert_array_equal(info["features"], phi(obs, 1, nxt))


def test_checkers_pass(cartpole):
    reward, _ = _cartpole_reward(cartpole)
    env = LearnedReward(cartpole, reward)
    gym_check_env(env.unwrapped)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)


def test_mismatched_feature_map_refused(cartpole):
    reward, _ = _cartpole_reward(cartpole)
    other = LinearReward(np.zeros(6), [f"f{i}" for i in range(6)])
    with pytest.raises(ValueError, match="no feature-map config"):
        LearnedReward(cartpole, other)
    with pytest.raises(ValueError, match="differ"):
        LearnedReward(cartpole, other, features=ObservationActionFeatures(cartpole.observation_space, cartpole.action_space))


def _rollout_single(reward, seeds, actions):
    """Rewards from the single-env wrapper, episode by episode, for reference."""
    out = []
    for seed, acts in zip(seeds, actions):
        env = LearnedReward(gym.make("CartPole-v1"), reward)
        env.reset(seed=int(seed))
        rs = []
        for a in acts:
            _, r, te, tr, _ = env.step(int(a))
            rs.append(r)
            if te or tr:
                break
        out.append(rs)
    return out


@pytest.mark.parametrize("with_info_features", [False, True])
def test_vecenv_batched_matches_single_across_episode_ends(with_info_features):
    base = gym.make("CartPole-v1")
    reward, phi = _cartpole_reward(base)
    make = (lambda: ComputeFeatures(gym.make("CartPole-v1"), phi)) if with_info_features else (lambda: gym.make("CartPole-v1"))
    venv = LearnedRewardVecEnv(DummyVecEnv([make, make]), reward)
    venv.seed(10)
    venv.reset()
    rng = np.random.default_rng(0)
    acts, rews, dones = [], [], []
    for _ in range(60):  # random CartPole episodes last ~20 steps: several resets happen
        a = rng.integers(2, size=2)
        _, r, d, infos = venv.step(a)
        acts.append(a), rews.append(r), dones.append(d)
    acts, rews, dones = map(np.array, (acts, rews, dones))
    assert dones.sum() >= 2
    for i in range(2):
        first_end = int(np.flatnonzero(dones[:, i])[0])
        ref = _rollout_single(reward, [10 + i], [acts[: first_end + 1, i]])[0]
        np.testing.assert_allclose(rews[: first_end + 1, i], ref, rtol=1e-6)  # incl. the terminal step


def test_subproc_highway_with_compute_features():
    # "highway_env:" imports highway-env (which registers its ids) in each worker process too
    env = gym.make("highway_env:highway-fast-v0", config=SMALL_HIGHWAY)
    phi = ObservationActionFeatures(env.observation_space, env.action_space)
    reward = NeuralReward(phi.names, hidden=(8,), feature_map=phi.config(), seed=0)
    make = lambda: ComputeFeatures(gym.make("highway_env:highway-fast-v0", config=SMALL_HIGHWAY), phi)  # noqa: E731
    venv = LearnedRewardVecEnv(SubprocVecEnv([make, make]), reward)
    obs = venv.reset()
    _, r, _, infos = venv.step(np.array([1, 1]))
    np.testing.assert_allclose(r, reward(np.stack([i["features"] for i in infos])), rtol=1e-6)
    assert all("env_reward" in i for i in infos)
    venv.close()


def test_gymnasium_vector_env_next_step_autoreset():
    base = gym.make("CartPole-v1")
    reward, phi = _cartpole_reward(base)
    venv = LearnedRewardVectorEnv(gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2), reward)
    obs, _ = venv.reset(seed=[3, 4])
    rng = np.random.default_rng(0)
    prev_done = np.zeros(2, bool)
    seen_reset_step = False
    for _ in range(80):
        a = rng.integers(2, size=2)
        nobs, r, te, tr, info = venv.step(a)
        for i in range(2):
            if prev_done[i]:
                assert r[i] == 0.0  # the autoreset step carries no transition
                seen_reset_step = True
            else:
                assert r[i] == pytest.approx(reward(phi(obs[i], a[i], nobs[i])))
        prev_done = te | tr
        obs = nobs
    assert seen_reset_step


@pytest.mark.parametrize("algo", [DQN, PPO])
def test_sb3_learns_on_wrapped_env(algo):
    base = gym.make("CartPole-v1")
    reward, _ = _cartpole_reward(base)
    venv = LearnedRewardVecEnv(DummyVecEnv([lambda: gym.make("CartPole-v1")]), reward)
    kw = dict(learning_starts=50) if algo is DQN else dict(n_steps=64, batch_size=32)
    model = algo("MlpPolicy", venv, policy_kwargs=dict(net_arch=[32]), seed=0, **kw)
    model.learn(300)
    single = LearnedReward(gym.make("CartPole-v1"), reward)
    model2 = algo("MlpPolicy", single, policy_kwargs=dict(net_arch=[32]), seed=0, **kw)
    model2.learn(300)
    assert model2.num_timesteps >= 300
