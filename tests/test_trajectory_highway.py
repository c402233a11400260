"""Trajectory-level IRL on real highway-env (tiny config): rollouts, cache, planner, learn."""

import dataclasses

import numpy as np
import pytest

from irl_gym import demos
from irl_gym.highway.features import HighwayFeatures
from irl_gym.highway.recording import record_style
from irl_gym.rewards import load_reward
from irl_gym.trajectory import maxent
from irl_gym.highway.domain import HIGHWAY, proposal_library
from irl_gym.trajectory.learn import LearnConfig, env_config_of, learn
from irl_gym.highway.planner import plan
from irl_gym.trajectory.rollout import cached_rollout, job_key, pad, rollout

TINY = {"vehicles_count": 6, "duration": 6}
FMAP = HighwayFeatures().config()


def _job(controller, seed=0):
    return {"domain": HIGHWAY.name, "env_config": TINY, "seed": seed, "options": None, "controller": controller, "features": FMAP, "horizon": 6}


def test_rollout_deterministic_and_replayable():
    a = rollout(_job({"kind": "expert", "style": "aggressive", "params": None, "noise": 0.2, "seed": 3}))
    b = rollout(_job({"kind": "expert", "style": "aggressive", "params": None, "noise": 0.2, "seed": 3}))
    np.testing.assert_array_equal(a.features, b.features)
    c = rollout(_job({"kind": "actions", "actions": a.actions.tolist()}))
    np.testing.assert_array_equal(a.features, c.features)
    np.testing.assert_array_equal(a.signature, c.signature)
    assert a.features.shape == (6, len(HighwayFeatures.names))


def test_pad_repeats_final_step():
    out = pad([np.array([1.0, 2.0]), np.array([3.0, 4.0])], 4)
    np.testing.assert_array_equal(out, [[1, 2], [3, 4], [3, 4], [3, 4]])
    np.testing.assert_array_equal(pad([np.array([1.0, 2.0])], 3, fill=np.array([0.0, 9.0])), [[1, 2], [0, 9], [0, 9]])


def test_crashed_candidate_is_padded_with_the_stopped_absorbing_state():
    """A crash at speed must not lock in the crash step's speed for the rest of the horizon."""
    names = HighwayFeatures.names
    job = {"domain": HIGHWAY.name, "env_config": {"vehicles_count": 12, "duration": 10, "vehicles_density": 2.5}, "seed": 0, "options": None,
           "controller": {"kind": "random", "seed": 0}, "features": FMAP, "horizon": 10}
    traj = rollout(job)
    n = len(traj.actions)
    assert traj.terminated and n < 10  # dense traffic + random actions crash within a few steps
    crash = traj.features[n - 1]
    assert crash[names.index("collision")] == 1.0 and crash[names.index("speed")] > 0.3
    expected = HighwayFeatures().absorbing(crash)
    np.testing.assert_array_equal(traj.features[n:], np.repeat(expected[None], 10 - n, axis=0))
    for name in ("speed", "lane_change", "accelerating", "braking"):
        assert expected[names.index(name)] == 0.0
    keep = [i for i, nm in enumerate(names) if nm not in ("speed", "lane_change", "accelerating", "braking")]
    np.testing.assert_array_equal(expected[keep], crash[keep])
    with pytest.raises(ValueError, match="shape"):
        HighwayFeatures().absorbing(np.zeros(3))


def test_planner_reserve_keeps_a_way_out_of_dead_ends():
    """A greedy beam (width 1) under a speed-loving cost drives into slow dense traffic and crashes; the
    safe reserve keeps a crash-free continuation in the search, and the plan found is cheaper."""
    names = HighwayFeatures.names
    w = np.zeros(len(names))
    w[names.index("speed")], w[names.index("collision")] = -1.0, 1.0
    job = {"domain": HIGHWAY.name, "env_config": {"vehicles_count": 12, "duration": 10, "vehicles_density": 2.0}, "seed": 1, "options": None,
           "features": FMAP, "horizon": 10, "beam": 1, "cost_weights": w.tolist()}
    greedy = plan(job)
    safe = plan(job | {"reserve": 2})
    assert greedy.terminated and not safe.terminated
    assert (safe.features @ w).sum() < (greedy.features @ w).sum()
    # the reserve plan is exactly executable
    replay = rollout({"domain": HIGHWAY.name, "env_config": job["env_config"], "seed": 1, "options": None, "features": FMAP, "horizon": 10,
                      "controller": {"kind": "actions", "actions": safe.actions.tolist()}})
    np.testing.assert_array_equal(replay.features, safe.features)


def test_cache_hit_and_damaged_entry(tmp_path):
    job = _job({"kind": "random", "seed": 1})
    t1 = cached_rollout((job, str(tmp_path)))
    path = tmp_path / "candidates" / f"{job_key(job)}.npz"
    assert path.is_file()
    t2 = cached_rollout((job, str(tmp_path)))
    np.testing.assert_array_equal(t1.features, t2.features)
    path.write_bytes(b"damaged")
    t3 = cached_rollout((job, str(tmp_path)))
    np.testing.assert_array_equal(t1.features, t3.features)
    assert job_key(job) != job_key(_job({"kind": "random", "seed": 2}))
    big = np.zeros((40, 40))
    big2 = big.copy()
    big2[20, 20] = 1.0  # differs only where str() would elide
    assert job_key({"reward": big}) != job_key({"reward": big2})


def test_planner_follows_its_cost_and_replays():
    speed = HighwayFeatures.names.index("speed")
    w = np.zeros(len(HighwayFeatures.names))
    w[speed] = -1.0
    w[HighwayFeatures.names.index("collision")] = 10.0
    fast = plan({**_job(None), "cost_weights": w.tolist(), "beam": 2})
    w[speed] = +1.0
    slow = plan({**_job(None), "cost_weights": w.tolist(), "beam": 2})
    assert fast.feature_sum[speed] > slow.feature_sum[speed] + 0.1
    replay = rollout(_job({"kind": "actions", "actions": fast.actions.tolist()}))
    np.testing.assert_allclose(replay.features, fast.features)


def test_proposal_library_is_seeded():
    a = proposal_library(np.ones(6, int), 12, np.random.default_rng(0))
    b = proposal_library(np.ones(6, int), 12, np.random.default_rng(0))
    assert a == b and len(a) == 12
    assert {s["kind"] for s in proposal_library(np.ones(6, int), 13, np.random.default_rng(0))} == {"expert", "perturbed", "random"}


@pytest.fixture(scope="module")
def tiny_demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "tail"
    record_style("tailgating", episodes=3, seed=0, out=path, env_config=TINY, progress=False)
    return demos.load(path)


@pytest.mark.parametrize("algo", ["maxent", "mmp"])
def test_learn_end_to_end(tiny_demos, tmp_path, algo):
    assert env_config_of(tiny_demos)["duration"] == 6
    cfg = LearnConfig(algo=algo, candidates=6, rounds=1, beam=2, cache_dir=str(tmp_path / "cache"), iterations=100)
    reward, report = learn(tiny_demos, cfg)
    assert report.replay_max_abs_diff == 0.0
    assert reward.feature_names == HighwayFeatures.names and reward.feature_map == FMAP
    assert len(report.curves) == 2  # initial fit + one constraint-generation round
    assert all(n >= 1 for n in report.candidates_per_demo)
    curve = report.curves[0]["objective"]
    assert min(curve) < curve[0]  # the fit improved on w = 0
    path = reward.save(tmp_path / "r.npz")
    assert load_reward(path, feature_names=HighwayFeatures.names).weights.tolist() == reward.weights.tolist()
    np.testing.assert_allclose(reward.cost_weights, report.cost_weights)
    # a second learn is served from the cache: same fits, so the same plan jobs, no new rollouts or plans
    cached = {p.name for p in (tmp_path / "cache").rglob("*.npz")}
    assert any(p.parent.name == "plans" for p in (tmp_path / "cache").rglob("*.npz"))
    again, _ = learn(tiny_demos, cfg)
    np.testing.assert_array_equal(again.weights, reward.weights)
    assert {p.name for p in (tmp_path / "cache").rglob("*.npz")} == cached


def test_planner_infeasible_crash_prefers_any_crash_free_plan():
    """Under a cost that rewards crashing (negative collision weight, speed loved), the absorbing planner
    crashes; with crash='infeasible' the plan is the cheapest crash-free one, which exists on this seed."""
    names = HighwayFeatures.names
    w = np.zeros(len(names))
    w[names.index("speed")], w[names.index("collision")] = -1.0, -20.0
    job = {"domain": HIGHWAY.name, "env_config": {"vehicles_count": 12, "duration": 10, "vehicles_density": 2.0}, "seed": 1, "options": None,
           "features": FMAP, "horizon": 10, "beam": 2, "reserve": 2, "cost_weights": w.tolist()}
    absorbing = plan(job)
    feasible = plan(job | {"crash": "infeasible"})
    assert absorbing.terminated and not feasible.terminated
    assert (feasible.features @ w).sum() > (absorbing.features @ w).sum()  # it gave up a cheaper (crashed) plan
    with pytest.raises(ValueError, match="crash"):
        plan(job | {"crash": "sometimes"})


def test_learn_with_style_features_and_infeasible_crashes(tmp_path):
    """Learning over a feature map other than the recorded one replays the demos with it; with
    crash='infeasible' crashed candidates leave the support, so the collision feature never enters the fit
    (its weight stays exactly 0), while crash='absorbing' keeps them in and learns a collision weight."""
    from irl_gym.highway.features import HighwayStyleFeatures

    dense = {"vehicles_count": 12, "duration": 8, "vehicles_density": 2.0}
    record_style("tailgating", episodes=2, seed=1, out=tmp_path / "dense", env_config=dense, progress=False)  # no demo crashes
    demo_set = demos.load(tmp_path / "dense")
    style = HighwayStyleFeatures().config()
    common = dict(algo="maxent", candidates=12, rounds=0, cache_dir=str(tmp_path / "cache"), features=style)
    reward, report = learn(demo_set, LearnConfig(**common))
    assert reward.feature_names == HighwayStyleFeatures.names and reward.feature_map == style
    col = HighwayStyleFeatures.names.index("collision")
    assert report.cost_weights[col] == 0.0
    _, rep2 = learn(demo_set, LearnConfig(**common, crash="absorbing"))
    assert sum(rep2.candidates_per_demo) == sum(report.candidates_per_demo)  # same pool ...
    assert report.curves[0]["candidates"] < rep2.curves[0]["candidates"]  # ... but crashed ones left the support
    assert rep2.cost_weights[col] > 0.0  # the demos never crash: in the support, crashing is learned as costly
    with pytest.raises(ValueError, match="crash"):
        LearnConfig(crash="never")
    with pytest.raises(ValueError, match="features"):
        LearnConfig(features="highway_style")


def test_policy_candidates_join_each_demos_candidates(tmp_path):
    """An agent given as a policy candidate drives from every demo's start; each drive joins that demo's
    candidates (one more per demo), and the report's margin is the learned reward's return of the demo
    minus that of the agent's drive, recomputed here from an independent drive of the same agent."""
    from irl_gym.highway.agents import agent_env_config, load_policy, save_bc_agent
    from irl_gym.bc import BCConfig, train_bc
    from irl_gym.highway.features import HighwayStyleFeatures
    from irl_gym.highway.env import make_highway_env

    cfg_env = {"vehicles_count": 8, "duration": 8}
    record_style("tailgating", episodes=3, seed=3, out=tmp_path / "d", env_config=cfg_env, progress=False)
    demo_set = demos.load(tmp_path / "d")
    save_bc_agent(train_bc(demo_set, BCConfig(hidden=(16,), max_epochs=2, seed=0)), tmp_path / "bc", cfg_env)
    style = HighwayStyleFeatures().config()
    common = dict(algo="maxent", candidates=6, rounds=0, cache_dir=str(tmp_path / "cache"), features=style)
    _, plain = learn(demo_set, LearnConfig(**common))
    reward, rep = learn(demo_set, LearnConfig(**common, policy_candidates=[str(tmp_path / "bc")]))
    assert plain.policy_candidates == []
    (pc,) = rep.policy_candidates
    assert pc["agent"] == str(tmp_path / "bc") and pc["drives"] == 3

    env, policy = make_highway_env(agent_env_config(tmp_path / "bc", env_config_of(demo_set))), load_policy(tmp_path / "bc")

    def replay(ep, actions):
        return rollout({"domain": HIGHWAY.name, "env_config": env_config_of(demo_set), "seed": int(ep.seed), "options": ep.options, "features": style,
                        "horizon": 8, "controller": {"kind": "actions", "actions": list(actions)}})

    drives = []
    for ep in demo_set:
        obs, _ = env.reset(seed=int(ep.seed), options=ep.options)
        acts, done = [], False
        while not done and len(acts) < 8:
            a = int(policy.predict(obs, deterministic=True)[0])
            obs, _, term, trunc, _ = env.step(a)
            acts.append(a)
            done = term or trunc
        drives.append(replay(ep, acts))
    assert pc["crashed"] == sum(d.terminated for d in drives) < 3
    margins = [float(np.sum(reward(replay(ep, ep.actions.tolist()).features))) - float(np.sum(reward(d.features)))
               for ep, d in zip(demo_set, drives) if not d.terminated]
    assert pc["demo_margin"] == pytest.approx(np.mean(margins), abs=1e-9)
    assert pc["demo_margin"] > 0  # among the candidates, the clone's drive is ranked below the demo
    new = [a - b for a, b in zip(rep.candidates_per_demo, plain.candidates_per_demo)]
    assert all(n in (0, 1) for n in new) and sum(new) >= 2  # one more each, unless already there
    with pytest.raises(ValueError, match="policy_candidates"):
        LearnConfig(policy_candidates="expert:evasive")
    with pytest.raises(FileNotFoundError, match="not an agent directory"):
        learn(demo_set, LearnConfig(**common, policy_candidates=[str(tmp_path / "nowhere")]))


def test_feature_tolerance_stops_constraint_generation_when_the_plans_match(tiny_demos):
    """Each round records how far its plans' feature expectations are from the demos'; a tolerance above the first
    round's gap stops there (the first fit is kept), one below every gap runs all rounds."""
    base = LearnConfig(candidates=4, rounds=2, beam=2, crash="infeasible", features={"kind": "highway_style"})
    _, full = learn(tiny_demos, base)
    gaps = [c["plan_feature_gap"] for c in full.curves[:-1]]
    assert len(full.curves) == 3 and all(g >= 0 for g in gaps) and "plan_feature_gap" not in full.curves[-1]
    assert all(np.isfinite(c["plan_margin"]) for c in full.curves[:-1])
    _, stopped = learn(tiny_demos, dataclasses.replace(base, feature_tolerance=gaps[0] + 1e-9))
    assert len(stopped.curves) == 1 and stopped.curves[0]["stopped"] == "feature tolerance"
    _, first_fit = learn(tiny_demos, dataclasses.replace(base, rounds=0))
    assert stopped.cost_weights == pytest.approx(first_fit.cost_weights)
    _, all_rounds = learn(tiny_demos, dataclasses.replace(base, feature_tolerance=min(gaps) / 2 if min(gaps) > 0 else 1e-12))
    assert len(all_rounds.curves) == 3
    with pytest.raises(ValueError, match="feature_tolerance"):
        LearnConfig(feature_tolerance=0.0)


def test_refine_rounds_plan_with_the_wider_beam_after_the_narrow_rounds(tiny_demos, tmp_path):
    """The refinement rounds come after the narrow ones, whose plans (the same jobs) the cache serves again."""
    cache = str(tmp_path / "cache")
    base = LearnConfig(candidates=4, rounds=1, beam=2, crash="infeasible", features={"kind": "highway_style"}, cache_dir=cache)
    _, narrow = learn(tiny_demos, base)
    plans_before = {p.name for p in (tmp_path / "cache" / "plans").iterdir()}
    _, refined = learn(tiny_demos, dataclasses.replace(base, refine_rounds=1, refine_beam=6, refine_reserve=1))
    assert len(refined.curves) == len(narrow.curves) + 1
    assert refined.curves[0]["objective"] == narrow.curves[0]["objective"]  # the same first fit and round
    new = {p.name for p in (tmp_path / "cache" / "plans").iterdir()} - plans_before
    assert len(new) == len(tiny_demos)  # only the refinement round's plans were planned anew
    with pytest.raises(ValueError, match="refine"):
        LearnConfig(refine_rounds=-1)


def test_average_rounds_returns_the_mean_of_the_last_fits(tiny_demos, tmp_path):
    """With ``average_rounds=k`` the reward is the mean of the last k fits: the fits of ``rounds`` = 0, 1, 2 are the final
    fits of runs that stop there (the same jobs, the same seeds)."""
    base = LearnConfig(candidates=4, rounds=2, beam=2, crash="infeasible", features={"kind": "highway_style"},
                       cache_dir=str(tmp_path / "cache"))
    finals = [np.asarray(learn(tiny_demos, dataclasses.replace(base, rounds=r))[1].cost_weights) for r in (0, 1, 2)]
    assert not np.allclose(finals[1], finals[2])  # the rounds moved the reward: the mean is not the last fit
    reward, avg = learn(tiny_demos, dataclasses.replace(base, average_rounds=2))
    np.testing.assert_allclose(avg.cost_weights, (finals[1] + finals[2]) / 2, rtol=1e-12)
    np.testing.assert_allclose(reward.cost_weights, avg.cost_weights, rtol=1e-12)
    assert avg.curves[-1]["averaged_fits"] == 2
    _, all_fits = learn(tiny_demos, dataclasses.replace(base, average_rounds=9))  # more than there are: all of them
    np.testing.assert_allclose(all_fits.cost_weights, np.mean(finals, axis=0), rtol=1e-12)
    with pytest.raises(ValueError, match="average_rounds"):
        LearnConfig(average_rounds=-1)
    with pytest.raises(ValueError, match="average_rounds"):
        LearnConfig(average_rounds=2, reward="neural")


def test_calibrate_rounds_make_the_demos_score_at_least_as_well_as_the_plans(tiny_demos, tmp_path):
    """Calibration starts from the learned reward; the first round's plans, planned again here under that reward,
    score above the demos, and under the calibrated reward the demos' mean features score at least as well as them
    (and as every later round's, which the report's violation states)."""
    from irl_gym.trajectory.rollout import cached_map

    cache = str(tmp_path / "cache")
    base = LearnConfig(candidates=4, rounds=1, beam=2, crash="infeasible", features={"kind": "highway_style"},
                       cache_dir=cache, refine_beam=6, refine_reserve=1)
    learned, plain = learn(tiny_demos, base)
    reward, cal = learn(tiny_demos, dataclasses.replace(base, calibrate_rounds=2))
    assert plain.calibration == [] and len(cal.calibration) >= 1
    assert cal.curves == plain.curves  # the same constraint generation before calibration
    first = cal.calibration[0]
    assert first["plan_margin"] > 0 and first["constraints"] == 1  # the round's own plans
    _, every = learn(tiny_demos, dataclasses.replace(base, calibrate_rounds=1, calibrate_constraints="all"))
    assert every.calibration[0]["constraints"] == 2  # and the one constraint-generation round's
    fmap = {"kind": "highway_style"}
    jobs = [{"domain": HIGHWAY.name, "env_config": TINY, "seed": int(ep.seed), "options": ep.options, "features": fmap,
             "horizon": 6, "beam": 6, "reserve": 1, "crash": "infeasible", "cost_weights": learned.cost_weights.tolist()}
            for ep in tiny_demos]
    plans = cached_map("plans", jobs, None)
    replays = cached_map("candidates", [{"domain": HIGHWAY.name, "env_config": TINY, "seed": int(ep.seed), "options": ep.options,
                                         "controller": {"kind": "actions", "actions": ep.actions.astype(int).tolist()},
                                         "features": fmap, "horizon": 6} for ep in tiny_demos], None)
    gap = np.mean([p.feature_sum - r.feature_sum for p, r in zip(plans, replays)], axis=0)
    assert learned.cost_weights @ gap < 0  # the learned reward scores its plans above the demos
    assert reward.cost_weights @ gap >= -1e-9  # the calibrated one does not
    assert all(e.get("violation", 0.0) <= 1e-8 for e in cal.calibration)
    assert not np.allclose(reward.cost_weights, learned.cost_weights)
    assert cal.timings_s["calibration_s"] > 0
    with pytest.raises(ValueError, match="calibrate"):
        LearnConfig(calibrate_rounds=-1)
    with pytest.raises(ValueError, match="calibrate"):
        LearnConfig(calibrate_margin=-0.1)
    with pytest.raises(ValueError, match="calibrate_rounds"):
        LearnConfig(calibrate_rounds=1, reward="neural")
    with pytest.raises(ValueError, match="calibrate_constraints"):
        LearnConfig(calibrate_constraints="some")
