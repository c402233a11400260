"""Driving-style metrics of highway episodes, following CIOC's evaluation (Levine & Koltun 2012, §5).

:func:`style_metrics` reads the raw per-step measurements of
:class:`irl_gym.highway.features.HighwayMeasurements` (recorded datasets, or in-memory episodes from
:func:`rollout_episodes`) and gives per-episode values and their mean with a 95 % confidence interval:

=========================  ==========================================================================  =======
key                        per-episode value                                                           unit
=========================  ==========================================================================  =======
``speed_kph``              mean forward speed                                                          km/h
``collision_rate``         1 if the episode ended in a crash, else 0 (CI: Wilson score interval)       -
``time_behind``            fraction of steps with a car ahead in the ego lane within 1.0 s headway     -
``time_in_front``          fraction of steps with a car behind in the ego lane within 1.0 s headway    -
``lane_changes_per_min``   lane changes (lane index changes) per minute of driving                     1/min
``mean_clearance_m``       mean centre distance to the nearest other car (capped at 200 m)             m
``mean_headway_s``         mean time headway to the car ahead, each step capped at 5 s                 s
=========================  ==========================================================================  =======

The headway of the car behind is its gap divided by *its* speed (the time it has before reaching the ego).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from irl_gym.episodes import run_episode
from rich.table import Table
from irl_gym.demos import Episode
from irl_gym.highway.features import HighwayMeasurements

CLOSE_HEADWAY_S = 1.0
"""A car within this time headway counts for ``time_behind`` / ``time_in_front`` [s]."""
HEADWAY_CAP_S = 5.0
"""``mean_headway_s`` caps each step's headway here [s] (free road would otherwise dominate)."""

METRIC_KEYS: tuple[str, ...] = (
    "speed_kph",
    "collision_rate",
    "time_behind",
    "time_in_front",
    "lane_changes_per_min",
    "mean_clearance_m",
    "mean_headway_s",
)
METRIC_UNITS: dict[str, str] = {
    "speed_kph": "km/h",
    "collision_rate": "-",
    "time_behind": "-",
    "time_in_front": "-",
    "lane_changes_per_min": "1/min",
    "mean_clearance_m": "m",
    "mean_headway_s": "s",
}
REQUIRED_MEASUREMENTS: tuple[str, ...] = (
    "time_s",
    "speed_mps",
    "lane_change",
    "front_headway_s",
    "rear_headway_s",
    "clearance_m",
)


@dataclass(frozen=True)
class StyleMetrics:
    """Style metrics of a set of episodes.

    Attributes:
        per_episode: ``key -> (N,) float64`` per-episode values (keys: :data:`METRIC_KEYS`).
        mean: ``key -> `` mean over episodes.
        ci95: ``key -> (low, high)`` 95 % confidence interval of the mean (t-interval; Wilson for
            ``collision_rate``); ``(nan, nan)`` with fewer than two episodes for the t-intervals.
        n_episodes: N.
        n_steps: total steps over all episodes.
    """

    per_episode: dict[str, np.ndarray]
    mean: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    n_episodes: int
    n_steps: int


def _column(ep: Any, name: str) -> np.ndarray:
    return np.asarray(ep.measurements, dtype=np.float64)[:, tuple(ep.measurement_names).index(name)]


def _episode_values(ep: Any, where: str) -> dict[str, float]:
    if getattr(ep, "measurements", None) is None:
        raise ValueError(
            f"{where} has no measurements: record with measurements=HighwayMeasurements() "
            "(irl-gym record does) or build episodes with irl_gym.highway.metrics.rollout_episodes"
        )
    missing = [n for n in REQUIRED_MEASUREMENTS if n not in tuple(ep.measurement_names)]
    if missing:
        raise ValueError(
            f"{where} lacks measurements {missing} (has {list(ep.measurement_names)}); "
            "style metrics need HighwayMeasurements"
        )
    T = len(ep.measurements)
    if T == 0:
        raise ValueError(f"{where} has no steps")
    col = lambda n: _column(ep, n)  # noqa: E731
    time_s = col("time_s")
    dt = float(np.median(np.diff(time_s))) if T > 1 else float(time_s[0])
    minutes = T * dt / 60.0
    crashed = bool(col("crashed")[-1] > 0.5) if "crashed" in tuple(ep.measurement_names) else bool(ep.terminated)
    return {
        "speed_kph": float(col("speed_mps").mean() * 3.6),
        "collision_rate": float(crashed),
        "time_behind": float((col("front_headway_s") < CLOSE_HEADWAY_S).mean()),
        "time_in_front": float((col("rear_headway_s") < CLOSE_HEADWAY_S).mean()),
        "lane_changes_per_min": float(col("lane_change").sum() / minutes) if minutes > 0 else 0.0,
        "mean_clearance_m": float(col("clearance_m").mean()),
        "mean_headway_s": float(np.minimum(col("front_headway_s"), HEADWAY_CAP_S).mean()),
    }


def _t_interval(x: np.ndarray) -> tuple[float, float]:
    from scipy import stats  # lazy: heavy dependency, imported where used

    n = len(x)
    if n < 2:
        return (float("nan"), float("nan"))
    half = float(stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / np.sqrt(n))
    return (float(x.mean() - half), float(x.mean() + half))


def _wilson_interval(successes: float, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return (float(max(centre - half, 0.0)), float(min(centre + half, 1.0)))


def style_metrics(episodes: Iterable[Any]) -> StyleMetrics:
    """Style metrics of ``episodes`` (a :class:`irl_gym.demos.Demonstrations` or any list of episodes).

    Each episode needs ``measurements (T, m)`` with ``measurement_names`` from
    :class:`~irl_gym.highway.features.HighwayMeasurements`, and ``terminated``.

    Raises:
        ValueError: no episodes, or an episode without the needed measurements (names them).
    """
    eps = list(episodes)
    if not eps:
        raise ValueError("style_metrics needs at least one episode, got none")
    rows = [_episode_values(ep, f"episode {getattr(ep, 'id', i)}") for i, ep in enumerate(eps)]
    per = {k: np.array([r[k] for r in rows], dtype=np.float64) for k in METRIC_KEYS}
    n = len(eps)
    ci = {k: _t_interval(v) for k, v in per.items()}
    ci["collision_rate"] = _wilson_interval(float(per["collision_rate"].sum()), n)
    return StyleMetrics(
        per_episode=per,
        mean={k: float(v.mean()) for k, v in per.items()},
        ci95=ci,
        n_episodes=n,
        n_steps=int(sum(len(ep.measurements) for ep in eps)),
    )


# --- presentation ---------------------------------------------------------------------------------


def none_if_nan(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def metrics_to_json(metrics: StyleMetrics | Mapping[str, StyleMetrics]) -> dict[str, Any]:
    """JSON-able dict: ``{"n_episodes", "n_steps", "metrics": {key: {"mean", "ci95", "unit", "per_episode"}}}``.

    A mapping ``label -> StyleMetrics`` gives ``{label: <that dict>}``. NaN becomes ``null``.
    """
    if isinstance(metrics, Mapping):
        return {label: metrics_to_json(m) for label, m in metrics.items()}
    return {
        "n_episodes": metrics.n_episodes,
        "n_steps": metrics.n_steps,
        "metrics": {
            k: {
                "mean": metrics.mean[k],
                "ci95": [none_if_nan(metrics.ci95[k][0]), none_if_nan(metrics.ci95[k][1])],
                "unit": METRIC_UNITS[k],
                "per_episode": [float(x) for x in metrics.per_episode[k]],
            }
            for k in METRIC_KEYS
        },
    }


def _mean_pm(m: StyleMetrics, key: str, digits: int = 2) -> str:
    """``mean ± half-width``, or ``mean [low, high]`` for an asymmetric (Wilson) interval."""
    mean, (lo, hi) = m.mean[key], m.ci95[key]
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return f"{mean:.{digits}f}"
    if abs((lo + hi) / 2 - mean) > 1e-9 * max(1.0, abs(mean)):
        return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
    return f"{mean:.{digits}f} ± {(hi - lo) / 2:.{digits}f}"


def format_metrics_table(metrics: StyleMetrics | Mapping[str, StyleMetrics], title: str | None = None):
    """A rich ``Table``: one metric per row (a single result) or one run per row (a ``label -> metrics`` map)."""

    if isinstance(metrics, Mapping):
        table = Table(title=title)
        table.add_column("run")
        table.add_column("episodes", justify="right")
        for k in METRIC_KEYS:
            table.add_column(f"{k} [{METRIC_UNITS[k]}]", justify="right")
        for label, m in metrics.items():
            table.add_row(label, str(m.n_episodes), *(_mean_pm(m, k) for k in METRIC_KEYS))
        return table
    table = Table(title=title, caption=f"{metrics.n_episodes} episodes, {metrics.n_steps} steps; mean and 95 % CI")
    for col, justify in (("metric", "left"), ("unit", "left"), ("mean", "right"), ("95 % CI", "right")):
        table.add_column(col, justify=justify)
    for k in METRIC_KEYS:
        lo, hi = metrics.ci95[k]
        ci = f"[{lo:.3f}, {hi:.3f}]" if np.isfinite(lo) and np.isfinite(hi) else "-"
        table.add_row(k, METRIC_UNITS[k], f"{metrics.mean[k]:.3f}", ci)
    return table


def metrics_to_markdown(metrics: Mapping[str, StyleMetrics]) -> str:
    """A Markdown table, one run per row, each cell ``mean ± 95 % CI half-width`` (``mean [lo, hi]`` if asymmetric)."""
    header = "| run | episodes | " + " | ".join(f"{k} [{METRIC_UNITS[k]}]" for k in METRIC_KEYS) + " |"
    sep = "|---|---:|" + "---:|" * len(METRIC_KEYS)
    rows = [f"| {label} | {m.n_episodes} | " + " | ".join(_mean_pm(m, k) for k in METRIC_KEYS) + " |" for label, m in metrics.items()]
    return "\n".join([header, sep, *rows])


# --- in-memory rollouts ---------------------------------------------------------------------------


def rollout_episodes(
    env: Any,
    policy: Callable[[Any, Any], Any] | Any,
    seeds: Sequence[int],
    *,
    measurements: Any = None,
    features: Any = None,
    max_steps: int | None = None,
) -> list:
    """Run ``policy`` in ``env`` from each seed and return in-memory :class:`irl_gym.demos.Episode` objects.

    Args:
        env: a highway env (e.g. :func:`irl_gym.highway.make_highway_env`); not closed here.
        policy: ``policy(obs, env) -> action`` (e.g. a :class:`~irl_gym.highway.experts.StyleExpert`,
            whose ``reset(seed=)`` is called with each episode's seed), or an object with an SB3-style
            ``predict(obs, deterministic=True)`` (SB3 models, :class:`irl_gym.bc.BCPolicy`).
        seeds: one reset seed per episode.
        measurements: map recorded per step (default: a new ``HighwayMeasurements``).
        features: optional reward-feature map (e.g. ``HighwayFeatures()``).
        max_steps: stop an episode after this many steps (marked truncated); default: the env's own end.
    """

    if measurements is None:
        measurements = HighwayMeasurements()
    episodes = []
    for i, seed in enumerate(seeds):
        seed = int(seed)
        buf: dict[str, list] = {"obs": [], "act": [], "rew": [], "meas": [], "feat": []}

        def on_reset(obs, info):
            buf["obs"].append(obs)
            for fmap in (measurements, features):
                if fmap is not None:
                    fmap.reset(env.unwrapped, obs)

        def on_step(s):
            buf["meas"].append(measurements(s.obs, s.action, s.next_obs, env.unwrapped))
            if features is not None:
                buf["feat"].append(features(s.obs, s.action, s.next_obs, env.unwrapped))
            buf["obs"].append(s.next_obs)
            buf["act"].append(s.action)
            buf["rew"].append(s.reward)

        end = run_episode(env, policy, seed=seed, max_steps=max_steps, on_reset=on_reset, on_step=on_step)
        terminated, truncated = end.terminated, end.truncated
        episodes.append(
            Episode(
                observations=np.asarray(buf["obs"]),
                actions=np.asarray(buf["act"]),
                rewards=np.asarray(buf["rew"]),
                terminated=bool(terminated),
                truncated=bool(truncated),
                seed=seed,
                features=np.asarray(buf["feat"]) if features is not None else None,
                feature_names=tuple(features.names) if features is not None else (),
                measurements=np.asarray(buf["meas"]),
                measurement_names=tuple(measurements.names),
                id=i,
            )
        )
    return episodes
