"""The imitation commands end to end at tiny budgets: ``irl-gym imitate --algo bc|gail|dagger|sqil`` and ``irl-gym learn
--algo airl|preferences`` write agents and reward files that ``irl-gym evaluate`` and ``irl-gym train`` take; mistakes
are one clear line with exit code 2."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from irl_gym import demos
from irl_gym.agents import read_agent
from irl_gym.cli import app
from irl_gym.recording import record_demos
from irl_gym.rewards import load_reward

runner = CliRunner()


@pytest.fixture(scope="module")
def cartpole_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli-imitation") / "demos"
    record_demos("CartPole-v1", "irl_gym.envs.experts:cartpole", episodes=3, seed=0, out=out)
    return out


def _ok(args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output + repr(res.exception)
    return res


def _evaluate(agent) -> float:
    res = _ok(["evaluate", agent, "--episodes", "2", "--json"])
    return json.loads(res.stdout[res.stdout.index("{"):])["env_return"]["mean"]


def test_imitate_gail_sqil_write_sb3_agents_that_evaluate(cartpole_demos, tmp_path):
    for algo, extra in (("gail", ["--steps", "2048", "--n-envs", "4"]), ("sqil", ["--steps", "600"])):
        out = tmp_path / algo
        _ok(["imitate", cartpole_demos, "--algo", algo, "--out", out, "--seed", "1", *extra])
        meta = read_agent(out)
        assert meta["kind"] == "sb3" and meta["env"]["id"] == "CartPole-v1" and meta["learner"] == algo
        assert (out / "model.zip").is_file() and "reward" not in meta  # no transferable reward
        assert 8 <= _evaluate(out) <= 500
    assert json.loads((tmp_path / "gail" / "history.json").read_text())["history"]


def test_imitate_dagger_with_a_scripted_expert_aggregates_a_dataset(cartpole_demos, tmp_path):
    out = tmp_path / "dagger"
    args = ["imitate", cartpole_demos, "--algo", "dagger", "--expert", "irl_gym.envs.experts:cartpole", "--rounds", "1",
            "--steps-per-round", "100", "--out", out]
    _ok(args + ["--rounds", "0"])
    _ok(args)  # a rerun into the same agent directory replaces its dataset
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []
    assert read_agent(out)["kind"] == "bc"
    agg = demos.load(out / "dagger-data")
    assert sum(len(e) for e in agg) >= sum(len(e) for e in demos.load(cartpole_demos)) + 100  # the demos and round 1
    assert _evaluate(out) > 100  # random actions: about 22


def test_learn_airl_writes_a_reward_that_trains_a_fresh_agent(cartpole_demos, tmp_path):
    reward = tmp_path / "airl.npz"
    _ok(["learn", cartpole_demos, "--algo", "airl", "--steps", "2048", "--n-envs", "4", "--out", reward,
         "--policy-out", tmp_path / "gen"])
    model = load_reward(reward)
    assert model.env["id"] == "CartPole-v1" and not any(n.startswith("action") for n in model.feature_names)  # state-only g
    report = json.loads(reward.with_suffix(".json").read_text())
    assert report["algo"] == "airl" and report["history"]
    assert read_agent(tmp_path / "gen")["kind"] == "sb3"
    _ok(["train", reward, "--algo", "ppo", "--steps", "256", "--out", tmp_path / "fresh"])
    assert read_agent(tmp_path / "fresh")["reward"] == "reward.npz"


def test_learn_preferences_writes_reward_and_the_comparisons(cartpole_demos, tmp_path):
    reward = tmp_path / "prefs.npz"
    _ok(["learn", cartpole_demos, "--algo", "preferences", "--steps", "1024", "--n-envs", "4", "--comparisons", "12",
         "--out", reward])
    assert load_reward(reward).env["id"] == "CartPole-v1"
    report = json.loads(reward.with_suffix(".json").read_text())
    assert pathlib.Path(report["preferences"]).is_file()
    # the comparisons file is the human-label format: learning from it alone (no oracle queries) works
    again = tmp_path / "again.npz"
    _ok(["learn", cartpole_demos, "--algo", "preferences", "--steps", "512", "--n-envs", "4", "--comparisons", "0",
         "--preferences", report["preferences"], "--out", again])
    assert load_reward(again).feature_names == load_reward(reward).feature_names


@pytest.mark.parametrize("args, words", [
    (["imitate", "{demos}", "--algo", "dagger", "--out", "{tmp}/a"], "--expert"),
    (["imitate", "{demos}", "--algo", "gail", "--expert", "random", "--out", "{tmp}/a"], "--expert"),
    (["imitate", "{demos}", "--algo", "sqil", "--rl-algo", "ppo", "--out", "{tmp}/a"], "off-policy"),
    (["imitate", "{demos}", "--algo", "gail", "--rl-algo", "dqn", "--out", "{tmp}/a"], "ppo or sac"),
    (["learn", "{demos}", "--algo", "airl", "--comparisons", "3", "--out", "{tmp}/a.npz"], "--algo preferences"),
    (["learn", "{demos}", "--algo", "preferences", "--preferences", "{tmp}/missing.npz", "--out", "{tmp}/a.npz"], "missing.npz"),
    (["imitate", "{tmp}/no-such-dataset", "--algo", "bc", "--out", "{tmp}/a"], "no-such-dataset"),
])
def test_mistakes_are_one_line_and_exit_code_2(cartpole_demos, tmp_path, args, words):
    argv = [a.format(demos=cartpole_demos, tmp=tmp_path) for a in args]
    res = subprocess.run([sys.executable, "-c", "from irl_gym.cli import main; main()", *argv], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert words in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "a").exists() and not (tmp_path / "a.npz").exists()  # nothing written
