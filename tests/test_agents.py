"""Crash valuation (survival bias), SB3 training on a learned highway reward, agent evaluation."""

import json

import gymnasium as gym
import numpy as np
import pytest

from irl_gym.highway.agents import evaluate_agent, horizon_of, read_agent, save_bc_agent
from irl_gym.highway.training import TrainConfig, train_agent
from irl_gym.bc import BCConfig, train_bc
from irl_gym.features import ObservationActionFeatures
from irl_gym.highway.features import HighwayFeatures
from irl_gym.rewards import LinearReward
from wrappers import LearnedReward

TINY = {"duration": 6, "vehicles_count": 6}


def _episode_return(env, seed):
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    total, n = 0.0, 0
    while True:
        _, r, te, tr, _ = env.step(int(rng.integers(2)))
        total, n = total + r, n + 1
        if te or tr:
            return total, n, te


@pytest.mark.parametrize("terminal", ["plain", "absorbing"])
def test_absorbing_terminal_removes_survival_bias(terminal):
    """A constant offset shifts every episode's return by offset*H under 'absorbing' (so ending early
    gains nothing), but by offset*length under 'plain' (so a negative offset rewards ending early)."""
    base = gym.make("CartPole-v1", max_episode_steps=50)
    phi = ObservationActionFeatures(base.observation_space, base.action_space)
    w = np.zeros(phi.dim)
    w[2] = -1.0
    diffs, lengths = [], []
    for seed in range(4):
        rets = []
        for offset in (0.0, -3.0):
            env = LearnedReward(gym.make("CartPole-v1", max_episode_steps=50), LinearReward(w, phi.names, phi.config(), offset=offset),
                                terminal=terminal, gamma=1.0, horizon=50)
            ret, n, terminated = _episode_return(env, seed)
            rets.append(ret)
        assert terminated and n < 50  # random CartPole falls early
        diffs.append(rets[1] - rets[0])
        lengths.append(n)
    expected = [-3.0 * 50] * 4 if terminal == "absorbing" else [-3.0 * n for n in lengths]
    np.testing.assert_allclose(diffs, expected, rtol=1e-9)


class _StoppedFeatures(ObservationActionFeatures):
    """CartPole features whose absorbing state zeroes the observation part (keeps the action one-hot)."""

    def absorbing(self, phi):
        out = np.array(phi, copy=True)
        out[:4] = 0.0
        return out


def _drive_until_done(env):
    """Drive CartPole with a fixed pattern until the episode ends: ``(last reward, terminated, steps, last
    info, [(reward, learned_reward) per step])``."""
    env.reset(seed=1)
    n, steps = 0, []
    while True:
        _, r, te, tr, info = env.step(int(n % 2 == 0 or n > 6))
        n += 1
        steps.append((r, info["learned_reward"]))
        if te or tr:
            return r, te, n, info, steps


def test_absorbing_terminal_pays_the_feature_maps_absorbing_state():
    base = gym.make("CartPole-v1", max_episode_steps=30)
    phi = _StoppedFeatures(base.observation_space, base.action_space)
    reward = LinearReward(np.array([1.0, 0.5, -2.0, 0.3, 1.5, -0.7]), phi.names, phi.config())
    env = LearnedReward(base, reward, phi, terminal="absorbing", gamma=0.8, horizon=30)
    r, te, n, info, _ = _drive_until_done(env)
    assert te and n < 30
    own = info["learned_reward"]
    r_abs = float(reward(phi.absorbing(info["features"])[None])[0])
    assert r_abs != pytest.approx(own)  # the absorbing state is valued differently from the crash step
    assert r == pytest.approx(own + r_abs * sum(0.8**k for k in range(1, 30 - n + 1)), rel=1e-12)


def test_terminal_factor_discounted():
    base = gym.make("CartPole-v1")
    phi = ObservationActionFeatures(base.observation_space, base.action_space)
    env = LearnedReward(base, LinearReward(np.zeros(phi.dim), phi.names, phi.config()), terminal="absorbing", gamma=0.8, horizon=10)
    assert env.terminal_factor(4) == pytest.approx(sum(0.8**k for k in range(7)))
    assert env.terminal_factor(10) == 1.0
    with pytest.raises(ValueError, match="horizon"):
        LearnedReward(gym.make("CartPole-v1"), LinearReward(np.zeros(phi.dim), phi.names, phi.config()), terminal="absorbing")


def test_infeasible_terminal_pays_the_crash_reward_to_the_horizon(tmp_path):
    """terminal='infeasible': the terminal step is worth crash_reward for itself and every absorbing step
    after it; crash_reward survives save/load and moves with the offset; 'auto' picks it when set."""
    from irl_gym.highway.training import resolve_terminal
    from irl_gym.rewards import load_reward

    base = gym.make("CartPole-v1", max_episode_steps=30)
    phi = ObservationActionFeatures(base.observation_space, base.action_space)
    reward = LinearReward(np.array([1.0, 0.5, -2.0, 0.3, 1.5, -0.7]), phi.names, phi.config())
    with pytest.raises(ValueError, match="crash_reward"):
        LearnedReward(base, reward, phi, terminal="infeasible", gamma=0.8, horizon=30)
    assert resolve_terminal("auto", reward) == "absorbing"
    reward.crash_reward = -4.0
    assert resolve_terminal("auto", reward) == "infeasible"
    loaded = load_reward(reward.save(tmp_path / "r.npz"))
    assert loaded.crash_reward == -4.0 and loaded.with_offset(1.5).crash_reward == -2.5
    env = LearnedReward(base, loaded, phi, terminal="infeasible", gamma=0.8, horizon=30)
    r, te, n, info, steps = _drive_until_done(env)
    assert all(ri == pytest.approx(own) for ri, own in steps[:-1])  # ordinary steps are untouched
    assert te and n < 30
    assert r == pytest.approx(-4.0 * sum(0.8**k for k in range(0, 30 - n + 1)), rel=1e-12)
    with pytest.raises(ValueError, match="terminal"):
        resolve_terminal("sometimes", reward)


def test_crash_reward_is_below_every_feasible_step():
    from irl_gym.trajectory.learn import crash_reward_of
    from irl_gym.trajectory.rollout import Trajectory

    rng = np.random.default_rng(0)
    names = ("a", "b")
    reward = LinearReward([1.0, -2.0], names)
    trajs = [Trajectory(np.zeros(5, np.int64), rng.random((5, 2)), np.zeros((5, 2), np.int64), False)
             for _ in range(4)]
    crashed = Trajectory(np.zeros(5, np.int64), np.full((5, 2), [0.0, 10.0]), np.zeros((5, 2), np.int64), True)
    c = crash_reward_of(reward, trajs + [crashed])  # the crashed one (reward -20 per step) does not count
    r = np.concatenate([reward(t.features) for t in trajs])
    assert c == pytest.approx(2 * r.min() - r.max()) and c > -20
    with pytest.raises(ValueError, match="crash-free"):
        crash_reward_of(reward, [crashed])


def test_horizon_of():
    assert horizon_of(TINY) == 6
    assert horizon_of(None) == 30


@pytest.fixture(scope="module")
def highway_reward(tmp_path_factory):
    names = HighwayFeatures.names
    w = np.zeros(len(names))
    w[names.index("speed")] = 1.0
    w[names.index("collision")] = -5.0
    path = tmp_path_factory.mktemp("reward") / "r.npz"
    return LinearReward(w, names, HighwayFeatures().config()).save(path)


@pytest.mark.parametrize("algo,n_envs", [("dqn", 1), ("ppo", 2)])
def test_train_and_evaluate_sb3(tmp_path, highway_reward, algo, n_envs):
    out = train_agent(highway_reward, tmp_path / algo, TrainConfig(algo=algo, steps=300, n_envs=n_envs, env_config=TINY,
                                                                    eval_every=150, eval_seeds=(200,), checkpoint_every=0,
                                                                    net_arch=(32,)), progress=False)
    meta = read_agent(out)
    assert meta["kind"] == "sb3" and meta["algo"] == algo and meta["env_config"] == TINY
    assert (out / "model.zip").is_file() and (out / "reward.npz").is_file()
    assert any((out / "tb").rglob("events.out.tfevents*"))
    res = evaluate_agent(out, episodes=2, seed=100)
    assert res["metrics"].n_episodes == 2 and res["learned_return"] is not None
    # the learned return is the reward summed over the evaluation episodes' features
    from irl_gym.rewards import load_reward

    r = load_reward(out / "reward.npz")
    expected = np.mean([r(ep.features).sum() for ep in res["episodes"]])
    assert res["learned_return"][0] == pytest.approx(expected)
    assert res["env_return"][0] == pytest.approx(np.mean([ep.rewards.sum() for ep in res["episodes"]]))


def test_evaluate_expert_and_bc(tmp_path):
    from irl_gym.highway.metrics import rollout_episodes
    from irl_gym.highway.env import make_highway_env
    from irl_gym.highway.experts import StyleExpert
    from irl_gym import demos

    ex = evaluate_agent("expert:tailgating", episodes=2, seed=100, env_config=TINY)
    assert ex["kind"] == "expert" and ex["metrics"].n_episodes == 2
    # the expert evaluated through the CLI path equals a direct rollout
    direct = rollout_episodes(make_highway_env(TINY), StyleExpert("tailgating", seed=0), [100, 101])
    np.testing.assert_array_equal(ex["episodes"][0].actions, direct[0].actions)
    with pytest.raises(ValueError, match="valid styles"):
        read_agent("expert:sleepy")
    with pytest.raises(FileNotFoundError, match="agent directory"):
        read_agent(tmp_path)
    d = demos.Demonstrations(tuple(direct), make_highway_env(TINY).observation_space, gym.spaces.Discrete(5))
    pol = train_bc(d, BCConfig(hidden=(16,), max_epochs=3))
    save_bc_agent(pol, tmp_path / "bc", TINY)
    res = evaluate_agent(tmp_path / "bc", episodes=1, seed=100)
    assert res["kind"] == "bc" and json.loads((tmp_path / "bc" / "agent.json").read_text())["env_config"] == TINY


def test_agents_keep_the_observation_they_were_trained_on(tmp_path):
    """An agent runs with the observation recorded in its agent.json whatever traffic it is evaluated in;
    one saved before the observation was recorded (no "observation" key) gets highway-env's old default."""
    from irl_gym.highway.agents import agent_env_config
    from irl_gym.highway.metrics import rollout_episodes
    from irl_gym.highway.env import LEGACY_OBSERVATION, OBSERVATION, make_highway_env
    from irl_gym.highway.experts import StyleExpert
    from irl_gym import demos

    assert agent_env_config({"kind": "bc", "env_config": None})["observation"] == LEGACY_OBSERVATION
    assert agent_env_config({"kind": "sb3", "env_config": {"observation": {"vehicles_count": 8}}})["observation"] == \
        {"type": "Kinematics", "see_behind": False, "vehicles_count": 8}
    assert agent_env_config({"kind": "expert", "env_config": None})["observation"] == OBSERVATION
    behind = {"type": "Kinematics", "see_behind": True, "vehicles_count": 7}
    new = {"kind": "bc", "env_config": TINY, "observation": behind}
    shifted = agent_env_config(new, {"lanes_count": 4}, use_agent_config=False)
    assert shifted["observation"] == behind and shifted["lanes_count"] == 4 and "duration" not in shifted

    # a BC policy cloned from 7-row observations evaluates with them, in its own traffic and in another
    env = make_highway_env({**TINY, "observation": behind})
    eps = rollout_episodes(env, StyleExpert("tailgating", seed=0), [0, 1])
    pol = train_bc(demos.Demonstrations(tuple(eps), env.observation_space, env.action_space), BCConfig(hidden=(16,), max_epochs=3))
    save_bc_agent(pol, tmp_path / "bc", TINY, behind)
    meta = json.loads((tmp_path / "bc" / "agent.json").read_text())
    assert meta["observation"] == behind
    assert evaluate_agent(tmp_path / "bc", episodes=1, seed=100)["metrics"].n_episodes == 1
    assert evaluate_agent(tmp_path / "bc", episodes=1, seed=100, env_config={"lanes_count": 4},
                          use_agent_config=False)["metrics"].n_episodes == 1
    del meta["observation"]  # read as an older agent: 5 rows, and a clear error
    (tmp_path / "bc" / "agent.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"takes observations of shape \(7, 5\).*gives \(5, 5\)"):
        evaluate_agent(tmp_path / "bc", episodes=1, seed=100)
    # the report's GIF writer runs the same check (as scripts/learned_return.py does)
    from irl_gym.highway.agents import load_policy
    from irl_gym.highway.report import write_gif

    with pytest.raises(ValueError, match=r"agent '.*bc' takes observations of shape \(7, 5\).*gives \(5, 5\)"):
        write_gif(load_policy(tmp_path / "bc"), 0, agent_env_config(tmp_path / "bc"), tmp_path / "bc.gif", name=str(tmp_path / "bc"))
    assert not (tmp_path / "bc.gif").exists()


def test_overlapped_dqn_makes_sb3s_gradient_steps_while_the_envs_step(tmp_path, highway_reward):
    """--overlap: the same SB3 DQN, the same number of gradient steps on the same schedule, made by the vec-env
    wrapper while the subprocess envs step; refused where there is nothing to overlap."""
    from stable_baselines3 import DQN

    updates = {}
    for overlap in (False, True):
        cfg = TrainConfig(algo="dqn", steps=240, n_envs=2, env_config=TINY, eval_every=0, checkpoint_every=0, net_arch=(16,),
                          hyperparameters={"learning_starts": 40}, overlap=overlap)
        out = train_agent(highway_reward, tmp_path / f"o{overlap}", cfg, progress=False)
        model = DQN.load(out / "model.zip", device="cpu")
        updates[overlap] = model._n_updates
        assert model.num_timesteps == 240 and read_agent(out).get("overlap", False) is overlap
    # SB3's loop trains once per vec step after learning_starts; the overlapped one the same, plus the single
    # gradient step SB3 makes after its one long rollout
    assert updates[False] == (240 - 40) // 2 and updates[True] in (updates[False], updates[False] + 1)
    with pytest.raises(ValueError, match="overlap"):
        train_agent(highway_reward, tmp_path / "bad", TrainConfig(algo="dqn", steps=50, n_envs=1, env_config=TINY, eval_every=0,
                                                                   checkpoint_every=0, overlap=True), progress=False)


def test_keep_best_keeps_the_evaluation_with_the_highest_learned_return(tmp_path, highway_reward):
    from stable_baselines3 import DQN

    from irl_gym.highway import make_highway_env
    from irl_gym.highway.crash import learned_return
    from irl_gym.highway.metrics import rollout_episodes
    from irl_gym.rewards import load_reward

    cfg = TrainConfig(steps=400, env_config=TINY, eval_every=100, eval_seeds=(200, 201), checkpoint_every=100, keep_best=True)
    out = train_agent(highway_reward, tmp_path / "best", cfg, progress=False)
    best = json.loads((out / "agent.json").read_text())["best_eval"]
    history = json.loads((out / "eval_history.json").read_text())["history"]
    assert best["valued_return"] == max(h["valued_return"] for h in history)
    assert best["timesteps"] == next(h["timesteps"] for h in history if h["valued_return"] == best["valued_return"])
    assert best["timesteps"] < history[-1]["timesteps"] and not (out / "best_model.zip").exists()

    def params(path):
        return np.concatenate([p.detach().ravel().numpy() for p in DQN.load(path, device="cpu").policy.parameters()])

    kept = params(out / "model.zip")  # the best evaluation's policy, not the last one
    np.testing.assert_array_equal(kept, params(out / "checkpoints" / f"model_{best['timesteps']}_steps.zip"))
    assert not np.array_equal(kept, params(out / "checkpoints" / "model_400_steps.zip"))
    reward = load_reward(highway_reward)
    env = make_highway_env(TINY)
    eps = rollout_episodes(env, DQN.load(out / "model.zip", device="cpu"), [200, 201], features=HighwayFeatures())
    env.close()
    assert np.mean([learned_return(reward, ep, horizon_of(TINY)) for ep in eps]) == pytest.approx(best["valued_return"])
    with pytest.raises(ValueError, match="keep_best"):
        train_agent(highway_reward, tmp_path / "x", TrainConfig(steps=10, env_config=TINY, eval_every=0, keep_best=True))


def test_learned_return_values_an_episodes_crash_to_the_horizon():
    import types

    from irl_gym.highway.crash import learned_return

    reward = LinearReward([1.0], ["one"])
    reward.crash_reward = -2.0
    crashed = types.SimpleNamespace(features=np.ones((4, 1)), actions=np.zeros(4), terminated=True)
    assert learned_return(reward, crashed, 10) == 3.0 + 7 * -2.0  # 3 steps driven, the crash step and 6 more at -2
    assert learned_return(reward, types.SimpleNamespace(features=np.ones((4, 1)), actions=np.zeros(4), terminated=False), 10) == 4.0
