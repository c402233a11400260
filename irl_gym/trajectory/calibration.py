"""Planner calibration: move linear cost weights the least so that the demos score at least as well as each
planned set of trajectories, on average.

MaxEnt IRL over candidate sets matches the demos' feature expectations under its own soft distribution; a strong
planner takes the argmax, and the two can differ (a style whose key metric is a count, like lane changes, is
where it shows). Calibration closes the loop with the planner itself, as apprenticeship learning does (Abbeel & Ng,
2004): plan from every demo's start under the current cost, and when the plans score above the demos, project
the cost onto the half-spaces

    w . g_k >= c_k,    g_k = mean_i (phi(plan_k,i) - phi(demo_i)) / H,    c_k = margin,

one per planned set k (the demos' mean feature sums cost no more than the plans', by ``margin`` per step), with
the least change to the starting weights in standardised units (each feature scaled by its spread over the
demos and candidates, the scale the MaxEnt fit regularises in). The projection is a small quadratic programme,
solved by Hildreth's row-action method on its dual (exact in the limit; a few hundred sweeps over a handful of
constraints).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Projection:
    """:func:`project_cost` 's result: the weights, how far they moved, and how well the constraints hold."""

    cost_weights: np.ndarray
    change: float  #: ||(w - w0) * scale||, the standardised distance moved
    start_norm: float  #: ||w0 * scale||
    violation: float  #: the largest ``c_k - w . g_k`` left (<= ~0 when every constraint holds)
    active: int  #: constraints with a positive multiplier (binding)
    sweeps: int


def project_cost(w0: np.ndarray, gaps: np.ndarray, margins: np.ndarray | float, scale: np.ndarray, *,
                 tol: float = 1e-10, max_sweeps: int = 10_000) -> Projection:
    """The cost weights nearest ``w0`` (in the metric ``sum_j ((w_j - w0_j) scale_j)^2``) with ``w . g_k >= c_k``.

    Args:
        w0: ``(d,)`` starting cost weights (original units).
        gaps: ``(K, d)`` one row per constraint, ``g_k``.
        margins: ``(K,)`` or a scalar, ``c_k``.
        scale: ``(d,)`` positive per-feature scales (standardised weight = ``w * scale``).
        tol: stop when no constraint is violated by more than this (relative to ``|c_k| + |g_k . w|``) and the
            multipliers have settled.
        max_sweeps: cap on Hildreth sweeps (an infeasible set of constraints never settles).

    Example:
        >>> p = project_cost(np.array([1.0, 0.0]), np.array([[0.0, 1.0]]), 1.0, np.ones(2))
        >>> p.cost_weights.round(6).tolist(), p.active
        ([1.0, 1.0], 1)
    """
    w0 = np.asarray(w0, dtype=np.float64)
    G = np.atleast_2d(np.asarray(gaps, dtype=np.float64))
    scale = np.asarray(scale, dtype=np.float64)
    if G.shape[1:] != w0.shape or scale.shape != w0.shape:
        raise ValueError(f"project_cost: gaps must be (K, {w0.shape[0]}) and scale ({w0.shape[0]},), got {G.shape}, {scale.shape}")
    if not np.all(scale > 0):
        raise ValueError("project_cost: scale must be positive")
    c = np.broadcast_to(np.asarray(margins, dtype=np.float64), (len(G),)).copy()
    # standardised coordinates: v = w * scale, h_k = g_k / scale, so that w . g_k = v . h_k
    v0 = w0 * scale
    Hs = G / scale
    norms = np.einsum("kd,kd->k", Hs, Hs)
    lam = np.zeros(len(G))
    v = v0.copy()
    sweeps = 0
    for sweeps in range(1, max_sweeps + 1):
        moved = 0.0
        for k in range(len(G)):
            if norms[k] <= 0:
                continue
            new = max(0.0, lam[k] + (c[k] - Hs[k] @ v) / norms[k])
            step = new - lam[k]
            if step:
                v += step * Hs[k]
                lam[k] = new
                moved = max(moved, abs(step) * np.sqrt(norms[k]))
        slack = c - Hs @ v
        if moved <= tol * (1.0 + np.linalg.norm(v)) and (len(G) == 0 or np.max(slack) <= tol * (1.0 + np.max(np.abs(c)))):
            break
    slack = c - Hs @ v
    return Projection(cost_weights=v / scale, change=float(np.linalg.norm(v - v0)), start_norm=float(np.linalg.norm(v0)),
                      violation=float(np.max(slack)) if len(G) else 0.0, active=int(np.sum(lam > 0)), sweeps=sweeps)
