"""Smooth highway features for CIOC, in torch, and the same features as an env feature map.

:func:`smooth_features` scores ego states and normalised actions against the other cars at the same
instants (the recorded trajectories of a scene). Every feature is smooth (C∞) in the ego state and
action, so CIOC's second-order model and trajectory optimisation apply. There is deliberately no heading
cost: with one, the learned rewards make the experts' lane changes too costly to re-optimise into
(the aggressive style then never passes). In vector order
(``dx, dy`` = other car minus ego centre, in m):

=====================  =====================================================================
``speed``              forward speed / 40 m/s
``neg_speed_sq``       −(speed / 40 m/s)²  (with ``speed``: any preferred speed)
``neg_lane_offset``    −sin²(π y / w): 0 at lane centres, −1 on lane lines (w = lane width)
``neg_off_road``       −softplus²(distance beyond the outer lane centres, m)
``neg_accel_sq``       −(normalised acceleration)²  (1 = 5 m/s²)
``neg_steer_sq``       −(normalised steering / 0.1)²
``front_close``        Σ_cars m(dy)·σ(dx / 2 m)·exp(−½(dx / 20 m)²), m(dy) = exp(−½(dy / 1.5 m)²)
``rear_close``         same with σ(−dx / 2 m) (a car close behind in the ego lane)
``side_close``         Σ_cars exp(−½((|dy|−w) / 1.5 m)²)·exp(−½(dx / 20 m)²) (|dy| smoothed)
``neg_overlap``        −Σ_cars exp(−½(dx / 5 m)² − ½(dy / 2 m)²) (collision proximity)
=====================  =====================================================================

:class:`SmoothHighwayFeatures` computes the same vector from a live env (ego from ``env.vehicle``,
other cars from ``env.road``) for :class:`wrappers.LearnedReward`; register kind ``"highway_smooth"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from irl_gym.features.base import register_feature_map

FEATURE_NAMES: tuple[str, ...] = (
    "speed",
    "neg_speed_sq",
    "neg_lane_offset",
    "neg_off_road",
    "neg_accel_sq",
    "neg_steer_sq",
    "front_close",
    "rear_close",
    "side_close",
    "neg_overlap",
)
SPEED_SCALE = 40.0
STEER_SCALE = 0.1
LONG_SCALE = 20.0
LANE_SIGMA = 1.5


def smooth_features(X: Tensor, U: Tensor, others: Tensor, lane_width: float = 4.0, lanes_count: int = 3) -> Tensor:
    """``(R, 10)`` features (see the module table).

    Args:
        X: ``(R, 4)`` ego ``(x, y, heading, speed)`` after each action.
        U: ``(R, 2)`` normalised ``(acceleration, steering)``.
        others: ``(R, n, 3)`` other cars ``(x, y, forward speed)`` at the same instants.
        lane_width: [m]; lane ``i``'s centre is at ``y = i·lane_width``.
        lanes_count: number of lanes (for ``neg_off_road``).
    """
    others = torch.as_tensor(others, dtype=X.dtype)
    if X.ndim != 2 or U.ndim != 2 or others.ndim != 3 or others.shape[0] != X.shape[0]:
        raise ValueError(f"need X (R, 4), U (R, 2), others (R, n, 3), got {tuple(X.shape)}, {tuple(U.shape)}, {tuple(others.shape)}")
    y, heading, v = X[:, 1], X[:, 2], X[:, 3]
    speed = v * torch.cos(heading) / SPEED_SCALE
    beyond = torch.nn.functional.softplus(y - (lanes_count - 1) * lane_width, beta=2.0) + torch.nn.functional.softplus(-y, beta=2.0)
    dx = others[..., 0] - X[:, None, 0]
    dy = others[..., 1] - X[:, None, 1]
    long = torch.exp(-0.5 * (dx / LONG_SCALE) ** 2)
    same = torch.exp(-0.5 * (dy / LANE_SIGMA) ** 2)
    abs_dy = torch.sqrt(dy**2 + 0.01)
    side = torch.exp(-0.5 * ((abs_dy - lane_width) / LANE_SIGMA) ** 2)
    cols = [
        speed,
        -(speed**2),
        -torch.sin(torch.pi * y / lane_width) ** 2,
        -(beyond**2),
        -(U[:, 0] ** 2),
        -((U[:, 1] / STEER_SCALE) ** 2),
        (same * torch.sigmoid(dx / 2.0) * long).sum(-1),
        (same * torch.sigmoid(-dx / 2.0) * long).sum(-1),
        (side * long).sum(-1),
        -torch.exp(-0.5 * (dx / 5.0) ** 2 - 0.5 * (dy / 2.0) ** 2).sum(-1),
    ]
    return torch.stack(cols, dim=-1)


def scene_features(others: np.ndarray | Tensor, lane_width: float = 4.0, lanes_count: int = 3):
    """CIOC stage features ``φ(X, U, t) -> (T, 10)`` for one demo window; ``others (T, n, 3)``."""
    others = torch.as_tensor(np.asarray(others), dtype=torch.float64)
    return lambda X, U, t: smooth_features(X, U, others[t], lane_width, lanes_count)


@register_feature_map("highway_smooth")
class SmoothHighwayFeatures:
    """:func:`smooth_features` of a live highway-env transition (after the step).

    The action is read from the ego (``vehicle.action``, the last applied acceleration / steering), so
    the map works under ``ContinuousAction`` and ``DiscreteMetaAction`` alike.

    Args:
        acceleration_scale: m/s² per unit normalised acceleration (ContinuousAction's 5).
        steering_scale: rad per unit normalised steering (ContinuousAction's π/4).
        lane_width, lanes_count: road geometry (highway-fast: 4 m, 3 lanes).
    """

    names = FEATURE_NAMES

    def __init__(self, acceleration_scale: float = 5.0, steering_scale: float = float(np.pi / 4), lane_width: float = 4.0, lanes_count: int = 3):
        if not (acceleration_scale > 0 and steering_scale > 0 and lane_width > 0 and lanes_count >= 1):
            raise ValueError("SmoothHighwayFeatures: scales and lane_width must be > 0, lanes_count >= 1")
        self.acceleration_scale, self.steering_scale = float(acceleration_scale), float(steering_scale)
        self.lane_width, self.lanes_count = float(lane_width), int(lanes_count)

    @property
    def dim(self) -> int:
        return len(self.names)

    def config(self) -> dict[str, Any]:
        return {
            "kind": "highway_smooth",
            "acceleration_scale": self.acceleration_scale,
            "steering_scale": self.steering_scale,
            "lane_width": self.lane_width,
            "lanes_count": self.lanes_count,
        }

    def reset(self, env: Any, obs: Any = None) -> None:
        """No per-episode memory."""

    def __call__(self, obs: Any, action: Any, next_obs: Any, env: Any = None) -> np.ndarray:
        u = getattr(env, "unwrapped", env)
        if getattr(u, "vehicle", None) is None or getattr(u, "road", None) is None:
            raise ValueError("SmoothHighwayFeatures reads the simulator: pass the highway env as env=")
        ego = u.vehicle
        X = torch.tensor([[ego.position[0], ego.position[1], ego.heading, ego.speed]], dtype=torch.float64)
        U = torch.tensor([[ego.action["acceleration"] / self.acceleration_scale, ego.action["steering"] / self.steering_scale]], dtype=torch.float64)
        others = [[v.position[0], v.position[1], v.speed * np.cos(v.heading)] for v in u.road.vehicles if v is not ego]
        O = torch.tensor(others, dtype=torch.float64).reshape(1, -1, 3)
        return smooth_features(X, U, O, self.lane_width, self.lanes_count)[0].numpy()
