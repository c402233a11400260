"""Demonstrations: typed, validated containers and a loader for any Minari dataset.

The containers are frozen dataclasses that check shapes and finiteness in ``__post_init__``:

- :class:`Episode` — one episode: ``observations (T+1, ...)``, ``actions (T, ...)``, ``rewards (T,)``,
  ``terminated``/``truncated`` kept apart, the reset ``seed``/``options``, optional per-step ``features
  (T, d)`` and ``measurements (T, m)`` with their names.
- :class:`Demonstrations` — a sequence of episodes sharing spaces and feature names, with
  :meth:`Demonstrations.transitions` (flat arrays for behaviour cloning) and
  :meth:`Demonstrations.feature_sums` (per-episode ``(N, d)`` feature sums for IRL).

:func:`load` reads a dataset written by :class:`wrappers.RecordDemonstrations` or by minari's own API
(``arrow`` or minari's default ``hdf5`` format).
"""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

#: Key in the dataset-level Minari metadata under which irl-gym keeps its own fields.
META_KEY = "irl_gym"
#: Schema of irl-gym's dataset metadata; a dataset with a newer one is refused.
DATASET_SCHEMA_VERSION = 1


class DemonstrationError(ValueError):
    """A dataset or episode that cannot be used as demonstrations (names the input and the problem)."""


def _finite(name: str, arr: np.ndarray | None, where: str) -> None:
    if arr is None or arr.dtype.kind not in "fc":
        return
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr.reshape(len(arr), -1)))[0]
        raise DemonstrationError(f"{where}: {name} contains NaN or inf (first at step {int(bad[0])})")


@dataclass(frozen=True)
class Episode:
    """One recorded episode.

    Attributes:
        observations: ``(T+1, *obs_shape)``, including the observation after the final step.
        actions: ``(T, *act_shape)``.
        rewards: ``(T,) float64`` environment rewards.
        terminated: the episode ended in a terminal state (e.g. a crash).
        truncated: the episode was cut off (time limit, or abandoned by ``reset()`` while recording).
        seed: the ``reset(seed=...)`` seed, or ``None``.
        options: the ``reset(options=...)`` dict, or ``None``.
        features: ``(T, d) float64`` feature vectors phi(s_t, a_t, s_{t+1}), or ``None``.
        feature_names: ``d`` names, empty when ``features`` is ``None``.
        measurements: ``(T, m) float64`` raw per-step measurements (SI units) for metrics, or ``None``.
        measurement_names: ``m`` names.
        id: episode index in its dataset.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    truncated: bool
    seed: int | None = None
    options: dict | None = None
    features: np.ndarray | None = None
    feature_names: tuple[str, ...] = ()
    measurements: np.ndarray | None = None
    measurement_names: tuple[str, ...] = ()
    id: int = 0

    def __post_init__(self) -> None:
        where = f"episode {self.id}"
        obs, act = np.asarray(self.observations), np.asarray(self.actions)
        rew = np.asarray(self.rewards, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "actions", act)
        object.__setattr__(self, "rewards", rew)
        T = len(act)
        if len(obs) != T + 1:
            raise DemonstrationError(f"{where}: expected T+1={T + 1} observations for T={T} actions, got {len(obs)}")
        if len(rew) != T:
            raise DemonstrationError(f"{where}: expected {T} rewards, got {len(rew)}")
        object.__setattr__(self, "terminated", bool(self.terminated))
        object.__setattr__(self, "truncated", bool(self.truncated))
        for kind in ("features", "measurements"):
            arr = getattr(self, kind)
            names = tuple(getattr(self, kind[:-1] + "_names"))
            object.__setattr__(self, kind[:-1] + "_names", names)
            if arr is None:
                continue
            try:
                arr = np.asarray(arr, dtype=np.float64)
            except ValueError as e:  # ragged lists
                raise DemonstrationError(f"{where}: {kind} are ragged (rows of different lengths): {e}") from None
            if arr.ndim != 2 or len(arr) != T:
                raise DemonstrationError(f"{where}: {kind} must have shape (T={T}, d), got {arr.shape}")
            if names and len(names) != arr.shape[1]:
                raise DemonstrationError(
                    f"{where}: {len(names)} {kind[:-1]} names for {arr.shape[1]} columns"
                )
            _finite(kind, arr, where)
            object.__setattr__(self, kind, arr)
        _finite("observations", obs, where)
        _finite("actions", act, where)
        _finite("rewards", rew, where)

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def feature_sum(self) -> np.ndarray:
        """``(d,)`` sum of the per-step features: phi(xi) of the trajectory."""
        if self.features is None:
            raise DemonstrationError(f"episode {self.id} has no recorded features")
        return self.features.sum(axis=0)

    def measurement(self, name: str) -> np.ndarray:
        """``(T,)`` column of a named measurement."""
        if self.measurements is None or name not in self.measurement_names:
            raise KeyError(f"episode {self.id} has no measurement {name!r}; has {list(self.measurement_names)}")
        return self.measurements[:, self.measurement_names.index(name)]


@dataclass(frozen=True)
class Transitions:
    """Flat transitions for behaviour cloning: ``obs (N, ...)``, ``acts (N, ...)``, ``next_obs``,
    ``rewards (N,)``, ``terminated (N,) bool`` (true only on the last step of a terminated episode),
    ``episode_ids (N,)``."""

    obs: np.ndarray
    acts: np.ndarray
    next_obs: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    episode_ids: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.obs)
        for name in ("acts", "next_obs", "rewards", "terminated", "episode_ids"):
            if len(getattr(self, name)) != n:
                raise DemonstrationError(f"transitions: {name} has {len(getattr(self, name))} rows, obs has {n}")

    def __len__(self) -> int:
        return len(self.obs)


@dataclass(frozen=True)
class Demonstrations(Sequence):
    """Episodes that share spaces and feature names.

    Attributes:
        episodes: the episodes, in dataset order.
        observation_space / action_space: the dataset's spaces (``None`` if unknown).
        metadata: the dataset-level metadata (irl-gym's own fields under ``"irl_gym"``).
    """

    episodes: tuple[Episode, ...]
    observation_space: gym.Space | None = None
    action_space: gym.Space | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "episodes", tuple(self.episodes))
        if self.episodes:
            names = self.episodes[0].feature_names
            for ep in self.episodes[1:]:
                if ep.feature_names != names:
                    raise DemonstrationError(
                        f"episode {ep.id} has feature names {ep.feature_names}, episode "
                        f"{self.episodes[0].id} has {names}: all episodes must share one feature map"
                    )
                if (ep.features is None) != (self.episodes[0].features is None):
                    raise DemonstrationError(f"episode {ep.id}: features recorded for some episodes only")

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return Demonstrations(self.episodes[i], self.observation_space, self.action_space, self.metadata)
        return self.episodes[i]

    def __len__(self) -> int:
        return len(self.episodes)

    def __iter__(self) -> Iterator[Episode]:
        return iter(self.episodes)

    @property
    def feature_names(self) -> tuple[str, ...]:
        return self.episodes[0].feature_names if self.episodes else ()

    @property
    def feature_map_config(self) -> dict | None:
        """The recording feature map's ``config()``, when recorded by irl-gym."""
        return self.metadata.get(META_KEY, {}).get("feature_map")

    def feature_sums(self) -> np.ndarray:
        """``(N, d)`` per-episode feature sums phi(xi_D)."""
        return np.stack([ep.feature_sum for ep in self.episodes]) if self.episodes else np.zeros((0, 0))

    def transitions(self) -> Transitions:
        """All steps of all episodes, flattened (for behaviour cloning)."""
        if not self.episodes:
            raise DemonstrationError("no episodes to take transitions from")
        term = [np.zeros(len(ep), bool) for ep in self.episodes]
        for t, ep in zip(term, self.episodes):
            if len(ep) and ep.terminated:
                t[-1] = True
        return Transitions(
            obs=np.concatenate([ep.observations[:-1] for ep in self.episodes]),
            acts=np.concatenate([ep.actions for ep in self.episodes]),
            next_obs=np.concatenate([ep.observations[1:] for ep in self.episodes]),
            rewards=np.concatenate([ep.rewards for ep in self.episodes]),
            terminated=np.concatenate(term),
            episode_ids=np.concatenate([np.full(len(ep), ep.id) for ep in self.episodes]),
        )

    def split(self, n_val: int | float, seed: int = 0) -> tuple[Demonstrations, Demonstrations]:
        """Hold out whole episodes: ``n_val`` episodes (int) or that fraction (float), chosen by ``seed``."""
        n = len(self)
        k = int(round(n_val * n)) if isinstance(n_val, float) else int(n_val)
        if not 0 < k < n:
            raise DemonstrationError(f"cannot hold out {n_val!r} of {n} episodes: need 0 < held-out < {n}")
        perm = np.random.default_rng(seed).permutation(n)
        val, train = sorted(perm[:k]), sorted(perm[k:])
        mk = lambda idx: Demonstrations(tuple(self.episodes[i] for i in idx), self.observation_space, self.action_space, self.metadata)  # noqa: E731
        return mk(train), mk(val)

    def check_env(self, env: gym.Env) -> None:
        """Raise :class:`DemonstrationError` if the env's spaces differ from the dataset's."""
        check_spaces(self.observation_space, self.action_space, env, what="demonstrations")


def check_spaces(obs_space: gym.Space | None, act_space: gym.Space | None, env: gym.Env, what: str) -> None:
    """Compare a dataset's spaces with an env's (by their minari serialisation, so dtypes and bounds count)."""
    from minari.serialization import serialize_space  # lazy: heavy dependency, imported where used

    for name, mine, theirs in (
        ("observation_space", obs_space, env.observation_space),
        ("action_space", act_space, env.action_space),
    ):
        if mine is None:
            continue
        if serialize_space(mine) != serialize_space(theirs):
            raise DemonstrationError(f"{what}: {name} {mine} does not match the env's {theirs}")


def resolve_data_path(path: str | os.PathLike) -> pathlib.Path:
    """The Minari ``data`` directory (the one holding ``metadata.json``) for a dataset path.

    Accepts the dataset directory (holding ``data/``), the ``data`` directory itself, or a minari
    dataset id found under minari's datasets root.
    """
    p = pathlib.Path(path)
    for cand in (p / "data", p):
        if (cand / "metadata.json").is_file():
            return cand
    if not p.exists() and not p.is_absolute() and p.suffix == "":
        try:
            from minari.storage.datasets_root_dir import get_dataset_path  # lazy: heavy dependency, imported where used

            cand = pathlib.Path(get_dataset_path(str(path))) / "data"
            if (cand / "metadata.json").is_file():
                return cand
        except Exception:  # not a valid dataset id either
            pass
    if not p.exists():
        raise FileNotFoundError(f"demonstrations path {str(path)!r} does not exist")
    raise DemonstrationError(
        f"{str(path)!r} is not a Minari dataset: expected {p / 'data' / 'metadata.json'} or {p / 'metadata.json'}"
    )


def _plain(value: Any) -> Any:
    """numpy scalars and arrays (as minari's hdf5 storage returns episode attributes) as Python values."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("utf-8")
    return value


def _check_storage_format(data_path: pathlib.Path, where: str) -> None:
    """Refuse, with the fix, a dataset whose minari storage format needs a package that is not installed."""
    try:
        fmt = json.loads((data_path / "metadata.json").read_text()).get("data_format")
    except (OSError, ValueError, AttributeError):
        return  # minari itself reports an unreadable metadata.json
    if fmt == "hdf5":
        try:
            import h5py  # noqa: F401
        except ImportError:
            raise DemonstrationError(
                f"{where}: stored in minari's hdf5 format, which needs h5py: pip install h5py"
            ) from None


def _episode_from_minari(ep: Any, meta: dict, feature_names: tuple, measurement_names: tuple) -> Episode:
    infos = getattr(ep, "infos", None) or {}
    feats = infos.get("features") if isinstance(infos, dict) else None
    meas = infos.get("measurements") if isinstance(infos, dict) else None
    # infos hold T+1 rows (row 0 is the reset info); step t's features are in row t+1.
    feats = None if feats is None else np.asarray(feats, dtype=np.float64)[1:]
    meas = None if meas is None else np.asarray(meas, dtype=np.float64)[1:]
    term = np.asarray(ep.terminations, dtype=bool)
    trunc = np.asarray(ep.truncations, dtype=bool)
    return Episode(
        observations=np.asarray(ep.observations),
        actions=np.asarray(ep.actions),
        rewards=np.asarray(ep.rewards, dtype=np.float64),
        terminated=bool(term[-1]) if len(term) else False,
        truncated=bool(trunc[-1]) if len(trunc) else False,
        seed=None if meta.get("seed") is None else int(meta["seed"]),
        options=_plain(meta.get("options")),
        features=feats,
        feature_names=feature_names if feats is not None else (),
        measurements=meas,
        measurement_names=measurement_names if meas is not None else (),
        id=int(ep.id),
    )


def load(source: Any, *, env: gym.Env | None = None, episodes: Sequence[int] | None = None) -> Demonstrations:
    """Load demonstrations from a Minari dataset, in either of minari's storage formats (arrow, hdf5).

    Observations, actions, rewards and the episode's terminated/truncated flags come back as stored; the
    reset ``seed`` as an int and ``options`` as plain Python values (hdf5 keeps them as numpy scalars).

    Args:
        source: a dataset directory (ours, or ``<root>/<id>/``), its ``data`` directory, a minari dataset
            id, or a :class:`minari.MinariDataset`.
        env: if given, the dataset's spaces must match this env's.
        episodes: indices to load (default: all).

    Raises:
        FileNotFoundError: the path does not exist.
        DemonstrationError: not a dataset, a corrupted file, NaN/inf or ragged features, spaces that don't
            match ``env``, or a newer irl-gym schema.
    """
    import minari  # lazy: heavy dependency, imported where used

    if isinstance(source, minari.MinariDataset):
        dataset = source
        where = str(dataset.spec.data_path) if hasattr(dataset, "spec") else "MinariDataset"
    else:
        data_path = resolve_data_path(source)
        where = str(source)
        _check_storage_format(data_path, where)
        try:
            dataset = minari.MinariDataset(data_path)
        except json.JSONDecodeError as e:
            raise DemonstrationError(f"{where}: corrupted metadata.json ({e})") from None
        except Exception as e:
            raise DemonstrationError(f"{where}: cannot open as a Minari dataset: {type(e).__name__}: {e}") from None
    try:
        meta_all = dataset.storage.metadata
    except json.JSONDecodeError as e:
        raise DemonstrationError(f"{where}: corrupted metadata.json ({e})") from None
    ours = meta_all.get(META_KEY) or {}
    if isinstance(ours, str):
        ours = json.loads(ours)
    if ours.get("schema_version", DATASET_SCHEMA_VERSION) > DATASET_SCHEMA_VERSION:
        raise DemonstrationError(
            f"{where}: written by a newer irl-gym (dataset schema {ours['schema_version']}, "
            f"this version reads ≤ {DATASET_SCHEMA_VERSION}); upgrade irl-gym"
        )
    feature_names = tuple(ours.get("feature_names", ()))
    measurement_names = tuple(ours.get("measurement_names", ()))
    idx = list(range(dataset.total_episodes)) if episodes is None else list(episodes)
    try:
        ep_metas = list(dataset.storage.get_episode_metadata(idx))
        raw = list(dataset.iterate_episodes(idx))
    except Exception as e:
        raise DemonstrationError(f"{where}: corrupted episode data: {type(e).__name__}: {e}") from None
    eps = tuple(_episode_from_minari(ep, m, feature_names, measurement_names) for ep, m in zip(raw, ep_metas))
    demos = Demonstrations(eps, dataset.observation_space, dataset.action_space, {k: v for k, v in meta_all.items() if k not in ("observation_space", "action_space")} | {META_KEY: ours})
    if env is not None:
        demos.check_env(env)
    return demos
