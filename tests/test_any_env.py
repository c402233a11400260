"""Any Gymnasium env from the command line and the API: record -> learn -> train -> evaluate (tiny budgets)."""

import dataclasses
import importlib.util
import json

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

from irl_gym import demos
from irl_gym.cli import app
from irl_gym.demos import DemonstrationError
from irl_gym.features import ObservationActionFeatures
from irl_gym.gym_domain import GYM
from irl_gym.recording import record_demos
from irl_gym.rewards import LinearReward, load_reward
from irl_gym.trajectory.domain import domain_for_env
from irl_gym.trajectory.learn import LearnConfig, learn
from wrappers import LearnedReward

runner = CliRunner()


def _ok(args):
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output + repr(res.exception)
    return res.output


@pytest.fixture(scope="module")
def cartpole_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("cp") / "demos"
    expert = tmp_path_factory.mktemp("pol") / "expert.py"
    expert.write_text("def act(obs):\n    x, v, th, w = obs\n    return int(th + 0.5 * w + 0.01 * x + 0.1 * v > 0)\n")
    _ok(["record", "--env", "CartPole-v1", "--policy", f"{expert}:act", "--episodes", "3", "--seed", "0",
         "--max-steps", "60", "--out", str(out)])
    return out


def test_the_generic_domain_takes_envs_no_other_domain_claims():
    assert domain_for_env("CartPole-v1") is GYM
    assert domain_for_env("highway-fast-v0").name == "irl_gym.highway.domain:HIGHWAY"


def test_cli_record_learn_train_evaluate_on_cartpole(cartpole_demos, tmp_path):
    d = demos.load(cartpole_demos)
    assert len(d) == 3 and [ep.seed for ep in d] == [0, 1, 2]
    reward_file = tmp_path / "r.npz"
    _ok(["learn", str(cartpole_demos), "--out", str(reward_file), "--candidates", "6", "--rounds", "0",
         "--cache-dir", str(tmp_path / "cache")])
    r = load_reward(reward_file)
    assert r.env["id"] == "CartPole-v1"  # the reward file carries its env
    assert "absorbing" in r.feature_names and "obs[2]^2" in r.feature_names  # the generic default features
    agent = tmp_path / "agent"
    _ok(["train", str(reward_file), "--algo", "ppo", "--steps", "256", "--out", str(agent),
         "--hyperparameters", '{"n_steps": 128, "batch_size": 64}'])
    out = json.loads(_ok(["evaluate", str(agent), "--episodes", "3", "--seed", "100", "--json"]))
    assert out["n_episodes"] == 3 and len(out["env_return"]["per_episode"]) == 3
    assert out["env_return"]["mean"] == pytest.approx(np.mean(out["env_return"]["per_episode"]))
    assert out["learned_return"] is not None and len(out["learned_return"]["per_episode"]) == 3
    # CartPole pays 1 per step: the env return is the episode length
    assert out["env_return"]["per_episode"] == out["episode_length"]["per_episode"]


def test_cli_learn_takes_default_map_options_and_the_policy_rounds_sb3_settings(cartpole_demos, tmp_path):
    from stable_baselines3 import PPO

    reward_file, cache = tmp_path / "r.npz", tmp_path / "cache"
    _ok(["learn", str(cartpole_demos), "--out", str(reward_file), "--candidates", "3", "--rounds", "1",
         "--features", '{"actions": false}', "--policy-steps", "128", "--n-envs", "2",
         "--hyperparameters", '{"n_steps": 64, "batch_size": 32, "gamma": 0.95}', "--cache-dir", str(cache)])
    names = load_reward(reward_file).feature_names
    assert "absorbing" in names and "obs[2]^2" in names and not any(n.startswith("action") for n in names)
    (agent,) = (cache / "policies").glob("policy-*.zip")
    model = PPO.load(agent)  # the round's agent: Discrete actions, so PPO, with the given settings
    assert (model.gamma, model.n_steps, model.n_envs) == (0.95, 64, 2)
    bad = runner.invoke(app, ["learn", str(cartpole_demos), "--out", str(tmp_path / "b.npz"), "--rounds", "0",
                              "--features", '{"bogus": 1}', "--cache-dir", str(cache)])
    assert bad.exit_code == 2 and "--features" in bad.output and not (tmp_path / "b.npz").exists()


def test_cli_evaluates_random_and_function_policies(tmp_path):
    rnd = json.loads(_ok(["evaluate", "random", "--env", "CartPole-v1", "--episodes", "4", "--json"]))
    f = tmp_path / "p.py"
    f.write_text("def act(obs):\n    return 0\n")
    left = json.loads(_ok(["evaluate", f"{f}:act", "--env", "CartPole-v1", "--episodes", "4", "--json"]))
    assert rnd["n_episodes"] == left["n_episodes"] == 4
    assert rnd["env_return"]["mean"] > left["env_return"]["mean"]  # always pushing left falls fastest
    res = runner.invoke(app, ["evaluate", "random", "--episodes", "2"])
    assert res.exit_code == 2 and "--env" in res.output


def test_cli_bc_on_cartpole_evaluates_in_its_env(cartpole_demos, tmp_path):
    _ok(["bc", str(cartpole_demos), "--out", str(tmp_path / "bc"), "--epochs", "5"])
    out = json.loads(_ok(["evaluate", str(tmp_path / "bc"), "--episodes", "2", "--json"]))
    assert out["env"]["id"] == "CartPole-v1" and out["learned_return"] is None


def test_cli_learn_uses_the_exact_tabular_solver_for_a_finite_model(tmp_path):
    path = record_demos("FrozenLake-v1", "random", episodes=4, seed=0, out=tmp_path / "fl", env_kwargs={"is_slippery": False})
    out = _ok(["learn", str(path), "--out", str(tmp_path / "r.npz")])
    assert "finite model" in out and "tabular" in out
    r = load_reward(tmp_path / "r.npz")
    assert r.env["id"] == "FrozenLake-v1" and r.env["kwargs"]["is_slippery"] is False
    assert r.feature_names[:16] == tuple(f"obs[{i}]" for i in range(16))
    out = _ok(["learn", str(path), "--out", str(tmp_path / "s.npz"), "--shaping-gamma", "0.9"])
    shaped = load_reward(tmp_path / "s.npz")
    assert "discount 0.9" in out and json.loads((tmp_path / "s.json").read_text())["shaping_gamma"] == 0.9
    assert shaped.feature_names[-16:] == tuple(f"prev_obs[{i}]" for i in range(16))
    assert not np.allclose(shaped.weights[:16], r.weights[:16])  # the potential's g * Phi(s') joined the reward
    bad = runner.invoke(app, ["learn", str(path), "--out", str(tmp_path / "b.npz"), "--shaping-gamma", "1.5"])
    assert bad.exit_code == 2 and "--shaping-gamma" in bad.output and not (tmp_path / "b.npz").exists()


class _Unseeded(gym.Env):
    """An env whose reset ignores its seed: replays from a demo's seed cannot reproduce the demo."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float64)
    action_space = gym.spaces.Discrete(2)
    _calls = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        type(self)._calls += 1
        self.x = np.array([0.1 * (type(self)._calls % 7)])
        return self.x.copy(), {}

    def step(self, action):
        self.x = np.clip(self.x + (0.1 if action else -0.1), -1, 1)
        return self.x.copy(), 0.0, False, False, {}


def test_an_env_that_does_not_replay_from_its_seed_is_refused(tmp_path):
    if "irl_gym_test/Unseeded-v0" not in gym.registry:
        gym.register("irl_gym_test/Unseeded-v0", entry_point="tests.test_any_env:_Unseeded", max_episode_steps=5)
    base = gym.make("irl_gym_test/Unseeded-v0")
    phi = ObservationActionFeatures(base.observation_space, base.action_space)
    path = record_demos("irl_gym_test/Unseeded-v0", "random", episodes=2, seed=0, out=tmp_path / "u", features=phi)
    with pytest.raises(DemonstrationError, match="not deterministic enough for candidate replay"):
        learn(demos.load(path), LearnConfig(candidates=2, rounds=0))


def test_box_actions_are_learned_from_perturbed_and_random_candidates(tmp_path):
    path = record_demos("Pendulum-v1", "random", episodes=2, seed=0, out=tmp_path / "p", max_steps=15)
    d = demos.load(path)
    reward, report = learn(d, LearnConfig(candidates=4, rounds=0, bc_proposals=1, cache_dir=str(tmp_path / "c")))
    assert report.candidates_per_demo == [5, 5]  # 4 proposals + 1 BC drive, none equal to the demo
    assert np.all(np.isfinite(reward.weights)) and reward.env is None


def test_absorbing_valuation_makes_a_reward_offset_irrelevant_to_ending_early():
    """The survival bias: with terminal="plain" a reward shifted to be negative everywhere pays an agent for
    ending the episode early; with terminal="absorbing" (the default for other envs than highway) the terminal
    step is paid to the horizon, so the offset moves both choices alike."""
    env = gym.make("CartPole-v1")
    phi = ObservationActionFeatures(env.observation_space, env.action_space, squares=True, absorbing_indicator=True)
    w = np.zeros(phi.dim)
    w[phi.names.index("obs[2]^2")] = -1.0

    def returns(offset, terminal):
        r = LinearReward(w, phi.names, phi.config(), offset=offset)
        out = []
        for action in (0, None):  # always left (falls early), a balancing rule (survives the horizon)
            e = LearnedReward(gym.make("CartPole-v1", max_episode_steps=60), r, terminal=terminal, gamma=1.0, horizon=60)
            obs, _ = e.reset(seed=0)
            total, done = 0.0, False
            while not done:
                a = action if action is not None else int(obs[2] + 0.5 * obs[3] > 0)
                obs, rew, te, tr, _ = e.step(a)
                total, done = total + rew, te or tr
            out.append(total)
        return out

    fall, survive = returns(0.0, "absorbing")
    fall_neg, survive_neg = returns(-5.0, "absorbing")
    assert survive - fall == pytest.approx(survive_neg - fall_neg)  # both paid for 60 steps
    plain_fall, plain_survive = returns(-5.0, "plain")
    assert plain_fall > plain_survive  # without it, ending early pays


def test_state_only_features_drop_the_action_everywhere():
    env = gym.make("CartPole-v1")
    full = ObservationActionFeatures(env.observation_space, env.action_space, squares=True, absorbing_indicator=True)
    state = ObservationActionFeatures(env.observation_space, env.action_space, squares=True, absorbing_indicator=True,
                                      actions=False)
    assert state.names == tuple(n for n in full.names if not n.startswith("action"))
    o, a, o2 = np.array([0.1, -0.2, 0.03, 0.4]), 1, np.array([0.2, -0.1, 0.05, 0.3])
    keep = [i for i, n in enumerate(full.names) if not n.startswith("action")]
    np.testing.assert_array_equal(state(o, a, o2), full(o, a, o2)[keep])
    np.testing.assert_array_equal(state.batch(o[None], np.array([a]), o2[None])[0], state(o, a, o2))
    np.testing.assert_array_equal(state.absorbing(state(o, a, o2)), full.absorbing(full(o, a, o2))[keep])
    from irl_gym.features import make_feature_map

    assert make_feature_map(state.config()).names == state.names and "actions" not in full.config()


def test_final_obs_features_value_where_an_episode_ends_apart_from_the_way_there():
    from irl_gym.features import absorbing_features, make_feature_map

    env = gym.make("CartPole-v1")
    base = ObservationActionFeatures(env.observation_space, env.action_space, squares=True, absorbing_indicator=True,
                                     previous_obs=True)
    f = ObservationActionFeatures(env.observation_space, env.action_space, squares=True, absorbing_indicator=True,
                                  previous_obs=True, final_obs=True)
    final = [i for i, n in enumerate(f.names) if n.startswith("final_obs")]
    assert [f.names[i] for i in final] == [f"final_obs[{i}]" for i in range(4)] + [f"final_obs[{i}]^2" for i in range(4)]
    o, o2 = np.array([0.1, -0.2, 0.03, 0.4]), np.array([0.2, -0.1, 0.05, 0.3])
    phi = f(o, 1, o2)
    keep = [i for i in range(f.dim) if i not in final]
    assert not phi[final].any()  # 0 on every step: the per-step reward is the base map's
    np.testing.assert_array_equal(phi[keep], base(o, 1, o2))
    np.testing.assert_array_equal(f.batch(o[None], np.array([1]), o2[None])[0], phi)
    ab = absorbing_features(f, phi)
    np.testing.assert_array_equal(ab[final], np.concatenate([o2, o2 * o2]))  # the terminal observation and its squares
    np.testing.assert_array_equal(ab[keep], base.absorbing(base(o, 1, o2)))
    assert make_feature_map(f.config()).names == f.names
    # a reward on the final observation alone tells two endings apart and pays nothing on the way
    w = np.zeros(f.dim)
    w[f.names.index("final_obs[2]^2")] = -1.0
    r = LinearReward(w, f.names, feature_map=f.config())
    upright, tipped = f(o, 0, np.array([0.0, 0.0, 0.01, 0.0])), f(o, 0, np.array([0.0, 0.0, 0.2, 0.0]))
    assert r(np.stack([upright, tipped])).tolist() == [0.0, 0.0]
    assert r(absorbing_features(f, upright)[None])[0] > r(absorbing_features(f, tipped)[None])[0]


def test_proposal_weights_make_maxent_blind_to_how_many_copies_a_proposal_draws():
    """With ``candidate_weights="proposal"`` a proposal that draws the same trajectory three times weighs what it
    weighs with one draw; with uniform weights the copies pull the fit towards themselves."""
    from irl_gym.trajectory.learn import proposal_log_weights
    from irl_gym.trajectory.rollout import Trajectory

    def traj(phi, label):
        return Trajectory(np.zeros(1), np.array([phi], float), np.zeros((1, 1)), False, proposal=label)

    demo = np.array([[1.0, 0.0], [0.8, 0.3]])
    near = [traj([0.9, 0.2], "perturbed"), traj([0.7, 0.1], "perturbed")]
    far = [traj([0.0, 1.0], "random"), traj([0.2, 0.9], "random")]
    once = [[near[i], far[i]] for i in range(2)]
    thrice = [[near[i]] * 3 + [far[i]] for i in range(2)]

    def nll(support, weighted, w):
        from irl_gym.trajectory.maxent import maxent_nll, stack_candidates

        lw = proposal_log_weights(support) if weighted else None
        phi, lws = stack_candidates(demo, [np.stack([c.feature_sum for c in cs]) for cs in support], lw)
        return maxent_nll(w, phi, lws, 1.0, 0.0)[:2]

    for w in np.random.default_rng(0).normal(size=(5, 2)) * 3:
        (f1, g1), (f3, g3) = nll(once, True, w), nll(thrice, True, w)
        assert f1 == pytest.approx(f3) and np.allclose(g1, g3)
        (u1, _), (u3, _) = nll(once, False, w), nll(thrice, False, w)
        assert abs(u1 - u3) > 1e-3  # uniform weights: the copies do count


def test_a_policy_round_trains_its_agent_with_the_given_sb3_settings_and_adds_its_drives(cartpole_demos, tmp_path):
    from stable_baselines3 import PPO

    d = demos.load(cartpole_demos)
    hyper = {"n_steps": 64, "batch_size": 32, "gamma": 0.9}
    cfg = LearnConfig(candidates=3, rounds=1, bc_proposals=0, policy_steps=256, policy_hyperparameters=hyper,
                      policy_n_envs=2, cache_dir=str(tmp_path / "c"))
    _, report = learn(d, cfg)
    (agent,) = (tmp_path / "c" / "policies").glob("policy-*.zip")
    model = PPO.load(agent)
    assert (model.gamma, model.n_steps, model.batch_size, model.n_envs) == (0.9, 64, 32, 2)
    assert len(report.curves) == 2 and np.isfinite(report.curves[0]["plan_feature_gap"])
    # the round's agent drove from every demo's start (deterministic, ε 0.1, ε 0.3): up to 3 more candidates each
    before = learn(d, dataclasses.replace(cfg, rounds=0))[1].candidates_per_demo
    assert all(b < a <= b + 3 for a, b in zip(report.candidates_per_demo, before))
    with pytest.raises(ValueError, match="calibrate_rounds plans with the domain's planner"):
        learn(d, dataclasses.replace(cfg, calibrate_rounds=1))  # refused before any work: no planner to calibrate with
    with pytest.raises(ValueError, match="policy_n_envs"):
        LearnConfig(policy_n_envs=0)
    with pytest.raises(ValueError, match="policy_hyperparameters"):
        LearnConfig(policy_hyperparameters=[("gamma", 0.9)])


def test_a_policy_digest_is_its_content_not_when_it_was_saved(tmp_path):
    import zipfile

    from stable_baselines3 import PPO

    from irl_gym.gym_domain import digest

    def trained(seed, name):
        model = PPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, seed=seed, device="cpu")
        model.learn(64)
        model.save(tmp_path / name)
        return digest(tmp_path / f"{name}.zip")

    assert trained(0, "a") == trained(0, "b") != trained(1, "c")  # the zips' bytes differ in wall-clock times
    assert (tmp_path / "a.zip").read_bytes() != (tmp_path / "b.zip").read_bytes()
    for name, when in (("x.npz", (2020, 1, 1, 0, 0, 0)), ("y.npz", (2021, 6, 1, 12, 0, 0))):
        with zipfile.ZipFile(tmp_path / name, "w") as z:
            z.writestr(zipfile.ZipInfo("w.npy", date_time=when), b"weights")
    assert digest(tmp_path / "x.npz") == digest(tmp_path / "y.npz")


def test_learn_config_refuses_unknown_candidate_weights():
    with pytest.raises(ValueError, match="candidate_weights"):
        LearnConfig(candidate_weights="balanced")


def test_dqn_trains_on_a_learned_reward_of_a_discrete_observation_env(tmp_path):
    """SB3's VecNormalize cannot replay Discrete observations off-policy; the reward is normalised without it."""
    from irl_gym.sb3 import SB3Config, evaluate, train_on_reward
    from irl_gym.tabular.env_learn import learn_tabular

    kwargs = {"is_slippery": False}
    path = record_demos("FrozenLake-v1", "random", episodes=3, seed=0, out=tmp_path / "fl", env_kwargs=kwargs)
    reward, _ = learn_tabular(demos.load(path), gym.make("FrozenLake-v1", **kwargs))
    ecfg = {"id": "FrozenLake-v1", "kwargs": kwargs}
    model = train_on_reward(reward, ecfg, SB3Config(algo="dqn", steps=300, hyperparameters={"learning_starts": 50}))
    assert model.num_timesteps == 300
    assert evaluate(model, ecfg, episodes=2, seed=0)["n_episodes"] == 2


def test_evaluation_numbers_do_not_depend_on_the_workers():
    from irl_gym.sb3 import evaluate_agent_spec

    cfg = {"id": "CartPole-v1", "kwargs": {}}
    one = evaluate_agent_spec("random", cfg, episodes=4, seed=7, workers=1)
    two = evaluate_agent_spec("random", cfg, episodes=4, seed=7, workers=2)
    assert one["env_return"]["per_episode"] == two["env_return"]["per_episode"]
    assert one["seeds"] == [7, 8, 9, 10] and len(set(one["env_return"]["per_episode"])) > 1  # the episodes differ


def test_shipped_experts_solve_their_envs():
    from irl_gym.envs import experts
    from irl_gym.sb3 import evaluate

    assert evaluate(experts.cartpole, {"id": "CartPole-v1", "kwargs": {}}, episodes=3, seed=1000)["env_return"]["mean"] == 500
    assert evaluate(experts.mountaincar, {"id": "MountainCar-v0", "kwargs": {}}, episodes=3, seed=1000)["env_return"]["mean"] > -150
    assert evaluate(experts.pendulum, {"id": "Pendulum-v1", "kwargs": {}}, episodes=3, seed=1000)["env_return"]["mean"] > -300
    if importlib.util.find_spec("Box2D") is not None:  # an optional dependency (the test extra has it)
        ll = evaluate(experts.lunarlander, {"id": "LunarLander-v3", "kwargs": {}}, episodes=3, seed=1000)["env_return"]["mean"]
        assert ll > 100  # landed (random actions: about -200)
    fl = {"id": "FrozenLake-v1", "kwargs": {"map_name": "8x8", "is_slippery": True}}
    assert evaluate(experts.frozenlake_8x8, fl, episodes=60, seed=1000)["env_return"]["mean"] > 0.4  # random: about 0
