"""The flagship bar: how a run's table rows are judged (nearest own expert, key metrics within 20 %, few crashes).

Each style has its key metric(s) (:data:`KEY_METRICS`): tailgating the share of time close behind a car,
aggressive speed and lane changes, evasive the clearance to the nearest car. A row meets the bar
(:func:`meets_bar`) when its agent is nearest its own expert under :func:`irl_gym.highway.comparison.nearest_expert`,
every key metric is within :data:`KEY_METRIC_TOLERANCE` (relative) of the expert's, and its collision rate is at
most :data:`MAX_COLLISION_RATE`.
"""

from __future__ import annotations

import numpy as np

from irl_gym.highway.run_config import RunConfig, agent_label, rl_seeds_of


KEY_METRICS = {"tailgating": ("time_behind",), "aggressive": ("speed_kph", "lane_changes_per_min"), "evasive": ("mean_clearance_m",)}


KEY_METRIC_TOLERANCE = 0.20
"""The flagship bar: each key metric within 20 % of the own expert's (see :func:`meets_bar`)."""


MAX_COLLISION_RATE = 0.10
"""The flagship bar's highest collision rate (crashed episodes per episode)."""


def meets_bar(row: dict) -> bool:
    """Whether a table row meets the flagship bar: nearest its own expert, every key metric within
    :data:`KEY_METRIC_TOLERANCE` of the expert's, collision rate ≤ :data:`MAX_COLLISION_RATE`."""
    return bool(row["correct"] and all(e <= KEY_METRIC_TOLERANCE for e in row["key_metric_rel_error"].values())
                and row["collision_rate"] <= MAX_COLLISION_RATE)


def seed_summary(table: dict[str, dict], cfg: RunConfig) -> dict[str, dict]:
    """Per ``STYLE/irl-ALGO``, over the run's SB3 seeds: how many are nearest their own expert and meet the bar,
    and the own-style distance's mean, min and max. Empty for a one-seed run."""
    if cfg.rl_seeds < 2:
        return {}
    out = {}
    for style in cfg.styles:
        for algo in cfg.algos:
            present = [(s, table[k]) for s in rl_seeds_of(cfg) if (k := f"{style}/{agent_label(algo, s, cfg)}") in table]
            if not present:
                continue
            rows = [r for _, r in present]
            d = [r["distance_to_own_expert"] for r in rows]
            out[f"{style}/irl-{algo}"] = {"seeds": [s for s, _ in present], "n": len(rows),
                                         "nearest_own": sum(r["correct"] for r in rows),
                                         "meets_bar": sum(r["meets_bar"] for r in rows),
                                         "distance_mean": sum(d) / len(d), "distance_min": min(d), "distance_max": max(d)}
    return out


def key_metric_error(style: str, m, expert) -> dict[str, float]:
    """Relative error of the style's key metric(s) against its expert."""
    out = {}
    for k in KEY_METRICS[style]:
        e = float(expert.mean[k])
        out[k] = abs(float(m.mean[k]) - e) / abs(e) if abs(e) > 1e-9 else float("inf")
    return out


def key_metric_rel_diff_ci95(style: str, m, expert, n_boot: int = 2000, seed: int = 0) -> dict[str, tuple[float, float]]:
    """95 % bootstrap interval of the signed relative difference ``(agent − expert) / |expert|`` of each key metric.

    Paired over reset seeds: the agent and the expert were evaluated from the same reset seeds (the run's
    ``eval_seed, eval_seed+1, ...``), so one resample draws the same episodes for both (the first ``min`` of their
    episode counts). The percentile interval of ``n_boot`` resamples from a generator seeded with ``seed``: a rerun
    gives the same interval. It says whether a key metric's error is larger than the evaluation's resolution (over
    20 episodes the evasive expert's own mean clearance has a 95 % interval of about ±25 %). Resamples in which the
    expert's mean is 0 are dropped; ``(nan, nan)`` when none is left or a metric has no episodes.
    """

    rng = np.random.default_rng(seed)
    out = {}
    for k in KEY_METRICS[style]:
        a, e = np.asarray(m.per_episode[k], float), np.asarray(expert.per_episode[k], float)
        n = min(len(a), len(e))
        if n == 0:
            out[k] = (float("nan"), float("nan"))
            continue
        idx = rng.integers(0, n, size=(n_boot, n))
        with np.errstate(invalid="ignore", divide="ignore"):
            ea, ee = np.nanmean(a[:n][idx], axis=1), np.nanmean(e[:n][idx], axis=1)
            d = (ea - ee) / np.abs(ee)
        d = d[np.isfinite(d)]
        out[k] = (float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))) if len(d) else (float("nan"), float("nan"))
    return out
