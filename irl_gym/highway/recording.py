"""Record scripted style experts into one Minari dataset, in parallel worker processes.

:func:`record_style` runs episode ``i`` with reset seed ``seed + i`` (the expert's noise generator is
seeded with the same number), spreads the episodes over ``workers`` processes, lets every worker record
through :class:`wrappers.RecordDemonstrations` (with :class:`HighwayFeatures` and
:class:`HighwayMeasurements`) into its own temporary dataset, and finally merges the parts into one dataset
at ``out`` in episode order. The merged dataset is written next to ``out`` and renamed into place, so
``out`` either does not exist or holds the complete dataset.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile
import uuid
import warnings
from typing import Any

import numpy as np

from irl_gym.episodes import run_episode
from irl_gym.highway.env import highway_config, make_highway_env
from irl_gym.highway.experts import STYLES, StyleExpert, StyleParams, style_params
from irl_gym.highway.features import HighwayFeatures, HighwayMeasurements
from wrappers import RecordDemonstrations
from irl_gym.parallel import parallel_map
import irl_gym.highway.features
import wrappers
from irl_gym import demos

# One recorder per worker process and recording run (keyed by run folder and pid): a worker records all
# the episodes it is handed into its own part dataset.
_WORKER: dict[str, Any] = {}


def _worker_recorder(job: dict[str, Any]):

    key = f"{job['parts_dir']}:{os.getpid()}"
    if _WORKER.get("key") != key:
        env = make_highway_env(job["env_config"])
        part = pathlib.Path(job["parts_dir"]) / f"part-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        rec = RecordDemonstrations(
            env, part, features=HighwayFeatures(), measurements=HighwayMeasurements(), dataset_id=job["dataset_id"],
            description=job["description"],
        )
        params = StyleParams(**job["params"])
        _WORKER.clear()
        _WORKER.update(key=key, env=rec, part=str(part), expert=StyleExpert(params, noise=job["noise"]))
    return _WORKER["env"], _WORKER["expert"], _WORKER["part"]


def _record_episode(job: dict[str, Any]) -> tuple[int, str, int]:
    """Record episode ``job['index']`` in this process; returns ``(index, part dataset, episode id in it)``."""
    env, expert, part = _worker_recorder(job)
    run_episode(env, expert, seed=int(job["seed"]))
    return job["index"], part, env.episodes_written - 1


def _release_worker() -> None:
    """Close this process's recorder (in-process recording with ``workers=1``)."""
    rec = _WORKER.get("env")
    if rec is not None:
        rec.close()
    _WORKER.clear()


def merge_datasets(parts: list[tuple[str, int]], out: str | os.PathLike) -> pathlib.Path:
    """Write the episodes ``[(part dataset path, episode id), ...]`` in that order into a new dataset ``out``.

    The parts must share spaces and irl-gym metadata (they come from one :func:`record_style` run).
    The merged dataset is built in a hidden folder next to ``out`` and renamed to ``out`` at the end.

    Raises:
        ValueError: no parts, or ``out`` already exists.
    """
    from minari.data_collector.episode_buffer import EpisodeBuffer  # lazy: heavy dependency, imported where used
    from minari.dataset.minari_storage import METADATA_FILE_NAME, MinariStorage  # lazy: heavy dependency, imported where used

    out = pathlib.Path(out).absolute()  # minari/pyarrow mis-join relative dataset paths

    out = pathlib.Path(out)
    if not parts:
        raise ValueError("merge_datasets needs at least one (part, episode id), got none")
    if out.exists():
        raise ValueError(f"output dataset {str(out)!r} already exists: choose a new directory or remove it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.merging-{uuid.uuid4().hex[:8]}"
    try:
        storages: dict[str, Any] = {}
        for part, _ in parts:
            if part not in storages:
                storages[part] = MinariStorage.read(pathlib.Path(part) / "data")
        first = storages[parts[0][0]]
        # The merged metadata starts as the first part's (spaces, env spec, irl-gym fields), emptied.
        base = MinariStorage.read_raw_metadata(first.data_path)
        base.update(total_episodes=0, total_steps=0, dataset_size=0.0)
        (tmp / "data").mkdir(parents=True)
        (tmp / "data" / METADATA_FILE_NAME).write_text(json.dumps(base))
        merged = MinariStorage.read(tmp / "data")
        for new_id, (part, ep_id) in enumerate(parts):
            storage = storages[part]
            (ep,) = storage.get_episodes([ep_id])
            (meta,) = storage.get_episode_metadata([ep_id])
            merged.update_episodes(
                [
                    EpisodeBuffer(
                        id=new_id, seed=meta.get("seed"), options=meta.get("options"),
                        observations=ep["observations"], actions=ep["actions"], rewards=ep["rewards"],
                        terminations=ep["terminations"], truncations=ep["truncations"], infos=ep["infos"] or None,
                    )
                ]
            )
        size_mb = sum(f.stat().st_size for f in (tmp / "data").rglob("*") if f.is_file()) / 1e6
        merged.update_metadata({"dataset_size": round(size_mb, 3)})
        os.rename(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _write_gif(style_or_params: StyleParams, noise: float, seed: int, env_config: dict | None, path, fps: int = 4):
    """Re-simulate episode 0 with rendering and write it as a GIF (the env replays exactly from its seed)."""
    import imageio.v2 as imageio  # lazy: heavy dependency, imported where used

    env = make_highway_env(env_config, render_mode="rgb_array")
    expert = StyleExpert(style_or_params, noise=noise)
    frames, actions = [], []

    def on_step(s):
        frames.append(env.render())
        actions.append(s.action)

    run_episode(env, expert, seed=seed, on_reset=lambda obs, info: frames.append(env.render()), on_step=on_step)
    env.close()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, [np.asarray(f) for f in frames], duration=1000 / fps, loop=0)
    return actions


def record_style(
    style: str,
    episodes: int,
    seed: int,
    out: str | os.PathLike,
    noise: float = 0.0,
    workers: int = 1,
    env_config: dict | None = None,
    video: str | os.PathLike | None = None,
    progress: bool = True,
    params: StyleParams | None = None,
) -> pathlib.Path:
    """Record ``episodes`` episodes of the ``style`` expert into a new Minari dataset at ``out``.

    Args:
        style: ``"aggressive"``, ``"evasive"`` or ``"tailgating"`` (stored in the dataset description).
        episodes: number of episodes, >= 1; episode ``i`` is reset with seed ``seed + i``.
        seed: base seed (int).
        out: dataset directory to create (must not exist); ``irl_gym.demos.load(out)`` reads it.
        noise: probability in [0, 1] of a random action per step (seeded by the episode seed).
        workers: worker processes (1 records in this process).
        env_config: highway-env overrides merged into :data:`irl_gym.highway.DEFAULT_CONFIG`.
        video: if given, a GIF of episode 0 is written there.
        progress: show a progress bar (one tick per episode).
        params: custom :class:`StyleParams` instead of the style's defaults.

    Returns:
        The dataset path ``out``.

    Raises:
        ValueError: unknown style, ``episodes`` < 1, ``workers`` < 1, ``noise`` outside [0, 1], a bad env
            config, or ``out`` already exists.
    """

    # Import the recorder (and, through `wrappers`, torch) here: forked workers then inherit the modules
    # instead of each paying seconds of imports.

    if style not in STYLES:
        raise ValueError(f"unknown driving style {style!r}; valid styles: {', '.join(STYLES)}")
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    if not 0.0 <= float(noise) <= 1.0:
        raise ValueError(f"noise must be a probability in [0, 1], got {noise!r}")
    highway_config(env_config)  # validate before starting workers
    out = pathlib.Path(out)
    if out.exists():
        raise ValueError(f"output dataset {str(out)!r} already exists: choose a new directory or remove it")
    params = params if params is not None else style_params(style)
    out.parent.mkdir(parents=True, exist_ok=True)
    parts_dir = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.parts-", dir=out.parent))
    common = {
        "parts_dir": str(parts_dir), "env_config": env_config, "params": params.to_dict(), "noise": float(noise),
        "dataset_id": f"irl-gym/highway-{style}-v0",
        "description": f"irl-gym scripted {style} expert, noise={float(noise)}, seeds {seed}..{seed + episodes - 1}",
    }
    jobs = [dict(common, index=i, seed=int(seed) + i) for i in range(int(episodes))]
    try:
        if int(workers) == 1:
            try:
                results = parallel_map(_record_episode, jobs, workers=1, progress=progress, desc=f"record {style}", unit="ep")
            finally:
                _release_worker()
        else:
            results = parallel_map(_record_episode, jobs, workers=int(workers), progress=progress, desc=f"record {style}", unit="ep")
        results.sort(key=lambda r: r[0])
        merge_datasets([(part, ep_id) for _, part, ep_id in results], out)
    finally:
        shutil.rmtree(parts_dir, ignore_errors=True)
    if video is not None:
        actions = _write_gif(params, float(noise), int(seed), env_config, video)

        recorded = demos.load(out, episodes=[0]).episodes[0].actions.tolist()
        if [int(a) for a in actions] != [int(a) for a in recorded]:  # the env replays exactly from its seed
            warnings.warn(f"the GIF {video} re-simulates episode 0 but its actions differ from the recorded ones")
    return out
