"""Candidate trajectories: replay an env from a demo's start state under a controller, cache the result.

A *job* is plain data — env config, reset seed/options, a controller spec, the feature-map config and the
horizon — so it pickles into worker processes and hashes into a cache key. The env is deterministic given
``reset(seed, options)`` and the actions, so a trajectory is fully described by its job.

Controller specs (``{"kind": ...}``):

- ``{"kind": "expert", "style": "aggressive"|..., "params": {...}|None, "noise": p, "seed": s}`` —
  a :class:`irl_gym.highway.experts.StyleExpert` (``params`` overrides the style's, e.g. varied ones);
- ``{"kind": "actions", "actions": [...]}`` — open-loop replay (a demo, or a plan);
- ``{"kind": "perturbed", "actions": [...], "p": p, "seed": s}`` — the demo's actions, each replaced by a
  uniformly random one with probability ``p``;
- ``{"kind": "random", "seed": s}`` — uniformly random actions.

**Episodes that end early** (a crash terminates highway-env) are padded to the horizon with the features
of the absorbing state that follows (:func:`irl_gym.features.absorbing_features`; highway: the crash scene
with the ego braked to a stop), so every candidate has the same length and a crash costs
``(H - t_crash)`` absorbing steps, not a shorter, cheaper trajectory (the survival bias of an early end).
Lanes and speed bins repeat their last values.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from irl_gym.features.base import absorbing_features

CACHE_VERSION = 3  # 2: crashed candidates padded with absorbing-state features; 3: highway_style map settled
_ENVS: dict[str, Any] = {}  # per-process: one env per config


@dataclass(frozen=True)
class Trajectory:
    """One rolled-out trajectory.

    Attributes:
        actions: ``(T,) int64`` actions taken (``T ≤ H``).
        features: ``(H, d) float64`` per-step features, padded to the horizon ``H`` (see module docstring).
        lanes: ``(H,) int64`` ego lane index after each step (padded likewise).
        speed_bins: ``(H,) int64`` ego target-speed index after each step.
        terminated: the episode ended in a terminal state (crash) before the horizon.
    """

    actions: np.ndarray
    features: np.ndarray
    lanes: np.ndarray
    speed_bins: np.ndarray
    terminated: bool

    @property
    def feature_sum(self) -> np.ndarray:
        return self.features.sum(axis=0)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"actions": self.actions, "features": self.features, "lanes": self.lanes,
                "speed_bins": self.speed_bins, "terminated": np.array(self.terminated)}

    @classmethod
    def from_arrays(cls, z: Any) -> "Trajectory":
        return cls(np.asarray(z["actions"]), np.asarray(z["features"]), np.asarray(z["lanes"]),
                   np.asarray(z["speed_bins"]), bool(z["terminated"]))


def pad(rows: list[np.ndarray] | np.ndarray, horizon: int, fill: np.ndarray | None = None) -> np.ndarray:
    """Stack per-step rows and fill up to ``horizon`` rows with ``fill`` (default: the last row)."""
    arr = np.asarray(rows)
    if len(arr) == 0:
        raise ValueError("cannot pad an empty trajectory")
    if len(arr) >= horizon:
        return arr[:horizon]
    last = arr[-1:] if fill is None else np.asarray(fill, dtype=arr.dtype).reshape(arr[-1:].shape)
    return np.concatenate([arr, np.repeat(last, horizon - len(arr), axis=0)])


def pad_features(feats: list[np.ndarray], horizon: int, feature_map, terminated: bool) -> np.ndarray:
    """``(horizon, d)`` float64 features: after a terminal step, the absorbing state's features."""
    fill = absorbing_features(feature_map, feats[-1]) if terminated and feats else None
    return pad(feats, horizon, fill).astype(np.float64)


def get_env(env_config: dict | None):
    """This process's env for ``env_config`` (made once, reused)."""
    from irl_gym.highway.env import make_highway_env

    key = json.dumps(env_config or {}, sort_keys=True)
    if key not in _ENVS:
        _ENVS[key] = make_highway_env(env_config)
    return _ENVS[key]


def ego_signature(u) -> tuple[int, int]:
    """(lane index, target-speed index) of the ego vehicle of an unwrapped highway env."""
    ego = u.vehicle
    return int(ego.lane_index[2]), int(getattr(ego, "speed_index", 0))


def make_controller(spec: dict):
    """A callable ``(t, obs, env) -> action`` for a controller spec (see module docstring)."""
    kind = spec.get("kind")
    if kind == "expert":
        from irl_gym.highway.experts import StyleExpert, StyleParams, style_params

        params = style_params(spec["style"]) if spec.get("params") is None else StyleParams(**spec["params"])
        expert = StyleExpert(params, noise=float(spec.get("noise", 0.0)), seed=spec.get("seed"))
        expert.reset(seed=spec.get("seed"))
        return lambda t, obs, env: expert(obs, env)
    if kind == "actions":
        acts = list(spec["actions"])
        return lambda t, obs, env: int(acts[t]) if t < len(acts) else 1  # IDLE past the end
    if kind == "perturbed":
        acts = list(spec["actions"])
        rng = np.random.default_rng(spec["seed"])
        p = float(spec["p"])

        def perturbed(t, obs, env):
            a = int(acts[t]) if t < len(acts) else 1
            draw, rand = rng.random(), int(rng.integers(env.action_space.n))
            return rand if draw < p else a

        return perturbed
    if kind == "random":
        rng = np.random.default_rng(spec["seed"])
        return lambda t, obs, env: int(rng.integers(env.action_space.n))
    raise ValueError(f"unknown controller kind {kind!r}; expected expert, actions, perturbed or random")


def rollout(job: dict) -> Trajectory:
    """Run one job: ``{"env_config", "seed", "options", "controller", "features", "horizon"}``."""
    from irl_gym.features import make_feature_map

    env = get_env(job.get("env_config"))
    u = env.unwrapped
    phi = make_feature_map(job["features"])
    controller = make_controller(job["controller"])
    horizon = int(job["horizon"])
    obs, _ = env.reset(seed=job["seed"], options=job.get("options"))
    phi.reset(u, obs)
    actions, feats, lanes, speeds = [], [], [], []
    terminated = False
    for t in range(horizon):
        a = int(controller(t, obs, env))
        nobs, _, term, trunc, _ = env.step(a)
        actions.append(a)
        feats.append(phi(obs, a, nobs, u))
        lane, sb = ego_signature(u)
        lanes.append(lane)
        speeds.append(sb)
        obs = nobs
        if term or trunc:
            terminated = bool(term)
            break
    return Trajectory(np.asarray(actions, np.int64), pad_features(feats, horizon, phi, terminated),
                      pad(lanes, horizon).astype(np.int64), pad(speeds, horizon).astype(np.int64), terminated)


# ------------------------------------------------------------------------------------------ cache
def default_cache_dir() -> pathlib.Path:
    """``$IRL_GYM_CACHE`` or ``~/.cache/irl-gym``."""
    return pathlib.Path(os.environ.get("IRL_GYM_CACHE", pathlib.Path.home() / ".cache" / "irl-gym"))


def _json_exact(o):
    # arrays in full (str() of a large array elides its middle, which would make different jobs collide)
    return o.tolist() if isinstance(o, np.ndarray) else o.item() if isinstance(o, np.generic) else str(o)


def job_key(job: dict) -> str:
    """Cache key: a hash of (env config, seed, options, controller, feature map, horizon)."""
    payload = json.dumps({"v": CACHE_VERSION, **job}, sort_keys=True, default=_json_exact)
    return hashlib.sha256(payload.encode()).hexdigest()[:32]


def cached_rollout(job_and_dir: tuple[dict, str | None]) -> Trajectory:
    """:func:`rollout` through the on-disk cache (``None`` dir: no cache). Written atomically."""
    return _cached(rollout, "candidates", *job_and_dir)


def cached_plan(job_and_dir: tuple[dict, str | None]) -> Trajectory:
    """:func:`irl_gym.trajectory.planner.plan` through the cache: a plan is fixed by its job (start state,
    cost weights, beam, margin), and a repeated ``learn`` makes the same fits, hence the same plan jobs."""
    from irl_gym.trajectory.planner import plan

    return _cached(plan, "plans", *job_and_dir)


def _cached(fn, kind: str, job: dict, cache_dir: str | None) -> Trajectory:
    if cache_dir is None:
        return fn(job)
    folder = pathlib.Path(cache_dir) / kind
    path = folder / f"{job_key(job)}.npz"
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return Trajectory.from_arrays(z)
        except Exception:  # a damaged entry is recomputed
            pass
    traj = fn(job)
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=folder)
    with os.fdopen(fd, "wb") as f:
        np.savez(f, **traj.to_arrays())
    os.replace(tmp, path)
    return traj
