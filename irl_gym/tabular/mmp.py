"""Maximum Margin Planning (Ratliff, Bagnell & Zinkevich 2006; lecture §13.2.2, eqs. 13.8–13.10).

**Sign convention:** MMP learns *cost* weights ``w``; a path's cost is ``U(xi) = w^T phi(xi)`` with
``phi(xi) = sum_{t<H} phi(s_t[, a_t])``, and planners minimise it. (As a reward: ``r = -w^T phi``;
:meth:`MMPResult.to_reward_model` does that conversion.)

For demonstrations ``xi_D`` (one per example; an example is a map and a path on it) the objective is

    C(w) = mean_i [ w^T phi(xi_i) - min_xi ( w^T phi(xi) - l(xi, xi_i) ) ] + lambda/2 ||w||^2      (13.8)

with the Hamming margin ``l(xi, xi_i)`` = number of steps ``(s_t, a_t)`` of ``xi`` that ``xi_i`` never takes
(:func:`hamming_loss`). Its subgradient step (13.10) is

    w <- w (1 - alpha lambda) - alpha (phi_D - phi(xi*_w)),

``xi*_w`` the loss-augmented optimum (:func:`~irl_gym.tabular.planning.loss_augmented_plan`), and
``phi_D``, ``phi(xi*_w)`` means over the examples. All examples are planned at once on the disjoint union
of their MDPs (one copy per path), so an iteration is one backward and one forward pass.

Example (the lecture's grass/rock step, eq. 13.11):
    >>> import numpy as np
    >>> mmp_update(np.array([1.0, 2.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), 0.1, 0.5)
    array([0.85, 2.  ])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from irl_gym.tabular.mdp import FiniteMDP, Path
from irl_gym.tabular.paths import check_path, demo_visitation, feature_counts
from irl_gym.tabular.planning import greedy_path, hard_value_iteration, loss_augmented_plan
from irl_gym.rewards import LinearReward

SCHEDULES = ("constant", "inverse_sqrt", "inverse")


@dataclass(frozen=True)
class MMPConfig:
    """Hyper-parameters of :func:`mmp`.

    Attributes:
        step_size: ``alpha`` in eq. 13.10 (at iteration 0).
        regularization: ``lambda`` in eqs. 13.8 / 13.10.
        schedule: ``"constant"`` (``alpha_i = alpha``), ``"inverse_sqrt"`` (``alpha / sqrt(i + 1)``) or
            ``"inverse"`` (``alpha / (i + 1)``), ``i = 0, 1, ...``.
        n_iters: number of subgradient steps.
        margin: scale of the Hamming loss (loss per step off the demonstration).
        min_weight: if set, project ``w`` onto ``w >= min_weight`` after each step (keeps costs positive so
            optimal paths head for the goal); None applies eq. 13.10 exactly.
    """

    step_size: float = 0.1
    regularization: float = 0.01
    schedule: str = "constant"
    n_iters: int = 100
    margin: float = 1.0
    min_weight: float | None = None

    def __post_init__(self) -> None:
        if not self.step_size > 0 or self.regularization < 0 or self.n_iters < 0 or self.margin < 0:
            raise ValueError("MMPConfig: step_size must be > 0 and regularization, n_iters, margin >= 0")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"MMPConfig.schedule must be one of {SCHEDULES}, got {self.schedule!r}")

    def step(self, i: int) -> float:
        """``alpha_i`` for iteration ``i`` (0-based)."""
        if self.schedule == "inverse_sqrt":
            return self.step_size / np.sqrt(i + 1.0)
        if self.schedule == "inverse":
            return self.step_size / (i + 1.0)
        return self.step_size


@dataclass
class MMPResult:
    """What :func:`mmp` learned.

    Attributes:
        cost_weights: ``(d,)`` final cost weights ``w``.
        feature_names: names of the ``d`` features (None if the MDPs have none).
        history: per iteration, ``"objective"`` (``C(w_i)``, eq. 13.8, before the step) and ``"weights"``
            (``w_i``); ``"weights"`` has one more entry (the final ``w``).
    """

    cost_weights: np.ndarray
    feature_names: tuple[str, ...] | None
    history: dict[str, list] = field(default_factory=dict)

    def to_reward_model(self):
        """An :class:`irl_gym.rewards.LinearReward` with reward ``-w^T phi``."""

        names = self.feature_names or tuple(f"phi[{i}]" for i in range(len(self.cost_weights)))
        return LinearReward.from_cost_weights(self.cost_weights, names)


def mmp_update(w: np.ndarray, demo_features: np.ndarray, plan_features: np.ndarray, alpha: float, lam: float) -> np.ndarray:
    """Eq. 13.10: ``w (1 - alpha lambda) - alpha (phi(xi_D) - phi(xi*_w))``."""
    return np.asarray(w, dtype=np.float64) * (1.0 - alpha * lam) - alpha * (
        np.asarray(demo_features, dtype=np.float64) - np.asarray(plan_features, dtype=np.float64)
    )


def hamming_loss(mdp: FiniteMDP, path: Path, margin: float = 1.0) -> np.ndarray:
    """``(S, A)`` per-step margin: ``margin`` where the demonstration never took ``a`` in ``s``, else 0.

    Summed along a path ``xi`` this is the Hamming distance between the state-action visitation indicators
    of ``xi`` and ``path`` (counted on ``xi``'s steps). Absorbing states (every action a self-loop) get no
    loss: their actions are indistinguishable, so which one a path "takes" there is no difference.
    """
    counts, _ = demo_visitation(mdp, [path])
    loss = np.where(counts > 0, 0.0, float(margin))
    loss[mdp.absorbing_states()] = 0.0
    return loss


def _as_examples(mdps, paths) -> tuple[list[FiniteMDP], list[Path]]:
    """Flatten to one (mdp, path) pair per demonstration."""
    if isinstance(mdps, FiniteMDP):
        return [mdps] * len(paths), list(paths)
    mdps = list(mdps)
    if len(mdps) != len(paths):
        raise ValueError(f"paths must hold one list of paths per MDP: {len(mdps)} MDPs, {len(paths)} lists")
    pairs = [(m, p) for m, ps in zip(mdps, paths) for p in ps]
    return [m for m, _ in pairs], [p for _, p in pairs]


def mmp(
    mdps: FiniteMDP | Sequence[FiniteMDP],
    paths: Sequence[Path] | Sequence[Sequence[Path]],
    config: MMPConfig = MMPConfig(),
    *,
    init_weights: np.ndarray | None = None,
) -> MMPResult:
    """Maximum Margin Planning by the subgradient method of eq. 13.10.

    Args:
        mdps: one MDP, or several with the same ``A``, ``H`` and feature layout (e.g. one per map).
        paths: for one MDP its list of ``(states, actions)`` paths; for several, one list per MDP.
            Each path starts its own loss-augmented problem at its own start state.
        config: hyper-parameters (:class:`MMPConfig`).
        init_weights: ``(d,)`` initial cost weights ``w_0`` (default zeros).

    Returns:
        An :class:`MMPResult`.
    """
    mdp_list, path_list = _as_examples(mdps, paths)
    if not path_list:
        raise ValueError("paths: need at least one demonstration path")
    for i, m in enumerate(mdp_list):
        if m.features is None:
            raise ValueError(f"mdps[{i}] has no features; MMP learns cost weights over features")
    checked = [check_path(m, p, f"paths[{i}]") for i, (m, p) in enumerate(zip(mdp_list, path_list))]
    union, offsets = FiniteMDP.union(mdp_list)
    loss = np.concatenate([hamming_loss(m, p, config.margin) for m, p in zip(mdp_list, path_list)])
    start = np.zeros(union.n_states)
    demo_counts = np.zeros((union.n_states, union.n_actions))
    for off, (s, a) in zip(offsets, checked):
        start[off + s[0]] += 1.0 / len(checked)
        np.add.at(demo_counts, (off + s, a), 1.0 / len(checked))
    phi_demo = feature_counts(union, demo_counts)

    w = np.zeros(union.n_features) if init_weights is None else np.array(init_weights, dtype=np.float64)
    if w.shape != (union.n_features,):
        raise ValueError(f"init_weights must have shape ({union.n_features},), got {w.shape}")
    history: dict[str, list] = {"objective": [], "weights": [w.copy()]}
    lam = config.regularization
    for i in range(config.n_iters):
        plan = loss_augmented_plan(union, union.linear_cost(w), loss, start_dist=start)
        phi_star = feature_counts(union, plan.visitation)
        history["objective"].append(float(w @ phi_demo - plan.value + 0.5 * lam * w @ w))
        w = mmp_update(w, phi_demo, phi_star, config.step(i), lam)
        if config.min_weight is not None:
            w = np.maximum(w, config.min_weight)
        history["weights"].append(w.copy())
    return MMPResult(cost_weights=w, feature_names=union.feature_names, history=history)


def plan_path(mdp: FiniteMDP, cost_weights: np.ndarray, start: int) -> tuple[np.ndarray, np.ndarray]:
    """The optimal path from ``start`` under the cost ``w^T phi`` on a deterministic MDP (no margin)."""
    _, _, policy = hard_value_iteration(mdp, mdp.linear_cost(cost_weights))
    return greedy_path(mdp, policy, start)
