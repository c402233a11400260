"""Which Gymnasium env a dataset, a reward or an agent belongs to, as plain data, and how to make it again.

An *env config* is ``{"id": ENV_ID, "kwargs": {...}}`` (plus ``"entry_point"`` and ``"max_episode_steps"`` when
the id is not registered in this process, e.g. a ``module:Class`` env). Minari datasets record the recorder's env
spec (:func:`env_config_from_spec`), reward files and agent directories carry the config they were made for,
and :func:`make_env` rebuilds the env from it, in any process.

Example:
    >>> cfg = env_config("CartPole-v1")
    >>> make_env(cfg).spec.id
    'CartPole-v1'
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec


def env_config(env_id: str, kwargs: dict | None = None) -> dict[str, Any]:
    """``{"id": env_id, "kwargs": kwargs}`` for a registered id or a ``module:Class`` / ``module:id`` entry point.

    Raises:
        ValueError: ``env_id`` is empty or not a string, or ``kwargs`` is not a dict.
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env id must be a non-empty string (a registered id or module:Class), got {env_id!r}")
    if kwargs is not None and not isinstance(kwargs, dict):
        raise ValueError(f"env kwargs must be a JSON object (dict), got {type(kwargs).__name__}")
    return {"id": env_id, "kwargs": dict(kwargs or {})}


def env_config_from_spec(spec: str | dict | gym.envs.registration.EnvSpec | None) -> dict[str, Any] | None:
    """The env config of an env spec (minari's ``env_spec`` JSON, its dict, or an ``EnvSpec``); ``None`` for none."""
    if spec is None or spec == "":
        return None
    if isinstance(spec, gym.envs.registration.EnvSpec):
        spec = json.loads(spec.to_json())
    elif isinstance(spec, str):
        try:
            spec = json.loads(spec)
        except json.JSONDecodeError:
            return None
    if not isinstance(spec, dict) or not spec.get("id"):
        return None
    out = {"id": spec["id"], "kwargs": dict(spec.get("kwargs") or {})}
    for key in ("entry_point", "max_episode_steps"):
        if spec.get(key) is not None:
            out[key] = spec[key]
    return out


def env_config_of(demos: Any) -> dict[str, Any] | None:
    """The env config of a :class:`irl_gym.demos.Demonstrations` (its dataset's recorded env spec), or ``None``."""
    return env_config_from_spec(demos.metadata.get("env_spec"))


def make_env(config: dict[str, Any], *, render_mode: str | None = None) -> gym.Env:
    """Make the env of an env config (:func:`make_env_id` of its id with its kwargs and step limit).

    Raises:
        ValueError: not an env config, or gymnasium cannot make it (its message included).
    """
    if not isinstance(config, dict) or not config.get("id"):
        raise ValueError(f"env config must be a dict with an 'id', got {config!r}")
    env_id, kwargs = config["id"], dict(config.get("kwargs") or {})
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if config.get("max_episode_steps") is not None:
        kwargs.setdefault("max_episode_steps", int(config["max_episode_steps"]))
    if ":" not in env_id and env_id not in gym.registry and config.get("entry_point"):
        gym.register(id=env_id, entry_point=config["entry_point"])
    return make_env_id(env_id, kwargs)


ENV_FORMS = "a registered Gymnasium id (e.g. 'CartPole-v1'), 'module:env-id' or 'module:EnvClass'"
"""The env id forms :func:`make_env` accepts, as named in its error messages."""


def make_env_id(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> gym.Env:
    """``gymnasium.make(env_id, **env_kwargs)``, also for a ``module:EnvClass`` (or ``module:factory``) entry point.

    Args:
        env_id: a registered id (``"CartPole-v1"``), ``"module:env-id"`` (the module registers the id when
            imported, e.g. ``"highway_env:highway-fast-v0"``) or ``"module:EnvClass"`` (made through an
            :class:`~gymnasium.envs.registration.EnvSpec` whose id and entry point are ``env_id``).
        env_kwargs: keyword arguments of ``gymnasium.make`` (the env's own, ``render_mode``,
            ``max_episode_steps``, ...).

    Raises:
        ValueError: an unknown id or module (gymnasium's message included), or kwargs the env refuses.

    Example:
        >>> make_env_id("gymnasium.envs.classic_control.cartpole:CartPoleEnv").spec.id
        'gymnasium.envs.classic_control.cartpole:CartPoleEnv'
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env id must be a non-empty string, {ENV_FORMS}; got {env_id!r}")
    kwargs = dict(env_kwargs or {})
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:  # NameNotFound, VersionNotFound, ... (gymnasium's own errors)
        entry = _entry_point(env_id)
        if entry is None:
            raise ValueError(f"env id {env_id!r}: {e}. Expected {ENV_FORMS}") from None
        first = e
    except ModuleNotFoundError as e:
        raise ValueError(f"env id {env_id!r}: {e}. Expected {ENV_FORMS}") from None
    except TypeError as e:
        raise ValueError(f"env id {env_id!r} refused env_kwargs {kwargs!r}: {e}") from None
    try:
        return gym.make(EnvSpec(id=entry, entry_point=entry), **kwargs)
    except TypeError as e:
        raise ValueError(f"env id {env_id!r} refused env_kwargs {kwargs!r}: {e}") from None
    except Exception as e:
        raise ValueError(f"env id {env_id!r}: {first}; as an entry point: {type(e).__name__}: {e}") from None


def _entry_point(env_id: str) -> str | None:
    """``env_id`` when it names a callable ``module:attribute`` (an env class or factory), else ``None``."""
    if ":" not in env_id:
        return None
    module_name, _, attr = env_id.rpartition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        return None
    obj = module
    for part in attr.split("."):
        obj = getattr(obj, part, None)
    return env_id if callable(obj) else None


def horizon_of(env: gym.Env, default: int | None = None) -> int:
    """The env's episode length limit (``spec.max_episode_steps``), else ``default``.

    Raises:
        ValueError: the env has no time limit and no ``default`` is given.
    """
    steps = getattr(getattr(env, "spec", None), "max_episode_steps", None)
    if steps is None:
        if default is None:
            raise ValueError(f"env {getattr(env.spec, 'id', env)!r} has no time limit (max_episode_steps); pass a horizon")
        return int(default)
    return int(steps)
