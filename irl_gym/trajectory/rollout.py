"""Candidate trajectories: replay an env from a demo's start state under a controller, cache the result.

A *job* is plain data — the domain's name (:mod:`irl_gym.trajectory.domain`), env config, reset
seed/options, a controller spec, the feature-map config and the horizon — so it pickles into worker
processes and hashes into a cache key. The env is deterministic given ``reset(seed, options)`` and the
actions, so a trajectory is fully described by its job.

Generic controller specs (``{"kind": ...}``; a domain adds its own, e.g. highway's ``"expert"``):

- ``{"kind": "actions", "actions": [...]}`` — open-loop replay (a demo, a plan, an agent's drive); past its
  end, the domain's ``default_action``;
- ``{"kind": "perturbed", "actions": [...], "p": p, "seed": s}`` — the demo's actions, each replaced by a
  uniformly random one with probability ``p``;
- ``{"kind": "random", "seed": s}`` — uniformly random actions.

**Episodes that end early** (a crash terminates highway-env) are padded to the horizon with the features
of the absorbing state that follows (:func:`irl_gym.features.absorbing_features`; highway: the crash scene
with the ego braked to a stop), so every candidate has the same length and a crash costs
``(H - t_crash)`` absorbing steps, not a shorter, cheaper trajectory (the survival bias of an early end).
Signatures repeat their last row.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from irl_gym.atomic import save_npz_atomic
from irl_gym.episodes import run_episode
from irl_gym.features.base import absorbing_features, make_feature_map
from irl_gym.parallel import parallel_map
from irl_gym.trajectory.domain import TrajectoryDomain, resolve_domain

CACHE_VERSION = 4  # 2: crashed candidates padded with absorbing-state features; 3: highway_style map settled; 4: domains
_ENVS: dict[str, Any] = {}  # per-process: one env per (domain, config)


@dataclass(frozen=True)
class Trajectory:
    """One rolled-out trajectory.

    Attributes:
        actions: ``(T,) int64`` actions taken (``T ≤ H``; ``(T, m) float64`` for Box actions).
        features: ``(H, d) float64`` per-step features, padded to the horizon ``H`` (see module docstring).
        signature: ``(H, k) int64`` the domain's state signature after each step (padded likewise; highway:
            ego lane index and target-speed index).
        terminated: the episode ended in a terminal state (crash) before the horizon.
        proposal: what proposed it (``"perturbed"``, ``"random"``, ``"bc"``, ``"policy round 1"``, ``"plan"``, ...):
            set by the learner, not stored in the cache; ``""`` when unknown.
    """

    actions: np.ndarray
    features: np.ndarray
    signature: np.ndarray
    terminated: bool
    proposal: str = field(default="", compare=False)

    @property
    def feature_sum(self) -> np.ndarray:
        return self.features.sum(axis=0)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"actions": self.actions, "features": self.features, "signature": self.signature,
                "terminated": np.array(self.terminated)}

    @classmethod
    def from_arrays(cls, z: Any) -> "Trajectory":
        return cls(np.asarray(z["actions"]), np.asarray(z["features"]), np.asarray(z["signature"]), bool(z["terminated"]))

    @classmethod
    def from_steps(cls, actions: list, feats: list, signatures: list, horizon: int, feature_map: Any,
                   terminated: bool) -> "Trajectory":
        """A trajectory from per-step lists, padded to ``horizon`` (absorbing features after a terminal step)."""
        sig = np.asarray(signatures, dtype=np.int64).reshape(len(signatures), -1)
        acts = np.asarray(actions)
        acts = acts.astype(np.int64) if np.issubdtype(acts.dtype, np.integer) else acts.astype(np.float64)
        return cls(acts, pad_features(feats, horizon, feature_map, terminated),
                   pad(sig, horizon).astype(np.int64), bool(terminated))


def pad(rows: list[np.ndarray] | np.ndarray, horizon: int, fill: np.ndarray | None = None) -> np.ndarray:
    """Stack per-step rows and fill up to ``horizon`` rows with ``fill`` (default: the last row).

    Example:
        >>> pad([1, 2], 4).tolist()
        [1, 2, 2, 2]
    """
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


def get_env(domain: TrajectoryDomain | str, env_config: dict | None):
    """This process's env of ``domain`` for ``env_config`` (made once, reused)."""
    dom = resolve_domain(domain)
    key = dom.name + json.dumps(env_config or {}, sort_keys=True)
    if key not in _ENVS:
        _ENVS[key] = dom.make_env(env_config)
    return _ENVS[key]


def make_controller(spec: dict, domain: TrajectoryDomain | str):
    """A callable ``(t, obs, env) -> action`` for a controller spec (see module docstring). Discrete and Box
    action spaces: a Box perturbation adds Gaussian noise of ``p`` × half the action range, clipped."""
    dom = resolve_domain(domain)
    own = dom.controller(spec)
    if own is not None:
        return own
    kind = spec.get("kind")
    idle = getattr(dom, "default_action", None)
    if kind == "actions":
        acts = list(spec["actions"])
        return lambda t, obs, env: _action(acts, t, env.action_space, idle)
    if kind == "perturbed":
        acts = list(spec["actions"])
        rng = np.random.default_rng(spec["seed"])
        p = float(spec["p"])

        def perturbed(t, obs, env):
            space = env.action_space
            a = _action(acts, t, space, idle)
            if isinstance(space, gym.spaces.Discrete):
                draw, rand = rng.random(), int(rng.integers(space.n))
                return rand if draw < p else a
            noisy = a + rng.normal(0.0, p * (space.high - space.low) / 2)
            return np.clip(noisy, space.low, space.high).astype(space.dtype)

        return perturbed
    if kind == "random":
        rng = np.random.default_rng(spec["seed"])

        def random(t, obs, env):
            space = env.action_space
            if isinstance(space, gym.spaces.Discrete):
                return int(rng.integers(space.n))
            return rng.uniform(space.low, space.high).astype(space.dtype)

        return random
    raise ValueError(f"unknown controller kind {kind!r}; expected actions, perturbed, random or one of the domain's")


def _action(acts: list, t: int, space, idle):
    """Step ``t``'s action of a recorded list; past its end ``idle`` (default: 0, or the middle of a Box)."""
    if isinstance(space, gym.spaces.Discrete):
        if t < len(acts):
            return int(acts[t])
        return idle if idle is not None else int(space.start)
    if t < len(acts):
        return np.asarray(acts[t], dtype=space.dtype)
    return ((space.low + space.high) / 2).astype(space.dtype)


class _Timed:
    """A ``(t, obs, env)`` controller as a ``(obs, env)`` policy for :func:`irl_gym.episodes.run_episode`."""

    def __init__(self, controller):
        self.controller, self.t = controller, 0

    def __call__(self, obs, env):
        a = self.controller(self.t, obs, env)
        self.t += 1
        return int(a) if isinstance(env.action_space, gym.spaces.Discrete) else np.asarray(a)


def rollout(job: dict) -> Trajectory:
    """Run one job: ``{"domain", "env_config", "seed", "options", "controller", "features", "horizon"}``."""
    dom = resolve_domain(job["domain"])
    env = get_env(dom, job.get("env_config"))
    u = env.unwrapped
    phi = make_feature_map(job["features"])
    horizon = int(job["horizon"])
    actions, feats, sigs = [], [], []

    def on_step(s):
        actions.append(s.action)
        feats.append(phi(s.obs, s.action, s.next_obs, u))
        sigs.append(dom.signature(u, s.action))

    end = run_episode(env, _Timed(make_controller(job["controller"], dom)), seed=job["seed"], options=job.get("options"),
                      max_steps=horizon, on_reset=lambda obs, info: phi.reset(u, obs), on_step=on_step)
    return Trajectory.from_steps(actions, feats, sigs, horizon, phi, end.terminated)


# ------------------------------------------------------------------------------------------ cache
def default_cache_dir() -> pathlib.Path:
    """``$IRL_GYM_CACHE`` or ``~/.cache/irl-gym``."""
    return pathlib.Path(os.environ.get("IRL_GYM_CACHE", pathlib.Path.home() / ".cache" / "irl-gym"))


def _json_exact(o):
    # arrays in full (str() of a large array elides its middle, which would make different jobs collide)
    return o.tolist() if isinstance(o, np.ndarray) else o.item() if isinstance(o, np.generic) else str(o)


def job_key(job: dict) -> str:
    """Cache key: a hash of (domain, env config, seed, options, controller, feature map, horizon)."""
    payload = json.dumps({"v": CACHE_VERSION, **job}, sort_keys=True, default=_json_exact)
    return hashlib.sha256(payload.encode()).hexdigest()[:32]


def cached_rollout(job_and_dir: tuple[dict, str | None]) -> Trajectory:
    """:func:`rollout` through the on-disk cache (``None`` dir: no cache). Written atomically."""
    return _cached(rollout, "candidates", *job_and_dir)


def plan(job: dict) -> Trajectory:
    """The job's domain's plan (``job["domain"]``'s :meth:`~irl_gym.trajectory.domain.TrajectoryDomain.plan`)."""
    return resolve_domain(job["domain"]).plan(job)


def cached_plan(job_and_dir: tuple[dict, str | None]) -> Trajectory:
    """:func:`plan` through the cache: a plan is fixed by its job (start state, cost weights, beam, margin),
    and a repeated ``learn`` makes the same fits, hence the same plan jobs."""
    return _cached(plan, "plans", *job_and_dir)


def cached_map(kind: str, jobs: list[dict], cache_dir: str | None, **kw) -> list[Trajectory]:
    """:func:`rollout` (``kind="candidates"``) or :func:`plan` (``"plans"``) of every job, through the on-disk cache,
    with the jobs not in the cache run by :func:`irl_gym.parallel.parallel_map` (``kw``: its options). The cache is
    read and written here, in the driver: workers need no shared disk (a Ray cluster's nodes), and a result
    reaches the cache only whole (written atomically)."""
    fn = {"candidates": rollout, "plans": plan}[kind]
    if cache_dir is None:
        return parallel_map(fn, jobs, **kw)
    paths = [pathlib.Path(cache_dir) / kind / f"{job_key(j)}.npz" for j in jobs]
    out: list[Trajectory | None] = [_load(p) for p in paths]
    missing = [i for i, t in enumerate(out) if t is None]
    for i, traj in zip(missing, parallel_map(fn, [jobs[i] for i in missing], **kw)):
        save_npz_atomic(paths[i], traj.to_arrays())
        out[i] = traj
    return out  # type: ignore[return-value]


def _load(path: pathlib.Path) -> Trajectory | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return Trajectory.from_arrays(z)
    except Exception:  # a damaged entry is recomputed
        return None


def _cached(fn, kind: str, job: dict, cache_dir: str | None) -> Trajectory:
    if cache_dir is None:
        return fn(job)
    path = pathlib.Path(cache_dir) / kind / f"{job_key(job)}.npz"
    cached = _load(path)
    if cached is not None:
        return cached
    traj = fn(job)
    save_npz_atomic(path, traj.to_arrays())
    return traj
