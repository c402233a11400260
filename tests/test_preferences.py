"""Preference comparisons (Christiano et al. 2017): the Bradley-Terry fit recovers a known ranking, the preferences
file round-trips and refuses malformed files, a reward is learned from a file of labels alone, a short CartPole run
beats a random policy, SAC runs on Pendulum, seeded runs repeat, bad options are refused by name."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest

from irl_gym import demos
from irl_gym.envspec import env_config
from irl_gym.features import ObservationActionFeatures
from irl_gym.preferences import (
    PreferenceConfig,
    PreferenceDataset,
    PreferenceFileError,
    Trajectory,
    cut_fragments,
    fit_reward,
    learn_preferences,
    predicted_returns,
    query_schedule,
    synthetic_preferences,
    trajectories_from_demos,
)
from irl_gym.policies import load_policy_spec
from irl_gym.recording import record_demos
from irl_gym.rewards import NeuralReward, load_reward
from irl_gym.sb3 import SB3Config, evaluate, train_on_reward
from wrappers import LearnedReward

CARTPOLE = env_config("CartPole-v1")


@pytest.fixture(scope="module")
def expert_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("prefs") / "expert"
    return demos.load(record_demos("CartPole-v1", "irl_gym.envs.experts:cartpole", episodes=3, seed=0, out=out))


@pytest.fixture(scope="module")
def random_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("prefs") / "random"
    return demos.load(record_demos("CartPole-v1", "random", episodes=25, seed=0, out=out))


def _spaces():
    env = gym.make("CartPole-v1")
    return env.observation_space, env.action_space


def _pairs(trajs, n, length, rng, **oracle):
    obs_space, act_space = _spaces()
    f = cut_fragments(trajs, 2 * n, length, rng)
    a, b = f.take(np.arange(0, 2 * n, 2)), f.take(np.arange(1, 2 * n, 2))
    labels = synthetic_preferences(a.returns, b.returns, rng=rng, **oracle)
    return PreferenceDataset.from_fragments(a, b, labels, observation_space=obs_space, action_space=act_space)


def _reward(actions=False, seed=0):
    obs_space, act_space = _spaces()
    phi = ObservationActionFeatures(obs_space, act_space, absorbing_indicator=True, actions=actions)
    return NeuralReward(phi.names, (32, 32), "relu", feature_map=phi.config(), seed=seed)


def _ranking_accuracy(reward, ds):
    r1, r2 = predicted_returns(reward, ds)
    decided = ds.returns1 != ds.returns2
    return float(np.mean((r1 > r2)[decided] == (ds.returns1 > ds.returns2)[decided])), int(decided.sum())


def test_bradley_terry_fit_ranks_expert_fragments_above_random_ones(expert_demos, random_demos, one_torch_thread):
    trajs = trajectories_from_demos(expert_demos) + trajectories_from_demos(random_demos)
    rng = np.random.default_rng(0)
    train, test = _pairs(trajs, 60, 30, rng), _pairs(trajs, 200, 30, rng)
    reward = _reward()
    m = fit_reward(reward, train, epochs=60, rng=rng)
    assert m["accuracy"] > 0.75  # of sampled labels, some of them against the returns (measured 0.83)
    acc, n = _ranking_accuracy(reward, test)
    assert n > 50 and acc > 0.9, (acc, n)  # measured 0.97
    # the expert's fragments (all 30 steps balanced) above the random policy's (most fall within 30 steps)
    obs_space, act_space = _spaces()
    ex = cut_fragments(trajectories_from_demos(expert_demos), 100, 30, rng)
    rd = cut_fragments(trajectories_from_demos(random_demos), 100, 30, rng)
    mixed = PreferenceDataset.from_fragments(ex, rd, np.ones(100), observation_space=obs_space, action_space=act_space)
    r_ex, r_rd = predicted_returns(reward, mixed)
    decided = ex.returns > rd.returns
    assert decided.sum() > 50 and np.mean(r_ex[decided] > r_rd[decided]) > 0.9
    # an untrained net ranks them no better than chance would
    acc0, _ = _ranking_accuracy(_reward(seed=1), test)
    assert acc0 < 0.8  # measured 0.62


def test_bradley_terry_fit_recovers_a_known_state_reward(random_demos, one_torch_thread):
    """Labels from a known reward of the state, r*(s') = -|pole angle|, on fragments that never end: the fitted net
    orders held-out pairs as r* does."""
    trajs = [Trajectory(t.observations, t.actions, -10 * np.abs(t.observations[1:, 2]), terminated=False)
             for t in trajectories_from_demos(random_demos)]
    rng = np.random.default_rng(1)
    train, test = _pairs(trajs, 200, 8, rng, temperature=0.05), _pairs(trajs, 200, 8, rng, sample=False)
    reward = _reward()
    fit_reward(reward, train, epochs=60, rng=rng)
    acc, n = _ranking_accuracy(reward, test)
    assert n == 200 and acc > 0.9, acc  # measured 0.97; an untrained net: 0.54


def test_fragments_of_ended_episodes_run_on_in_the_absorbing_state():
    obs = np.arange(4 * 4, dtype=np.float32).reshape(4, 4)
    t = Trajectory(obs, np.array([0, 1, 0]), np.ones(3), terminated=True)
    f = cut_fragments([t], 50, 5, np.random.default_rng(0))
    assert f.obs.shape == (50, 5, 4) and f.absorbing.shape == (50, 5)
    real = (~f.absorbing).sum(axis=1)
    np.testing.assert_array_equal(f.returns, real)  # the absorbing steps pay nothing
    assert set(real.tolist()) == {1, 2, 3}  # a fragment starts at each of the 3 steps
    k = int(np.argmin(real))
    np.testing.assert_array_equal(f.obs[k, 1:], np.repeat(obs[3][None], 4, axis=0))  # the terminal observation stays
    # an episode cut off by its time limit only holds fragments inside it
    t2 = Trajectory(obs, np.array([0, 1, 0]), np.ones(3), terminated=False)
    assert not cut_fragments([t2], 20, 2, np.random.default_rng(0)).absorbing.any()
    with pytest.raises(ValueError, match="fragment_length=5"):
        cut_fragments([t2], 2, 5, np.random.default_rng(0))


def test_query_schedule_spends_every_comparison():
    assert query_schedule(200, 5) == [20, 51, 41, 34, 29, 25]
    assert sum(query_schedule(37, 4, 0.3, "inverse_quadratic")) == 37
    assert query_schedule(10, 3, 0.0, "constant") == [1, 3, 3, 3]  # at least one comparison before the agent trains
    assert query_schedule(0, 3) == [0, 0, 0, 0]


def test_preference_file_round_trips(tmp_path, random_demos):
    ds = _pairs(trajectories_from_demos(random_demos), 12, 10, np.random.default_rng(0))
    path = ds.save(tmp_path / "labels")
    assert path.name == "labels.npz"
    with np.load(path, allow_pickle=False) as z:  # plain arrays and a JSON string, no pickles
        meta = json.loads(str(z["__meta__"]))
        assert z["obs1"].shape == (12, 10, 4) and z["acts1"].shape == (12, 10) and z["absorbing1"].dtype == bool
    assert meta["schema_version"] == 1 and meta["kind"] == "preferences" and meta["fragment_length"] == 10
    back = PreferenceDataset.load(path)
    for k in ("obs1", "acts1", "next_obs1", "obs2", "acts2", "next_obs2", "preference", "absorbing1", "absorbing2",
              "returns1", "returns2"):
        np.testing.assert_array_equal(getattr(back, k), getattr(ds, k))
    assert back.observation_space == ds.observation_space and back.action_space == ds.action_space
    # a file of people's labels: no returns, no absorbing masks, no spaces
    arrays = {k: getattr(ds, k) for k in ("obs1", "acts1", "next_obs1", "obs2", "acts2", "next_obs2", "preference")}
    np.savez(tmp_path / "human.npz", __meta__=json.dumps({"schema_version": 1, "kind": "preferences"}), **arrays)
    human = PreferenceDataset.load(tmp_path / "human.npz")
    assert len(human) == 12 and human.returns1 is None and not human.absorbing1.any()


def _write(path, arrays, meta=None):
    meta = {"schema_version": 1, "kind": "preferences"} if meta is None else meta
    np.savez(path, __meta__=json.dumps(meta), **arrays)
    return path


def test_malformed_preference_files_are_refused_by_name(tmp_path, random_demos):
    ds = _pairs(trajectories_from_demos(random_demos), 6, 10, np.random.default_rng(0))
    good = {k: getattr(ds, k) for k in ("obs1", "acts1", "next_obs1", "obs2", "acts2", "next_obs2", "preference")}
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        PreferenceDataset.load(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(PreferenceFileError, match="not a readable preferences file"):
        PreferenceDataset.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "nometa.npz", **good)
    with pytest.raises(PreferenceFileError, match="no __meta__"):
        PreferenceDataset.load(tmp_path / "nometa.npz")
    with pytest.raises(PreferenceFileError, match="newer"):
        PreferenceDataset.load(_write(tmp_path / "new.npz", good, {"schema_version": 99, "kind": "preferences"}))
    with pytest.raises(PreferenceFileError, match="next_obs2"):
        PreferenceDataset.load(_write(tmp_path / "missing.npz", {k: v for k, v in good.items() if k != "next_obs2"}))
    with pytest.raises(PreferenceFileError, match="acts2"):
        PreferenceDataset.load(_write(tmp_path / "short.npz", good | {"acts2": good["acts2"][:, :7]}))
    with pytest.raises(PreferenceFileError, match=r"preference must be numbers of shape \(N,\) = \(6,\)"):
        PreferenceDataset.load(_write(tmp_path / "npref.npz", good | {"preference": np.ones(5)}))
    with pytest.raises(PreferenceFileError, match=r"preference must lie in \[0, 1\]"):
        PreferenceDataset.load(_write(tmp_path / "range.npz", good | {"preference": np.array([0, 1, 0.5, 1.5, 0, 1])}))
    with pytest.raises(PreferenceFileError, match="absorbing1 must be a suffix"):
        mask = np.zeros((6, 10), bool)
        mask[0, 3] = True
        PreferenceDataset.load(_write(tmp_path / "mask.npz", good | {"absorbing1": mask}))
    # shapes that do not fit the recorded spaces
    saved = json.loads(str(np.load(ds.save(tmp_path / "ok"))["__meta__"]))
    bad_obs = good | {k: good[k][..., :3] for k in ("obs1", "next_obs1", "obs2", "next_obs2")}
    with pytest.raises(PreferenceFileError, match=r"obs1 has per-step shape \(3,\)"):
        PreferenceDataset.load(_write(tmp_path / "space.npz", bad_obs, saved | {"n_pairs": 6, "fragment_length": 10}))
    with pytest.raises(PreferenceFileError, match="acts1 must hold integers"):
        PreferenceDataset.load(_write(tmp_path / "act.npz", good | {"acts1": good["acts1"] + 5}, saved))


def test_reward_from_a_file_of_labels_alone_and_the_saved_net_is_the_trained_one(tmp_path, expert_demos, random_demos,
                                                                                   one_torch_thread):
    trajs = trajectories_from_demos(expert_demos) + trajectories_from_demos(random_demos)
    rng = np.random.default_rng(2)
    labels = _pairs(trajs, 40, 25, rng)
    human = PreferenceDataset(labels.obs1, labels.acts1, labels.next_obs1, labels.obs2, labels.acts2, labels.next_obs2,
                              labels.preference, labels.absorbing1, labels.absorbing2)  # people's labels: no returns
    path = human.save(tmp_path / "human.npz")
    cfg = PreferenceConfig(steps=0, comparisons=0, fragment_length=10, reward_epochs=3, initial_epoch_multiplier=20, seed=0)
    res = learn_preferences(None, CARTPOLE, cfg, preferences=path)
    assert len(res.dataset) == 40 and len(res.history) == cfg.iterations + 1
    assert res.history[0]["reward_epochs"] == 60 and all(h["reward_loss"] is None for h in res.history[1:])
    acc, n = _ranking_accuracy(res.reward, _pairs(trajs, 150, 25, rng))
    assert n > 50 and acc > 0.9, acc
    # the file written is the trained net: same rewards, and the same loss on the labels as the fit reported
    saved = load_reward(res.reward.save(tmp_path / "reward.npz"))
    assert saved.env == CARTPOLE
    x = np.random.default_rng(0).normal(size=(64, saved.dim))
    np.testing.assert_array_equal(saved(x), res.reward(x))
    r1, r2 = predicted_returns(saved, res.dataset)
    d, y = r1 - r2, res.dataset.preference
    loss = float(np.mean(y * np.logaddexp(0, -d) + (1 - y) * np.logaddexp(0, d)))
    assert math.isclose(loss, res.history[0]["reward_loss"], rel_tol=1e-9, abs_tol=1e-12)
    # people's pairs first, then the oracle's (from the untrained agent: steps=0), their returns unknown
    both = learn_preferences(None, CARTPOLE, PreferenceConfig(steps=0, comparisons=4, iterations=1, fragment_length=25,
                                                                reward_epochs=3, initial_epoch_multiplier=2), preferences=path)
    assert len(both.dataset) == 44 and both.history[0]["new_comparisons"] == 1 and both.history[-1]["oracle_comparisons"] == 4
    np.testing.assert_array_equal(both.dataset.obs1[:40], human.obs1)
    assert np.isnan(both.dataset.returns1[:40]).all() and np.isfinite(both.dataset.returns1[40:]).all()
    # it drives LearnedReward
    env = LearnedReward(gym.make("CartPole-v1"), saved, terminal="absorbing", gamma=0.99, horizon=500)
    env.reset(seed=0)
    _, r, *_ = env.step(0)
    assert np.isfinite(r)


def test_short_cartpole_run_beats_random(expert_demos, tmp_path):
    """A few thousand PPO steps on the learned reward: the in-loop agent balances longer than a random policy
    (31 steps over the same reset seeds); a fresh agent trains on the saved reward."""
    cfg = PreferenceConfig(steps=6_144, comparisons=40, iterations=1, fragment_length=25, initial_comparison_frac=0.5,
                           initial_epoch_multiplier=10, reward_epochs=10, n_envs=4, seed=0,
                           hyperparameters={"n_steps": 128, "n_epochs": 5, "batch_size": 128, "learning_rate": 1e-3})
    res = learn_preferences(expert_demos, CARTPOLE, cfg)
    assert res.history[-1]["oracle_comparisons"] == 40 and len(res.dataset) == 40
    assert res.history[-1]["agent_steps"] == 6_144
    agent = evaluate(res.policy, CARTPOLE, episodes=10, seed=100)["env_return"]["mean"]
    rand = evaluate(load_policy_spec("random", gym.make("CartPole-v1"), seed=0), CARTPOLE, episodes=10,
                    seed=100)["env_return"]["mean"]
    assert agent > rand + 50, (agent, rand)  # seeds 0-3 measured: 116, 144, 443, 109 against 31
    fresh = train_on_reward(load_reward(res.reward.save(tmp_path / "r.npz")), CARTPOLE,
                            SB3Config(steps=128, hyperparameters={"n_steps": 64, "batch_size": 32}))
    assert fresh.num_timesteps >= 128


def test_pendulum_with_sac_runs_and_saves(tmp_path):
    cfg = PreferenceConfig(steps=300, comparisons=6, iterations=1, fragment_length=20, reward_epochs=3,
                           initial_epoch_multiplier=5, net_arch=(16, 16), seed=0,
                           hyperparameters={"learning_starts": 200, "batch_size": 32, "buffer_size": 1000})
    res = learn_preferences(None, env_config("Pendulum-v1"), cfg)
    assert type(res.policy).__name__ == "SAC" and res.history[-1]["agent_steps"] >= 300
    assert res.reward.feature_names[-1] == "absorbing" and len(res.dataset) == 6
    buf = res.policy.replay_buffer  # relabelled with the last reward
    n = buf.pos
    assert n >= 300 and np.all(np.isfinite(buf.rewards[:n]))
    res.policy.save(tmp_path / "sac.zip")
    from stable_baselines3 import SAC

    SAC.load(tmp_path / "sac.zip", device="cpu")
    env = LearnedReward(gym.make("Pendulum-v1"), res.reward.save(tmp_path / "r.npz"))
    env.reset(seed=0)
    assert np.isfinite(env.step(np.array([0.5], dtype=np.float32))[1])


def test_seeded_runs_repeat(expert_demos):
    cfg = dict(steps=256, comparisons=8, iterations=1, fragment_length=10, n_envs=2, reward_epochs=3,
               initial_epoch_multiplier=5, hyperparameters={"n_steps": 64, "n_epochs": 2})
    a = learn_preferences(expert_demos, CARTPOLE, PreferenceConfig(**cfg, seed=3))
    b = learn_preferences(expert_demos, CARTPOLE, PreferenceConfig(**cfg, seed=3))
    c = learn_preferences(expert_demos, CARTPOLE, PreferenceConfig(**cfg, seed=4))
    strip = lambda h: [{k: v for k, v in row.items() if k != "elapsed_s"} for row in h]  # noqa: E731
    assert strip(a.history) == strip(b.history)
    np.testing.assert_array_equal(a.dataset.obs1, b.dataset.obs1)
    np.testing.assert_array_equal(a.dataset.preference, b.dataset.preference)
    x = np.random.default_rng(0).normal(size=(32, a.reward.dim))
    np.testing.assert_array_equal(a.reward(x), b.reward(x))
    obs = np.zeros((1, 4), np.float32)
    np.testing.assert_array_equal(a.policy.predict(obs, deterministic=True)[0], b.policy.predict(obs, deterministic=True)[0])
    assert not np.array_equal(a.reward(x), c.reward(x))


@pytest.mark.parametrize("field, value", [
    ("steps", -1), ("comparisons", 1.5), ("fragment_length", 0), ("iterations", 0), ("initial_comparison_frac", 1.2),
    ("query_schedule", "linear"), ("algo", "dqn"), ("n_envs", 0), ("reward_epochs", 0), ("hidden", (0,)),
    ("oracle_temperature", -1.0), ("noise_prob", 1.0), ("demo_fraction", 2), ("terminal", "infeasible"),
    ("activation", "gelu"), ("hyperparameters", "lr=1"), ("oracle_sample", "yes"), ("seed", -2),
])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"PreferenceConfig.{field}"):
        PreferenceConfig(**{field: value})


def test_bad_inputs_are_refused(tmp_path, random_demos):
    with pytest.raises(ValueError, match="comparisons is 0 and no preferences"):
        learn_preferences(None, CARTPOLE, PreferenceConfig(comparisons=0))
    with pytest.raises(ValueError, match="sac needs a Box action space"):
        learn_preferences(None, CARTPOLE, PreferenceConfig(algo="sac"))
    ds = _pairs(trajectories_from_demos(random_demos), 4, 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="fragment_length=10"):
        learn_preferences(None, CARTPOLE, PreferenceConfig(fragment_length=20), preferences=ds)
    with pytest.raises(PreferenceFileError, match="observation"):
        learn_preferences(None, env_config("MountainCar-v0"), PreferenceConfig(comparisons=0), preferences=ds)
    with pytest.raises(ValueError, match="fragment_length=10: the agent's episodes are too short"):
        learn_preferences(None, {"id": "Pendulum-v1", "kwargs": {"max_episode_steps": 5}},
                          PreferenceConfig(steps=0, comparisons=2, fragment_length=10, hyperparameters={"buffer_size": 100}))
    with pytest.raises(ValueError, match="replay_buffer_class"):
        PreferenceConfig(hyperparameters={"replay_buffer_class": object})
