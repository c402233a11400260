"""Domain plugins: how the generic core finds feature maps and reward kinds that a domain package defines.

A domain (such as :mod:`irl_gym.highway`) registers its feature maps with
:func:`irl_gym.features.register_feature_map` and its reward kinds with
:func:`irl_gym.rewards.register_reward_kind` when its module is imported. It declares those modules as
Python entry points (``pyproject.toml``), the entry point's name being the kind::

    [project.entry-points."irl_gym.feature_maps"]
    highway_style = "irl_gym.highway.features"

When a dataset or a reward file names a kind that is not registered yet, the core imports the module the
entry point names (:func:`load_plugin`), so ``make_feature_map({"kind": "highway_style"})`` works without the
core importing highway-env up front. A third-party package adds its own kinds the same way.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

FEATURE_MAP_ENTRY_POINTS = "irl_gym.feature_maps"
"""Entry-point group of feature-map kinds (name: the kind, value: the module that registers it)."""

REWARD_ENTRY_POINTS = "irl_gym.reward_kinds"
"""Entry-point group of reward-model kinds (name: the kind, value: the module that registers it)."""


def load_plugin(group: str, name: str) -> bool:
    """Import the module that entry point ``name`` of ``group`` names; ``False`` when there is none.

    Example:
        >>> load_plugin(FEATURE_MAP_ENTRY_POINTS, "no such kind")
        False
    """
    found = False
    for ep in entry_points(group=group, name=name):
        importlib.import_module(ep.value.split(":", 1)[0])
        found = True
    return found
