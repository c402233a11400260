"""Continuous-action highway demos for CIOC, and style measurements of model trajectories.

:func:`record_scene` drives a :class:`~irl_gym.highway.experts.StyleExpert` in the shared
``DiscreteMetaAction`` env and records, at every *simulation* sub-step (``dt = 1/simulation_frequency``,
0.2 s on highway-fast), the ego state, the low-level ``(acceleration, steering)`` that highway-env's
controller applied (after ``Vehicle.clip_actions``) and every other car's ``(x, y, forward speed)``.
Under :func:`demo_kinematics` (one sub-step per model step, no ``[-1, 1]`` clip: the controller
commands up to ±π/3 rad and beyond ±5 m/s²) the recorded actions reproduce the recorded ego states.

:func:`scene_windows` cuts a scene into CIOC demos (the other cars follow their recording, as in
Levine & Koltun 2012); :func:`trajectory_episode` turns an ego trajectory among recorded cars into an
episode with the measurements :func:`irl_gym.highway.metrics.style_metrics` reads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from irl_gym.episodes import run_episode
from irl_gym.highway.cioc.dynamics import HighwayKinematics, ego_state
from irl_gym.cioc.laplace import Demo
from irl_gym.highway import make_highway_env
from irl_gym.highway.experts import StyleExpert

CAR_LENGTH_M = 5.0
CAR_WIDTH_M = 2.0
LANE_WIDTH_M = 4.0
GAP_CAP_M = 200.0


def demo_kinematics(simulation_frequency: int = 5) -> HighwayKinematics:
    """The model of recorded sub-steps: ``dt = 1/simulation_frequency``, 1 sub-step, unclipped actions."""
    return HighwayKinematics(dt=1.0 / simulation_frequency, substeps=1, clip=False)


@dataclass(frozen=True)
class HighwayScene:
    """One expert episode at sub-step resolution.

    Attributes:
        style: expert style name; seed: env reset seed.
        dt: sub-step length [s].
        ego: ``(T+1, 4)`` ego states ``(x, y, heading, speed)``, row 0 the start.
        actions: ``(T, 2)`` normalised ``(acceleration/5, steering/(π/4))`` applied from ``ego[t]``.
        others: ``(T+1, n, 3)`` other cars' ``(x [m], y [m], forward speed [m/s])``.
        crashed: the episode ended in a crash (``ego`` stops before it).
    """

    style: str
    seed: int
    dt: float
    ego: np.ndarray
    actions: np.ndarray
    others: np.ndarray
    crashed: bool


def _others(road, ego) -> np.ndarray:
    return np.array(
        [[v.position[0], v.position[1], v.speed * np.cos(v.heading)] for v in road.vehicles if v is not ego], dtype=np.float64
    ).reshape(-1, 3)


def record_scene(style: str, seed: int, config: dict | None = None, noise: float = 0.0, max_steps: int | None = None) -> HighwayScene:
    """Run ``StyleExpert(style)`` from ``env.reset(seed=seed)`` and record every sub-step.

    The recording stops before the first crash (the crash step's states are not modelled).
    """

    env = make_highway_env(config)
    model = demo_kinematics(int(env.unwrapped.config["simulation_frequency"]))
    expert = StyleExpert(style, noise=noise, seed=seed)
    states, acts, others = [], [], []
    hold: dict = {}

    def on_reset(obs, info):  # record every simulator sub-step of the ego through road.step
        road, ego = env.unwrapped.road, env.unwrapped.vehicle
        hold["ego"] = ego
        states.append(ego_state(ego))
        others.append(_others(road, ego))
        original = road.step

        def recording_step(dt: float) -> None:
            original(dt)
            if not ego.crashed:
                acts.append([ego.action["acceleration"], ego.action["steering"]])  # as applied (clipped in place)
                states.append(ego_state(ego))
                others.append(_others(road, ego))

        road.step = recording_step

    run_episode(env, expert, seed=seed, max_steps=max_steps, on_reset=on_reset)
    crashed = bool(hold["ego"].crashed)
    env.close()
    n = min(len(o) for o in others)
    actions = model.normalise(*np.asarray(acts, dtype=np.float64).reshape(-1, 2).T).numpy()
    return HighwayScene(style, int(seed), model.dt, np.array(states), actions, np.stack([o[:n] for o in others]), crashed)


def scene_windows(scene: HighwayScene, horizon: int, stride: int | None = None) -> list[tuple[Demo, np.ndarray]]:
    """``(Demo, others (horizon, n, 3))`` for windows of ``horizon`` sub-steps; ``others[t]`` goes with ``x_t``."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1 sub-step, got {horizon}")
    stride = horizon if stride is None else stride
    out = []
    for s in range(0, len(scene.actions) - horizon + 1, stride):
        demo = Demo(torch.as_tensor(scene.ego[s]), torch.as_tensor(scene.actions[s : s + horizon]))
        out.append((demo, scene.others[s + 1 : s + 1 + horizon]))
    return out


@dataclass(frozen=True)
class TrajectoryEpisode:
    """An episode built from a trajectory, readable by :func:`irl_gym.highway.metrics.style_metrics`."""

    measurements: np.ndarray
    measurement_names: tuple[str, ...]
    terminated: bool


MEASUREMENT_NAMES = ("time_s", "speed_mps", "lane_change", "front_headway_s", "rear_headway_s", "clearance_m", "crashed")


def trajectory_episode(states: np.ndarray, others: np.ndarray, dt: float, lane_width: float = LANE_WIDTH_M) -> TrajectoryEpisode:
    """Style measurements of ego ``states (T, 4)`` among recorded ``others (T, n, 3)``.

    Lane index = nearest lane centre (``round(y / lane_width)``); gaps are bumper gaps to cars whose
    centre is in the ego's lane; a crash is a bounding-box overlap (the episode is cut there).
    """
    states, others = np.asarray(states, dtype=np.float64), np.asarray(others, dtype=np.float64)
    if states.ndim != 2 or others.ndim != 3 or len(states) != len(others):
        raise ValueError(f"need states (T, 4) and others (T, n, 3), got {states.shape} and {others.shape}")
    lane = np.round(states[:, 1] / lane_width)
    dx = others[..., 0] - states[:, None, 0]
    dy = others[..., 1] - states[:, None, 1]
    same = np.round(others[..., 1] / lane_width) == lane[:, None]
    hit = (np.abs(dx) < CAR_LENGTH_M) & (np.abs(dy) < CAR_WIDTH_M)
    crash_at = np.flatnonzero(hit.any(-1))
    T = len(states) if len(crash_at) == 0 else int(crash_at[0]) + 1
    speed = states[:, 3] * np.cos(states[:, 2])
    front_gap = np.where(same & (dx > 0), dx - CAR_LENGTH_M, np.inf).min(-1)
    rear_gap = np.where(same & (dx < 0), -dx - CAR_LENGTH_M, np.inf)
    rear_speed = np.where(np.isfinite(rear_gap), others[..., 2], 1.0)
    rear_idx = rear_gap.argmin(-1)
    rows = np.arange(len(states))
    front_hw = np.minimum(np.maximum(front_gap, 0.0), GAP_CAP_M) / np.maximum(speed, 1e-3)
    rear_hw = np.minimum(np.maximum(rear_gap[rows, rear_idx], 0.0), GAP_CAP_M) / np.maximum(rear_speed[rows, rear_idx], 1e-3)
    clearance = np.minimum(np.sqrt(dx**2 + dy**2).min(-1) if others.shape[1] else np.full(len(states), GAP_CAP_M), GAP_CAP_M)
    change = np.concatenate([[0.0], (np.diff(lane) != 0).astype(float)])
    crashed = np.zeros(len(states))
    crashed[T - 1] = float(len(crash_at) > 0)
    time_s = dt * (1 + np.arange(len(states)))
    meas = np.stack([time_s, speed, change, front_hw, rear_hw, clearance, crashed], -1)[:T]
    return TrajectoryEpisode(meas, MEASUREMENT_NAMES, bool(len(crash_at)))


def save_scene(scene: HighwayScene, path) -> None:
    """Write ``scene`` to ``path`` (``.npz``, no pickle)."""
    meta = np.array([scene.style, str(scene.seed), repr(scene.dt), str(int(scene.crashed))])
    np.savez(path, meta=meta, ego=scene.ego, actions=scene.actions, others=scene.others)


def load_scene(path) -> HighwayScene:
    """Read a scene written by :func:`save_scene`."""
    with np.load(path, allow_pickle=False) as data:
        missing = {"meta", "ego", "actions", "others"} - set(data.files)
        if missing:
            raise ValueError(f"{path}: not a CIOC highway scene (missing {sorted(missing)})")
        style, seed, dt, crashed = (str(x) for x in data["meta"])
        return HighwayScene(style, int(seed), float(dt), data["ego"], data["actions"], data["others"], crashed == "1")
