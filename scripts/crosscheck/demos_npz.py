"""Expert demonstrations as one plain ``.npz`` file, the hand-over format between irl-gym and imitation.

The cross-check benchmark trains irl-gym's and imitation's imitation-learning algorithms on the same expert
episodes. irl-gym keeps demonstrations as Minari datasets; imitation's venv (gymnasium 0.29, no minari) reads
this npz instead. :func:`export_npz` runs in irl-gym's venv (it reads the dataset with
:func:`irl_gym.demos.load`); :func:`load_npz` needs numpy only, so both venvs import this module by path.

Format (``np.savez``, no pickled objects; ``N`` episodes, episode ``i`` with ``T_i`` steps):

    ``format``           str scalar ``"irl-gym-demos-npz/1"``
    ``env_id``           str scalar, the Gymnasium id the episodes come from (``""`` if unknown)
    ``n_episodes``       int scalar ``N``
    ``obs_{i}``          ``(T_i + 1, *obs_shape)`` observations, the final one included
    ``acts_{i}``         ``(T_i, *act_shape)`` actions (int64 for Discrete, float32 for Box)
    ``rews_{i}``         ``(T_i,)`` float64 environment rewards
    ``terminated_{i}``   bool scalar: the episode ended in a terminal state (not by the time limit)
    ``truncated_{i}``    bool scalar: the episode was cut by the time limit
    ``seed_{i}``         int64 scalar, the ``reset`` seed of the episode (``-1`` if unknown)

Example (irl-gym venv)::

    export_npz("/tmp/bench-demos/CartPole-v1", "/tmp/bench-demos/CartPole-v1.npz")
    episodes, meta = load_npz("/tmp/bench-demos/CartPole-v1.npz")
"""

from __future__ import annotations

import os
import pathlib
from typing import Any

import numpy as np

FORMAT = "irl-gym-demos-npz/1"


def episodes_to_arrays(episodes: list[dict[str, Any]], env_id: str = "") -> dict[str, np.ndarray]:
    """The npz arrays of ``episodes`` (dicts with ``obs``, ``acts``, ``rews``, ``terminated``, ``truncated``,
    optional ``seed``), checked for consistent lengths.

    Raises:
        ValueError: no episodes, or an episode whose arrays disagree in length.
    """
    if not episodes:
        raise ValueError("episodes: expected at least one episode, got none")
    arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT), "env_id": np.array(str(env_id)),
                                     "n_episodes": np.array(len(episodes), dtype=np.int64)}
    for i, ep in enumerate(episodes):
        obs, acts, rews = np.asarray(ep["obs"]), np.asarray(ep["acts"]), np.asarray(ep["rews"], dtype=np.float64)
        if len(obs) != len(acts) + 1 or len(rews) != len(acts):
            raise ValueError(f"episode {i}: expected len(obs) == len(acts) + 1 == len(rews) + 1, got "
                             f"{len(obs)}, {len(acts)}, {len(rews)}")
        seed = ep.get("seed")
        arrays.update({f"obs_{i}": obs, f"acts_{i}": acts, f"rews_{i}": rews,
                       f"terminated_{i}": np.array(bool(ep["terminated"])),
                       f"truncated_{i}": np.array(bool(ep["truncated"])),
                       f"seed_{i}": np.array(-1 if seed is None else int(seed), dtype=np.int64)})
    return arrays


def export_npz(dataset_dir: str | os.PathLike, out_path: str | os.PathLike) -> pathlib.Path:
    """Write the Minari dataset at ``dataset_dir`` (as recorded by ``irl-gym record``) to ``out_path`` in the
    format above, atomically. Runs in irl-gym's venv.

    Returns:
        ``out_path`` as a path.
    """
    import json

    from irl_gym import atomic, demos

    d = demos.load(dataset_dir)
    env_id = ""
    spec = d.metadata.get("env_spec")
    if spec:
        try:
            env_id = json.loads(spec).get("id", "") if isinstance(spec, str) else str(spec.get("id", ""))
        except (ValueError, AttributeError):
            env_id = ""
    episodes = [{"obs": ep.observations, "acts": ep.actions, "rews": ep.rewards, "terminated": ep.terminated,
                 "truncated": ep.truncated, "seed": ep.seed} for ep in d]
    return atomic.save_npz_atomic(out_path, episodes_to_arrays(episodes, env_id))


def load_npz(path: str | os.PathLike) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Read a demos npz: (episodes, meta). Plain numpy, for either venv.

    Each episode is a dict with ``obs`` ``(T+1, ...)``, ``acts`` ``(T, ...)``, ``rews`` ``(T,)``,
    ``terminated``, ``truncated`` (bools) and ``seed`` (int or ``None``); ``meta`` has ``env_id`` and
    ``n_episodes``.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not in this format or an episode is inconsistent.
    """
    p = pathlib.Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"demos npz {str(p)!r}: no such file (write it with export_npz)")
    with np.load(p, allow_pickle=False) as data:
        fmt = str(data["format"]) if "format" in data.files else None
        if fmt != FORMAT or "n_episodes" not in data.files:
            raise ValueError(f"demos npz {str(p)!r}: expected format {FORMAT!r} with n_episodes, got format {fmt!r}")
        n = int(data["n_episodes"])
        episodes = []
        for i in range(n):
            missing = [k for k in ("obs", "acts", "rews", "terminated", "truncated") if f"{k}_{i}" not in data.files]
            if missing:
                raise ValueError(f"demos npz {str(p)!r}: episode {i} lacks {missing}")
            obs, acts, rews = data[f"obs_{i}"], data[f"acts_{i}"], data[f"rews_{i}"]
            if len(obs) != len(acts) + 1 or len(rews) != len(acts):
                raise ValueError(f"demos npz {str(p)!r}: episode {i} has {len(obs)} observations, {len(acts)} "
                                 f"actions, {len(rews)} rewards (expected T+1, T, T)")
            seed = int(data[f"seed_{i}"]) if f"seed_{i}" in data.files else -1
            episodes.append({"obs": obs, "acts": acts, "rews": rews, "terminated": bool(data[f"terminated_{i}"]),
                             "truncated": bool(data[f"truncated_{i}"]), "seed": None if seed < 0 else seed})
        meta = {"env_id": str(data["env_id"]) if "env_id" in data.files else "", "n_episodes": n}
    return episodes, meta
