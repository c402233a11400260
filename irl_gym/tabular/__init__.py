"""Exact tabular IRL on sparse finite MDPs: soft/hard planning, MaxEnt / MCE IRL, Maximum Margin Planning.

Conventions (imitation 1.0.1's): finite horizon ``H``, reward or cost per state ``(S,)`` or per state-action
``(S, A)``; ``V (H, S)``, ``Q (H, S, A)``, policy ``(H, S, A)``, occupancy ``D (H+1, S)``.
:func:`soft_value_iteration` takes a reward; MMP and :func:`maxent_irl` take cost weights ``w``
(cost ``U = w^T phi``, reward ``-beta U``), as in the lecture notes.
"""

from irl_gym.tabular.maxent import MaxEntConfig, MaxEntResult, maxent_gradient, maxent_irl
from irl_gym.tabular.gymnasium import gymnasium_reward
from irl_gym.tabular.mdp import FiniteMDP, Path, prob_tolerance, random_mdp
from irl_gym.tabular.paths import demo_visitation, feature_counts, path_features, paths_from_demonstrations
from irl_gym.tabular.mmp import MMPConfig, MMPResult, hamming_loss, mmp, mmp_update, plan_path
from irl_gym.tabular.planning import (
    Plan,
    greedy_path,
    hard_value_iteration,
    loss_augmented_plan,
    occupancy,
    sample_paths,
    soft_policy,
    soft_value_iteration,
    soft_visitation,
    state_action_visitation,
)

__all__ = [
    "FiniteMDP",
    "MMPConfig",
    "MMPResult",
    "MaxEntConfig",
    "MaxEntResult",
    "Path",
    "Plan",
    "demo_visitation",
    "feature_counts",
    "greedy_path",
    "gymnasium_reward",
    "hamming_loss",
    "hard_value_iteration",
    "loss_augmented_plan",
    "maxent_gradient",
    "maxent_irl",
    "mmp",
    "mmp_update",
    "occupancy",
    "path_features",
    "paths_from_demonstrations",
    "plan_path",
    "prob_tolerance",
    "random_mdp",
    "sample_paths",
    "soft_policy",
    "soft_value_iteration",
    "soft_visitation",
    "state_action_visitation",
]
