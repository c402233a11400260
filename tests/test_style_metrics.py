"""style_metrics on hand-made measurements (exact numbers), intervals, and the presentation helpers."""

import json

import numpy as np
import pytest
from scipy import stats

from irl_gym.demos import Episode
from irl_gym.highway.metrics import (
    METRIC_KEYS,
    format_metrics_table,
    metrics_to_json,
    metrics_to_markdown,
    style_metrics,
)
from irl_gym.highway.features import HighwayMeasurements

NAMES = HighwayMeasurements.names


def _episode(T=30, speed=20.0, front_hw=None, rear_hw=None, lane_changes=(), clearance=None, crashed=False, i=0):
    m = np.zeros((T, len(NAMES)))
    col = {n: k for k, n in enumerate(NAMES)}
    m[:, col["time_s"]] = np.arange(1, T + 1)  # 1 s decisions
    m[:, col["speed_mps"]] = speed
    m[:, col["front_headway_s"]] = 10.0 if front_hw is None else front_hw
    m[:, col["rear_headway_s"]] = 10.0 if rear_hw is None else rear_hw
    m[:, col["clearance_m"]] = 50.0 if clearance is None else clearance
    m[list(lane_changes), col["lane_change"]] = 1.0
    m[-1, col["crashed"]] = float(crashed)
    return Episode(
        observations=np.zeros((T + 1, 2)), actions=np.ones(T, dtype=np.int64), rewards=np.zeros(T),
        terminated=crashed, truncated=not crashed, measurements=m, measurement_names=NAMES, id=i,
    )


def test_exact_values_of_one_episode():
    front = np.full(30, 0.5)
    front[:10] = 2.0  # 20 of 30 steps within 1 s of the leader
    rear = np.full(30, 3.0)
    rear[:3] = 0.9  # 3 of 30 steps with a close follower
    ep = _episode(speed=20.0, front_hw=front, rear_hw=rear, lane_changes=(4, 9), clearance=np.linspace(10, 20, 30))
    m = style_metrics([ep])
    v = {k: m.per_episode[k][0] for k in METRIC_KEYS}
    assert v["speed_kph"] == pytest.approx(72.0)
    assert v["time_behind"] == pytest.approx(20 / 30)
    assert v["time_in_front"] == pytest.approx(3 / 30)
    assert v["lane_changes_per_min"] == pytest.approx(4.0)  # 2 changes in half a minute
    assert v["mean_clearance_m"] == pytest.approx(15.0)
    assert v["mean_headway_s"] == pytest.approx((10 * 2.0 + 20 * 0.5) / 30)
    assert v["collision_rate"] == 0.0
    assert m.n_episodes == 1 and m.n_steps == 30
    assert all(np.isnan(m.ci95["speed_kph"]))  # one episode: no t-interval


def test_headway_is_capped_and_crash_read_from_measurement():
    ep = _episode(T=10, front_hw=np.full(10, 60.0), crashed=True)
    m = style_metrics([ep])
    assert m.mean["mean_headway_s"] == pytest.approx(5.0)
    assert m.mean["collision_rate"] == 1.0


def test_aggregates_t_interval_and_wilson():
    eps = [_episode(speed=s, crashed=(i == 0), i=i) for i, s in enumerate([18.0, 20.0, 22.0, 24.0])]
    m = style_metrics(eps)
    kph = np.array([18.0, 20.0, 22.0, 24.0]) * 3.6
    half = stats.t.ppf(0.975, 3) * kph.std(ddof=1) / 2
    assert m.mean["speed_kph"] == pytest.approx(kph.mean())
    assert m.ci95["speed_kph"] == pytest.approx((kph.mean() - half, kph.mean() + half))
    lo, hi = m.ci95["collision_rate"]
    assert m.mean["collision_rate"] == 0.25 and 0.0 < lo < 0.25 < hi < 1.0
    # Wilson with no crashes in 20: upper bound 0.161
    zero = style_metrics([_episode(i=i) for i in range(20)])
    assert zero.ci95["collision_rate"][0] == pytest.approx(0.0, abs=1e-12)
    assert zero.ci95["collision_rate"][1] == pytest.approx(0.1611, abs=1e-3)


def test_errors_name_the_problem():
    with pytest.raises(ValueError, match="at least one episode"):
        style_metrics([])
    bare = Episode(observations=np.zeros((3, 1)), actions=np.zeros(2), rewards=np.zeros(2), terminated=False, truncated=True)
    with pytest.raises(ValueError, match="no measurements"):
        style_metrics([bare])
    few = Episode(
        observations=np.zeros((3, 1)), actions=np.zeros(2), rewards=np.zeros(2), terminated=False, truncated=True,
        measurements=np.zeros((2, 1)), measurement_names=("speed_mps",),
    )
    with pytest.raises(ValueError, match="clearance_m"):
        style_metrics([few])


def test_json_table_and_markdown():
    one = style_metrics([_episode()])
    doc = metrics_to_json(one)
    text = json.dumps(doc, allow_nan=False)  # NaN intervals become null
    assert set(doc["metrics"]) == set(METRIC_KEYS) and "null" in text
    many = {"a": style_metrics([_episode(i=i) for i in range(3)]), "b": one}
    assert set(metrics_to_json(many)) == {"a", "b"}
    assert format_metrics_table(one).row_count == len(METRIC_KEYS)
    assert format_metrics_table(many).row_count == 2
    md = metrics_to_markdown(many).splitlines()
    assert len(md) == 4 and md[2].startswith("| a | 3 | 72.00 ± 0.00")
