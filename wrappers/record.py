"""RecordDemonstrations: write every episode of a Gymnasium env into a Minari dataset on disk."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import uuid
import warnings
from typing import Any, Generic, SupportsFloat, TypeVar

import gymnasium as gym
import numpy as np

from irl_gym.demos import DATASET_SCHEMA_VERSION, META_KEY, DemonstrationError, check_spaces

ObsType = TypeVar("ObsType")
ActType = TypeVar("ActType")


def _size_mb(folder: pathlib.Path) -> float:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 1e6


def _minari_storage():
    from minari.dataset.minari_storage import MinariStorage  # lazy: heavy dependency, imported where used

    return MinariStorage


class RecordDemonstrations(gym.Wrapper[ObsType, ActType, ObsType, ActType], Generic[ObsType, ActType]):
    """Record every episode into a Minari dataset (arrow format) that ``minari.MinariDataset`` reads.

    Each episode is written when it ends (``terminated`` or ``truncated``): observations including the
    final one, actions, env rewards, the two flags kept apart, the reset ``seed`` and ``options`` (in the
    episode's metadata), and — when maps are given — per-step ``features`` and ``measurements`` (in the
    episode's ``infos``; row ``t+1`` holds step ``t``'s vector, row 0 is a zero placeholder for the reset,
    following minari's convention that ``infos`` has T+1 rows). Feature names and the map's ``config()``
    are kept in the dataset metadata under ``"irl_gym"``.

    Crash safety: an episode is staged in a hidden folder and committed by renaming its folder into place
    and atomically replacing ``metadata.json``; a process killed mid-episode loses only that episode, and
    one killed mid-write leaves the previous, loadable dataset.

    An episode abandoned by ``reset()`` (or ``close()``) before it ended is **recorded as truncated**, so no
    stepped data is lost; pass ``record_abandoned=False`` to drop such episodes instead.

    Recording into an existing dataset appends; a dataset whose spaces or feature names differ from this
    env's is refused with a :class:`irl_gym.demos.DemonstrationError`.

    Args:
        env: the env to record.
        path: dataset directory; the Minari data lives in ``path/data``.
        features: a feature map (``irl_gym.features``) evaluated as ``features(obs, action, next_obs,
            env.unwrapped)`` after each step.
        measurements: a second feature map with raw quantities for metrics (e.g. ``HighwayMeasurements``).
        dataset_id: the Minari dataset id stored in the metadata (default: the folder name + ``-v0``).
        info_keys: scalar entries of ``info`` to record per step (missing values are NaN).
        record_abandoned: record an episode cut short by ``reset()``/``close()`` as truncated (default)
            or drop it.
        description / author: optional Minari metadata.

    Example:
        >>> import gymnasium as gym, tempfile
        >>> from wrappers import RecordDemonstrations
        >>> env = RecordDemonstrations(gym.make("CartPole-v1"), tempfile.mkdtemp() + "/demos")
        >>> obs, _ = env.reset(seed=0)
        >>> done = False
        >>> while not done:
        ...     obs, r, term, trunc, _ = env.step(env.action_space.sample())
        ...     done = term or trunc
        >>> env.episodes_written
        1
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        path: str | os.PathLike,
        *,
        features: Any = None,
        measurements: Any = None,
        dataset_id: str | None = None,
        info_keys: tuple[str, ...] | list[str] = (),
        record_abandoned: bool = True,
        description: str | None = None,
        author: str | None = None,
    ):
        gym.Wrapper.__init__(self, env)
        self.path = pathlib.Path(path).absolute()  # minari/pyarrow mis-join relative paths
        self.data_path = self.path / "data"
        self.features = features
        self.measurements = measurements
        self.info_keys = tuple(info_keys)
        self.record_abandoned = bool(record_abandoned)
        self.episodes_written = 0
        self._buf: dict[str, Any] | None = None
        irl_meta = {
            "schema_version": DATASET_SCHEMA_VERSION,
            "feature_names": list(features.names) if features is not None else [],
            "feature_map": features.config() if features is not None else None,
            "measurement_names": list(measurements.names) if measurements is not None else [],
            "measurement_map": measurements.config() if measurements is not None else None,
            "info_keys": list(self.info_keys),
            "abandoned_episodes": "truncated" if self.record_abandoned else "dropped",
        }
        if (self.data_path / "metadata.json").is_file():
            self._open_existing(irl_meta)
        else:
            self._create(irl_meta, dataset_id or f"{self.path.name}-v0", description, author)

    # ----------------------------------------------------------------------------- dataset on disk
    def _create(self, irl_meta: dict, dataset_id: str, description: str | None, author: str | None) -> None:
        import minari  # lazy: heavy dependency, imported where used

        self.path.mkdir(parents=True, exist_ok=True)
        tmp = self.path / f".creating-{uuid.uuid4().hex}"
        spec = self.env.spec
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an env spec that is not JSON-able is only a lost convenience
            storage = _minari_storage().new(
                tmp, observation_space=self.env.observation_space, action_space=self.env.action_space,
                env_spec=spec, data_format="arrow",
            )
        extra: dict[str, Any] = {"dataset_id": dataset_id, "minari_version": minari.__version__, META_KEY: irl_meta}
        if description:
            extra["description"] = description
        if author:
            extra["author"] = {author}
        storage.update_metadata(extra)
        try:
            os.rename(tmp, self.data_path)
        except OSError:  # another recorder created it first: append to theirs
            shutil.rmtree(tmp, ignore_errors=True)
            if not (self.data_path / "metadata.json").is_file():
                raise
            self._open_existing(irl_meta)

    def _open_existing(self, irl_meta: dict) -> None:
        storage = self._read_storage()
        check_spaces(storage.observation_space, storage.action_space, self.env, what=f"existing dataset {self.path}")
        theirs = storage.metadata.get(META_KEY) or {}
        for key in ("feature_names", "measurement_names"):
            if list(theirs.get(key, [])) != irl_meta[key]:
                raise DemonstrationError(
                    f"existing dataset {self.path} was recorded with {key} {theirs.get(key, [])}, "
                    f"this recorder has {irl_meta[key]}: record into a new path"
                )

    def _read_storage(self):
        try:
            return _minari_storage().read(self.data_path)
        except json.JSONDecodeError as e:
            raise DemonstrationError(f"dataset {self.path}: corrupted metadata.json ({e})") from None

    def _write_episode(self, buf: dict[str, Any]) -> None:
        from minari.data_collector.episode_buffer import EpisodeBuffer  # lazy: heavy dependency, imported where used
        from minari.dataset.minari_storage import METADATA_FILE_NAME  # lazy: heavy dependency, imported where used

        storage = self._read_storage()
        ep_id = storage.total_episodes
        infos: dict[str, Any] = {}
        if buf["features"] is not None:
            infos["features"] = np.asarray(buf["features"], dtype=np.float64)
        if buf["measurements"] is not None:
            infos["measurements"] = np.asarray(buf["measurements"], dtype=np.float64)
        for k in self.info_keys:
            infos[k] = [float(v) for v in buf["info"][k]]  # a list: minari can't decode 1-D info arrays
        episode = EpisodeBuffer(
            id=ep_id,
            seed=buf["seed"],
            options=buf["options"],
            observations=np.asarray(buf["obs"]),
            actions=np.asarray(buf["actions"]),
            rewards=np.asarray(buf["rewards"], dtype=np.float64),
            terminations=np.asarray(buf["terminations"], dtype=bool),
            truncations=np.asarray(buf["truncations"], dtype=bool),
            infos=infos or None,
        )
        # Stage: a private copy of metadata.json next to the new episode folder, then commit by renames.
        stage = self.data_path / f".stage-{uuid.uuid4().hex}"
        stage.mkdir()
        try:
            shutil.copy2(self.data_path / METADATA_FILE_NAME, stage / METADATA_FILE_NAME)
            staged = type(storage)(stage, storage.observation_space, storage.action_space, jpeg_encoding=storage.jpeg_encoding)
            staged.update_episodes([episode])
            # minari sizes only what it sees (the staging folder): add the committed dataset's size back.
            meta_file = stage / METADATA_FILE_NAME
            meta = json.loads(meta_file.read_text())
            meta["dataset_size"] = round(float(storage.metadata.get("dataset_size", 0.0)) + _size_mb(stage / str(ep_id)), 3)
            meta_file.write_text(json.dumps(meta))
            target = self.data_path / str(ep_id)
            if target.exists():  # left over from a writer killed between the two renames
                shutil.rmtree(target)
            os.rename(stage / str(ep_id), target)
            os.replace(stage / METADATA_FILE_NAME, self.data_path / METADATA_FILE_NAME)  # the commit point
        finally:
            shutil.rmtree(stage, ignore_errors=True)
        self.episodes_written += 1

    # ----------------------------------------------------------------------------- gym API
    def _new_buffer(self, obs: Any, info: dict, seed: int | None, options: dict | None) -> dict[str, Any]:
        unwrapped = self.env.unwrapped
        buf: dict[str, Any] = {
            "seed": seed, "options": options, "obs": [obs], "actions": [], "rewards": [],
            "terminations": [], "truncations": [], "features": None, "measurements": None,
            "info": {k: [float(info.get(k, np.nan))] for k in self.info_keys},
        }
        for name in ("features", "measurements"):
            fmap = getattr(self, name)
            if fmap is not None:
                if hasattr(fmap, "reset"):
                    fmap.reset(unwrapped, obs)
                buf[name] = [np.zeros(fmap.dim)]
        return buf

    def _finish_abandoned(self) -> None:
        buf, self._buf = self._buf, None
        if buf is not None and buf["actions"] and self.record_abandoned:
            buf["truncations"][-1] = True
            self._write_episode(buf)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[ObsType, dict[str, Any]]:
        self._finish_abandoned()
        obs, info = self.env.reset(seed=seed, options=options)
        self._buf = self._new_buffer(obs, info, seed, options)
        return obs, info

    def step(self, action: ActType) -> tuple[ObsType, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._buf is None:
            raise gym.error.ResetNeeded("RecordDemonstrations: call reset() before step()")
        buf = self._buf
        prev_obs = buf["obs"][-1]
        obs, reward, terminated, truncated, info = self.env.step(action)
        buf["obs"].append(obs)
        buf["actions"].append(action)
        buf["rewards"].append(float(reward))
        buf["terminations"].append(bool(terminated))
        buf["truncations"].append(bool(truncated))
        unwrapped = self.env.unwrapped
        for name in ("features", "measurements"):
            fmap = getattr(self, name)
            if fmap is not None:
                buf[name].append(np.asarray(fmap(prev_obs, action, obs, unwrapped), dtype=np.float64))
        for k in self.info_keys:
            buf["info"][k].append(float(info.get(k, np.nan)))
        if terminated or truncated:
            self._buf = None
            self._write_episode(buf)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        self._finish_abandoned()
        super().close()
