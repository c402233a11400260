"""Record demonstrations of any Gymnasium env into a Minari dataset: a policy spec, or a person at the keyboard.

:func:`record_demos` makes the env (:func:`irl_gym.envspec.make_env_id`: a registered id, ``module:env-id`` or
``module:EnvClass``), wraps it in :class:`wrappers.RecordDemonstrations` and runs episode ``i`` with reset
seed ``seed + i`` through :func:`irl_gym.episodes.run_episode`. The dataset's metadata keeps the env spec
(id, kwargs, step limit; the render mode left out), so :func:`make_recorded_env` rebuilds the env from the
dataset alone.

This module knows no environment family (highway-env's recorder of scripted experts is
:mod:`irl_gym.highway.recording`).

Example:
    >>> import tempfile
    >>> from irl_gym import demos
    >>> out = record_demos("CartPole-v1", "random", episodes=2, seed=0, out=tempfile.mkdtemp() + "/cartpole")
    >>> d = demos.load(out)
    >>> [ep.seed for ep in d.episodes], d.episodes[0].features.shape[1]  # obs, one-hot action, obs², absorbing
    ([0, 1], 11)
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec
from tqdm import tqdm

from irl_gym.demos import DemonstrationError, resolve_data_path
from irl_gym.envspec import env_config_from_spec, make_env_id
from irl_gym.envspec import make_env as make_env_from_config
from irl_gym.episodes import run_episode
from irl_gym.features import FeatureMap, ObservationActionFeatures, make_feature_map
from irl_gym.manual import KeyboardPolicy, ManualStop, check_agent_controls
from irl_gym.policies import ACCEPTED_SPECS, load_policy_spec
from wrappers import RecordDemonstrations

MANUAL = "manual"
"""The policy spec of a person at the keyboard (:class:`irl_gym.manual.KeyboardPolicy`)."""

def rebuild_spec(env: gym.Env) -> EnvSpec | None:
    """The env's spec as a learner rebuilds the env from it: ``env.spec`` without ``render_mode``."""
    spec = env.spec
    if spec is None:
        return None
    return dataclasses.replace(spec, kwargs={k: v for k, v in spec.kwargs.items() if k != "render_mode"})


class _RecordedSpec(gym.Wrapper):
    """Reports :func:`rebuild_spec` as its ``spec`` (what :class:`RecordDemonstrations` stores); else a no-op."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._rebuild = rebuild_spec(env)

    @property
    def spec(self) -> EnvSpec | None:
        return self._rebuild


def make_recorded_env(source: Any, *, render_mode: str | None = None) -> gym.Env:
    """Rebuild the env a dataset was recorded in, from the env spec in its metadata.

    Args:
        source: a dataset path, or :class:`irl_gym.demos.Demonstrations` (its ``metadata["env_spec"]``).
        render_mode: the render mode of the rebuilt env.

    Raises:
        ValueError: the dataset records no env spec.
    """
    metadata = getattr(source, "metadata", None)
    if metadata is None:
        path = resolve_data_path(source) / "metadata.json"
        metadata = json.loads(path.read_text())
    config = env_config_from_spec(metadata.get("env_spec"))
    if config is None:
        raise ValueError(f"dataset {source!r} records no env spec: make the env yourself")
    return make_env_from_config(config, render_mode=render_mode)


def _check_existing(out: pathlib.Path, spec: EnvSpec | None) -> None:
    """Refuse appending to a dataset recorded in another env (its env spec's id or kwargs differ)."""
    meta_file = out / "data" / "metadata.json"
    if spec is None or not meta_file.is_file():
        return
    try:
        text = json.loads(meta_file.read_text()).get("env_spec")
        theirs = json.loads(text) if text else None
    except (ValueError, TypeError):
        return  # RecordDemonstrations reports a corrupted dataset
    if not theirs:
        return
    mine = json.loads(spec.to_json())
    for key in ("id", "kwargs"):
        if theirs.get(key) != mine.get(key):
            raise DemonstrationError(
                f"existing dataset {str(out)!r} was recorded in env {key} {theirs.get(key)!r}, this recording's "
                f"is {mine.get(key)!r}: record into a new path"
            )


def _features(spec: Any, env: gym.Env) -> Any:
    if isinstance(spec, str):
        if spec != "auto":
            raise ValueError(f"features must be 'auto', None, a feature map or its config dict, got {spec!r}")
        supported = (gym.spaces.Box, gym.spaces.Discrete)
        if isinstance(env.observation_space, supported) and isinstance(env.action_space, supported):
            # the generic default of the learners: squares let a linear reward prefer an entry near 0, the absorbing
            # indicator value an episode's end (failing CartPole, reaching MountainCar's goal) on its own
            return ObservationActionFeatures.default(env.observation_space, env.action_space)
        return None
    if spec is None or isinstance(spec, FeatureMap):
        return spec
    if isinstance(spec, Mapping):
        return make_feature_map(dict(spec))
    raise ValueError(f"features must be 'auto', None, a feature map or its config dict, got {type(spec).__name__}")


class _ObservationPolicy:
    """A :class:`irl_gym.policies.Policy` (``policy(obs)``) as :func:`run_episode`'s ``policy(obs, env)``."""

    def __init__(self, policy: Any):
        self.policy = policy

    def __call__(self, obs: Any, env: Any) -> Any:
        return self.policy(obs)

    def reset(self, seed: int | None = None) -> None:
        if callable(getattr(self.policy, "reset", None)):
            self.policy.reset(seed)


def record_demos(
    env_id: str,
    policy: Any,
    *,
    episodes: int,
    seed: int,
    out: str | os.PathLike,
    env_kwargs: dict | None = None,
    features: Any = "auto",
    progress: bool = False,
    max_steps: int | None = None,
    manual: bool = False,
    render_mode: str | None = "auto",
    key_map: Mapping[int | str, Any] | None = None,
    step_timeout_s: float | None = None,
) -> pathlib.Path:
    """Record ``episodes`` episodes of ``policy`` in ``env_id`` into the Minari dataset at ``out``.

    Args:
        env_id: see :func:`irl_gym.envspec.make_env_id`.
        policy: a policy spec (:func:`irl_gym.policies.load_policy_spec`: ``random``, ``model.zip``,
            ``module:function``, ``file.py:function``), ``"manual"`` (a person at the keyboard,
            :class:`irl_gym.manual.KeyboardPolicy`), or a policy object as :func:`run_episode` takes it
            (``predict(obs, deterministic=True)`` or ``policy(obs, env)``).
        episodes: number of episodes, >= 1; episode ``i`` is reset with seed ``seed + i`` (and the policy
            reset with the same seed).
        seed: base seed (int); the ``random`` policy starts from it too.
        out: dataset directory; a new one is created, an existing dataset of the same env (same env id and
            kwargs) is appended to.
        env_kwargs: keyword arguments of ``gymnasium.make`` (JSON-able: they are stored in the dataset's env spec).
        features: ``"auto"``: :class:`irl_gym.features.ObservationActionFeatures` when the observation and
            action spaces are both Box or Discrete, else none; ``None``: none; a feature map or its
            ``config()`` dict.
        progress: show a progress bar (one tick per episode).
        max_steps: end each episode after this many steps (recorded as truncated); ``None``: the env's end.
        manual: a person chooses the actions with the keyboard (also when ``policy == "manual"``).
        render_mode: ``"auto"``: ``"human"`` when manual (a window to watch), else none (or the
            ``render_mode`` in ``env_kwargs``); else the render mode to make the env with.
        key_map: manual only: key -> action (see :class:`irl_gym.manual.KeyboardPolicy`; default: the env's
            default keys).
        step_timeout_s: manual only: seconds each step waits for a key (default: the env's decision period).

    Returns:
        The dataset path ``out`` (``irl_gym.demos.load(out)`` reads it).

    Raises:
        ValueError: an unknown env id (gymnasium's message included) or env kwargs the env refuses, a bad
            policy spec, ``episodes`` < 1, a non-int ``seed``, ``max_steps`` < 1, env kwargs that are not
            JSON-able, a bad ``features``, a manual recording of an env that ignores the agent's action, or
            a dataset at ``out`` of another env (:class:`irl_gym.demos.DemonstrationError`).

    A manual recording stops early when the person presses Esc or closes the window: the episodes recorded
    so far are kept, the one in progress as truncated.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int, got {seed!r}")
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
        raise ValueError(f"max_steps must be an int >= 1 or None, got {max_steps!r}")
    if env_kwargs is not None and not isinstance(env_kwargs, Mapping):
        raise ValueError(f"env_kwargs must be a dict of gymnasium.make keyword arguments, got {env_kwargs!r}")
    kwargs = dict(env_kwargs or {})
    try:
        json.dumps(kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"env_kwargs must be JSON-able (the dataset stores them to rebuild the env): {e}") from None
    manual = bool(manual) or (isinstance(policy, str) and policy == MANUAL)
    if render_mode != "auto":
        if "render_mode" in kwargs and kwargs["render_mode"] != render_mode:
            raise ValueError(f"render_mode {render_mode!r} and env_kwargs render_mode {kwargs['render_mode']!r} differ")
        kwargs["render_mode"] = render_mode
    elif manual:
        kwargs.setdefault("render_mode", "human")
    if manual and isinstance(policy, (str, os.PathLike)) and policy != MANUAL:
        raise ValueError(f"manual=True records a person at the keyboard: policy must be {MANUAL!r} (or None), got {policy!r}")
    if not manual and (key_map is not None or step_timeout_s is not None):
        raise ValueError("key_map and step_timeout_s are for manual recording (manual=True or policy 'manual')")

    env = make_env_id(env_id, kwargs)
    rec = None
    agent: Any = None
    try:
        if manual:
            check_agent_controls(env)
        fmap = _features(features, env)
        if manual and (policy is None or (isinstance(policy, str) and policy == MANUAL)):
            agent = KeyboardPolicy(key_map, step_timeout_s=step_timeout_s)
        elif isinstance(policy, (str, os.PathLike)):
            agent = _ObservationPolicy(load_policy_spec(policy, env, seed=seed))
        elif hasattr(policy, "predict") or callable(policy):
            agent = policy
        else:
            raise ValueError(f"policy must be a spec ({ACCEPTED_SPECS}, or 'manual') or a policy object, got {policy!r}")
        out = pathlib.Path(out)
        recorded = _RecordedSpec(env)
        _check_existing(out, recorded.spec)
        how = "keyboard (manual)" if manual else (str(policy) if isinstance(policy, (str, os.PathLike)) else type(policy).__name__)
        rec = RecordDemonstrations(
            recorded, out, features=fmap,
            description=f"irl-gym record: {how} on {env_id}, seeds {seed}..{seed + episodes - 1}",
        )
        for i in tqdm(range(episodes), desc=f"record {env_id}", unit="episode", disable=not progress):
            try:
                run_episode(rec, agent, seed=seed + i, max_steps=max_steps)
            except ManualStop:
                break
    finally:
        if rec is not None:
            rec.close()  # writes an episode cut short (max_steps, ManualStop) as truncated
        else:
            env.close()
        if isinstance(agent, KeyboardPolicy) and agent is not policy:  # made here: let key events through again
            agent.close()
    return out


make_env = make_env_id
"""The env of an id and kwargs (:func:`irl_gym.envspec.make_env_id`)."""
