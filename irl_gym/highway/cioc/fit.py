"""CIOC on highway: learn a style reward from continuous demos, re-optimise it, compare styles.

Pipeline (all under :func:`~irl_gym.highway.cioc.demos.demo_kinematics`, other cars replaying their
recording):

1. :func:`style_windows`: record ``StyleExpert`` scenes and cut them into demo windows.
2. :func:`fit_highway`: linear CIOC (:class:`~irl_gym.cioc.linear.LinearCIOC`) on the smooth
   features of :mod:`~irl_gym.highway.cioc.features`, with a small L2 prior ``−½ λ‖θ‖²`` (a
   deterministic expert that never steers makes some lateral weights otherwise unbounded).
3. :func:`reoptimise`: trajectory optimisation of the learned reward from held-out starts (initial
   actions: hold speed, no steering), and :func:`style_episodes` turns the results into episodes for
   :func:`irl_gym.highway.metrics.style_metrics`.
4. :func:`evaluate_styles`: steps 1–3 for the three styles, with the nearest expert of each.
5. :func:`to_linear_reward`: an :class:`irl_gym.rewards.LinearReward` over
   :class:`~irl_gym.highway.cioc.features.SmoothHighwayFeatures` for ``LearnedReward`` / SB3.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from irl_gym.highway.cioc.demos import HighwayScene, demo_kinematics, record_scene, scene_windows, trajectory_episode
from irl_gym.highway.cioc.features import FEATURE_NAMES, SmoothHighwayFeatures, scene_features
from irl_gym.cioc.laplace import Demo
from irl_gym.cioc.linear import LinearCIOC, linear_reward
from irl_gym.cioc.result import CIOCResult
from irl_gym.cioc.trajopt import optimize_actions
from irl_gym.highway.experts import STYLES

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


def initial_actions(horizon: int, steer: float = 0.03, ramp: int = 5) -> torch.Tensor:
    """``(3, horizon, 2)`` planner starts (not from any demo): keep lane, and a left and a right
    lane-change manoeuvre (normalised steering ``∓steer`` for ``ramp`` sub-steps, then back)."""
    out = torch.zeros(3, horizon, 2, dtype=torch.float64)
    for row, sign in ((1, -1.0), (2, 1.0)):
        out[row, :ramp, 1] = sign * steer
        out[row, ramp : 2 * ramp, 1] = -sign * steer
    return out


def reoptimise(result: CIOCResult, windows: Sequence[Window], max_iter: int = 50) -> list[np.ndarray]:
    """Ego states ``(T, 4)`` per window maximising the learned reward from the window's start.

    ``result``: a linear fit (:func:`fit_highway`) or a GP fit
    (:func:`~irl_gym.highway.cioc.gp.fit_highway_gp`). Newton from the three :func:`initial_actions`
    starts; the local optimum with the highest learned reward is kept. The other cars replay their
    recording.
    """
    model = demo_kinematics()
    out = []
    for demo, others in windows:
        if result.gp is not None:
            from irl_gym.highway.cioc.gp import gp_window_reward

            reward = gp_window_reward(result, others)
        else:
            reward = linear_reward(scene_features(others), result.weights)
        starts = initial_actions(demo.horizon)
        res = optimize_actions(model, reward, demo.x0.expand(len(starts), -1), starts, max_iter=max_iter)
        out.append(res.states[int(torch.argmax(res.reward))].numpy())
    return out


def window_loglik(result: CIOCResult, windows: Sequence[Window]) -> torch.Tensor:
    """Per-window Laplace log-likelihood ``(N,)`` of a fit (linear or GP; no prior terms) on ``windows``,
    e.g. held-out ones; ``-inf`` where the learned reward is not concave enough at the demo (``−H`` not
    positive definite)."""
    windows = list(windows)
    demos = [d for d, _ in windows]
    if result.gp is None:
        cioc = LinearCIOC(demo_kinematics(), [scene_features(o) for _, o in windows], demos, feature_names=FEATURE_NAMES)
        return cioc.loglik(result.weights)
    from irl_gym.cioc.gp import GPCIOC
    from irl_gym.highway.cioc.gp import _split

    parts = [_split(o, result.feature_names) for _, o in windows]
    cioc = GPCIOC(demo_kinematics(), [p[0] for p in parts], demos, linear_features=[p[1] for p in parts], num_inducing=2)
    g = result.gp
    cioc.inducing = g.inducing
    params = torch.cat([g.values, g.log_lambda, torch.tensor([g.log_beta], dtype=torch.float64), result.weights])
    with torch.no_grad():
        return cioc.loglik(params)


def style_episodes(states: Sequence[np.ndarray], windows: Sequence[Window], dt: float = 0.2) -> list:
    """Episodes (for ``style_metrics``) of ego ``states`` among each window's recorded cars."""
    return [trajectory_episode(s, o, dt) for s, (_, o) in zip(states, windows)]


def demo_episodes(windows: Sequence[Window], dt: float = 0.2) -> list:
    """Episodes of the demos themselves (the expert's reference style on the same windows)."""
    model = demo_kinematics(round(1.0 / dt))
    from irl_gym.cioc.dynamics import rollout

    return [trajectory_episode(rollout(model, d.x0, d.actions).numpy(), o, dt) for d, o in windows]


def to_linear_reward(result: CIOCResult, features: SmoothHighwayFeatures | None = None):
    """The learned reward as an :class:`irl_gym.rewards.LinearReward` over ``SmoothHighwayFeatures``."""
    from irl_gym.rewards import LinearReward

    if tuple(result.feature_names) != FEATURE_NAMES:
        raise ValueError(f"result is not over the highway smooth features: {result.feature_names}")
    features = SmoothHighwayFeatures() if features is None else features
    return LinearReward(result.weights.numpy(), FEATURE_NAMES, features.config())




def evaluate_styles(
    train_seeds: Sequence[int] = (0, 1, 2, 3),
    test_seeds: Sequence[int] = (10, 11),
    *,
    styles: Sequence[str] = STYLES,
    horizon: int = 25,
    l2: float = 1e-3,
    max_iter: int = 30,
    reward: str = "linear",
    scenes: dict | None = None,
    gp_kwargs: dict | None = None,
) -> dict:
    """Fit each style on ``train_seeds`` scenes, re-optimise it from ``test_seeds`` windows' starts.

    ``reward``: ``"linear"`` (:func:`fit_highway`) or ``"gp"``
    (:func:`~irl_gym.highway.cioc.gp.fit_highway_gp`). ``scenes``: optional ``{(style, seed):
    HighwayScene}`` already recorded (e.g. loaded with :func:`~irl_gym.highway.cioc.demos.load_scene`);
    missing ones are recorded. ``gp_kwargs``: passed to ``fit_highway_gp`` (e.g. ``beta=None`` for the
    fit without capacity selection); its selection folds are the ``train_seeds`` scenes.

    Returns ``{"fits": {style: CIOCResult}, "experts": {style: StyleMetrics of the held-out demos},
    "learned": {style: StyleMetrics of the re-optimised trajectories}, "nearest": {style: (name,
    {expert: distance})}}`` (:func:`irl_gym.highway.comparison.nearest_expert`, default style keys); the
    experts are all three styles whichever ``styles`` are fitted.
    """
    from irl_gym.highway.comparison import nearest_expert
    from irl_gym.highway.metrics import style_metrics

    if reward not in ("linear", "gp"):
        raise ValueError(f"reward must be 'linear' or 'gp', got {reward!r}")
    scenes = {} if scenes is None else scenes
    gp_kwargs = {} if gp_kwargs is None else dict(gp_kwargs)

    def windows(style, seeds):
        out = []
        for seed in seeds:
            scene = scenes.get((style, int(seed)))
            out += scene_windows(scene if scene is not None else record_scene(style, int(seed)), horizon)
        return out

    if reward == "gp":
        from irl_gym.highway.cioc.gp import fit_highway_gp as fit
    else:
        fit = fit_highway
    fits, experts, learned = {}, {}, {}
    # The experts compared against are always all three styles (and any other fitted one).
    test = {s: windows(s, test_seeds) for s in dict.fromkeys([*STYLES, *styles])}
    experts = {s: style_metrics(demo_episodes(w)) for s, w in test.items()}
    for s in styles:
        if reward == "gp":  # folds of the capacity selection: the train seeds' scenes (never test_seeds)
            per_seed = [(seed, windows(s, [seed])) for seed in train_seeds]
            fits[s] = fit([w for _, ws in per_seed for w in ws], l2=l2, groups=[seed for seed, ws in per_seed for _ in ws], **gp_kwargs)
        else:
            fits[s] = fit(windows(s, train_seeds), l2=l2)
    for s in styles:
        learned[s] = style_metrics(style_episodes(reoptimise(fits[s], test[s], max_iter=max_iter), test[s]))
    return {"fits": fits, "experts": experts, "learned": learned, "nearest": {s: nearest_expert(learned[s], experts) for s in styles}}


__all__ = [
    "evaluate_styles", "HighwayScene", "window_loglik", "demo_episodes", "fit_highway", "reoptimise", "style_episodes", "style_windows", "to_linear_reward"]
