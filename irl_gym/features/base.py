"""The feature-map protocol and a generic observation/action feature map."""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from irl_gym.plugins import FEATURE_MAP_ENTRY_POINTS, load_plugin

_REGISTRY: dict[str, Callable[..., "FeatureMap"]] = {}


@runtime_checkable
class FeatureMap(Protocol):
    """phi(s, a, s') -> (dim,) float64.

    Attributes:
        names: one name per feature, in vector order.
        dim: ``len(names)``.
    """

    names: tuple[str, ...]

    @property
    def dim(self) -> int: ...

    def config(self) -> dict[str, Any]:
        """JSON-able description; ``make_feature_map(cfg)`` rebuilds an equal map."""
        ...

    def reset(self, env: gym.Env | None, obs: Any) -> None:
        """Start of an episode (clears per-episode memory such as the previous lane)."""
        ...

    def __call__(self, obs: Any, action: Any, next_obs: Any, env: gym.Env | None = None) -> np.ndarray:
        """Features of one transition, ``(dim,) float64``."""
        ...

    # Optional: ``absorbing(phi) -> (dim,)``, the per-step features of the absorbing state that follows a
    # terminal step with features ``phi`` (see :func:`absorbing_features`); maps without it repeat ``phi``.


def absorbing_features(feature_map: Any, phi: np.ndarray) -> np.ndarray:
    """Per-step features of the absorbing state after a terminal step whose features are ``phi``.

    A terminal state (e.g. a crash) is valued as absorbing to the horizon, by the IRL learners (padding
    crashed candidates) and by :class:`wrappers.LearnedReward` (``terminal="absorbing"``). What the world
    looks like there is the feature map's business: a map may define ``absorbing(phi)`` (highway: the
    crashed car has braked to a stop, see :class:`irl_gym.highway.features.HighwayFeatures`); without it
    the terminal step's features repeat.
    """
    fn = getattr(feature_map, "absorbing", None)
    out = np.asarray(phi, dtype=np.float64) if fn is None else np.asarray(fn(np.asarray(phi, dtype=np.float64)), dtype=np.float64)
    if out.shape != np.shape(phi):
        raise ValueError(f"{type(feature_map).__name__}.absorbing returned shape {out.shape}, expected {np.shape(phi)}")
    return out


def register_feature_map(kind: str):
    """Class decorator: make ``make_feature_map({"kind": kind, ...})`` build this class."""

    def deco(cls):
        _REGISTRY[kind] = cls
        cls.kind = kind
        return cls

    return deco


def make_feature_map(config: dict[str, Any]) -> FeatureMap:
    """Rebuild a feature map from its ``config()`` dict."""
    if not isinstance(config, dict) or "kind" not in config:
        raise ValueError(f"feature-map config must be a dict with a 'kind' key, got {config!r}")
    kind = config["kind"]
    if kind not in _REGISTRY:
        load_plugin(FEATURE_MAP_ENTRY_POINTS, kind)
    if kind not in _REGISTRY:
        raise ValueError(f"unknown feature-map kind {kind!r}; known kinds: {sorted(_REGISTRY)}")
    kwargs = {k: v for k, v in config.items() if k != "kind"}
    return _REGISTRY[kind](**kwargs)


def _space_size(space: gym.Space) -> int:
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape))
    raise ValueError(f"ObservationActionFeatures supports Box and Discrete spaces, got {space}")


@register_feature_map("observation_action")
class ObservationActionFeatures:
    """Generic map: flattened next observation (or observation), then the action (one-hot if discrete).

    Args:
        observation_space: a Box or Discrete space (Discrete observations are one-hot encoded).
        action_space: a Box or Discrete space (Discrete actions are one-hot encoded).
        use_next_obs: featurise s' (default) rather than s.
        squares: also the square of each Box observation entry (``obs[i]^2``), so that a linear reward can
            prefer an entry near 0 (a pole upright, a pendulum at the top) whatever its sign.
        absorbing_indicator: add an ``absorbing`` feature, 0 on every step and 1 in the absorbing state after a
            terminal step (:meth:`absorbing`), so that a linear reward can value ending an episode (failing
            CartPole, reaching MountainCar's goal) on its own, apart from where it ended.
        actions: include the action (default). ``False`` gives a state-only reward (of ``s'``, or of ``s`` with
            ``use_next_obs=False``), as AIRL's disentangled reward is: a linear reward over one-hot actions is a
            state-independent preference for some actions, which a handful of demos can fit by chance (a few
            more right pushes than left in CartPole) and an agent then exploits.
        previous_obs: with ``use_next_obs``, also the observation the step was taken in (``s``, names
            ``prev_obs[i]``, appended last), so that a linear reward can hold a potential-based shaping term
            ``gamma * Phi(s') - Phi(s)`` (:func:`irl_gym.tabular.env_learn.learn_tabular` ``shaping_gamma``). In
            the absorbing state after a terminal step it repeats the terminal observation.
        final_obs: also the absorbing state's own copy of the final observation (names ``final_obs[i]``, and
            ``final_obs[i]^2`` with ``squares``; before ``prev_obs``): 0 on every step, the terminal observation in
            the absorbing state after a terminal step (:meth:`absorbing`). A linear reward can then value where an
            episode ends apart from the states on the way there (at rest on a landing pad against a crash beside
            it), which the per-step weights value alike.

    The spaces may also be given as minari-serialised JSON strings (that is how ``config()`` stores them).

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("CartPole-v1")
        >>> phi = ObservationActionFeatures(env.observation_space, env.action_space)
        >>> phi.dim
        6
    """

    kind = "observation_action"

    def __init__(self, observation_space: gym.Space | str, action_space: gym.Space | str, use_next_obs: bool = True,
                 squares: bool = False, absorbing_indicator: bool = False, actions: bool = True, previous_obs: bool = False,
                 final_obs: bool = False):
        from minari.serialization import deserialize_space  # lazy: heavy dependency, imported where used

        if isinstance(observation_space, str):
            observation_space = deserialize_space(observation_space)
        if isinstance(action_space, str):
            action_space = deserialize_space(action_space)
        self.observation_space = observation_space
        self.action_space = action_space
        self.use_next_obs = bool(use_next_obs)
        self.squares = bool(squares) and isinstance(observation_space, gym.spaces.Box)
        self.absorbing_indicator = bool(absorbing_indicator)
        self.actions = bool(actions)
        self.previous_obs = bool(previous_obs)
        self.final_obs = bool(final_obs)
        if self.previous_obs and not self.use_next_obs:
            raise ValueError("previous_obs=True needs use_next_obs=True (the observation the step was taken in is "
                             "already the feature with use_next_obs=False)")
        n_obs, n_act = _space_size(observation_space), _space_size(action_space) if actions else 0
        self.names = tuple(f"obs[{i}]" for i in range(n_obs)) + tuple(f"action[{i}]" for i in range(n_act))
        if self.squares:
            self.names += tuple(f"obs[{i}]^2" for i in range(n_obs))
        if self.absorbing_indicator:
            self.names += ("absorbing",)
        self._final = len(self.names)
        if self.final_obs:
            self.names += tuple(f"final_obs[{i}]" for i in range(n_obs))
            if self.squares:
                self.names += tuple(f"final_obs[{i}]^2" for i in range(n_obs))
        self._n_final = len(self.names) - self._final
        if self.previous_obs:
            self.names += tuple(f"prev_obs[{i}]" for i in range(n_obs))
        self._n_obs, self._n_act = n_obs, n_act

    @classmethod
    def default(cls, observation_space: gym.Space | str, action_space: gym.Space | str, **options) -> "ObservationActionFeatures":
        """The generic envs' default map: with ``squares`` and ``absorbing_indicator`` (what ``record`` and ``learn`` use
        when nothing else is given); ``options`` are keyword arguments over it, e.g. ``actions=False``."""
        return cls(observation_space, action_space, **({"squares": True, "absorbing_indicator": True} | options))

    @property
    def dim(self) -> int:
        return len(self.names)

    def config(self) -> dict[str, Any]:
        from minari.serialization import serialize_space  # lazy: heavy dependency, imported where used

        return {
            "kind": self.kind,
            "observation_space": serialize_space(self.observation_space),
            "action_space": serialize_space(self.action_space),
            "use_next_obs": self.use_next_obs,
        } | ({"squares": True} if self.squares else {}) | ({"absorbing_indicator": True} if self.absorbing_indicator else {}) \
            | ({} if self.actions else {"actions": False}) | ({"previous_obs": True} if self.previous_obs else {}) \
            | ({"final_obs": True} if self.final_obs else {})

    def reset(self, env: gym.Env | None, obs: Any) -> None:
        return None

    @staticmethod
    def _encode(space: gym.Space, x: Any) -> np.ndarray:
        if isinstance(space, gym.spaces.Discrete):
            out = np.zeros(int(space.n))
            out[int(x) - int(space.start)] = 1.0
            return out
        return np.asarray(x, dtype=np.float64).reshape(-1)

    def __call__(self, obs: Any, action: Any, next_obs: Any, env: gym.Env | None = None) -> np.ndarray:
        o = next_obs if self.use_next_obs else obs
        x = self._encode(self.observation_space, o)
        parts = [x, self._encode(self.action_space, action)] if self.actions else [x]
        if self.squares:
            parts.append(x * x)
        if self.absorbing_indicator:
            parts.append(np.zeros(1))
        if self.final_obs:
            parts.append(np.zeros(self._n_final))
        if self.previous_obs:
            parts.append(self._encode(self.observation_space, obs))
        return np.concatenate(parts)

    def absorbing(self, phi: np.ndarray) -> np.ndarray:
        """The absorbing state after a terminal step with features ``phi``. With ``absorbing_indicator``: the final
        observation stays, no action is taken (its entries 0) and the indicator is 1; without it, ``phi`` repeats.
        With ``previous_obs`` the absorbing step is taken in the final observation too; with ``final_obs`` its own
        copy of the final observation (and squares) holds the observation block of ``phi``."""
        out = np.array(phi, dtype=np.float64, copy=True)
        if self.absorbing_indicator:
            out[self._n_obs : self._n_obs + self._n_act] = 0.0
            out[self._final - 1] = 1.0
        if self.final_obs:
            n, k = self._n_obs, self._n_obs + self._n_act  # the squares block starts after the actions
            out[self._final : self._final + self._n_final] = np.concatenate([phi[:n], phi[k : k + n]]) if self.squares else phi[:n]
        if self.previous_obs:
            out[-self._n_obs :] = out[: self._n_obs]
        return out

    @staticmethod
    def _encode_batch(space: gym.Space, x: Any) -> np.ndarray:
        """:meth:`_encode` of ``N`` values at once: ``(N, n)``."""
        x = np.asarray(x)
        if isinstance(space, gym.spaces.Discrete):
            return np.eye(int(space.n))[x.astype(np.int64).reshape(-1) - int(space.start)]
        return x.reshape(len(x), -1).astype(np.float64)

    def batch(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        """Vectorised form: ``(N, ...)`` arrays in, ``(N, dim)`` out (used by vector reward wrappers)."""
        x = self._encode_batch(self.observation_space, next_obs if self.use_next_obs else obs)
        parts = [x, self._encode_batch(self.action_space, actions)] if self.actions else [x]
        if self.squares:
            parts.append(x * x)
        if self.absorbing_indicator:
            parts.append(np.zeros((len(x), 1)))
        if self.final_obs:
            parts.append(np.zeros((len(x), self._n_final)))
        if self.previous_obs:
            parts.append(self._encode_batch(self.observation_space, obs))
        return np.concatenate(parts, axis=1)
