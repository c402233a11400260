"""GAIL and AIRL (irl_gym.adversarial) on CartPole-v1 and Pendulum-v1 with small budgets: the discriminator tells the
expert from a random policy, the generator beats random, AIRL's reward file reproduces g and ranks the expert's states
above a random policy's, seeded runs repeat, SAC runs on Box actions, bad options are refused."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from irl_gym import demos as demos_mod
from irl_gym.adversarial import (
    AdversarialConfig,
    RunningNorm,
    TransitionBatch,
    discriminator_reward_vec_env,
    policy_log_prob,
    train_airl,
    train_gail,
)
from irl_gym.envspec import env_config_of
from irl_gym.features import make_feature_map
from irl_gym.recording import record_demos
from irl_gym.rewards import MLP, load_reward
from irl_gym.sb3 import SB3Config, evaluate, train_on_reward
from wrappers import LearnedReward

RANDOM_CARTPOLE = 22.0  # mean return of uniform random actions on CartPole-v1


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def cartpole(tmp_path_factory):
    out = tmp_path_factory.mktemp("adv") / "cartpole"
    record_demos("CartPole-v1", "irl_gym.envs.experts:cartpole", episodes=4, seed=0, out=out)
    d = demos_mod.load(out)
    return d, env_config_of(d)


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory):
    out = tmp_path_factory.mktemp("adv") / "pendulum"
    record_demos("Pendulum-v1", "irl_gym.envs.experts:pendulum", episodes=2, seed=0, out=out)
    d = demos_mod.load(out)
    return d, env_config_of(d)


def random_transitions(env_id: str, n: int, seed: int = 0) -> TransitionBatch:
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    rows = []
    while len(rows) < n:
        a = env.action_space.sample()
        nxt, _, term, trunc, _ = env.step(a)
        rows.append((obs, a, nxt, term))
        obs = env.reset()[0] if term or trunc else nxt
    o, a, n_, t = map(np.array, zip(*rows))
    return TransitionBatch(o, a, n_, t.astype(bool))


def expert_batch(d) -> TransitionBatch:
    t = d.transitions()
    return TransitionBatch(t.obs, t.acts, t.next_obs, t.terminated)


# A short PPO generator: 4 envs x 128 steps = 512 generator steps per round.
SHORT = dict(n_envs=4, demo_batch_size=512, hyperparameters={"n_steps": 128})


@pytest.mark.parametrize("field, value", [
    ("steps", 0), ("algo", "dqn"), ("n_envs", 0), ("demo_batch_size", 0), ("n_disc_updates_per_round", 0),
    ("gen_replay_buffer_capacity", -1), ("gen_train_timesteps", 0), ("disc_lr", -1e-3), ("disc_lr", float("nan")),
    ("hidden", (32, 0)), ("potential_hidden", "big"), ("activation", "sigmoid"), ("gamma", 1.5), ("gamma", 0.0),
    ("reward_normalization", "zscore"), ("entropy_reward", "yes"), ("hyperparameters", [("gamma", 0.9)]),
    ("hyperparameters", {"seed": 3}), ("seed", -1), ("torch_threads", 0),
])
def test_bad_config_values_raise_value_error_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        AdversarialConfig(**{field: value})


def test_bad_inputs_to_training_raise_value_error(cartpole):
    d, env = cartpole
    with pytest.raises(ValueError, match="steps"):  # under one round (4 x 128 = 512 steps)
        train_gail(d, env, AdversarialConfig(steps=256, **SHORT))
    with pytest.raises(ValueError, match="demo_batch_size"):  # more than the 2000 expert transitions
        train_gail(d, env, AdversarialConfig(steps=512, **(SHORT | {"demo_batch_size": 5000})))
    with pytest.raises(ValueError, match="gen_train_timesteps"):  # not a whole number of PPO rollouts
        train_gail(d, env, AdversarialConfig(steps=2048, gen_train_timesteps=700, **SHORT))
    with pytest.raises(ValueError, match="action_space|observation_space"):  # CartPole demos in MountainCar
        train_gail(d, {"id": "MountainCar-v0"}, AdversarialConfig(steps=512, **SHORT))
    with pytest.raises(ValueError, match="Box action"):
        train_airl(d, env, AdversarialConfig(steps=512, algo="sac", **SHORT))


def test_running_norm_folds_into_the_first_layer_exactly():
    rng = np.random.default_rng(0)
    norm = RunningNorm(3)
    for _ in range(3):
        norm.update(torch.as_tensor(rng.normal([1.0, -2.0, 5.0], [0.1, 3.0, 10.0], size=(50, 3))))
    x = torch.as_tensor(rng.normal(size=(20, 3)) * 4)
    assert torch.allclose(norm.mean, torch.as_tensor([1.0, -2.0, 5.0], dtype=torch.float64), atol=2.0)
    mlp = MLP(3, (8, 8), "relu")
    with torch.no_grad():
        assert torch.allclose(norm.fold_into(mlp)(x), mlp(norm(x)), rtol=1e-12, atol=1e-12)


def test_reward_wrapper_keeps_the_true_transitions_and_terminal_flags():
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    venv = discriminator_reward_vec_env(VecMonitor(DummyVecEnv([lambda: gym.make("CartPole-v1")] * 2)), lambda b: b.next_obs[:, 0] * 10)
    venv.seed(0)
    obs = venv.reset()
    rng = np.random.default_rng(0)
    seen_rewards = []
    for _ in range(200):
        venv.step_async(rng.integers(0, 2, size=2))
        obs, rew, done, infos = venv.step_wait()
        seen_rewards.append(rew)
    batch, rewards, returns = venv.pop()
    assert len(batch) == 400 and len(returns) >= 2  # random play ends episodes within 200 steps
    assert np.allclose(rewards, np.concatenate(seen_rewards)) and np.allclose(rewards, batch.next_obs[:, 0] * 10, atol=1e-5)
    ends = batch.terminated.reshape(200, 2)
    steps_obs, steps_next = batch.obs.reshape(200, 2, 4), batch.next_obs.reshape(200, 2, 4)
    for e in range(2):  # s' of each step is the next step's s, except where the episode ended (then the reset obs follows)
        cont = ~ends[:-1, e]
        assert np.allclose(steps_next[:-1, e][cont], steps_obs[1:, e][cont])
        fell = (np.abs(steps_next[ends[:, e], e][:, 2]) > 0.2) | (np.abs(steps_next[ends[:, e], e][:, 0]) > 2.4)
        assert ends[:, e].sum() >= 1 and np.all(fell)  # the terminal observation is kept, not the reset one
    assert venv.pop()[0] is None


def test_gail_discriminator_separates_expert_from_random_and_the_generator_beats_random(cartpole):
    d, env = cartpole
    res = train_gail(d, env, AdversarialConfig(steps=6144, n_disc_updates_per_round=8, **SHORT))  # 12 rounds
    rand = random_transitions("CartPole-v1", 2000)
    exp = expert_batch(d)
    acc = 0.5 * (np.mean(res.discriminator.logits(exp.obs, exp.acts, exp.next_obs) > 0)
                 + np.mean(res.discriminator.logits(rand.obs, rand.acts, rand.next_obs) < 0))
    assert acc > 0.8, acc  # measured: 0.87
    ret = evaluate(res.policy, env, episodes=5, seed=100)["env_return"]["mean"]
    assert ret > 5 * RANDOM_CARTPOLE, ret  # measured: 392 (500 from 10 000 steps on)
    assert res.reward is None and res.algo == "ppo"
    assert len(res.history["disc_acc"]) == 12 and set(res.timings_s) == {"generator", "discriminator", "total"}


def test_airl_reward_file_reproduces_g_ranks_expert_states_and_trains_an_agent(cartpole, tmp_path):
    d, env = cartpole
    res = train_airl(d, env, AdversarialConfig(steps=12_288, n_disc_updates_per_round=8, **SHORT))  # 24 rounds
    ret = evaluate(res.policy, env, episodes=5, seed=100)["env_return"]["mean"]
    assert ret > 2 * RANDOM_CARTPOLE, ret  # measured: 96 (AIRL starts slower than GAIL)
    path = res.reward.save(tmp_path / "g")
    g = load_reward(path)
    assert g.env["id"] == "CartPole-v1" and g.feature_names == ("obs[0]", "obs[1]", "obs[2]", "obs[3]")
    exp, rand = expert_batch(d), random_transitions("CartPole-v1", 2000)
    phi = make_feature_map(g.feature_map)
    with torch.no_grad():
        in_training = res.discriminator.net.state_reward(rand).numpy()
    assert np.allclose(g(phi.batch(rand.obs, rand.acts, rand.next_obs)), in_training, rtol=1e-10, atol=1e-10)
    g_exp, g_rand = g(phi.batch(exp.obs, exp.acts, exp.next_obs)), g(phi.batch(rand.obs, rand.acts, rand.next_obs))
    auc = np.mean(g_exp[:, None] > g_rand[None, :])  # P(g(expert state) > g(random state))
    assert auc > 0.8, auc  # measured: 0.97
    wrapped = LearnedReward(gym.make("CartPole-v1"), path)
    obs, _ = wrapped.reset(seed=3)
    nxt, r, *_ = wrapped.step(1)
    assert np.isclose(r, g(phi.batch(obs[None], np.array([1]), nxt[None]))[0])
    model = train_on_reward(g, env, SB3Config(algo="ppo", steps=256, hyperparameters={"n_steps": 128}))
    assert model.num_timesteps == 256


def test_seeded_runs_repeat_and_other_seeds_differ(cartpole, tmp_path, capsys):
    d, env = cartpole
    cfg = dict(steps=1024, gen_replay_buffer_capacity=256, **SHORT)
    a = train_airl(d, env, AdversarialConfig(seed=3, **cfg), progress=True, tensorboard_log=str(tmp_path / "tb"))
    assert "airl" in capsys.readouterr().err  # the progress bar
    b = train_airl(d, env, AdversarialConfig(seed=3, **cfg))
    c = train_airl(d, env, AdversarialConfig(seed=4, **cfg))
    assert a.history == b.history and a.history != c.history
    for pa, pb in zip(a.policy.policy.parameters(), b.policy.policy.parameters()):
        assert torch.equal(pa, pb)
    assert all(np.array_equal(x, y) for x, y in zip(a.reward.to_dict()["arrays"].values(), b.reward.to_dict()["arrays"].values()))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(next((tmp_path / "tb").glob("airl_*"))))
    events.Reload()
    assert {"airl/disc_acc", "airl/disc_loss", "rollout/ep_rew_mean"} <= set(events.Tags()["scalars"])


def test_sac_generator_on_pendulum_relabels_replay_and_its_log_prob(pendulum, tmp_path):
    d, env = pendulum
    sac = dict(steps=300, gen_train_timesteps=150, demo_batch_size=128, net_arch=(32, 32),
               hyperparameters={"learning_starts": 200, "buffer_size": 1000, "batch_size": 64})
    res = train_gail(d, env, AdversarialConfig(**sac))
    assert res.algo == "sac" and res.policy.num_timesteps == 300 and np.all(np.isfinite(res.history["disc_loss"]))
    res = train_airl(d, env, AdversarialConfig(reward_normalization="none", **sac))
    assert res.algo == "sac" and len(res.history["disc_loss"]) == 2
    net = res.discriminator.net
    # replayed minibatches carry the current discriminator's reward (SAC: f, its own entropy term stands for -log pi)
    samples = res.policy.replay_buffer.sample(64)
    low, high = res.policy.action_space.low, res.policy.action_space.high
    batch = TransitionBatch(samples.observations.numpy(), low + 0.5 * (samples.actions.numpy() + 1) * (high - low),
                            samples.next_observations.numpy(), samples.dones.numpy().reshape(-1) > 0.5)
    with torch.no_grad():
        assert np.allclose(samples.rewards.numpy().reshape(-1), net.shaped_reward(batch).numpy(), atol=1e-5)
    g = load_reward(res.reward.save(tmp_path / "pendulum-g"))
    exp = expert_batch(d)
    with torch.no_grad():
        assert np.allclose(g(make_feature_map(g.feature_map).batch(exp.obs, exp.acts, exp.next_obs)),
                           net.state_reward(exp).numpy(), rtol=1e-10, atol=1e-10)
    # policy_log_prob of SAC's own sampled actions (mapped back to the env's bounds) is the log-prob SAC reports
    actor = res.policy.policy.actor
    obs_t, _ = res.policy.policy.obs_to_tensor(exp.obs[:64])
    with torch.no_grad():
        squashed, logp = actor.action_log_prob(obs_t)
    env_actions = res.policy.policy.unscale_action(squashed.numpy())
    assert np.allclose(policy_log_prob(res.policy, exp.obs[:64], env_actions).numpy(), logp.numpy(), atol=1e-3)


@pytest.mark.slow
def test_cartpole_at_100k_steps_reaches_the_expert_and_airl_reward_transfers(tmp_path):
    out = tmp_path / "cartpole10"
    record_demos("CartPole-v1", "irl_gym.envs.experts:cartpole", episodes=10, seed=0, out=out)
    d = demos_mod.load(out)
    env = env_config_of(d)
    gail = train_gail(d, env, AdversarialConfig(steps=100_000))
    assert evaluate(gail.policy, env, episodes=10, seed=100)["env_return"]["mean"] > 450  # measured: 500
    airl = train_airl(d, env, AdversarialConfig(steps=100_000))
    assert evaluate(airl.policy, env, episodes=10, seed=100)["env_return"]["mean"] > 450  # measured: 500
    fresh = train_on_reward(load_reward(airl.reward.save(tmp_path / "g")), env, SB3Config(algo="ppo", steps=100_000))
    assert evaluate(fresh, env, episodes=10, seed=100)["env_return"]["mean"] > 400  # measured: 500
