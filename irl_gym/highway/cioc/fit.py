"""CIOC on highway: learn a style reward from continuous demos, re-optimise it, compare styles.

Pipeline (all under :func:`~irl_gym.highway.cioc.demos.demo_kinematics`, other cars replaying their
recording):

1. :func:`style_windows`: record ``StyleExpert`` scenes and cut them into demo windows.
2. :func:`fit_highway`: linear CIOC (:class:`~irl_gym.cioc.linear.LinearCIOC`) on the smooth
   features of :mod:`~irl_gym.highway.cioc.features`, with a small L2 prior ``−½ λ‖θ‖²`` (a
   deterministic expert that never steers makes some lateral weights otherwise unbounded).
3. :func:`~irl_gym.highway.cioc.evaluate.reoptimise`: trajectory optimisation of the learned reward from
   held-out starts (initial actions: hold speed, no steering), and
   :func:`~irl_gym.highway.cioc.evaluate.style_episodes` turns the results into episodes for
   :func:`irl_gym.highway.metrics.style_metrics`.
4. :func:`~irl_gym.highway.cioc.evaluate.evaluate_styles`: steps 1–3 for the three styles, with the nearest
   expert of each.
5. :func:`to_linear_reward`: an :class:`irl_gym.rewards.LinearReward` over
   :class:`~irl_gym.highway.cioc.features.SmoothHighwayFeatures` for ``LearnedReward`` / SB3.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from irl_gym.highway.cioc.demos import demo_kinematics, record_scene, scene_windows
from irl_gym.highway.cioc.features import FEATURE_NAMES, SmoothHighwayFeatures, scene_features
from irl_gym.cioc.laplace import Demo
from irl_gym.cioc.linear import LinearCIOC
from irl_gym.cioc.result import CIOCResult
from irl_gym.rewards import LinearReward

Window = tuple[Demo, np.ndarray]
"""A demo and the other cars ``(T, n, 3)`` along it."""


def style_windows(style: str, seeds: Sequence[int], horizon: int = 25, config: dict | None = None, noise: float = 0.0) -> list[Window]:
    """Demo windows of ``horizon`` sub-steps (0.2 s each) from one scene per seed."""
    out: list[Window] = []
    for seed in seeds:
        out += scene_windows(record_scene(style, int(seed), config=config, noise=noise), horizon)
    if not out:
        raise ValueError(f"no demo window of {horizon} sub-steps in the scenes of seeds {list(seeds)}")
    return out


class _L2LinearCIOC(LinearCIOC):
    """``Σ_i ℒ_i(θ) − ½ λ ‖θ‖²``."""

    l2: float = 0.0

    def value_and_grad(self, theta, rho: float = 0.0):
        value, grad, grad_rho = super().value_and_grad(theta, rho)
        theta = self._theta(theta)
        return value - 0.5 * self.l2 * float(theta @ theta), grad - self.l2 * theta, grad_rho


def fit_highway(windows: Sequence[Window], l2: float = 1e-2, **fit_kwargs) -> CIOCResult:
    """Linear CIOC on :data:`~irl_gym.highway.cioc.features.FEATURE_NAMES`.

    Args:
        windows: from :func:`style_windows` (or :func:`~irl_gym.highway.cioc.demos.scene_windows`).
        l2: prior weight ``λ >= 0`` per demo (the penalty is ``½ λ N ‖θ‖²``).
        **fit_kwargs: passed to :meth:`LinearCIOC.fit`.
    """
    windows = list(windows)
    if not windows:
        raise ValueError("fit_highway needs at least one demo window")
    if l2 < 0:
        raise ValueError(f"l2 must be >= 0, got {l2}")
    cioc = _L2LinearCIOC(demo_kinematics(), [scene_features(o) for _, o in windows], [d for d, _ in windows], feature_names=FEATURE_NAMES)
    cioc.l2 = float(l2) * len(windows)
    result = cioc.fit(**fit_kwargs)
    return CIOCResult(
        weights=result.weights, feature_names=result.feature_names, loglik=result.loglik, converged=result.converged,
        rho=result.rho, iterations=result.iterations, extra={**result.extra, "l2": float(l2), "domain": "highway"},
    )


def to_linear_reward(result: CIOCResult, features: SmoothHighwayFeatures | None = None):
    """The learned reward as an :class:`irl_gym.rewards.LinearReward` over ``SmoothHighwayFeatures``."""

    if tuple(result.feature_names) != FEATURE_NAMES:
        raise ValueError(f"result is not over the highway smooth features: {result.feature_names}")
    features = SmoothHighwayFeatures() if features is None else features
    return LinearReward(result.weights.numpy(), FEATURE_NAMES, features.config())


__all__ = ["Window", "fit_highway", "style_windows", "to_linear_reward"]
