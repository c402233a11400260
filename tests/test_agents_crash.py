"""Crash valuation by tolerated risk, and DQfD-style replay-buffer prefill with relabelled demonstrations."""

import gymnasium as gym
import numpy as np
import pytest

from irl_gym.highway.agents import read_agent
from irl_gym.highway.crash import CRASH_RULE, crash_reward_for_risk, crash_risk_of, huber_reward_scale
from irl_gym.highway.training import TrainConfig, demo_transitions, plan_transitions, prefill_replay_buffer, train_agent
from irl_gym.highway.features import HighwayFeatures
from irl_gym.rewards import LinearReward

TINY = {"duration": 6, "vehicles_count": 6}


def test_crash_reward_for_risk_rule():
    steps = np.array([-1.0, 0.5, 2.0])  # lo -1, hi 2, spread 3
    assert crash_reward_for_risk(steps, 0.5) == pytest.approx(-1.0 - 3.0)
    assert crash_reward_for_risk(steps, 0.1) == pytest.approx(-1.0 - 3.0 * 9)
    assert crash_reward_for_risk(steps, 0.25) == pytest.approx(-1.0 - 3.0 * 3)
    for bad in (0.0, 1.0, -0.2, 1.5):
        with pytest.raises(ValueError, match="crash_risk"):
            crash_reward_for_risk(steps, bad)
    with pytest.raises(ValueError):
        crash_reward_for_risk([], 0.1)


@pytest.mark.parametrize("q", [0.9, 0.5, 0.25, 0.12, 0.01])
def test_crash_risk_of_inverts_the_rule(q):
    steps = np.array([-1.2, -0.6, -0.2])
    assert crash_risk_of(crash_reward_for_risk(steps, q), steps) == pytest.approx(q)
    assert crash_risk_of(-0.5, steps) == 1.0  # a crash worth more than the worst feasible step: any risk pays


@pytest.mark.parametrize("q", [0.5, 0.2, 0.05])
def test_crash_risk_makes_gambles_at_or_above_q_not_worth_it(q):
    """Over any horizon and discount: safe driving at lo beats a gamble that earns hi but crashes with
    probability q' (the crash and the steps after it worth c each) exactly when q' > q."""
    lo, hi = -0.7, 1.9
    c = crash_reward_for_risk([lo, hi], q)
    for gamma, n in ((0.8, 30), (0.99, 200)):
        F = (1 - gamma ** n) / (1 - gamma)
        safe = lo * F
        gamble = lambda qq: (1 - qq) * hi * F + qq * c * F  # noqa: E731
        assert gamble(q * 1.05) < safe < gamble(q * 0.95)
        assert gamble(q) == pytest.approx(safe)


@pytest.fixture(scope="module")
def tiny_demos():
    from irl_gym import demos
    from irl_gym.highway.metrics import rollout_episodes
    from irl_gym.highway.env import make_highway_env
    from irl_gym.highway.experts import StyleExpert

    env = make_highway_env(TINY)
    eps = rollout_episodes(env, StyleExpert("tailgating", seed=0), [3, 4, 5], features=HighwayFeatures())
    env.close()
    return demos.Demonstrations(tuple(eps), env.observation_space, env.action_space)


def _reward():
    names = HighwayFeatures.names
    w = np.zeros(len(names))
    w[names.index("speed")] = 1.0
    w[names.index("front_closeness")] = -2.0
    r = LinearReward(w, names, HighwayFeatures().config())
    r.crash_reward = -4.0
    return r


def test_demo_transitions_relabel_with_the_learned_reward(tiny_demos):
    r = _reward()
    tr = demo_transitions(tiny_demos, r, TINY, gamma=0.8, horizon=6, terminal="infeasible")
    n = sum(len(ep) for ep in tiny_demos)
    assert len(tr["rewards"]) == n and tr["obs"].shape == (n, 5, 5) and tr["next_obs"].shape == (n, 5, 5)
    np.testing.assert_allclose(tr["obs"], np.concatenate([ep.observations[:-1] for ep in tiny_demos]), atol=1e-6)
    np.testing.assert_allclose(tr["next_obs"], np.concatenate([ep.observations[1:] for ep in tiny_demos]), atol=1e-6)
    np.testing.assert_array_equal(tr["actions"], np.concatenate([ep.actions for ep in tiny_demos]))
    # the learned reward of the recorded features, step by step (the demos do not crash)
    assert not any(ep.terminated for ep in tiny_demos)
    np.testing.assert_allclose(tr["rewards"], np.concatenate([r(ep.features) for ep in tiny_demos]), rtol=1e-9)
    ends = np.cumsum([len(ep) for ep in tiny_demos]) - 1
    assert tr["dones"].sum() == len(tiny_demos) and tr["dones"][ends].all()
    np.testing.assert_array_equal(tr["timeouts"], tr["dones"])  # time-limit ends: bootstrapped, not terminal
    with pytest.raises(ValueError, match="env config"):
        demo_transitions(tiny_demos, r, {"duration": 6, "vehicles_count": 12}, gamma=0.8, horizon=6, terminal="infeasible")
    behind = {**TINY, "observation": {"see_behind": True, "vehicles_count": 7}}  # demos recorded with 5 rows
    with pytest.raises(ValueError, match=r"observations of shape \(5, 5\), the training env's are \(7, 5\)"):
        demo_transitions(tiny_demos, r, behind, gamma=0.8, horizon=6, terminal="infeasible")


def test_prefill_replay_buffer_holds_the_transitions(tiny_demos):
    from stable_baselines3 import DQN
    from stable_baselines3.common.vec_env import DummyVecEnv

    from irl_gym.highway.env import make_highway_env

    tr = demo_transitions(tiny_demos, _reward(), TINY, gamma=0.8, horizon=6, terminal="infeasible")
    venv = DummyVecEnv([lambda: make_highway_env(TINY)] * 2)
    model = DQN("MlpPolicy", venv, buffer_size=100, learning_starts=0, policy_kwargs=dict(net_arch=[8]), device="cpu")
    n = prefill_replay_buffer(model, tr)
    assert n == (len(tr["rewards"]) // 2) * 2
    buf = model.replay_buffer
    assert buf.size() == n // 2  # rows of n_envs transitions
    np.testing.assert_allclose(buf.observations[: n // 2].reshape(n, 5, 5), tr["obs"][:n], atol=1e-6)
    np.testing.assert_allclose(buf.rewards[: n // 2].ravel(), tr["rewards"][:n], rtol=1e-6)
    np.testing.assert_array_equal(buf.actions[: n // 2].ravel(), tr["actions"][:n])
    np.testing.assert_array_equal(buf.timeouts[: n // 2].ravel(), tr["timeouts"][:n])
    venv.close()


def test_train_with_demos_and_crash_risk(tmp_path, tiny_demos):
    r = _reward()
    path = r.save(tmp_path / "r.npz")
    out = train_agent(path, tmp_path / "a", TrainConfig(steps=60, n_envs=1, env_config=TINY, eval_every=0, checkpoint_every=0,
                                                        net_arch=(16,), demos=tiny_demos, crash_risk=0.1), progress=False)
    meta = read_agent(out)
    tr_rewards = demo_transitions(tiny_demos, r, TINY, gamma=0.8, horizon=6, terminal="plain")["rewards"]
    assert meta["demo_transitions"] == len(tr_rewards) and meta["terminal"] == "infeasible"
    lo, hi = tr_rewards.min(), tr_rewards.max()
    assert meta["crash_reward"] == pytest.approx(lo - 9 * (hi - lo))  # the rule over the demos, not capped at -4
    assert meta["crash_reward_learned"] == -4.0 and meta["crash_rule"] == CRASH_RULE
    assert meta["crash_risk_learned"] == pytest.approx(crash_risk_of(-4.0, tr_rewards))
    assert meta["crash_reward"] != pytest.approx(-4.0)
    with pytest.raises(ValueError, match="needs demos"):
        train_agent(path, tmp_path / "b", TrainConfig(steps=10, env_config=TINY, crash_risk=0.1), progress=False)
    with pytest.raises(ValueError, match="dqn"):
        train_agent(path, tmp_path / "c", TrainConfig(algo="ppo", steps=10, env_config=TINY, demos=tiny_demos), progress=False)


def test_plan_transitions_are_the_planners_drives():
    """The teacher's rows are the planner's plans, replayed: its actions, the learned reward of the planned
    trajectory's features step by step, and one episode after another (each step's next observation the next
    step's observation, a time-limit end at the horizon)."""
    from irl_gym.highway.env import make_highway_env
    from irl_gym.highway.metrics import rollout_episodes
    from irl_gym.highway.planner_eval import OpenLoop, plan_actions

    r = _reward()
    seeds = [3, 4]
    tr = plan_transitions(r, TINY, seeds, gamma=0.8, horizon=6, terminal="infeasible", beam=2, reserve=1)
    plans = plan_actions(r, seeds, env_config=TINY, horizon=6, beam=2, reserve=1, crash="infeasible")
    np.testing.assert_array_equal(tr["actions"], np.concatenate(plans))
    env = make_highway_env(TINY)
    eps = [rollout_episodes(env, OpenLoop(a), [s], max_steps=6, features=HighwayFeatures())[0] for s, a in zip(seeds, plans)]
    env.close()
    assert not any(ep.terminated for ep in eps)
    np.testing.assert_allclose(tr["rewards"], np.concatenate([r(ep.features) for ep in eps]), rtol=1e-9)
    assert tr["obs"].shape == (12, 5, 5)
    np.testing.assert_allclose(tr["next_obs"][:5], tr["obs"][1:6], atol=1e-6)
    assert not np.allclose(tr["next_obs"][5], tr["obs"][6])  # a new episode starts at row 6
    np.testing.assert_array_equal(np.flatnonzero(tr["dones"]), [5, 11])
    np.testing.assert_array_equal(tr["timeouts"], tr["dones"])
    # the plans are what the reward pays for: every planned drive beats driving on at the set speed (IDLE)
    env = make_highway_env(TINY)
    idle = [rollout_episodes(env, OpenLoop([1] * 6), [s], max_steps=6, features=HighwayFeatures())[0] for s in seeds]
    env.close()
    for ep, base in zip(eps, idle):
        assert r(ep.features).sum() > r(base.features).sum()


def test_train_with_a_teacher(tmp_path):
    r = _reward()
    path = r.save(tmp_path / "r.npz")
    cfg = dict(steps=20, env_config=TINY, eval_every=0, checkpoint_every=0, net_arch=(8,), teacher_episodes=2,
               teacher_beam=2, teacher_reserve=1, cache_dir=str(tmp_path / "cache"))
    meta = read_agent(train_agent(path, tmp_path / "a", TrainConfig(**cfg), progress=False))
    assert meta["teacher"] == {"episodes": 2, "first_seed": 10_000, "beam": 2, "reserve": 1, "transitions": 12, "crashed": 0}
    assert any((tmp_path / "cache").rglob("*"))  # the plans went to the cache
    with pytest.raises(ValueError, match=r"12 prefilled transitions do not fit the replay buffer \(buffer_size 10\)"):
        train_agent(path, tmp_path / "b", TrainConfig(**cfg, hyperparameters={"buffer_size": 10}), progress=False)
    with pytest.raises(ValueError, match="only algo='dqn'"):
        train_agent(path, tmp_path / "c", TrainConfig(**cfg | {"algo": "ppo"}), progress=False)
    with pytest.raises(ValueError, match="teacher_beam ≥ 1"):
        train_agent(path, tmp_path / "d", TrainConfig(**cfg | {"teacher_beam": 0}), progress=False)


def test_train_with_a_kept_teacher_and_its_margin(tmp_path):
    """teacher_share / teacher_margin reach the agent: its buffer keeps the teacher's rows, its margin is in the units
    of the rewards it is trained on (the reward scale applied). The imitation itself: tests/test_replay.py."""
    from stable_baselines3 import DQN

    path = _reward().save(tmp_path / "r.npz")
    cfg = dict(steps=40, env_config=TINY, eval_every=0, checkpoint_every=0, net_arch=(8,), teacher_episodes=2,
               teacher_beam=2, teacher_reserve=1, cache_dir=str(tmp_path / "cache"), teacher_share=0.5, teacher_margin=0.3,
               hyperparameters={"learning_starts": 0}, reward_scale=2.0)
    meta = read_agent(train_agent(path, tmp_path / "a", TrainConfig(**cfg), progress=False))
    assert meta["kept_prefill"] == {"rows": 12, "share": 0.5, "margin": 0.3}
    model = DQN.load(tmp_path / "a" / "model.zip", device="cpu")
    assert model.margin == pytest.approx(0.6) and model.replay_buffer_kwargs == {"share": 0.5}
    assert "kept_prefill" not in read_agent(train_agent(path, tmp_path / "p", TrainConfig(**cfg | {"teacher_share": 0.0,
                                                                                                  "teacher_margin": 0.0}),
                                                        progress=False))
    with pytest.raises(ValueError, match="need algo='dqn' and teacher_episodes or demos"):
        train_agent(path, tmp_path / "b", TrainConfig(**cfg | {"teacher_episodes": 0}), progress=False)
    with pytest.raises(ValueError, match="leave replay_buffer_class"):
        train_agent(path, tmp_path / "c", TrainConfig(**cfg | {"hyperparameters": {"n_steps": 3}}), progress=False)
    with pytest.raises(ValueError, match=r"teacher_share must be in \[0, 1\)"):
        train_agent(path, tmp_path / "d", TrainConfig(**cfg | {"teacher_share": 1.0}), progress=False)
    with pytest.raises(ValueError, match="teacher_pretrain must be an int"):
        train_agent(path, tmp_path / "e", TrainConfig(**cfg | {"teacher_pretrain": -1}), progress=False)
    pre = TrainConfig(**cfg | {"teacher_share": 0.0, "teacher_margin": 0.0, "teacher_pretrain": 7})  # pretraining alone keeps
    assert read_agent(train_agent(path, tmp_path / "f", pre, progress=False))["kept_prefill"] == {
        "rows": 12, "share": 0.0, "margin": 0.0, "pretrain": 7}


def test_teacher_margin_from_the_demos_reward_spread(tmp_path, tiny_demos):
    """teacher_margin_spread sets the margin to that fraction of the demos' per-step learned-reward spread (before any
    crash value), or of the teacher's own uncrashed transitions without demos; the agent's margin is that, scaled."""
    from stable_baselines3 import DQN

    path = _reward().save(tmp_path / "r.npz")
    cfg = dict(steps=30, env_config=TINY, eval_every=0, checkpoint_every=0, net_arch=(8,), teacher_episodes=2,
               teacher_beam=2, teacher_reserve=1, cache_dir=str(tmp_path / "cache"), teacher_margin_spread=0.25,
               hyperparameters={"learning_starts": 0}, reward_scale=2.0)
    r = demo_transitions(tiny_demos, _reward(), TINY, gamma=0.8, horizon=6, terminal="plain")["rewards"]
    assert r.max() - r.min() > 0.1  # a spread to take a fraction of
    meta = read_agent(train_agent(path, tmp_path / "a", TrainConfig(**cfg, demos=tiny_demos, demo_prefill=False,
                                                                    crash_risk=0.2), progress=False))
    assert meta["kept_prefill"]["margin"] == pytest.approx(0.25 * (r.max() - r.min()))
    assert meta["kept_prefill"]["margin_spread"] == 0.25
    assert DQN.load(tmp_path / "a" / "model.zip", device="cpu").margin == pytest.approx(0.5 * (r.max() - r.min()))
    teach = plan_transitions(_reward(), TINY, range(10_000, 10_002), gamma=0.8, horizon=6, terminal="infeasible", beam=2,
                             reserve=1, cache_dir=str(tmp_path / "cache"))
    t = teach["rewards"][~(teach["dones"] & ~teach["timeouts"])]
    own = read_agent(train_agent(path, tmp_path / "b", TrainConfig(**cfg), progress=False))["kept_prefill"]
    assert own["margin"] == pytest.approx(0.25 * (t.max() - t.min()))
    assert own["margin"] != pytest.approx(meta["kept_prefill"]["margin"])  # the teacher's rewards are not the demos'
    with pytest.raises(ValueError, match="teacher_margin or teacher_margin_spread"):
        train_agent(path, tmp_path / "c", TrainConfig(**cfg | {"teacher_margin": 0.1}), progress=False)
    with pytest.raises(ValueError, match="teacher_margin or teacher_margin_spread"):
        train_agent(path, tmp_path / "d", TrainConfig(**cfg | {"teacher_margin_spread": -0.1}), progress=False)
    with pytest.raises(ValueError, match="need algo='dqn' and teacher_episodes or demos"):
        train_agent(path, tmp_path / "e", TrainConfig(**cfg | {"teacher_episodes": 0}), progress=False)


def _expected_huber_minimiser(targets, probs):
    """argmin_Q E[huber(Q - target)] (delta 1), by a fine grid search."""
    import torch

    t = torch.tensor(targets, dtype=torch.float64)
    p = torch.tensor(probs, dtype=torch.float64)
    lo, hi = float(t.min()), float(t.max())
    grid = torch.linspace(lo, hi, 200_001, dtype=torch.float64)
    loss = (torch.nn.functional.smooth_l1_loss(grid[:, None].expand(-1, len(t)), t.expand(len(grid), -1), reduction="none") * p).sum(1)
    return float(grid[loss.argmin()])


def test_huber_scale_makes_dqns_fixed_point_the_expected_value():
    """With the crash a rare, large TD target, SB3 DQN's Huber loss fits (nearly) the median, not the mean:
    the crash risk lowers Q by < 1 whatever it costs. Scaled by huber_reward_scale, the fit is the mean."""
    r = _reward()
    r.crash_reward = -7.7
    gamma = 0.8
    kappa = huber_reward_scale(r, "infeasible", gamma)
    assert kappa == pytest.approx(1.0 * (1 - gamma) / (2 * 7.7))
    drive_on, crash = 0.9 / (1 - gamma), -7.7 / (1 - gamma)  # values of driving on and of crashing now
    for p in (0.05, 0.2, 0.4):
        mean = (1 - p) * drive_on + p * crash
        raw = _expected_huber_minimiser([drive_on, crash], [1 - p, p])
        assert raw == pytest.approx(drive_on - p / (1 - p), abs=1e-3)  # the crash's size does not matter
        assert abs(raw - mean) > 1.0
        scaled = _expected_huber_minimiser([kappa * drive_on, kappa * crash], [1 - p, p]) / kappa
        assert scaled == pytest.approx(mean, abs=1e-2)
    # step rewards larger than the crash value bound the scale instead
    assert huber_reward_scale(r, "infeasible", gamma, step_rewards=[-20.0, 3.0]) == pytest.approx(0.2 / 40)
    with pytest.raises(ValueError, match="huber"):
        huber_reward_scale(_reward_no_crash(), "absorbing", gamma)


def _reward_no_crash():
    r = _reward()
    r.crash_reward = None
    return r


def test_learned_reward_scale_multiplies_the_agents_reward_and_crash_value():
    from irl_gym.highway.env import make_highway_env
    from wrappers import LearnedReward

    r = _reward()
    out = {}
    for scale in (1.0, 0.25):
        env = LearnedReward(make_highway_env(TINY), r, terminal="infeasible", gamma=0.8, horizon=6, scale=scale)
        env.reset(seed=7)
        rows = []
        for _ in range(6):
            _, rew, te, tr, info = env.step(3)  # FASTER: runs into traffic in some seeds
            rows.append((rew, info["learned_reward"], te))
            if te or tr:
                break
        out[scale] = rows
    for (r1, l1, te1), (r2, l2, te2) in zip(out[1.0], out[0.25]):
        assert r2 == pytest.approx(0.25 * r1) and l2 == pytest.approx(l1) and te1 == te2
    with pytest.raises(ValueError, match="scale"):
        LearnedReward(make_highway_env(TINY), r, scale=0.0)


def test_train_with_huber_reward_scale(tmp_path):
    path = _reward().save(tmp_path / "r.npz")
    out = train_agent(path, tmp_path / "a", TrainConfig(steps=40, n_envs=1, env_config=TINY, eval_every=0, checkpoint_every=0,
                                                        net_arch=(16,), reward_scale="huber"), progress=False)
    assert read_agent(out)["reward_scale"] == pytest.approx(huber_reward_scale(_reward(), "infeasible", 0.8))
    with pytest.raises(ValueError, match="DQN"):
        train_agent(path, tmp_path / "b", TrainConfig(algo="ppo", steps=10, env_config=TINY, reward_scale="huber"), progress=False)
    with pytest.raises(ValueError, match="positive"):
        train_agent(path, tmp_path / "c", TrainConfig(steps=10, env_config=TINY, reward_scale=-1.0), progress=False)


def test_cli_train_reward_scale(tmp_path):
    from typer.testing import CliRunner

    from irl_gym.cli import app

    import json

    path = _reward().save(tmp_path / "r.npz")
    runner = CliRunner()
    args = ["train", str(path), "--steps", "30", "--env-config", json.dumps(TINY), "--eval-every", "0"]
    res = runner.invoke(app, args + ["--out", str(tmp_path / "a"), "--reward-scale", "huber"])
    assert res.exit_code == 0, res.output
    assert read_agent(tmp_path / "a")["reward_scale"] == pytest.approx(huber_reward_scale(_reward(), "infeasible", 0.8))
    res = runner.invoke(app, args + ["--out", str(tmp_path / "b"), "--reward-scale", "0.5"])
    assert res.exit_code == 0, res.output
    assert read_agent(tmp_path / "b")["reward_scale"] == 0.5
    res = runner.invoke(app, args + ["--out", str(tmp_path / "c"), "--reward-scale", "big"])
    assert res.exit_code != 0


def test_hyperparameters_override_the_sb3_defaults(tmp_path):
    from irl_gym.highway.training import DQN_DEFAULTS, sb3_hyperparameters

    assert sb3_hyperparameters("dqn") == DQN_DEFAULTS
    h = sb3_hyperparameters("dqn", {"gamma": 0.95, "exploration_fraction": 0.3})
    assert h["gamma"] == 0.95 and h["exploration_fraction"] == 0.3 and h["batch_size"] == DQN_DEFAULTS["batch_size"]
    with pytest.raises(ValueError, match="'gama'"):
        sb3_hyperparameters("dqn", {"gama": 0.9})
    with pytest.raises(ValueError, match="gamma"):
        sb3_hyperparameters("ppo", {"gamma": 1.5})
    path = _reward().save(tmp_path / "r.npz")
    out = train_agent(path, tmp_path / "a", TrainConfig(steps=40, n_envs=1, env_config=TINY, eval_every=0, checkpoint_every=0,
                                                        net_arch=(16,), reward_scale="huber", hyperparameters={"gamma": 0.95}),
                      progress=False)
    meta = read_agent(out)
    assert meta["hyperparameters"]["gamma"] == 0.95
    # the discount reaches the Huber scale too: kappa = (1 - gamma) / (2 m)
    assert meta["reward_scale"] == pytest.approx(huber_reward_scale(_reward(), "infeasible", 0.95))
    from stable_baselines3 import DQN

    assert DQN.load(out / "model.zip", device="cpu").gamma == 0.95


def test_cli_train_hyperparameters(tmp_path):
    from typer.testing import CliRunner

    from irl_gym.cli import app

    import json

    path = _reward().save(tmp_path / "r.npz")
    args = ["train", str(path), "--steps", "30", "--env-config", json.dumps(TINY), "--eval-every", "0"]
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "a"), "--hyperparameters", '{"gamma": 0.9}'])
    assert res.exit_code == 0, res.output
    assert read_agent(tmp_path / "a")["hyperparameters"]["gamma"] == 0.9
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "b"), "--hyperparameters", "[0.9]"])
    assert res.exit_code != 0


def test_cli_train_teacher(tmp_path):
    import json

    from typer.testing import CliRunner

    from irl_gym.cli import app

    path = _reward().save(tmp_path / "r.npz")
    args = ["train", str(path), "--steps", "20", "--env-config", json.dumps(TINY), "--eval-every", "0", "--teacher-episodes", "1",
            "--teacher-beam", "2", "--teacher-reserve", "1", "--teacher-seed", "7"]
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    assert read_agent(tmp_path / "a")["teacher"] == {"episodes": 1, "first_seed": 7, "beam": 2, "reserve": 1, "transitions": 6,
                                                     "crashed": 0}
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "b"), "--algo", "ppo"])
    assert res.exit_code == 2 and "--teacher-episodes" in res.output and not (tmp_path / "b").exists()
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "c"), "--teacher-share", "0.5", "--teacher-margin", "0.1"])
    assert res.exit_code == 0, res.output
    assert read_agent(tmp_path / "c")["kept_prefill"] == {"rows": 6, "share": 0.5, "margin": 0.1}
    res = CliRunner().invoke(app, args[:-8] + ["--out", str(tmp_path / "d"), "--teacher-share", "0.5"])
    assert res.exit_code == 2 and "--teacher-share" in res.output and not (tmp_path / "d").exists()
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "e"), "--teacher-margin", "0.1", "--teacher-pretrain", "5"])
    assert res.exit_code == 0, res.output
    assert read_agent(tmp_path / "e")["kept_prefill"] == {"rows": 6, "share": 0.0, "margin": 0.1, "pretrain": 5}
    res = CliRunner().invoke(app, args[:-8] + ["--out", str(tmp_path / "g"), "--teacher-pretrain", "5"])
    assert res.exit_code == 2 and "--teacher-pretrain" in res.output and not (tmp_path / "g").exists()
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "h"), "--teacher-margin-spread", "0.5"])
    assert res.exit_code == 0, res.output
    assert read_agent(tmp_path / "h")["kept_prefill"]["margin_spread"] == 0.5
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "i"), "--teacher-margin", "0.1", "--teacher-margin-spread", "0.5"])
    assert res.exit_code == 2 and "--teacher-margin-spread" in res.output and not (tmp_path / "i").exists()
    res = CliRunner().invoke(app, args[:-8] + ["--out", str(tmp_path / "j"), "--teacher-margin-spread", "0.5"])
    assert res.exit_code == 2 and "--teacher-margin-spread" in res.output and not (tmp_path / "j").exists()
