"""demos.load on datasets written by minari's own API in both storage formats (hdf5, minari's default, and arrow)."""

import json
import sys
import warnings

import gymnasium as gym
import minari
import numpy as np
import pytest
from minari.data_collector import EpisodeBuffer

from irl_gym import demos
from irl_gym.demos import DemonstrationError
from irl_gym.tabular import FiniteMDP, paths_from_demonstrations


def _episodes(env, n, seed, cut=None):
    """Step ``env`` with seeded random actions; returns per-episode numpy arrays (the last one cut short
    and marked truncated when ``cut`` is given)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        O, A, R, TE, TR = [obs], [], [], [], []
        while True:
            a = int(rng.integers(env.action_space.n))
            obs, r, te, tr, _ = env.step(a)
            O.append(obs), A.append(a), R.append(r), TE.append(te), TR.append(tr)
            if cut is not None and i == n - 1 and len(A) == cut and not (te or tr):
                TR[-1] = True
            if TE[-1] or TR[-1]:
                break
        out.append(dict(observations=np.asarray(O), actions=np.asarray(A), rewards=np.asarray(R, dtype=np.float64),
                        terminations=np.asarray(TE), truncations=np.asarray(TR)))
    return out


def _write(dataset_id, env, eps, data_format, buffer_extra=None):
    buffers = [
        EpisodeBuffer(
            id=i, seed=None if i == 1 else 100 + i, options={"level": 2, "mix": {"p": 0.5}} if i == 2 else None,
            **ep, **(buffer_extra or {}).get(i, {}),
        )
        for i, ep in enumerate(eps)
    ]
    kwargs = {} if data_format is None else {"data_format": data_format}
    with warnings.catch_warnings():  # minari warns about the metadata it was not given (author, permalink, ...)
        warnings.simplefilter("ignore")
        return minari.create_dataset_from_buffers(dataset_id, buffers, env=env, **kwargs)


@pytest.mark.parametrize("data_format", ["hdf5", "arrow", None])
@pytest.mark.parametrize("env_id", ["CartPole-v1", "FrozenLake-v1"])
def test_minari_dataset_round_trips_exactly(tmp_path, monkeypatch, env_id, data_format):
    root = tmp_path / "minari_root"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    env = gym.make(env_id)
    eps = _episodes(env, 4, seed=7, cut=3)
    assert eps[-1]["truncations"][-1] and not eps[-1]["terminations"][-1]
    dataset_id = f"test/{env_id.split('-')[0].lower()}-v0"
    dataset = _write(dataset_id, env, eps, data_format)
    meta = json.loads((root / "test" / dataset_id.split("/")[1] / "data" / "metadata.json").read_text())
    assert meta["data_format"] == (data_format or "hdf5")  # None: minari's default, hdf5

    for source in (dataset_id, root / dataset_id, dataset):
        loaded = demos.load(source, env=env)
        assert len(loaded) == len(eps)
        for i, (ep, want) in enumerate(zip(loaded, eps)):
            for key in ("observations", "actions"):
                got = getattr(ep, key)
                assert got.dtype == want[key].dtype, (key, got.dtype, want[key].dtype)
                np.testing.assert_array_equal(got, want[key])
            np.testing.assert_array_equal(ep.rewards, want["rewards"])
            assert (ep.terminated, ep.truncated) == (bool(want["terminations"][-1]), bool(want["truncations"][-1]))
            assert ep.id == i
        steps = loaded.transitions()
        np.testing.assert_array_equal(steps.terminated, np.concatenate([e["terminations"] for e in eps]))
        assert [ep.seed for ep in loaded] == [100, None, 102, 103]
        assert type(loaded[0].seed) is int
        opts = loaded[2].options
        assert opts == {"level": 2, "mix": {"p": 0.5}}
        assert type(opts["level"]) is int and type(opts["mix"]["p"]) is float  # plain Python, not numpy
    subset = demos.load(dataset_id, episodes=[3, 0])
    assert [ep.id for ep in subset] == [3, 0]
    np.testing.assert_array_equal(subset[0].actions, eps[3]["actions"])


@pytest.mark.parametrize("data_format", ["hdf5", "arrow"])
def test_irl_gym_features_in_infos_survive_both_formats(tmp_path, monkeypatch, data_format):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    env = gym.make("CartPole-v1")
    eps = _episodes(env, 2, seed=0)
    rng = np.random.default_rng(1)
    infos = {i: {"infos": {"features": rng.standard_normal((len(e["actions"]) + 1, 3))}} for i, e in enumerate(eps)}
    dataset = _write("test/feat-v0", env, eps, data_format, infos)
    dataset.storage.update_metadata({demos.META_KEY: {"schema_version": 1, "feature_names": ["a", "b", "c"]}})
    loaded = demos.load("test/feat-v0")
    assert loaded.feature_names == ("a", "b", "c")
    for i, ep in enumerate(loaded):
        np.testing.assert_array_equal(ep.features, infos[i]["infos"]["features"][1:])  # row 0 is the reset info


def test_frozenlake_hdf5_dataset_gives_tabular_paths(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    env = gym.make("FrozenLake-v1")  # slippery; random episodes end in a hole, the goal, or at the time limit
    eps = _episodes(env, 6, seed=3)
    _write("test/lake-v0", env, eps, "hdf5")
    mdp = FiniteMDP.from_gymnasium(env)
    paths = paths_from_demonstrations(demos.load("test/lake-v0"), mdp)
    for (states, actions), ep in zip(paths, eps):
        T = len(ep["actions"])
        np.testing.assert_array_equal(states[: T + 1], ep["observations"])
        np.testing.assert_array_equal(actions[:T], ep["actions"])
        assert states.shape == (mdp.horizon + 1,) and (states[T:] == ep["observations"][-1]).all()


def test_hdf5_without_h5py_names_the_fix(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    env = gym.make("CartPole-v1")
    _write("test/nohdf-v0", env, _episodes(env, 1, seed=0), "hdf5")
    monkeypatch.setitem(sys.modules, "h5py", None)  # `import h5py` now raises ImportError, as when not installed
    with pytest.raises(DemonstrationError, match="test/nohdf-v0: stored in minari's hdf5 format, which needs h5py"):
        demos.load("test/nohdf-v0")
