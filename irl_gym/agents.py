"""Agent directories for any Gymnasium env: an SB3 agent trained on a learned reward, or a BC policy.

An agent directory holds ``agent.json`` (``{"kind": "sb3"|"bc", "env": ENV CONFIG, ...}``, the env config of
:mod:`irl_gym.envspec`) and the kind's files: ``model.zip`` (SB3) with ``reward.npz`` (the reward it was trained
on), or ``policy.npz`` (BC). :func:`load_agent` opens one, and also every policy spec of
:func:`irl_gym.policies.load_policy_spec` (``random``, an SB3 ``.zip``, ``module:function``).

The highway domain's agent directories (:mod:`irl_gym.highway.agents`) share the format, with a highway
``env_config`` instead of ``env``.
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any

from irl_gym.atomic import write_json_atomic
from irl_gym.bc import BCPolicy
from irl_gym.policies import Policy, load_policy_spec

AGENT_FILE = "agent.json"
KINDS = ("sb3", "bc")


def is_agent_dir(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a directory with an ``agent.json``."""
    return (pathlib.Path(path) / AGENT_FILE).is_file()


def read_agent(path: str | os.PathLike) -> dict[str, Any]:
    """The agent description in ``path/agent.json``.

    Raises:
        FileNotFoundError: ``path`` has no ``agent.json``.
        ValueError: the file is not JSON or names an unknown kind.
    """
    f = pathlib.Path(path) / AGENT_FILE
    if not f.is_file():
        raise FileNotFoundError(f"{str(path)!r} is not an agent directory (no {AGENT_FILE})")
    try:
        meta = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{f}: not a JSON agent description ({e})") from None
    if not isinstance(meta, dict) or meta.get("kind") not in KINDS + ("expert",):
        raise ValueError(f"{f}: unknown agent kind {meta.get('kind') if isinstance(meta, dict) else meta!r}; expected one of {KINDS}")
    return meta


def write_agent(path: str | os.PathLike, meta: dict[str, Any]) -> pathlib.Path:
    """Write ``agent.json`` (atomically) into ``path``."""
    return write_json_atomic(pathlib.Path(path) / AGENT_FILE, meta)


def open_agent_dir(path: str) -> Any:
    """The policy object of an agent directory: the SB3 model (``predict``) or the :class:`~irl_gym.bc.BCPolicy`."""
    meta = read_agent(path)
    if meta["kind"] == "bc":
        return BCPolicy.load(path)
    if meta["kind"] == "sb3":
        return pathlib.Path(path) / meta.get("model", "model.zip")
    raise ValueError(f"{path}: a {meta['kind']!r} agent is not a generic agent directory (a highway agent?)")


def load_agent(spec: str | os.PathLike, env, *, seed: int = 0) -> Policy:
    """A policy for ``env`` from an agent directory or a policy spec (``random``, ``.zip``, ``module:function``).

    Raises:
        ValueError: the spec is none of those, or the policy does not fit ``env``'s spaces.
    """
    text = str(spec)
    if is_agent_dir(text):
        opened = open_agent_dir(text)
        if isinstance(opened, pathlib.Path):  # an SB3 model: the spec loader checks it against env
            return load_policy_spec(str(opened), env, seed=seed)
        return load_policy_spec(text, env, seed=seed, agent_loader=lambda _: opened)
    return load_policy_spec(text, env, seed=seed)


def save_bc_agent(policy: BCPolicy, out: str | os.PathLike, env: dict | None) -> pathlib.Path:
    """Write a BC policy as an agent directory for the env config ``env``."""
    out = pathlib.Path(out)
    policy.save(out)
    write_agent(out, {"kind": "bc", "env": env, "best_epoch": policy.history.best_epoch})
    return out
