"""Feature maps phi(s, a, s') for reward learning.

A feature map is any object with ``names`` (tuple of str), ``dim`` (int), ``config()`` (a JSON-able
dict that rebuilds it through :func:`make_feature_map`), and ``__call__(obs, action, next_obs, env=None)``
returning a ``(dim,) float64`` vector for one transition. Maps that read the simulator state (highway)
take the unwrapped env through ``env``; maps with per-episode memory implement ``reset(env, obs)``; maps
whose terminal states look different afterwards implement ``absorbing(phi)`` (:func:`absorbing_features`).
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
    "HighwayFeatures",
    "HighwayMeasurements",
    "HighwayStyleFeatures",
    "ObservationActionFeatures",
    "absorbing_features",
    "make_feature_map",
    "register_feature_map",
]


def __getattr__(name):  # lazy: highway-env is imported only when a highway map is asked for
    if name in ("HighwayFeatures", "HighwayMeasurements", "HighwayStyleFeatures"):
        from irl_gym.features import highway

        return getattr(highway, name)
    raise AttributeError(f"module 'irl_gym.features' has no attribute {name!r}")
