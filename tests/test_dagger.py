"""DAgger: beats behaviour cloning on few demos, the beta schedules, the aggregated dataset, experts that do not fit,
seeds, Box actions, a person at the keyboard (headless pygame) and one who stops early."""

from __future__ import annotations

import gymnasium as gym
import minari
import numpy as np
import pytest

from irl_gym import demos
from irl_gym.bc import BCConfig, train_bc
from irl_gym.bc.dagger import DAggerConfig, beta_at, train_dagger
from irl_gym.envs.experts import cartpole
from irl_gym.envspec import env_config_of, make_env
from irl_gym.episodes import run_episode
from irl_gym.manual import ManualStop
from irl_gym.recording import record_demos
from irl_gym.sb3 import evaluate

EXPERT = "irl_gym.envs.experts:cartpole"
CARTPOLE = {"id": "CartPole-v1", "kwargs": {}}
BC = BCConfig(hidden=(32,), max_epochs=40, patience=5)
# 2 demos of 50 steps, then 4 rounds of >= 300 steps in which the learner alone acts (beta = 0 after round 0).
# Measured, seeds 0, 1, 2 (10 episodes from seed 100): BC alone returns 38, 20, 10 and agrees with the expert on
# 40 %, 55 %, 10 % of the states it visits; DAgger returns 482, 460, 388 and agrees on 93 %, 85 %, 82 %.
RUN = DAggerConfig(rounds=4, steps_per_round=300, beta_schedule="constant", beta_constant=0.0, bc=BC, seed=0)


@pytest.fixture(scope="module")
def few_demos(tmp_path_factory):
    out = record_demos("CartPole-v1", EXPERT, episodes=2, seed=0, out=tmp_path_factory.mktemp("demos") / "cartpole",
                       max_steps=50)
    return demos.load(out)


@pytest.fixture(scope="module")
def run(few_demos, tmp_path_factory, one_torch_thread):
    out = tmp_path_factory.mktemp("dagger") / "aggregated"
    return train_dagger(few_demos, env_config_of(few_demos), EXPERT, RUN, dataset_out=out)


def _agreement(policy, episodes=3, seed=100) -> float:
    """The fraction of the states ``policy`` visits itself on which it acts as the scripted expert would."""
    env = make_env(CARTPOLE)
    hits: list[bool] = []
    for k in range(episodes):
        run_episode(env, policy, seed=seed + k,
                    on_step=lambda s: hits.append(int(policy.predict(s.obs)[0]) == cartpole(s.obs)))
    return float(np.mean(hits))


def test_dagger_beats_behaviour_cloning_on_few_demos(few_demos, run, one_torch_thread):
    bc = train_bc(few_demos, BC)
    bc_return = evaluate(bc, CARTPOLE, episodes=10)["env_return"]["mean"]
    dagger_return = evaluate(run.policy, CARTPOLE, episodes=10)["env_return"]["mean"]
    assert dagger_return > 250 and dagger_return > bc_return + 200, (bc_return, dagger_return)  # random: ~22
    bc_agree, dagger_agree = _agreement(bc), _agreement(run.policy)
    assert dagger_agree > 0.75 and dagger_agree > bc_agree + 0.2, (bc_agree, dagger_agree)
    h = run.history
    assert [e["round"] for e in h] == [0, 1, 2, 3, 4] and h[0]["source"] == "demos" and h[0]["agreement"] is None
    assert all(e["steps"] >= 300 and e["expert_executed"] == 0.0 for e in h[1:])
    assert h[-1]["agreement"] > h[1]["agreement"]  # the learner it rolls out agrees more as data aggregates
    assert h[-1]["transitions"] == sum(e["steps"] for e in h)


def test_beta_schedules():
    linear = DAggerConfig()  # imitation's LinearBetaSchedule(15)
    assert [beta_at(i, linear) for i in (0, 1, 3, 15, 20)] == pytest.approx([1.0, 14 / 15, 12 / 15, 0.0, 0.0])
    assert [beta_at(i, DAggerConfig(beta_schedule="exponential", beta_decay=0.8)) for i in range(4)] == \
        pytest.approx([1.0, 0.8, 0.64, 0.512])
    assert [beta_at(i, DAggerConfig(beta_schedule="constant", beta_constant=0.3)) for i in range(3)] == [1.0, 0.3, 0.3]
    for bad in (dict(beta_schedule="cosine"), dict(beta_decay=0.0), dict(beta_constant=1.5), dict(rounds=-1),
                dict(steps_per_round=0), dict(beta_rampdown_rounds=0), dict(max_steps=0), dict(seed="0")):
        with pytest.raises(ValueError, match=next(iter(bad))):
            DAggerConfig(**bad)
    with pytest.raises(ValueError, match="round_index"):
        beta_at(-1)


def test_mixture_executes_the_expert_with_probability_beta(few_demos, one_torch_thread):
    cfg = DAggerConfig(rounds=3, steps_per_round=200, beta_rampdown_rounds=4, bc=BC, max_steps=100)
    h = train_dagger(few_demos, CARTPOLE, EXPERT, cfg).history
    assert [e["beta"] for e in h] == [1.0, 0.75, 0.5, 0.25]
    for e in h[1:]:  # >= 200 draws a round: within 4 standard deviations of beta
        assert abs(e["expert_executed"] - e["beta"]) < 4 * np.sqrt(e["beta"] * (1 - e["beta"]) / e["steps"]), e
        assert e["mean_return"] <= 100  # max_steps caps the episodes


def test_aggregated_dataset_holds_the_expert_labels(run, few_demos):
    d = demos.load(run.dataset)
    tr = d.transitions()
    assert len(tr) == run.history[-1]["transitions"] and len(d) == sum(e["episodes"] for e in run.history)
    np.testing.assert_array_equal(tr.acts, [cartpole(o) for o in tr.obs])  # actions are the expert's labels
    np.testing.assert_array_equal(d.episodes[0].observations, few_demos.episodes[0].observations)  # round 0 first
    assert env_config_of(d)["id"] == "CartPole-v1" and "labels" in d.metadata["description"]
    # the executed actions are kept beside the labels: the learner's, in the rounds where beta = 0
    ds = minari.MinariDataset(run.dataset / "data")
    n_demo = len(few_demos)
    executed, labels, by_expert = [], [], []
    for ep in ds.iterate_episodes(list(range(n_demo, len(d)))):
        executed += list(ep.infos["executed_action"][1:])
        by_expert += list(ep.infos["expert_executed"][1:])
        labels += list(ep.actions)
        assert set(ep.infos["beta"]) == {0.0}
    assert set(by_expert) == {0.0}
    disagreements = sum((1 - e["agreement"]) * e["steps"] for e in run.history[1:])
    assert np.sum(np.asarray(executed) != np.asarray(labels)) == pytest.approx(disagreements) and disagreements > 0
    with pytest.raises(ValueError, match="already exists"):
        train_dagger(few_demos, CARTPOLE, EXPERT, RUN, dataset_out=run.dataset)


def test_expert_that_does_not_fit_the_env_is_refused(few_demos, tmp_path):
    experts = tmp_path / "experts.py"
    experts.write_text("import numpy as np\n\ndef box(obs):\n    return np.array([0.5], np.float32)\n\n"
                       "def discrete(obs):\n    return 1\n")
    with pytest.raises(ValueError, match="experts.py:box.*not an action of the env's action space Discrete"):
        train_dagger(None, CARTPOLE, f"{experts}:box", DAggerConfig(rounds=0))  # a Box action for a Discrete env
    with pytest.raises(ValueError, match="experts.py:discrete.*not an action of the env's action space Box"):
        train_dagger(None, {"id": "Pendulum-v1", "kwargs": {}}, f"{experts}:discrete", DAggerConfig(rounds=0))
    with pytest.raises(ValueError, match="experts:pendulum.*failed on an observation"):  # 4 observations, not 3
        train_dagger(None, CARTPOLE, "irl_gym.envs.experts:pendulum", DAggerConfig(rounds=0))
    with pytest.raises(ValueError, match="policy spec 'no-such-expert'"):
        train_dagger(None, CARTPOLE, "no-such-expert", DAggerConfig(rounds=0))
    with pytest.raises(ValueError, match="observation_space"):  # demos of another env
        train_dagger(few_demos, {"id": "MountainCar-v0", "kwargs": {}}, "irl_gym.envs.experts:mountaincar")
    with pytest.raises(ValueError, match="expert must be"):
        train_dagger(None, CARTPOLE, 3)
    assert [p.name for p in tmp_path.iterdir()] == ["experts.py"]  # nothing written


def test_seeded_run_reproduces_and_starts_without_demos(one_torch_thread):
    cfg = DAggerConfig(rounds=1, steps_per_round=150, beta_rampdown_rounds=2, bc=BC, seed=5, max_steps=150)
    a, b = (train_dagger(None, CARTPOLE, EXPERT, cfg) for _ in range(2))
    assert a.history == b.history
    assert a.history[0]["source"] == "expert" and a.history[0]["expert_executed"] == 1.0
    assert a.history[0]["mean_return"] == 150  # the expert balances to the step limit
    x = np.random.default_rng(0).normal(size=(200, 4)).astype(np.float32)
    np.testing.assert_array_equal(a.policy.predict(x)[0], b.policy.predict(x)[0])
    c = train_dagger(None, CARTPOLE, EXPERT, DAggerConfig(rounds=1, steps_per_round=150, beta_rampdown_rounds=2, bc=BC,
                                                         seed=6, max_steps=150))
    assert c.history != a.history


def test_warm_start_and_box_actions(tmp_path, one_torch_thread):
    pendulum = {"id": "Pendulum-v1", "kwargs": {}}
    cfg = DAggerConfig(rounds=2, steps_per_round=100, max_steps=50, beta_schedule="constant", warm_start=True,
                       bc=BCConfig(hidden=(32,), max_epochs=20, patience=5))
    r = train_dagger(None, pendulum, "irl_gym.envs.experts:pendulum", cfg, dataset_out=tmp_path / "p")
    assert all(e["action_mse"] is not None and e["agreement"] is None for e in r.history[1:])
    d = demos.load(r.dataset)
    assert d.action_space == gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    from irl_gym.envs.experts import pendulum as expert
    np.testing.assert_allclose(d.transitions().acts, [expert(o) for o in d.transitions().obs], rtol=1e-6)


class _StopsAfter:
    """The scripted expert, as a person who presses Esc at the ``n``-th step."""

    def __init__(self, n):
        self.n, self.t = n, 0

    def __call__(self, obs, env):
        self.t += 1
        if self.t > self.n:
            raise ManualStop("stop key 'escape' pressed")
        return cartpole(obs)


def test_a_person_who_stops_keeps_the_data_so_far(tmp_path, one_torch_thread):
    cfg = DAggerConfig(rounds=5, steps_per_round=60, max_steps=40, bc=BC)
    r = train_dagger(None, CARTPOLE, _StopsAfter(1 + 80 + 30), cfg, dataset_out=tmp_path / "d")  # 1: the fit check
    assert [e["stopped"] for e in r.history] == [False, True]
    assert [e["steps"] for e in r.history] == [80, 30]  # two 40-step episodes, then 30 steps cut short
    d = demos.load(r.dataset)
    assert len(d.transitions()) == 110 and d.episodes[-1].truncated and not d.episodes[-1].terminated


@pytest.fixture
def headless_pygame(monkeypatch):
    pygame = pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    pygame.display.quit()
    yield
    if pygame.display.get_init():
        pygame.event.set_allowed(None)
    pygame.display.quit()


def test_manual_expert_labels_with_the_keys(tmp_path, headless_pygame, one_torch_thread):
    # Nobody presses a key: every label is CartPole's no-key action (0), whatever the learner executed.
    cfg = DAggerConfig(rounds=1, steps_per_round=6, max_steps=6, beta_schedule="constant", bc=BC)
    r = train_dagger(None, CARTPOLE, "manual", cfg, dataset_out=tmp_path / "m")
    d = demos.load(r.dataset)
    assert len(d.transitions()) == 12 and set(d.transitions().acts.tolist()) == {0}
    assert "keyboard" in d.metadata["description"]
