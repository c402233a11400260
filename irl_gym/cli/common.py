"""What the ``irl-gym`` commands share: the Typer app, the console, option parsers."""

from __future__ import annotations

import importlib.util
import json
import pathlib
from enum import Enum
from typing import Optional

import numpy as np
import typer
from rich.console import Console

from irl_gym.highway.domain import HIGHWAY
from irl_gym.parallel import current_backend, set_backend
from irl_gym.highway.experts import STYLES

app = typer.Typer(
    name="irl-gym",
    help="Inverse reinforcement learning for Gymnasium: record demos, learn rewards, train agents on them.",
    no_args_is_help=True,
    add_completion=False,
)
console = Console()

Style = Enum("Style", {s: s for s in STYLES}, type=str)
"""The expert styles (:data:`irl_gym.highway.experts.STYLES`)."""

StyleOrAll = Enum("StyleOrAll", {s: s for s in (*STYLES, "all")}, type=str)


class Backend(str, Enum):
    local = "local"
    ray = "ray"


BACKEND_HELP = "Where parallel work runs: local worker processes or Ray tasks (default: $IRL_GYM_BACKEND, else local)."
RAY_ADDRESS_HELP = "With --backend ray: the Ray cluster's address, e.g. 10.0.0.1:6379 (default: $RAY_ADDRESS, else a local Ray started for this command)."


def use_backend(backend: Optional[Backend], ray_address: Optional[str]) -> None:
    """Apply ``--backend`` / ``--ray-address`` to every parallel step of this command
    (:func:`irl_gym.parallel.set_backend`); a mistake is one clear line (exit code 2)."""
    try:
        chosen = backend.value if backend is not None else current_backend()[0]
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--backend") from None
    if ray_address is not None and chosen != "ray":
        raise typer.BadParameter("--ray-address needs --backend ray (or IRL_GYM_BACKEND=ray)", param_hint="--ray-address")
    if chosen == "ray" and importlib.util.find_spec("ray") is None:
        raise typer.BadParameter("the ray backend needs Ray: pip install 'irl-gym[ray]'", param_hint="--backend")
    set_backend(chosen, ray_address)


def parse_json_option(value: Optional[str], name: str) -> Optional[dict]:
    """Parse a ``--env-config`` style option: inline JSON or a path to a JSON file."""
    if value is None:
        return None
    text = value
    p = pathlib.Path(value)
    if not value.lstrip().startswith("{") and p.is_file():
        text = p.read_text()
    try:
        out = json.loads(text)
    except json.JSONDecodeError as e:
        raise typer.BadParameter(f"{name} must be a JSON object or a JSON file, got {value!r} ({e})") from None
    if not isinstance(out, dict):
        raise typer.BadParameter(f"{name} must be a JSON object, got {type(out).__name__}")
    return out


def sparkline(values, width: int = 12) -> str:
    """A few evenly spaced values of a curve, for the terminal."""
    if not values:
        return "-"
    idx = sorted(set(int(round(i)) for i in np.linspace(0, len(values) - 1, min(width, len(values)))))
    return " ".join(f"{values[i]:.4g}" for i in idx)


def is_highway_env(env_id: str | None) -> bool:
    """Whether ``env_id`` is one the highway domain handles (:data:`irl_gym.highway.domain.HIGHWAY`'s ``env_ids``,
    also spelled ``highway_env:ID``); every other env, other highway-env scenarios included, takes the generic path."""
    return bool(env_id) and env_id.split(":")[-1] in HIGHWAY.env_ids


def reward_scale_option(value: str | None):
    """``--reward-scale``: ``None``, ``"huber"`` or a positive number."""
    if value is None or value == "huber":
        return value
    try:
        return float(value)
    except ValueError:
        raise typer.BadParameter(f"--reward-scale must be 'huber' or a positive number, got {value!r}") from None
