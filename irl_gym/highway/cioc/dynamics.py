"""A torch model of highway-env's ego kinematics under ``ContinuousAction``, and env helpers.

:class:`HighwayKinematics` reproduces ``highway_env.vehicle.kinematics.Vehicle.step`` (the kinematic
bicycle model with slip angle ``β = arctan(½ tan δ)``) together with ``ContinuousAction.get_action``
(the map of ``[-1, 1]`` to acceleration / steering ranges and its clipping) and
``Vehicle.clip_actions`` (acceleration limited once the speed is past ``MAX_SPEED``/``MIN_SPEED``).
One model step is one *policy* step: ``substeps`` integrations of ``dt`` seconds with the same action,
as ``AbstractEnv._simulate`` does (``simulation_frequency // policy_frequency`` frames).

State ``x = (p_x [m], p_y [m], heading [rad], speed [m/s])`` (highway-env does not wrap the heading,
nor does the model); action ``u = (throttle, steering)`` normalised, ``[-1, 1]`` mapping to
``acceleration_range`` [m/s²] and ``steering_range`` [rad]. Not modelled: crashes (highway-env then
overrides the action and moves the car by the impact) — compare only up to the first crash.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers the env ids)
import numpy as np
import torch
from torch import Tensor

from irl_gym.highway.env import ENV_ID
from irl_gym.highway.env import merge_config

CONTINUOUS_CONFIG: dict[str, Any] = {"action": {"type": "ContinuousAction"}, "observation": {"type": "Kinematics"}}
"""Overrides of ``highway-fast-v0`` for a continuous-action ego (default ranges ±5 m/s², ±π/4 rad)."""


def make_continuous_env(config: dict[str, Any] | None = None, render_mode: str | None = None) -> gym.Env:
    """``highway-fast-v0`` with ``ContinuousAction`` (``config`` overrides merged on top, nested dicts merge)."""

    if config is not None and not isinstance(config, dict):
        raise ValueError(f"env config must be a dict of highway-env options, got {type(config).__name__}")
    merged = merge_config(CONTINUOUS_CONFIG, config or {})
    if merged["action"].get("type") != "ContinuousAction":
        raise ValueError(f"make_continuous_env needs action.type 'ContinuousAction', got {merged['action'].get('type')!r}")
    return gym.make(ENV_ID, config=merged, render_mode=render_mode)


def ego_state(vehicle: Any) -> np.ndarray:
    """``(4,)`` float64 ``(p_x, p_y, heading, speed)`` of a highway-env vehicle."""
    return np.array([vehicle.position[0], vehicle.position[1], vehicle.heading, vehicle.speed], dtype=np.float64)


@dataclass(frozen=True)
class HighwayKinematics:
    """highway-env's ego bicycle model under ``ContinuousAction``, differentiable in torch.

    ``f(x (..., 4), u (..., 2)) -> (..., 4)``, see the module docstring for units.

    Attributes:
        dt: integration step ``1 / simulation_frequency`` [s].
        substeps: integrations per model step (``simulation_frequency // policy_frequency``).
        acceleration_range: ``(low, high)`` [m/s²] that throttle ``-1, 1`` map to.
        steering_range: ``(low, high)`` [rad] that steering ``-1, 1`` map to.
        clip: clip ``u`` to ``[-1, 1]`` first (``ContinuousAction(clip=True)``, the default).
        max_speed, min_speed: ``Vehicle.MAX_SPEED`` / ``MIN_SPEED`` [m/s].
        length: vehicle length [m] (the wheel base is half of it).
    """

    dt: float = 0.2
    substeps: int = 5
    acceleration_range: tuple[float, float] = (-5.0, 5.0)
    steering_range: tuple[float, float] = (-np.pi / 4, np.pi / 4)
    clip: bool = True
    max_speed: float = 40.0
    min_speed: float = -40.0
    length: float = 5.0
    state_dim: int = 4
    action_dim: int = 2

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise ValueError(f"HighwayKinematics.dt must be > 0 s, got {self.dt}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"HighwayKinematics.substeps must be an integer >= 1, got {self.substeps}")
        for name in ("acceleration_range", "steering_range"):
            lo, hi = getattr(self, name)
            if not hi > lo:
                raise ValueError(f"HighwayKinematics.{name} must be (low, high) with high > low, got {(lo, hi)}")
            object.__setattr__(self, name, (float(lo), float(hi)))
        if not self.max_speed > self.min_speed:
            raise ValueError(f"max_speed must exceed min_speed, got {self.max_speed} <= {self.min_speed}")

    @classmethod
    def from_env(cls, env: gym.Env, clip: bool | None = None) -> "HighwayKinematics":
        """The model of ``env``'s ego (a ``ContinuousAction`` env: its ranges, frequencies, speed limits)."""
        u = env.unwrapped
        action_type = u.action_type
        if not hasattr(action_type, "acceleration_range"):
            raise ValueError(f"from_env needs a ContinuousAction env, got {type(action_type).__name__}")
        sim, pol = int(u.config["simulation_frequency"]), int(u.config["policy_frequency"])
        ego = u.vehicle
        min_speed, max_speed = action_type.speed_range or (ego.MIN_SPEED, ego.MAX_SPEED)
        return cls(
            dt=1.0 / sim,
            substeps=sim // pol,
            acceleration_range=tuple(action_type.acceleration_range),
            steering_range=tuple(action_type.steering_range),
            clip=action_type.clip if clip is None else clip,
            max_speed=float(max_speed),
            min_speed=float(min_speed),
            length=float(ego.LENGTH),
        )

    def physical(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """``(acceleration [m/s²], steering [rad])`` of normalised actions ``u (..., 2)`` (``utils.lmap``)."""
        if self.clip:
            u = torch.clamp(u, -1.0, 1.0)
        (a0, a1), (s0, s1) = self.acceleration_range, self.steering_range
        return a0 + (u[..., 0] + 1.0) * (a1 - a0) / 2.0, s0 + (u[..., 1] + 1.0) * (s1 - s0) / 2.0

    def normalise(self, acceleration: Tensor | np.ndarray, steering: Tensor | np.ndarray) -> Tensor:
        """Inverse of :meth:`physical` (without clipping): ``(..., 2)`` float64 normalised actions."""
        (a0, a1), (s0, s1) = self.acceleration_range, self.steering_range
        acc = torch.as_tensor(acceleration, dtype=torch.float64)
        steer = torch.as_tensor(steering, dtype=torch.float64)
        return torch.stack([(acc - a0) * 2.0 / (a1 - a0) - 1.0, (steer - s0) * 2.0 / (s1 - s0) - 1.0], dim=-1)

    def __call__(self, x: Tensor, u: Tensor) -> Tensor:
        acc, steer = self.physical(u)
        beta = torch.atan(0.5 * torch.tan(steer))
        px, py, heading, speed = x.unbind(-1)
        for _ in range(self.substeps):
            # Vehicle.clip_actions limits the acceleration past the speed limits *in place*: the
            # clipped value is what the following sub-steps of the same policy step start from.
            acc = torch.where(
                speed > self.max_speed,
                torch.minimum(acc, self.max_speed - speed),
                torch.where(speed < self.min_speed, torch.maximum(acc, self.min_speed - speed), acc),
            )
            px = px + speed * torch.cos(heading + beta) * self.dt
            py = py + speed * torch.sin(heading + beta) * self.dt
            heading = heading + speed * torch.sin(beta) / (self.length / 2.0) * self.dt
            speed = speed + acc * self.dt
        return torch.stack([px, py, heading, speed], dim=-1)
