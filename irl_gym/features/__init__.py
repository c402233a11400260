"""Feature maps phi(s, a, s') for reward learning.

A feature map is any object with ``names`` (tuple of str), ``dim`` (int), ``config()`` (a JSON-able
dict that rebuilds it through :func:`make_feature_map`), and ``__call__(obs, action, next_obs, env=None)``
returning a ``(dim,) float64`` vector for one transition. Maps that read the simulator state (highway)
take the unwrapped env through ``env``; maps with per-episode memory implement ``reset(env, obs)``; maps
whose terminal states look different afterwards implement ``absorbing(phi)`` (:func:`absorbing_features`).

Domain packages register their maps with :func:`register_feature_map` and declare them as the package's
``irl_gym.feature_maps`` entry points (name: the kind, value: the module that registers it), so that
:func:`make_feature_map` finds a recorded kind without the core importing any domain (highway's maps live
in :mod:`irl_gym.highway.features`).
"""

from irl_gym.features.base import (
    FeatureMap,
    ObservationActionFeatures,
    absorbing_features,
    make_feature_map,
    register_feature_map,
)

__all__ = [
    "FeatureMap",
    "ObservationActionFeatures",
    "absorbing_features",
    "make_feature_map",
    "register_feature_map",
]

