"""PointMass: a 2-D point mass reaching a goal among disc obstacles, with scene markers for registration.

The scene — goal, obstacles and a set of markers (points on the goal, the obstacles' rims and the corners
of the "pad" they sit on) — is what trajectory transfer registers (:mod:`irl_gym.transfer`); the goal and
obstacles are what trajectory adaptation constrains (:mod:`irl_gym.adaptation`). Scenes are passed as
``reset(options=scene.to_options())``, so recorded demos keep theirs.

Dynamics (semi-implicit Euler, ``dt = 0.05 s``): ``v ← clip_speed(v + dt·a_max·u)``, ``p ← p + dt·v``, with
``u ∈ [−1, 1]²``, ``a_max = 2 m/s²``, speed ≤ 1 m/s, positions in the ``[−1, 1]² m`` workspace (walls stop
the point). An episode terminates on reaching the goal (``‖p − g‖ ≤ goal_radius``: ``info["success"]``) or
entering an obstacle (``info["collision"]``), and is truncated after ``max_steps``.

Example:
    >>> import gymnasium as gym, irl_gym
    >>> from irl_gym.envs.point_mass import ModulationExpert, run_episode
    >>> env = gym.make("irl_gym/PointMass-v0")
    >>> out = run_episode(env, ModulationExpert(), seed=0)
    >>> out["success"], out["collision"]
    (True, False)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from irl_gym import episodes
from wrappers import RecordDemonstrations

DT = 0.05  #: s per step
MAX_ACCEL = 2.0  #: m/s² at |u| = 1
MAX_SPEED = 1.0  #: m/s
WORKSPACE = 1.0  #: positions lie in [−WORKSPACE, WORKSPACE]² m
NOMINAL_START = (-0.7, -0.7)
PAD_CORNERS = ((-0.5, -0.5), (0.9, -0.5), (0.9, 0.9), (-0.5, 0.9))
PAD_CENTRE = (0.2, 0.2)
GOAL_PATCH = 0.05  #: m, radius of the goal patch whose rim carries 4 markers


def scene_markers(goal, obstacles, pad_corners=PAD_CORNERS) -> np.ndarray:
    """The marker set ``(5 + 4k + 4, 2)``: the goal and 4 points on its patch (radius ``GOAL_PATCH``), 4 rim
    points per obstacle, the pad corners (each ring ordered E, N, W, S)."""
    ring = np.array([(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)])
    goal = np.asarray(goal, dtype=np.float64).reshape(2)
    rims = [np.asarray(o[:2]) + o[2] * ring for o in np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)]
    return np.vstack([goal[None], goal + GOAL_PATCH * ring, *rims, np.asarray(pad_corners, dtype=np.float64)])


@dataclass(frozen=True)
class Scene:
    """A goal, obstacles and markers, all in metres.

    Attributes:
        goal: ``(2,)`` goal centre.
        obstacles: ``(k, 3)`` rows ``(cx, cy, radius)``.
        markers: ``(M, 2)`` scene points that registration sees.
    """

    goal: np.ndarray
    obstacles: np.ndarray
    markers: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in (("goal", (2,)), ("obstacles", (-1, 3)), ("markers", (-1, 2))):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            try:
                arr = arr.reshape(shape)
            except ValueError:
                raise ValueError(f"scene {name} must have shape {shape} (-1: any), got {arr.shape}") from None
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"scene {name} must be finite, got {arr.tolist()}")
            object.__setattr__(self, name, arr)
        if np.any(self.obstacles[:, 2] <= 0):
            raise ValueError(f"scene obstacle radii must be > 0, got {self.obstacles[:, 2].tolist()}")

    @classmethod
    def nominal(cls) -> "Scene":
        """The demo scene: an obstacle just off the start–goal diagonal and a smaller one by the goal."""
        goal, obstacles = np.array([0.6, 0.6]), np.array([[-0.1, -0.05, 0.2], [0.3, 0.55, 0.12]])
        return cls(goal, obstacles, scene_markers(goal, obstacles))

    def transformed(self, point_map: Callable[[np.ndarray], np.ndarray]) -> "Scene":
        """Move goal, obstacle centres and markers by ``point_map ((n, 2) → (n, 2))``; radii are kept."""
        obstacles = np.hstack([point_map(self.obstacles[:, :2]), self.obstacles[:, 2:]])
        return Scene(point_map(self.goal[None])[0], obstacles, point_map(self.markers))

    def to_options(self) -> dict[str, list]:
        """``reset(options=...)`` form (JSON lists, so Minari records it)."""
        return {"goal": self.goal.tolist(), "obstacles": self.obstacles.tolist(), "markers": self.markers.tolist()}

    @classmethod
    def from_options(cls, options: dict[str, Any] | None, default: "Scene | None" = None) -> "Scene":
        """The scene in ``options`` (missing keys from ``default``, markers recomputed if only geometry moved)."""
        base = default or cls.nominal()
        opts = options or {}
        goal = opts.get("goal", base.goal)
        obstacles = opts.get("obstacles", base.obstacles)
        markers = opts.get("markers")
        if markers is None:
            markers = base.markers if "goal" not in opts and "obstacles" not in opts else scene_markers(goal, obstacles)
        return cls(goal, obstacles, markers)


def rigid_transform(rotation_deg: float, translation, centre=PAD_CENTRE) -> Callable[[np.ndarray], np.ndarray]:
    """``p ↦ R(θ)(p − centre) + centre + translation`` on ``(n, 2)`` points (θ in degrees, translation in m)."""
    th = np.deg2rad(rotation_deg)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    c, t = np.asarray(centre, dtype=np.float64), np.asarray(translation, dtype=np.float64)
    return lambda p: (np.asarray(p) - c) @ R.T + c + t


class PointMassEnv(gym.Env[np.ndarray, np.ndarray]):
    """Reach the goal without touching an obstacle.

    Args:
        scene: the default scene (``options`` override it per episode); default :meth:`Scene.nominal`.
        start: nominal start ``(2,)`` m; each reset draws ``start + U(−start_jitter, start_jitter)²``
            unless ``options["start"]`` is given.
        start_jitter: half-width of the start's uniform jitter, m.
        goal_radius: reaching distance, m.
        max_steps: truncation horizon.
        render_mode: None or ``"rgb_array"`` (``(200, 200, 3)`` uint8).

    Observation (``float32``, ``4 + 2 + 3k``): position, velocity, goal, then ``(cx, cy, r)`` per obstacle.
    Action: ``Box(−1, 1, (2,))``, acceleration as a fraction of ``a_max``. Reward: ``−dt·‖p − g‖`` per step,
    ``+1`` on reaching the goal, ``−1`` on a collision. ``reset`` options: ``start``, ``goal``,
    ``obstacles`` (same count as the default scene), ``markers``. ``info``: ``success``, ``collision``,
    ``distance``; reset's info adds ``markers (M, 2)``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / DT)}

    def __init__(self, scene: Scene | None = None, start=NOMINAL_START, start_jitter: float = 0.1,
                 goal_radius: float = 0.05, max_steps: int = 200, render_mode: str | None = None):
        self.default_scene = scene or Scene.nominal()
        self.nominal_start = np.asarray(start, dtype=np.float64).reshape(2)
        if not 0 <= start_jitter <= 0.5 or not goal_radius > 0 or max_steps < 1:
            raise ValueError(f"need 0 ≤ start_jitter ≤ 0.5, goal_radius > 0, max_steps ≥ 1; got "
                             f"{start_jitter}, {goal_radius}, {max_steps}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.start_jitter, self.goal_radius, self.max_steps = float(start_jitter), float(goal_radius), int(max_steps)
        self.render_mode = render_mode
        k = len(self.default_scene.obstacles)
        W = WORKSPACE
        low = np.array([-W, -W, -MAX_SPEED, -MAX_SPEED, -W, -W] + [-W, -W, 0.0] * k, dtype=np.float32)
        high = np.array([W, W, MAX_SPEED, MAX_SPEED, W, W] + [W, W, W] * k, dtype=np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.scene = self.default_scene
        self.position, self.velocity, self.steps = self.nominal_start.copy(), np.zeros(2), 0

    def _obs(self) -> np.ndarray:
        s = self.scene
        return np.concatenate([self.position, self.velocity, s.goal, s.obstacles.ravel()]).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        dist = float(np.linalg.norm(self.position - self.scene.goal))
        clear = np.linalg.norm(self.position - self.scene.obstacles[:, :2], axis=1) - self.scene.obstacles[:, 2]
        return {"success": dist <= self.goal_radius, "collision": bool(np.any(clear < 0)), "distance": dist}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - {"start", "goal", "obstacles", "markers"}
        if unknown:
            raise ValueError(f"PointMass reset: unknown options {sorted(unknown)}; use start, goal, obstacles, markers")
        scene = Scene.from_options(opts, self.default_scene)
        if scene.obstacles.shape != self.default_scene.obstacles.shape:
            raise ValueError(f"PointMass reset: options['obstacles'] must have shape {self.default_scene.obstacles.shape} "
                             f"(the observation's size), got {scene.obstacles.shape}")
        if np.any(np.abs(scene.goal) > WORKSPACE) or np.any(np.abs(scene.obstacles[:, :2]) > WORKSPACE):
            raise ValueError(f"PointMass reset: goal and obstacle centres must lie in [-{WORKSPACE}, {WORKSPACE}]²")
        self.scene = scene
        if "start" in opts:
            start = np.asarray(opts["start"], dtype=np.float64).reshape(-1)
            if start.shape != (2,) or np.any(np.abs(start) > WORKSPACE):
                raise ValueError(f"PointMass reset: options['start'] must be a point in the workspace, got {opts['start']}")
        else:
            start = self.nominal_start + self.np_random.uniform(-self.start_jitter, self.start_jitter, 2)
        self.position, self.velocity, self.steps = np.clip(start, -WORKSPACE, WORKSPACE), np.zeros(2), 0
        return self._obs(), {**self._info(), "markers": scene.markers.copy()}

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        v = self.velocity + DT * MAX_ACCEL * u
        speed = np.linalg.norm(v)
        v = v * (MAX_SPEED / speed) if speed > MAX_SPEED else v
        p = self.position + DT * v
        hit = np.abs(p) > WORKSPACE
        self.position, self.velocity = np.clip(p, -WORKSPACE, WORKSPACE), np.where(hit, 0.0, v)
        self.steps += 1
        info = self._info()
        reward = -DT * info["distance"] + (1.0 if info["success"] else 0.0) - (1.0 if info["collision"] else 0.0)
        terminated = info["success"] or info["collision"]
        return self._obs(), float(reward), bool(terminated), self.steps >= self.max_steps and not terminated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        n = 200
        g = (np.arange(n) + 0.5) / n * 2 * WORKSPACE - WORKSPACE
        X, Y = np.meshgrid(g, -g)
        img = np.full((n, n, 3), 245, dtype=np.uint8)

        def disc(c, r, colour):
            img[(X - c[0]) ** 2 + (Y - c[1]) ** 2 <= r**2] = colour

        for o in self.scene.obstacles:
            disc(o[:2], o[2], (120, 120, 120))
        disc(self.scene.goal, self.goal_radius, (60, 170, 60))
        for m in self.scene.markers:
            disc(m, 0.015, (200, 40, 40))
        disc(self.position, 0.03, (40, 80, 220))
        return img


# ----------------------------------------------------------------------------- policies on this env
class ModulationExpert:
    """The scripted demonstrator: a goal-attracting velocity field bent around obstacles, then tracked.

    The desired velocity points at the goal (speed ``speed``, slowing inside ``slow_radius``) and is
    modulated per obstacle as in Khansari-Zadeh & Billard (2012): with ``Γ = (‖p − c‖ / (r + safety))²``,
    the component towards the obstacle is scaled by ``1 − 1/Γ`` and the tangential one by ``1 + 1/Γ``,
    so the field never enters the inflated obstacle. The acceleration command reaches that velocity.
    """

    def __init__(self, speed: float = 0.6, slow_radius: float = 0.3, safety: float = 0.06):
        self.speed, self.slow_radius, self.safety = speed, slow_radius, safety

    def __call__(self, obs: np.ndarray, t: int = 0) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        p, v, goal = obs[:2], obs[2:4], obs[4:6]
        to_goal = goal - p
        dist = np.linalg.norm(to_goal)
        v_des = to_goal / max(dist, 1e-9) * self.speed * min(1.0, dist / self.slow_radius)
        for cx, cy, r in obs[6:].reshape(-1, 3):
            rel = p - (cx, cy)
            gamma = max((np.linalg.norm(rel) / (r + self.safety)) ** 2, 1.0 + 1e-6)
            normal = rel / np.linalg.norm(rel)
            tangent = np.array([-normal[1], normal[0]])
            vn, vt = v_des @ normal, v_des @ tangent
            vn = vn * (1 - 1 / gamma) if vn < 0 else vn  # only slow the approach, not the departure
            v_des = vn * normal + vt * (1 + 1 / gamma) * tangent
        return np.clip((v_des - v) / (DT * MAX_ACCEL), -1.0, 1.0).astype(np.float32)


class TrajectoryTracker:
    """Follow a time-indexed position reference (an adapted or transferred trajectory).

    At step t the command is the velocity that reaches the next reference point, corrected towards the
    current one: ``v_cmd = (ζ_{t+1} − ζ_t)/dt + gain·(ζ_t − p)``, converted to an acceleration fraction and
    clipped. On a reference the env itself produced, starting on it, tracking is exact. After the last
    point the tracker holds it.

    Args:
        reference: ``(N, 2)`` positions, one per step, m.
        gain: position-error feedback, 1/s.
    """

    def __init__(self, reference: np.ndarray, gain: float = 4.0):
        ref = np.asarray(reference, dtype=np.float64)
        if ref.ndim != 2 or ref.shape[1] != 2 or len(ref) < 1 or not np.all(np.isfinite(ref)):
            raise ValueError(f"reference must be a finite (N, 2) array of positions, got shape {ref.shape}")
        self.reference, self.gain = ref, float(gain)

    def __call__(self, obs: np.ndarray, t: int) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        p, v = obs[:2], obs[2:4]
        i = min(t, len(self.reference) - 1)
        nxt = self.reference[min(i + 1, len(self.reference) - 1)]
        v_cmd = (nxt - self.reference[i]) / DT + self.gain * (self.reference[i] - p)
        return np.clip((v_cmd - v) / (DT * MAX_ACCEL), -1.0, 1.0).astype(np.float32)


def run_episode(env: gym.Env, policy: Callable[[np.ndarray, int], np.ndarray], *, seed: int | None = None,
                options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Roll ``policy(obs, t) -> action`` out for one episode.

    Returns:
        ``{"success", "collision", "steps", "positions" (T+1, 2), "return"}``.
    """
    positions, last = [], {}

    def on_step(s):
        positions.append(s.next_obs[:2].astype(np.float64))
        last["info"] = s.info

    clock = iter(range(10**9))
    end = episodes.run_episode(env, lambda obs, _env: policy(obs, next(clock)), seed=seed, options=options,
                      on_reset=lambda obs, info: positions.append(obs[:2].astype(np.float64)), on_step=on_step)
    info = last["info"]
    return {"success": bool(info["success"]), "collision": bool(info["collision"]), "steps": end.steps,
            "positions": np.array(positions), "return": end.total_reward}


def record_expert_demos(path: str | os.PathLike, n_episodes: int, *, seed: int = 0, scene: Scene | None = None,
                        expert: ModulationExpert | None = None, **env_kwargs) -> int:
    """Record ``n_episodes`` expert episodes (reset seeds ``seed, seed + 1, ...``) into a Minari dataset.

    Each reset passes ``scene.to_options()``, so every episode keeps its scene (goal, obstacles, markers).
    Returns the number of episodes written.
    """

    scene = scene or Scene.nominal()
    expert = expert or ModulationExpert()
    env = RecordDemonstrations(gym.make("irl_gym/PointMass-v0", scene=scene, **env_kwargs), path)
    for i in range(n_episodes):
        run_episode(env, expert, seed=seed + i, options=scene.to_options())
    env.close()
    return env.episodes_written
