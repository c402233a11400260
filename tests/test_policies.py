"""load_policy_spec: each spec form on CartPole-v1, and the errors for specs it cannot use."""

import re
import subprocess
import sys
import textwrap
import zipfile

import gymnasium as gym
import numpy as np
import pytest

from irl_gym.policies import CallablePolicy, Policy, RandomPolicy, SB3Policy, load_policy_spec


def _observations(n=40, seed=0):
    """Observations from a few random CartPole episodes (varied states, not just resets)."""
    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(seed)
    out = []
    obs, _ = env.reset(seed=seed)
    while len(out) < n:
        out.append(obs)
        obs, _, term, trunc, _ = env.step(int(rng.integers(2)))
        if term or trunc:
            obs, _ = env.reset(seed=seed + len(out))
    return out


@pytest.fixture(scope="module")
def sb3_zips(tmp_path_factory, one_torch_thread):
    from stable_baselines3 import A2C, DQN, PPO

    env = gym.make("CartPole-v1")
    out = tmp_path_factory.mktemp("sb3")
    models = {
        "PPO": PPO("MlpPolicy", env, n_steps=64, batch_size=32, policy_kwargs={"net_arch": [16]}, seed=0).learn(128),
        "A2C": A2C("MlpPolicy", env, n_steps=8, policy_kwargs={"net_arch": [16]}, seed=0).learn(32),
        "DQN": DQN("MlpPolicy", env, learning_starts=16, policy_kwargs={"net_arch": [16]}, seed=0).learn(64),
    }
    paths = {}
    for name, model in models.items():
        paths[name] = out / f"{name.lower()}_cartpole.zip"
        model.save(paths[name])
    return models, paths


def test_random_spec_is_seeded_and_leaves_the_env_space_alone():
    env = gym.make("CartPole-v1")
    env.action_space.seed(1)
    env_state = env.action_space.np_random.bit_generator.state
    policy = load_policy_spec("random", env, seed=5)
    assert isinstance(policy, RandomPolicy) and isinstance(policy, Policy)
    obs = _observations(1)[0]
    first = [policy(obs) for _ in range(60)]
    assert set(first) == {0, 1} and all(env.action_space.contains(a) for a in first)
    policy.reset(5)
    assert [policy(obs) for _ in range(60)] == first
    policy.reset(6)
    assert [policy(obs) for _ in range(60)] != first
    assert [load_policy_spec("random", env, seed=5)(obs) for _ in range(1)] == first[:1]
    assert env.action_space.np_random.bit_generator.state == env_state


@pytest.mark.parametrize("algo", ["PPO", "A2C", "DQN"])
def test_sb3_zip_acts_as_deterministic_predict(sb3_zips, algo):
    models, paths = sb3_zips
    policy = load_policy_spec(str(paths[algo]), gym.make("CartPole-v1"))
    assert isinstance(policy, SB3Policy) and policy.algorithm == algo  # read from the zip's policy class
    for obs in _observations():
        want, _ = models[algo].predict(obs, deterministic=True)
        got = policy(obs)
        assert got == want.item() and type(got) is int
    # the very weights that were trained and saved (not a fresh model that happens to agree)
    want_w, got_w = models[algo].policy.state_dict(), policy.model.policy.state_dict()
    assert want_w.keys() == got_w.keys() and all((want_w[k] == got_w[k]).all() for k in want_w)


def test_sb3_zip_trained_on_other_spaces_is_refused(sb3_zips):
    _, paths = sb3_zips
    with pytest.raises(ValueError, match=r"ppo_cartpole\.zip'.*PPO model trained on other spaces.*Accepted: 'random'"):
        load_policy_spec(str(paths["PPO"]), gym.make("Acrobot-v1"))


def test_module_function_spec(tmp_path, monkeypatch):
    (tmp_path / "irl_gym_test_ctrl.py").write_text(textwrap.dedent("""
        def lean(obs):
            return int(obs[2] + 0.5 * obs[3] > 0)

        class Controllers:
            @staticmethod
            def left(obs):
                return 0
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    env = gym.make("CartPole-v1")
    policy = load_policy_spec("irl_gym_test_ctrl:lean", env)
    assert isinstance(policy, CallablePolicy)
    obs = _observations()
    assert [policy(o) for o in obs] == [int(o[2] + 0.5 * o[3] > 0) for o in obs]
    assert {policy(o) for o in obs} == {0, 1}
    assert load_policy_spec("irl_gym_test_ctrl:Controllers.left", env)(obs[0]) == 0


def test_file_path_spec_loads_by_path(tmp_path):
    file = tmp_path / "sub dir" / "ctrl.py"
    file.parent.mkdir()
    file.write_text(textwrap.dedent("""
        import numpy as np

        def act(obs):
            return np.int64(obs[2] > 0)   # numpy scalars are fine; 0-d arrays come back as Python ints

        class Stateful:
            def __init__(self):
                self.seeds = []
            def reset(self, seed=None):
                self.seeds.append(seed)
            def __call__(self, obs):
                return len(self.seeds) % 2

        stateful = Stateful()
    """))
    env = gym.make("CartPole-v1")
    policy = load_policy_spec(f"{file}:act", env)
    obs = _observations()
    assert [int(policy(o)) for o in obs] == [int(o[2] > 0) for o in obs]
    stateful = load_policy_spec(f"{file}:stateful", env)
    assert stateful(obs[0]) == 0
    stateful.reset(4)
    assert stateful.fn.seeds == [4] and stateful(obs[0]) == 1
    # the same file twice is one module: the same objects
    assert load_policy_spec(f"{file}:stateful", env).fn is stateful.fn


def test_directory_spec_goes_to_the_agent_loader(tmp_path, sb3_zips):
    models, paths = sb3_zips
    env = gym.make("CartPole-v1")
    agent_dir = tmp_path / "agent"
    agent_dir.mkdir()

    def sb3_loader(path):
        from stable_baselines3 import PPO

        assert path == str(agent_dir)
        return PPO.load(paths["PPO"], device="cpu")

    policy = load_policy_spec(str(agent_dir), env, agent_loader=sb3_loader)
    obs = _observations(10)
    assert [policy(o) for o in obs] == [models["PPO"].predict(o, deterministic=True)[0].item() for o in obs]

    def expert_loader(path):  # irl-gym's scripted experts read the env: policy(obs, env)
        return lambda obs, env_: int(env_.unwrapped.state[2] > 0)

    expert = load_policy_spec(str(agent_dir), env, agent_loader=expert_loader)
    env.reset(seed=0)
    assert expert(None) == int(env.unwrapped.state[2] > 0)


def _bad_specs(tmp_path):
    (tmp_path / "notzip.zip").write_text("not a zip")
    with zipfile.ZipFile(tmp_path / "junk.zip", "w") as z:
        z.writestr("data", '{"policy_class": {"__module__": "stable_baselines3.common.policies"}}')
    (tmp_path / "ctrl.py").write_text("def act(obs):\n    return 0\nvalue = 3\n")
    (tmp_path / "broken.py").write_text("raise RuntimeError('boom')\n")
    (tmp_path / "plain.txt").write_text("x")
    (tmp_path / "dir").mkdir()
    return [
        (str(tmp_path / "missing.zip"), "no such file"),
        (str(tmp_path / "notzip.zip"), "not a zip archive"),
        # the policy class (actor-critic, no clip range) names A2C: tried first, then the others in turn
        (str(tmp_path / "junk.zip"), r"no SB3 algorithm loads it \(A2C: .*; PPO: .*; DQN: .*; SAC: .*; TD3: "),
        (f"{tmp_path}/missing.py:act", "no such file"),
        (f"{tmp_path}/ctrl.py:nothere", "has no attribute 'nothere'"),
        (f"{tmp_path}/ctrl.py:value", "'value' is a int, not a callable"),
        (f"{tmp_path}/broken.py:act", "running .*broken.py' failed: RuntimeError: boom"),
        ("irl_gym_no_such_module:act", "no module named 'irl_gym_no_such_module'"),
        ("json:nothere", "has no attribute 'nothere'"),
        ("json:", "expected 'module:function'"),
        ("gibberish", "not a known form"),
        (str(tmp_path / "plain.txt"), "is a file but neither"),
        (str(tmp_path / "dir"), "is a directory; pass agent_loader="),
    ]


def test_bad_specs_name_the_spec_and_the_accepted_forms(tmp_path):
    env = gym.make("CartPole-v1")
    for spec, why in _bad_specs(tmp_path):
        with pytest.raises(ValueError) as info:
            load_policy_spec(spec, env)
        msg = str(info.value)
        assert msg.startswith(f"policy spec {spec!r}: "), msg
        assert "Accepted: 'random', an SB3 model 'path/to/model.zip', 'module:function', " in msg
        assert re.search(why, msg), (why, msg)


def test_importing_policies_pulls_in_no_env_package_nor_torch():
    code = (
        "import sys, irl_gym; before = set(sys.modules); import irl_gym.policies; "
        "new = set(sys.modules) - before; "
        "print(sorted(m for m in new if m.split('.')[0] in ('torch', 'stable_baselines3', 'highway_env') "
        "or m == 'irl_gym.agents'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
