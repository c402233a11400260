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

import json
from typing import Any

import gymnasium as gym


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
    """Make the env of an env config (registering its entry point first when the id is unknown here).

    Raises:
        ValueError: not an env config, or gymnasium cannot make it (its message included).
    """
    if not isinstance(config, dict) or not config.get("id"):
        raise ValueError(f"env config must be a dict with an 'id', got {config!r}")
    env_id, kwargs = config["id"], dict(config.get("kwargs") or {})
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if ":" not in env_id and env_id not in gym.registry and config.get("entry_point"):
        gym.register(id=env_id, entry_point=config["entry_point"], max_episode_steps=config.get("max_episode_steps"))
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        raise ValueError(f"env {env_id!r} cannot be made: {e}") from None
    except (ModuleNotFoundError, AttributeError) as e:
        raise ValueError(f"env {env_id!r} cannot be made ({type(e).__name__}: {e})") from None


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
