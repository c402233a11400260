"""CIOC on highway-env: exact ego kinematics, continuous demos, smooth features, fit, LearnedReward."""

import json

import numpy as np
import pytest
import torch

from irl_gym.cioc.dynamics import rollout
from irl_gym.highway.cioc.dynamics import HighwayKinematics, ego_state, make_continuous_env
from irl_gym.highway.cioc.demos import demo_kinematics, record_scene, scene_windows, trajectory_episode
from irl_gym.highway.cioc.features import FEATURE_NAMES, SmoothHighwayFeatures, scene_features, smooth_features
from irl_gym.highway.cioc.fit import fit_highway, style_windows
from irl_gym.cioc.result import CIOCResult


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _drive(env, actions):
    """Step ``env`` with ``actions`` until the episode ends or a crash; ego states after each step."""
    states, used = [], []
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if env.unwrapped.vehicle.crashed:
            break
        states.append(ego_state(env.unwrapped.vehicle))
        used.append(a)
        if term or trunc:
            break
    return np.array(states), np.array(used)


def test_kinematics_reproduce_continuous_action_episode_with_clipping_and_speed_limit():
    env = make_continuous_env({"vehicles_count": 3, "duration": 40})
    env.reset(seed=3)
    model = HighwayKinematics.from_env(env)
    assert (model.dt, model.substeps, model.clip) == (0.2, 5, True)
    x0 = ego_state(env.unwrapped.vehicle)
    rng = np.random.default_rng(0)
    # Full throttle past [-1, 1] drives the speed beyond MAX_SPEED (clip_actions), then random actions.
    actions = [np.array([1.5, rng.uniform(-0.04, 0.04)]) for _ in range(12)]
    actions += [np.array([rng.uniform(-1.3, 1.3), rng.uniform(-0.05, 0.05)]) for _ in range(28)]
    states, used = _drive(env, actions)
    env.close()
    assert len(states) >= 30 and states[:, 3].max() > model.max_speed  # the speed-limit branch ran
    predicted = rollout(model, torch.tensor(x0), torch.tensor(used)).numpy()
    assert np.abs(predicted - states).max() < 1e-6


def test_kinematics_follow_env_config_ranges_and_frequency():
    config = {"vehicles_count": 3, "duration": 5, "policy_frequency": 5,
              "action": {"acceleration_range": [-3.0, 2.0], "steering_range": [-0.3, 0.3], "clip": False}}
    env = make_continuous_env(config)
    env.reset(seed=1)
    model = HighwayKinematics.from_env(env)
    assert (model.substeps, model.acceleration_range, model.steering_range, model.clip) == (1, (-3.0, 2.0), (-0.3, 0.3), False)
    x0 = ego_state(env.unwrapped.vehicle)
    rng = np.random.default_rng(1)
    states, used = _drive(env, [rng.uniform(-1.2, 1.2, size=2) * [1.0, 0.1] for _ in range(25)])
    env.close()
    assert np.abs(rollout(model, torch.tensor(x0), torch.tensor(used)).numpy() - states).max() < 1e-6


def test_kinematics_reject_bad_parameters():
    with pytest.raises(ValueError, match="dt"):
        HighwayKinematics(dt=0.0)
    with pytest.raises(ValueError, match="substeps"):
        HighwayKinematics(substeps=0)
    with pytest.raises(ValueError, match="steering_range"):
        HighwayKinematics(steering_range=(0.5, -0.5))
    with pytest.raises(ValueError, match="ContinuousAction"):
        make_continuous_env({"action": {"type": "DiscreteMetaAction"}})


def test_recorded_expert_substeps_are_reproduced_by_the_demo_model():
    scene = record_scene("aggressive", seed=0, max_steps=12)
    assert scene.actions.shape == (60, 2) and scene.others.shape[:2] == (61, 20) and not scene.crashed
    assert np.abs(scene.actions[:, 1]).max() > 0  # it steered (changed lane) in these 12 s
    predicted = rollout(demo_kinematics(), torch.tensor(scene.ego[0]), torch.tensor(scene.actions)).numpy()
    assert np.abs(predicted - scene.ego[1:]).max() < 1e-6
    windows = scene_windows(scene, horizon=25)
    assert len(windows) == 2 and windows[1][0].actions.shape == (25, 2) and windows[1][1].shape == (25, 20, 3)
    torch.testing.assert_close(windows[1][0].x0, torch.tensor(scene.ego[25]))


def test_smooth_features_have_the_documented_shape_values_and_derivatives():
    X = torch.tensor([[0.0, 4.0, 0.0, 20.0], [0.0, 2.0, 0.0, 20.0]], dtype=torch.float64, requires_grad=True)
    U = torch.zeros(2, 2, dtype=torch.float64)
    others = torch.tensor([[[10.0, 4.0, 20.0], [-30.0, 8.0, 20.0]]] * 2, dtype=torch.float64)
    phi = smooth_features(X, U, others)
    named = dict(zip(FEATURE_NAMES, phi[0].detach().tolist()))
    assert phi.shape == (2, len(FEATURE_NAMES))
    assert abs(float(named["neg_lane_offset"])) < 1e-12 and float(phi[1, FEATURE_NAMES.index("neg_lane_offset")].detach()) == pytest.approx(-1.0)
    assert float(named["front_close"]) > 0.8 * np.exp(-0.5 * 0.25) and float(named["rear_close"]) < 0.02
    assert float(named["speed"]) == pytest.approx(0.5)
    grad = torch.autograd.grad(phi.sum(), X, create_graph=True)[0]
    hess = torch.autograd.grad(grad.sum(), X)[0]
    assert torch.isfinite(grad).all() and torch.isfinite(hess).all()


def test_env_feature_map_matches_torch_features_on_the_live_state():
    env = make_continuous_env({"vehicles_count": 5, "duration": 5})
    env.reset(seed=2)
    fmap = SmoothHighwayFeatures()
    env.step(np.array([0.4, 0.02]))
    u = env.unwrapped
    phi = fmap(None, None, None, env)
    X = torch.tensor(ego_state(u.vehicle)).unsqueeze(0)
    U = torch.tensor([[0.4, 0.02]], dtype=torch.float64)
    O = torch.tensor([[v.position[0], v.position[1], v.speed * np.cos(v.heading)] for v in u.road.vehicles if v is not u.vehicle]).unsqueeze(0)
    np.testing.assert_allclose(phi, smooth_features(X, U, O)[0].numpy(), atol=1e-12)
    env.close()


def test_trajectory_episode_measures_headway_lane_changes_and_crash():
    T = 10
    states = np.stack([np.arange(T) * 4.0, np.r_[np.zeros(5), np.full(5, 4.0)], np.zeros(T), np.full(T, 20.0)], -1)
    ahead = np.stack([np.arange(T) * 4.0 + 15.0, np.zeros(T), np.full(T, 20.0)], -1)[:, None]
    ep = trajectory_episode(states, ahead, dt=0.2)
    col = dict(zip(ep.measurement_names, ep.measurements.T))
    assert not ep.terminated and col["lane_change"].sum() == 1
    np.testing.assert_allclose(col["front_headway_s"][:5], 10.0 / 20.0)
    crash = trajectory_episode(states, np.stack([states[:, 0] + 3.0, states[:, 1], states[:, 3]], -1)[:, None], dt=0.2)
    assert crash.terminated and len(crash.measurements) == 1


def test_learned_reward_plugs_into_LearnedReward_on_a_continuous_env():
    from irl_gym.highway.cioc.fit import to_linear_reward
    from wrappers import LearnedReward

    weights = np.linspace(-1.0, 1.0, len(FEATURE_NAMES))
    reward = to_linear_reward(CIOCResult(weights=weights, feature_names=FEATURE_NAMES, loglik=0.0, converged=True))
    env = LearnedReward(make_continuous_env({"vehicles_count": 5, "duration": 5}), reward, features=SmoothHighwayFeatures())
    env.reset(seed=0)
    _, r, *_, info = env.step(env.action_space.sample())
    assert r == pytest.approx(float(info["features"] @ weights)) and info["features"].shape == (len(FEATURE_NAMES),)
    env.close()


def test_fit_highway_learns_that_evasive_keeps_away_from_the_car_ahead_more_than_tailgating():
    from irl_gym.highway.cioc.fit import fit_highway, style_windows

    fits = {s: fit_highway(style_windows(s, [0], horizon=25)) for s in ("tailgating", "evasive")}
    assert all(f.converged and f.rho == 0.0 for f in fits.values())
    front = {s: float(f.weights[FEATURE_NAMES.index("front_close")]) for s, f in fits.items()}
    assert front["evasive"] < -1.0 and front["evasive"] < front["tailgating"] - 1.0


@pytest.mark.slow
def test_reoptimised_learned_rewards_reproduce_each_style_from_held_out_starts():
    """Issue 7 item 4: nearest expert 3/3 by style_metrics (about 3 min on one thread)."""
    from irl_gym.highway.cioc.evaluate import evaluate_styles

    out = evaluate_styles(train_seeds=(0, 1, 2, 3), test_seeds=(10, 11))
    assert {s: out["nearest"][s][0] for s in out["nearest"]} == {s: s for s in out["nearest"]}


@pytest.mark.slow
def test_reoptimised_gp_rewards_reproduce_all_styles_from_held_out_starts():
    """The GP reward under the same protocol (about 5 min on one thread): 3/3 styles.

    Its capacity (kernel scale β) is chosen per style by leave-one-train-seed-out likelihood; with β
    learned instead, aggressive was not reproduced (README, "Continuous IOC"). The selection never
    sees the test seeds, and every fit starts at (so cannot lose to) the linear reward in training.
    """
    from irl_gym.highway.cioc.evaluate import evaluate_styles

    out = evaluate_styles(train_seeds=(0, 1, 2, 3), test_seeds=(10, 11), reward="gp")
    assert {s: out["nearest"][s][0] for s in out["nearest"]} == {s: s for s in out["nearest"]}
    for f in out["fits"].values():
        assert f.extra["loglik_sum"] >= f.extra["linear_loglik"]
        table = f.extra["capacity_selection"]
        assert sum(r["selected"] for r in table) == 1 and all(r["val_windows"] == 24 for r in table)


def test_learn_cioc_writes_a_reward_that_sb3_trains_on(tmp_path):
    from stable_baselines3 import SAC

    from irl_gym.highway.cioc.learn import learn_cioc, record_cioc_demos
    from irl_gym.rewards import load_reward
    from wrappers import LearnedReward

    record_cioc_demos("tailgating", [0], tmp_path, max_steps=10)
    with pytest.raises(ValueError, match="reward_kind"):
        learn_cioc(tmp_path, "tabular")
    with pytest.raises(ValueError, match="style 'evasive'"):
        learn_cioc(tmp_path, "linear", style="evasive")
    path = learn_cioc(tmp_path, "linear", style="tailgating")
    assert learn_cioc(tmp_path, "linear", out=tmp_path / "again.npz").exists()  # skips the reward file
    reward = load_reward(path)
    assert reward.feature_names == FEATURE_NAMES and path.with_suffix(".cioc.json").exists()
    env = LearnedReward(make_continuous_env({"vehicles_count": 5, "duration": 5}), reward, features=SmoothHighwayFeatures())
    model = SAC("MlpPolicy", env, learning_starts=10, batch_size=16, seed=0, device="cpu")
    model.learn(total_timesteps=20)
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    env.close()


def test_gp_fit_and_its_reward_model_agree_and_round_trip(tmp_path):
    from irl_gym.highway.cioc.fit import style_windows
    from irl_gym.highway.cioc.gp import GPHighwayReward, fit_highway_gp, gp_window_reward
    from irl_gym.rewards import load_reward

    windows = style_windows("tailgating", [0], horizon=25)[:3]
    result = fit_highway_gp(windows, num_inducing=8, max_iter=60, beta=1.0)
    assert result.kind == "gp" and np.isfinite(result.loglik)
    # It starts at the linear optimum (y = 0), so it can only add likelihood; λ stays near the data scale.
    assert result.extra["loglik_sum"] >= result.extra["linear_loglik"] - 1e-6
    data_scale = -torch.log(result.gp.inducing.var(0))
    assert (result.gp.log_lambda - data_scale).abs().max() < 5.0
    demo, others = windows[0]
    X = rollout(demo_kinematics(), demo.x0, demo.actions)
    t = torch.arange(demo.horizon)
    stage = gp_window_reward(result, others)(X, demo.actions, t)[:, 0]
    model = load_reward(GPHighwayReward(result).save(tmp_path / "gp.npz"))
    phi = scene_features(others)(X, demo.actions, t).numpy()
    np.testing.assert_allclose(model(phi), stage.detach().numpy(), rtol=1e-9, atol=1e-9)


def test_sac_trains_on_the_learned_cioc_reward_and_sees_exactly_it(tmp_path):
    """300 SAC steps on LearnedReward(continuous highway, CIOC reward): every reward SB3 stores is the model's."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from irl_gym.highway.cioc.learn import learn_cioc, record_cioc_demos
    from irl_gym.rewards import load_reward
    from wrappers import LearnedReward

    record_cioc_demos("evasive", [0], tmp_path, max_steps=10)
    reward = load_reward(learn_cioc(tmp_path, "linear"))

    class Seen(BaseCallback):
        def __init__(self):
            super().__init__()
            self.pairs = []

        def _on_step(self):
            for r, info in zip(self.locals["rewards"], self.locals["infos"]):
                self.pairs.append((float(r), float(reward(info["features"][None])[0]), float(info["env_reward"])))
            return True

    env = LearnedReward(make_continuous_env({"vehicles_count": 5, "duration": 10}), reward, features=SmoothHighwayFeatures())
    seen = Seen()
    model = SAC("MlpPolicy", env, learning_starts=100, batch_size=32, seed=0, device="cpu")
    model.learn(total_timesteps=300, callback=seen)
    env.close()
    got = np.array(seen.pairs)
    assert len(got) == 300 and model.num_timesteps == 300 and model.replay_buffer.size() == 300
    np.testing.assert_allclose(got[:, 0], got[:, 1], rtol=1e-6, atol=1e-6)  # SB3 trains on the learned reward...
    assert np.abs(got[:, 0] - got[:, 2]).max() > 0.1  # ...not on highway-env's own
    np.testing.assert_allclose(model.replay_buffer.rewards[:300, 0], got[:, 0], rtol=1e-6, atol=1e-5)


def test_cioc_sb3_script_runs_end_to_end_on_a_short_config(tmp_path, capsys):
    import importlib.util
    import json
    import pathlib

    spec = importlib.util.spec_from_file_location("cioc_sb3", pathlib.Path(__file__).parents[1] / "scripts" / "cioc_sb3.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "rows.json"
    rows = script.main(["--style", "tailgating", "--steps", "40", "--demos", "1", "--eval-seeds", "100", "--seed", "3",
                        "--env-config", json.dumps({"duration": 6, "vehicles_count": 8}), "--json", str(out)])
    (row,) = rows
    assert row["style"] == "tailgating" and row["steps"] == 40 and set(row["distances"]) == {"aggressive", "evasive", "tailgating"}
    assert row["nearest"] == min(row["distances"], key=row["distances"].get)
    assert json.loads(out.read_text())[0]["nearest"] == row["nearest"]
    assert "| tailgating |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        script.main(["--steps", "0"])


def test_learn_cioc_names_a_minari_dataset_as_the_wrong_input(tmp_path):
    from irl_gym.highway.cioc.learn import learn_cioc
    from irl_gym.highway.recording import record_style

    out = record_style("tailgating", 1, 0, tmp_path / "minari", env_config={"duration": 3}, progress=False)
    with pytest.raises(ValueError, match="Minari dataset .*irl-gym record --continuous"):
        learn_cioc(out, "linear")


def test_window_loglik_is_the_fits_likelihood_for_linear_and_gp():
    from irl_gym.highway.cioc.fit import fit_highway, style_windows
    from irl_gym.highway.cioc.gp import window_loglik
    from irl_gym.highway.cioc.gp import fit_highway_gp

    windows = style_windows("tailgating", [0], horizon=25)[:3]
    lin = fit_highway(windows, l2=0.0)
    assert float(window_loglik(lin, windows).sum()) == pytest.approx(lin.loglik, rel=1e-9)
    gp = fit_highway_gp(windows, num_inducing=8, max_iter=20, beta=1.0)
    assert float(window_loglik(gp, windows).sum()) == pytest.approx(gp.extra["loglik_sum"], rel=1e-9)


def test_gp_capacity_selection_only_scores_the_fit_windows(monkeypatch):
    """fit_highway_gp(beta="select") validates on folds of its own windows; the table is in the result."""
    import irl_gym.highway.cioc.gp as hf
    from irl_gym.highway.cioc.gp import fit_highway_gp

    windows = style_windows("tailgating", [0], horizon=25)[:4]
    starts = [tuple(d.x0.tolist()) for d, _ in windows]
    scored = []
    real = hf.window_loglik

    def spy(result, ws):
        scored.extend(tuple(d.x0.tolist()) for d, _ in ws)
        return real(result, ws)

    monkeypatch.setattr(hf, "window_loglik", spy)
    result = fit_highway_gp(windows, num_inducing=8, max_iter=20, groups=[0, 0, 1, 1], beta_grid=(0.0, 0.1))
    assert sorted(scored) == sorted(starts * 2)  # every window validated once per capacity, nothing else
    table = result.extra["capacity_selection"]
    assert [r["beta"] for r in table] == [0.0, 0.1] and sum(r["selected"] for r in table) == 1
    assert result.extra["beta_mode"] == "select" and result.extra["beta"] in (0.0, 0.1)
    assert json.loads(json.dumps(result.to_dict()))["extra"]["capacity_selection"] == table
    # β = 0 is exactly the linear reward (y = 0), in the GP result form.
    zero = fit_highway_gp(windows, num_inducing=8, beta=0.0)
    assert torch.equal(zero.gp.values, torch.zeros_like(zero.gp.values))
    assert zero.extra["loglik_sum"] == pytest.approx(float(real(fit_highway(windows, l2=1e-3), windows).sum()), rel=1e-9)
    with pytest.raises(ValueError, match="beta"):
        fit_highway_gp(windows, beta="pick")


def test_evaluate_styles_selects_gp_capacity_on_train_seeds_only(monkeypatch):
    import irl_gym.highway.cioc.gp as hg
    from irl_gym.highway.cioc.evaluate import evaluate_styles

    calls = []

    class Stop(Exception):
        pass

    def spy(windows, l2, groups=None, **kw):
        calls.append((list(windows), list(groups)))
        raise Stop

    monkeypatch.setattr(hg, "fit_highway_gp", spy)
    with pytest.raises(Stop):
        evaluate_styles(train_seeds=(0, 1), test_seeds=(10,), styles=("tailgating",), reward="gp")
    (windows, groups), = calls
    assert set(groups) == {0, 1} and len(groups) == len(windows)
    for seed in (0, 1):
        own = [tuple(d.x0.tolist()) for d, _ in scene_windows(record_scene("tailgating", seed), 25)]
        assert [tuple(d.x0.tolist()) for (d, _), g in zip(windows, groups) if g == seed] == own
