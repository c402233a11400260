"""record_style: parallel workers, ordered merge, same data as in-process recording and in-memory rollouts."""

import numpy as np
import pytest

from irl_gym import demos
from irl_gym.highway.metrics import rollout_episodes, style_metrics
from irl_gym.highway.features import HighwayFeatures, HighwayMeasurements
from irl_gym.highway import make_highway_env
from irl_gym.highway.experts import StyleExpert
from irl_gym.highway.recording import merge_datasets, record_style

TINY = {"duration": 5, "vehicles_count": 8}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec")
    two = record_style("aggressive", 3, seed=40, out=root / "two", noise=0.2, workers=2, env_config=TINY,
                       video=root / "ep0.gif", progress=False)
    one = record_style("aggressive", 3, seed=40, out=root / "one", noise=0.2, workers=1, env_config=TINY, progress=False)
    return root, demos.load(two), demos.load(one)


def test_parallel_recording_is_ordered_and_equals_in_process(recorded):
    root, two, one = recorded
    assert [e.seed for e in two] == [40, 41, 42] and [e.id for e in two] == [0, 1, 2]
    assert two.feature_names == HighwayFeatures.names
    assert two.episodes[0].measurement_names == HighwayMeasurements.names
    assert two.feature_map_config == HighwayFeatures().config()
    for a, b in zip(two, one):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_allclose(a.observations, b.observations)
        np.testing.assert_allclose(a.features, b.features)
        np.testing.assert_allclose(a.measurements, b.measurements)
        assert (a.terminated, a.truncated) == (b.terminated, b.truncated)
    # the temporary part datasets are gone: only the two datasets and the GIF remain
    assert sorted(p.name for p in root.iterdir()) == ["ep0.gif", "one", "two"]


def test_recording_equals_an_in_memory_rollout(recorded):
    _, two, _ = recorded
    env = make_highway_env(TINY)
    eps = rollout_episodes(env, StyleExpert("aggressive", noise=0.2), [40, 41, 42], features=HighwayFeatures())
    for a, b in zip(two, eps):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_allclose(a.features, b.features)
    assert style_metrics(two).mean == style_metrics(eps).mean


def test_video_has_one_frame_per_step(recorded):
    import imageio.v2 as imageio

    root, two, _ = recorded
    frames = imageio.mimread(root / "ep0.gif")
    assert len(frames) == len(two.episodes[0]) + 1
    assert len(np.unique(frames[0].reshape(-1, frames[0].shape[-1]), axis=0)) > 3  # not a blank frame


def test_bad_inputs_are_refused(tmp_path, recorded):
    root, _, _ = recorded
    with pytest.raises(ValueError, match="valid styles"):
        record_style("reckless", 1, 0, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="already exists"):
        record_style("evasive", 1, 0, root / "two", progress=False)
    with pytest.raises(ValueError, match="episodes"):
        record_style("evasive", 0, 0, tmp_path / "y", progress=False)
    with pytest.raises(ValueError, match="at least one"):
        merge_datasets([], tmp_path / "z")


def test_merge_keeps_the_given_order(tmp_path, recorded):
    root, two, _ = recorded
    out = merge_datasets([(str(root / "two"), 2), (str(root / "two"), 0)], tmp_path / "merged")
    merged = demos.load(out)
    assert [e.seed for e in merged] == [42, 40]
    np.testing.assert_array_equal(merged.episodes[0].actions, two.episodes[2].actions)
