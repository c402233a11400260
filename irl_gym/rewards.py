"""Reward models: r = f(phi(s, a, s')) over a named feature map, saved as data (npz, no pickle).

**Sign convention (the one place it is fixed).** The seeds' algorithms (MMP, MaxEnt) minimise a *cost*
``U(xi) = w . phi(xi)``; RL (SB3) maximises a *reward*. A reward model always returns a **reward**
(higher is better). Learners that work with cost weights ``w`` build models with
:meth:`LinearReward.from_cost_weights`, which stores ``theta = -w``; :attr:`LinearReward.cost_weights`
gives ``w`` back. ``offset`` is a constant added to every step's reward (see issue "survival bias": a
reward negative at every step teaches an agent that ends episodes early to end them).

File format (``.npz``, read with ``allow_pickle=False``): a ``__meta__`` JSON string with ``schema_version``,
``kind``, ``feature_names``, ``feature_map`` (the map's ``config()``), and kind-specific fields; numeric
arrays beside it. Writes go to a temporary name, then are renamed into place.
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from irl_gym.atomic import save_npz_atomic
from irl_gym.plugins import REWARD_ENTRY_POINTS, load_plugin

#: Schema of the reward file; files with a newer schema are refused.
SCHEMA_VERSION = 1


class RewardFileError(ValueError):
    """A reward file that cannot be loaded (names the file and the problem)."""


def _check_names(names: Sequence[str], dim: int, what: str) -> tuple[str, ...]:
    names = tuple(str(n) for n in names)
    if len(names) != dim:
        raise ValueError(f"{what}: {len(names)} feature names for {dim} weights/inputs")
    if len(set(names)) != len(names):
        raise ValueError(f"{what}: feature names must be unique, got {names}")
    return names


class RewardModel:
    """Base class: maps a batch of feature vectors ``(N, d)`` to rewards ``(N,) float64``.

    Attributes:
        feature_names: the ``d`` feature names the model was learned on, in input order.
        feature_map: the feature map's ``config()`` (rebuild with ``irl_gym.features.make_feature_map``),
            or ``None`` when the features are supplied by the caller.
        offset: constant added to every reward.
        crash_reward: per-step reward of a crash (terminal) state for learners that treat crashes as
            infeasible (``irl_gym.trajectory.learn`` with ``crash="infeasible"`` sets it below every step of
            the crash-free support; :class:`wrappers.LearnedReward` ``terminal="infeasible"`` pays it), or
            ``None``. Offset included.
        env: the env config (:mod:`irl_gym.envspec`, ``{"id", "kwargs"}``) of the env the reward was learned
            in, or ``None``; ``irl-gym train`` trains in it unless told otherwise.
    """

    kind: str = ""
    feature_names: tuple[str, ...]
    feature_map: dict | None
    offset: float
    crash_reward: float | None = None
    env: dict | None = None

    @property
    def dim(self) -> int:
        return len(self.feature_names)

    def _raw(self, features: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, features: np.ndarray) -> np.ndarray:
        """Rewards of a batch: ``(N, d)`` (or ``(d,)``) features -> ``(N,)`` (or scalar) float64."""
        x = np.asarray(features, dtype=np.float64)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.shape[1] != self.dim:
            raise ValueError(f"{type(self).__name__}: expected features of width {self.dim} ({self.feature_names}), got {x.shape}")
        r = self._raw(x) + self.offset
        return r[0] if single else r

    def with_offset(self, offset: float) -> "RewardModel":
        """A copy whose rewards are shifted by ``offset``."""
        d = self.to_dict()
        if d["meta"].get("crash_reward") is not None:  # it is a reward value: it moves with the offset
            d["meta"]["crash_reward"] = float(d["meta"]["crash_reward"]) + float(offset) - float(self.offset)
        d["meta"]["offset"] = float(offset)
        return reward_from_dict(d)

    # ---------------------------------------------------------------- data round trip
    def _meta(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION, "kind": self.kind, "feature_names": list(self.feature_names),
            "feature_map": self.feature_map, "offset": float(self.offset),
        } | ({} if self.crash_reward is None else {"crash_reward": float(self.crash_reward)}) \
            | ({} if self.env is None else {"env": self.env})

    def to_dict(self) -> dict[str, Any]:
        """``{"meta": JSON-able dict, "arrays": {name: np.ndarray}}``."""
        raise NotImplementedError

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write the model to ``path`` (``.npz`` appended if missing) atomically; returns the path."""
        path = pathlib.Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        d = self.to_dict()
        return save_npz_atomic(path, {"__meta__": np.array(json.dumps(d["meta"])), **d["arrays"]})


class LinearReward(RewardModel):
    """r = theta . phi + offset.

    Args:
        weights: ``(d,)`` reward weights theta.
        feature_names: the ``d`` names.
        feature_map: the feature map's ``config()`` (optional).
        offset: constant added to every reward.

    Example:
        >>> r = LinearReward.from_cost_weights([1.0, -2.0], ["grass", "rock"])
        >>> r([[1.0, 0.0], [0.0, 1.0]]).tolist()
        [-1.0, 2.0]
    """

    kind = "linear"

    def __init__(self, weights: Sequence[float], feature_names: Sequence[str], feature_map: dict | None = None, offset: float = 0.0):
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(w)):
            raise ValueError(f"LinearReward: weights must be finite, got {w}")
        self.weights = w
        self.feature_names = _check_names(feature_names, len(w), "LinearReward")
        self.feature_map = feature_map
        self.offset = float(offset)

    @classmethod
    def from_cost_weights(cls, cost_weights: Sequence[float], feature_names: Sequence[str], feature_map: dict | None = None, offset: float = 0.0) -> "LinearReward":
        """Reward model for the cost ``U = w . phi``: theta = -w."""
        return cls(-np.asarray(cost_weights, dtype=np.float64), feature_names, feature_map, offset)

    @property
    def cost_weights(self) -> np.ndarray:
        """w of the cost U = w . phi (= -theta)."""
        return -self.weights

    def _raw(self, features: np.ndarray) -> np.ndarray:
        return features @ self.weights

    def to_dict(self) -> dict[str, Any]:
        return {"meta": self._meta(), "arrays": {"weights": self.weights.copy()}}

    def __repr__(self) -> str:
        ws = ", ".join(f"{n}={w:+.3g}" for n, w in zip(self.feature_names, self.weights))
        return f"LinearReward({ws}, offset={self.offset:+.3g})"


class MLP(nn.Module):
    """Feature vector -> scalar reward: ``Linear -> act -> ... -> Linear(1)``."""

    def __init__(self, in_dim: int, hidden: Sequence[int] = (32, 32), activation: str = "tanh"):
        super().__init__()
        acts = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
        if activation not in acts:
            raise ValueError(f"activation must be one of {sorted(acts)}, got {activation!r}")
        layers: list[nn.Module] = []
        d = in_dim
        for h in hidden:
            layers += [nn.Linear(d, int(h)), acts[activation]()]
            d = int(h)
        layers.append(nn.Linear(d, 1))
        self.net = nn.Sequential(*layers).double()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).squeeze(-1)


class NeuralReward(RewardModel):
    """r = MLP(phi) + offset, a torch network over features (use ``ObservationActionFeatures`` for
    "observations in").

    Args:
        feature_names: the input names.
        hidden: hidden layer sizes.
        activation: ``"tanh"``, ``"relu"`` or ``"elu"``.
        feature_map: the feature map's ``config()`` (optional).
        seed: initialisation seed.
        offset: constant added to every reward.

    ``module`` is a float64 ``nn.Module`` that learners optimise directly (``reward.module(x)``).
    """

    kind = "neural"

    def __init__(self, feature_names: Sequence[str], hidden: Sequence[int] = (32, 32), activation: str = "tanh",
                 feature_map: dict | None = None, seed: int = 0, offset: float = 0.0):
        self.feature_names = tuple(str(n) for n in feature_names)
        _check_names(self.feature_names, len(self.feature_names), "NeuralReward")
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        self.feature_map = feature_map
        self.offset = float(offset)
        with torch.random.fork_rng(devices=[]):  # seeded init that leaves the global RNG alone
            torch.manual_seed(int(seed))
            self.module = MLP(len(self.feature_names), self.hidden, activation)

    def torch_reward(self, features: torch.Tensor) -> torch.Tensor:
        """Differentiable rewards ``(N,)`` for a ``(N, d)`` float64 tensor (offset included)."""
        return self.module(features) + self.offset

    def _raw(self, features: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.module(torch.from_numpy(features)).numpy().astype(np.float64)

    def to_dict(self) -> dict[str, Any]:
        meta = self._meta() | {"hidden": list(self.hidden), "activation": self.activation}
        arrays = {f"param:{k}": v.detach().cpu().numpy().copy() for k, v in self.module.state_dict().items()}
        return {"meta": meta, "arrays": arrays}


def reward_from_dict(d: dict[str, Any], *, source: str = "reward dict") -> RewardModel:
    """Rebuild a model from :meth:`RewardModel.to_dict` output."""
    model = _from_dict(d, source)
    crash = d["meta"].get("crash_reward")
    if crash is not None:
        if not np.isfinite(crash):
            raise RewardFileError(f"{source}: crash_reward must be a finite number, got {crash!r}")
        model.crash_reward = float(crash)
    env = d["meta"].get("env")
    if env is not None:
        if not (isinstance(env, dict) and isinstance(env.get("id"), str)):
            raise RewardFileError(f"{source}: env must be an env config with an 'id', got {env!r}")
        model.env = env
    return model


def _from_dict(d: dict[str, Any], source: str) -> RewardModel:
    meta, arrays = d["meta"], d["arrays"]
    version = meta.get("schema_version")
    if not isinstance(version, int) or version > SCHEMA_VERSION:
        raise RewardFileError(f"{source}: reward schema version {version!r} is newer than this irl-gym reads ({SCHEMA_VERSION}); upgrade irl-gym")
    kind = meta.get("kind")
    common = dict(feature_map=meta.get("feature_map"), offset=meta.get("offset", 0.0))
    if kind == "linear":
        return LinearReward(arrays["weights"], meta["feature_names"], **common)
    if kind == "neural":
        model = NeuralReward(meta["feature_names"], meta["hidden"], meta["activation"], **common)
        state = {k.split(":", 1)[1]: torch.from_numpy(np.array(v)) for k, v in arrays.items() if k.startswith("param:")}
        try:
            model.module.load_state_dict(state, strict=True)
        except RuntimeError as e:
            raise RewardFileError(f"{source}: network parameters do not match its architecture: {e}") from None
        return model
    if kind not in _EXTRA_KINDS and isinstance(kind, str):
        load_plugin(REWARD_ENTRY_POINTS, kind)  # a domain's reward kind (e.g. highway's "cioc_gp")
    if kind in _EXTRA_KINDS:
        return _EXTRA_KINDS[kind](meta, arrays)
    raise RewardFileError(f"{source}: unknown reward kind {kind!r}; known: linear, neural, {', '.join(_EXTRA_KINDS)}")


#: Other reward kinds (e.g. the highway CIOC GP reward, :mod:`irl_gym.highway.cioc.gp`) register a ``(meta, arrays) -> model`` builder.
_EXTRA_KINDS: dict[str, Any] = {}


def register_reward_kind(kind: str, builder) -> None:
    _EXTRA_KINDS[kind] = builder


def load_reward(path: str | os.PathLike, *, feature_names: Sequence[str] | None = None) -> RewardModel:
    """Load a reward file written by :meth:`RewardModel.save`.

    Args:
        path: the ``.npz`` file.
        feature_names: if given, the file's feature names must equal these (same order).

    Raises:
        FileNotFoundError, RewardFileError: a missing file, not a reward file, a newer schema, or other
            feature names.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"reward file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "__meta__" not in z.files:
                raise RewardFileError(f"{path}: not an irl-gym reward file (no __meta__ entry)")
            meta = json.loads(str(z["__meta__"]))
            arrays = {k: z[k] for k in z.files if k != "__meta__"}
    except RewardFileError:
        raise
    except Exception as e:
        raise RewardFileError(f"{path}: not a readable reward file ({type(e).__name__}: {e})") from None
    model = reward_from_dict({"meta": meta, "arrays": arrays}, source=str(path))
    if feature_names is not None and tuple(feature_names) != model.feature_names:
        raise RewardFileError(
            f"{path}: learned on features {list(model.feature_names)}, expected {list(feature_names)}"
        )
    return model
