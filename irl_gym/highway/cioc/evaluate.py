"""Evaluate highway CIOC rewards by what they drive: re-optimised trajectories in the demos' scenes, and their
style metrics against the experts' (:func:`evaluate_styles`)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from irl_gym.cioc.dynamics import rollout
from irl_gym.cioc.result import CIOCResult
from irl_gym.cioc.trajopt import optimize_actions
from irl_gym.highway.cioc.demos import demo_kinematics, record_scene, scene_windows, trajectory_episode
from irl_gym.highway.cioc.features import scene_features
from irl_gym.highway.cioc.fit import Window, fit_highway
from irl_gym.highway.cioc import gp as highway_gp
from irl_gym.cioc.linear import linear_reward
from irl_gym.highway.comparison import nearest_expert
from irl_gym.highway.experts import STYLES
from irl_gym.highway.metrics import style_metrics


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

            reward = highway_gp.gp_window_reward(result, others)
        else:
            reward = linear_reward(scene_features(others), result.weights)
        starts = initial_actions(demo.horizon)
        res = optimize_actions(model, reward, demo.x0.expand(len(starts), -1), starts, max_iter=max_iter)
        out.append(res.states[int(torch.argmax(res.reward))].numpy())
    return out


def style_episodes(states: Sequence[np.ndarray], windows: Sequence[Window], dt: float = 0.2) -> list:
    """Episodes (for ``style_metrics``) of ego ``states`` among each window's recorded cars."""
    return [trajectory_episode(s, o, dt) for s, (_, o) in zip(states, windows)]


def demo_episodes(windows: Sequence[Window], dt: float = 0.2) -> list:
    """Episodes of the demos themselves (the expert's reference style on the same windows)."""
    model = demo_kinematics(round(1.0 / dt))

    return [trajectory_episode(rollout(model, d.x0, d.actions).numpy(), o, dt) for d, o in windows]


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

    fit = highway_gp.fit_highway_gp if reward == "gp" else fit_highway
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
