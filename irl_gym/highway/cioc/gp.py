"""GP-reward CIOC on highway, and the GP reward as an ``irl_gym.rewards`` model (kind ``"cioc_gp"``).

The reward is a linear part over *every* smooth feature (the GP's linear mean) plus a zero-mean GP
residual over the interaction features :data:`GP_FEATURES`, fitted by
:class:`~irl_gym.cioc.gp.GPCIOC` from the linear CIOC optimum (``y = 0``; see :mod:`irl_gym.cioc.gp`)
with a log-normal length-scale prior around the features' data scale.

Why this form (diagnosed on the tailgating demos, 24 windows): the earlier fit put the GP features
in the GP only and started from the GP *interpolant* of the linear reward. That start was not
concave (``ℒ = −inf`` at ``ρ = 0`` and ``ρ = 1``; it needed ``ρ₀ = 100``), and on the way back to
``ρ = 0`` the optimiser flattened the GP: ``λ → 4e-8`` (length-scales 10⁴ × the data range), ``y``
constant. Flat is both concave and rewarded by the GP prior, whose ``−½ log|K|`` grows without bound
as ``K`` becomes rank one — most of the objective's "gain" over the linear fit was that term. The
speed preference (``speed`` was a GP feature) was lost with it. With the linear mean the start is
the linear optimum itself, and the length-scale prior removes the degenerate direction.

Capacity: the residual's kernel scale ``β`` (the prior variance of its values) is by default chosen
by leave-one-group-out (e.g. leave-one-scene-out) Laplace likelihood on the training windows
(:func:`~irl_gym.cioc.gp.select_capacity`), with ``β = 0`` (the linear reward) among the
candidates: with ``β`` learned, the fit's training-likelihood gain did not carry to held-out windows
(the GP overfits its curvature; aggressive got ``ℒ = −∞`` on 3/12 held-out windows).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from irl_gym.cioc.gp import DEFAULT_BETA_GRID, GPCIOC, ard_kernel, gp_stage_reward, select_capacity
from irl_gym.highway.cioc.demos import demo_kinematics
from irl_gym.highway.cioc.features import FEATURE_NAMES, SmoothHighwayFeatures, scene_features
from irl_gym.cioc.linear import LinearCIOC
from irl_gym.cioc.result import CIOCResult, GPParams
from irl_gym.rewards import RewardModel, register_reward_kind
from irl_gym.highway.cioc.fit import Window, fit_highway

GP_FEATURES: tuple[str, ...] = ("speed", "front_close", "rear_close", "side_close")
LINEAR_FEATURES: tuple[str, ...] = FEATURE_NAMES
"""The linear mean: all smooth features (so ``y = 0`` is exactly the linear CIOC reward)."""
_GP_COLS = [FEATURE_NAMES.index(n) for n in GP_FEATURES]


def _columns(names) -> list[int]:
    return [FEATURE_NAMES.index(n) for n in names]


def _split(others, linear_names=LINEAR_FEATURES):
    full = scene_features(others)
    cols = _columns(linear_names)
    return (lambda X, U, t: full(X, U, t)[:, _GP_COLS]), (lambda X, U, t: full(X, U, t)[:, cols])


def _fit_fixed(windows, linear: CIOCResult, beta, *, num_inducing, seed, length_scale_prior, max_iter, l2, weight_prior, **fit_kwargs) -> CIOCResult:
    """The GP fit at one capacity ``beta`` (0: the linear reward as a GP result with ``y = 0``;
    None: ``β`` learned under its inverse-gamma prior) from the linear fit ``linear``."""
    parts = [_split(o) for _, o in windows]
    cioc = GPCIOC(
        demo_kinematics(), [p[0] for p in parts], [d for d, _ in windows], linear_features=[p[1] for p in parts],
        gp_feature_names=GP_FEATURES, linear_feature_names=LINEAR_FEATURES, num_inducing=num_inducing, seed=seed,
        length_scale_prior=length_scale_prior, beta=None if beta is None or beta == 0 else float(beta),
        linear_l2=float(l2) * len(windows) if weight_prior else 0.0,
    )
    if beta is not None and beta == 0:
        x0 = torch.as_tensor(cioc.initial_params(linear))
        y, log_lambda, log_beta, w = cioc.split(x0)
        gp = GPParams(GP_FEATURES, cioc.inducing, y, log_lambda, float(log_beta), cioc.sigma)
        result = CIOCResult(w, LINEAR_FEATURES, float(linear.loglik), linear.converged, linear.rho, 0, gp,
                            {"num_demos": len(windows), "jitter": cioc.jitter, "beta_fixed": 0.0})
    else:
        result = cioc.fit(linear, max_iter=max_iter, **fit_kwargs)
    g = result.gp
    params = torch.cat([g.values, g.log_lambda, torch.tensor([g.log_beta], dtype=torch.float64), result.weights])
    with torch.no_grad():
        loglik_sum = float(cioc.loglik(params).sum())
    extra = {**result.extra, "linear_loglik": float(linear.loglik), "loglik_sum": loglik_sum, "l2": float(l2), "domain": "highway"}
    return CIOCResult(result.weights, result.feature_names, result.loglik, result.converged, result.rho, result.iterations, result.gp, extra)


def fit_highway_gp(
    windows: Sequence,
    num_inducing: int = 32,
    seed: int = 0,
    l2: float = 1e-3,
    length_scale_prior: float = 1.0,
    max_iter: int = 300,
    *,
    beta: float | str | None = "select",
    groups: Sequence | None = None,
    beta_grid: Sequence[float] = DEFAULT_BETA_GRID,
    weight_prior: bool = True,
    **fit_kwargs,
) -> CIOCResult:
    """GP CIOC on demo windows (from :func:`~irl_gym.highway.cioc.fit.style_windows`).

    Starts from the L2-regularised linear fit (:func:`~irl_gym.highway.cioc.fit.fit_highway`, ``l2``)
    with a zero GP residual; ``num_inducing`` inducing points are picked from the demos with ``seed``;
    ``length_scale_prior``: log-std of the length-scale prior (:class:`~irl_gym.cioc.gp.GPCIOC`);
    ``max_iter``: L-BFGS iterations at most; ``weight_prior``: keep the linear fit's L2 prior
    (``½ l2 N ‖w‖²``) on the linear mean's weights in the GP fit (:class:`~irl_gym.cioc.gp.GPCIOC`'s
    ``linear_l2``; without it the GP fit also drops the prior that keeps some lateral weights bounded,
    which by itself changes held-out likelihood).

    ``beta``: the GP's capacity, its kernel scale ``β`` (the prior variance of the residual's values):
    ``"select"`` (default) picks it from ``beta_grid`` by leave-one-group-out validation likelihood
    on ``windows`` themselves (:func:`~irl_gym.cioc.gp.select_capacity`; ``0`` in the grid is the
    linear reward, so the selection falls back to it when no residual generalises), then refits on
    all ``windows``; a number fixes it (``0``: the linear reward, as a GP result with ``y = 0``);
    None learns it under its inverse-gamma prior (no selection). ``groups``: one label per window for
    the folds (e.g. the seed of its scene; default: ``min(4, N)`` contiguous blocks).

    The result's ``extra``: ``linear_loglik`` (the linear start's likelihood), ``loglik_sum`` (the
    fitted GP's, both without the GP prior), ``beta`` (the capacity used; None: learned),
    ``beta_mode`` and, when selected, ``capacity_selection`` (the table of ``select_capacity``).
    """

    windows = list(windows)
    if not windows:
        raise ValueError("fit_highway_gp needs at least one demo window")
    opts = dict(num_inducing=num_inducing, seed=seed, length_scale_prior=length_scale_prior, max_iter=max_iter, l2=l2, weight_prior=weight_prior, **fit_kwargs)
    table = None
    if isinstance(beta, str):
        if beta != "select":
            raise ValueError(f"beta must be 'select', a kernel scale >= 0 or None (learned), got {beta!r}")
        if groups is None:
            k = min(4, len(windows))
            groups = [i * k // len(windows) for i in range(len(windows))]
        groups = list(groups)
        if len(groups) != len(windows):
            raise ValueError(f"groups needs one label per window: {len(groups)} labels, {len(windows)} windows")
        linear_fits: dict[tuple[int, ...], CIOCResult] = {}

        def fit(idx, b):
            sub = [windows[i] for i in idx]
            key = tuple(idx)
            if key not in linear_fits:
                linear_fits[key] = fit_highway(sub, l2=l2)
            return linear_fits[key] if b == 0 else _fit_fixed(sub, linear_fits[key], b, **opts)

        beta, table = select_capacity(fit, lambda res, idx: window_loglik(res, [windows[i] for i in idx]), groups, beta_grid)
        mode = "select"
    elif beta is None:
        mode = "learned"
    else:
        if not beta >= 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        beta, mode = float(beta), "fixed"
    result = _fit_fixed(windows, fit_highway(windows, l2=l2), beta, **opts)
    extra = {**result.extra, "beta": beta, "beta_mode": mode}
    if table is not None:
        extra["capacity_selection"] = table
    return CIOCResult(result.weights, result.feature_names, result.loglik, result.converged, result.rho, result.iterations, result.gp, extra)


def gp_window_reward(result: CIOCResult, others):
    """The learned stage reward ``(R, 1)`` of a GP fit along one window's recorded cars (for trajopt)."""
    gp_f, lin_f = _split(others, result.feature_names)
    return gp_stage_reward(result.gp, gp_f, lin_f, result.weights)


class GPHighwayReward(RewardModel):
    """``r(φ) = k(φ_gp, F) K⁻¹y + w·φ_lin`` over the full smooth feature vector (numpy, for LearnedReward)."""

    kind = "cioc_gp"

    def __init__(self, result: CIOCResult, feature_map: dict | None = None, offset: float = 0.0):
        if result.gp is None or tuple(result.gp.feature_names) != GP_FEATURES or not set(result.feature_names) <= set(FEATURE_NAMES):
            raise ValueError("GPHighwayReward needs a CIOCResult of fit_highway_gp")
        self._lin_cols = _columns(result.feature_names)
        self.result = result
        self.feature_names = FEATURE_NAMES
        self.feature_map = SmoothHighwayFeatures().config() if feature_map is None else feature_map
        self.offset = float(offset)
        g = result.gp
        log_beta = torch.tensor(g.log_beta, dtype=torch.float64)
        K = ard_kernel(g.inducing, g.inducing, g.log_lambda, log_beta, g.sigma, same=True)
        K = K + 1e-8 * torch.exp(log_beta) * torch.eye(K.shape[0], dtype=torch.float64)
        self._alpha = torch.linalg.solve(K, g.values)

    def _raw(self, features: np.ndarray) -> np.ndarray:
        g = self.result.gp
        phi = torch.as_tensor(features, dtype=torch.float64)
        k = ard_kernel(phi[:, _GP_COLS], g.inducing, g.log_lambda, torch.tensor(g.log_beta, dtype=torch.float64), g.sigma)
        return (k @ self._alpha + phi[:, self._lin_cols] @ self.result.weights).numpy()

    def to_dict(self) -> dict[str, Any]:
        meta = self._meta()
        meta["cioc"] = {k: v for k, v in self.result.to_dict().items()}
        return {"meta": meta, "arrays": {}}


def _build(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> GPHighwayReward:
    return GPHighwayReward(CIOCResult.from_dict(meta["cioc"]), meta.get("feature_map"), meta.get("offset", 0.0))


register_reward_kind("cioc_gp", _build)


def window_loglik(result: CIOCResult, windows: Sequence[Window]) -> torch.Tensor:
    """Per-window Laplace log-likelihood ``(N,)`` of a fit (linear or GP; no prior terms) on ``windows``,
    e.g. held-out ones; ``-inf`` where the learned reward is not concave enough at the demo (``−H`` not
    positive definite)."""
    windows = list(windows)
    demos = [d for d, _ in windows]
    if result.gp is None:
        cioc = LinearCIOC(demo_kinematics(), [scene_features(o) for _, o in windows], demos, feature_names=FEATURE_NAMES)
        return cioc.loglik(result.weights)

    parts = [_split(o, result.feature_names) for _, o in windows]
    cioc = GPCIOC(demo_kinematics(), [p[0] for p in parts], demos, linear_features=[p[1] for p in parts], num_inducing=2)
    g = result.gp
    cioc.inducing = g.inducing
    params = torch.cat([g.values, g.log_lambda, torch.tensor([g.log_beta], dtype=torch.float64), result.weights])
    with torch.no_grad():
        return cioc.loglik(params)
