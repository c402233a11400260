"""Compare driving styles: a normalised distance between style metrics, and the nearest expert.

The distance between an agent's and an expert's metric means is

    dist(a, e) = sqrt( mean_k ((a_k - e_k) / s_k)^2 )

over the metric keys k, where ``s_k`` is the spread (max - min) of the three experts' means on key k, so
every metric counts equally whatever its unit. Keys on which the experts do not differ (spread ~ 0, e.g.
``collision_rate`` when no expert crashes) carry no style and are left out; ``collision_rate`` is left
out by default anyway, since it is a safety measure, reported separately, not a style.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

STYLE_KEYS: tuple[str, ...] = (
    "speed_kph",
    "time_behind",
    "time_in_front",
    "lane_changes_per_min",
    "mean_clearance_m",
    "mean_headway_s",
)


def _means(m) -> Mapping[str, float]:
    return m.mean if hasattr(m, "mean") and not callable(m.mean) else m


def metric_scales(experts: Mapping[str, object], keys: Sequence[str] = STYLE_KEYS) -> dict[str, float]:
    """Spread of the experts' means per key (keys with spread < 1e-9 are dropped)."""
    out = {}
    for k in keys:
        vals = [float(_means(m)[k]) for m in experts.values()]
        spread = max(vals) - min(vals)
        if spread > 1e-9:
            out[k] = spread
    return out


def style_distance(agent, expert, scales: Mapping[str, float]) -> float:
    """Normalised RMS distance between two metric sets (``StyleMetrics`` or ``{key: mean}``)."""
    a, e = _means(agent), _means(expert)
    if not scales:
        raise ValueError("style_distance: no metric separates the experts (empty scales)")
    return float(np.sqrt(np.mean([((float(a[k]) - float(e[k])) / s) ** 2 for k, s in scales.items()])))


def nearest_expert(agent, experts: Mapping[str, object], keys: Sequence[str] = STYLE_KEYS) -> tuple[str, dict[str, float]]:
    """``(name of the nearest expert, {expert: distance})``."""
    scales = metric_scales(experts, keys)
    d = {name: style_distance(agent, m, scales) for name, m in experts.items()}
    return min(d, key=d.get), d
