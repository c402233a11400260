"""CIOC with a Gaussian-process reward (Levine & Koltun 2012, eqs. 6–7).

The reward is the GP posterior mean at the stage's GP features ``f = φ_gp(x, u, t)``, plus an
optional linear part (e.g. a control cost, whose weight keeps ``H`` negative definite):

    r(x, u, t) = k(f, F) K⁻¹ y + wᵀ φ_lin(x, u, t),
    k(fⁱ, fʲ) = β exp(−½ Σ_k λ_k [(fⁱ_k − fʲ_k)² + 1_{i≠j} σ²]).

``F (M, d)`` are inducing points picked from the demos' GP features, ``y (M,)`` the learned reward
values there. ``y``, ``λ``, ``β`` and ``w`` jointly maximise ``Σ_i ℒ_i + log P(y, λ, β | F)`` with

    log P(y, λ, β | F) = −½ yᵀK⁻¹y − ½ log|K| − (M/2) log 2π − Σ_k log(λ_k + 1) − (a+1) log β − b/β,

with the authors' sparsity-favouring prior on the inverse length-scales and an inverse-gamma
``(a, b)`` prior on ``β``. The latter is our addition: without it the objective is unbounded as
``y → 0, β → 0`` (``−½ log|K| → ∞``), and fits from a weak linear start fall into that.

The same unboundedness has a second direction: ``λ → 0`` (infinite length-scales) makes ``K``
rank one (``β 11ᵀ`` up to the jitter), so ``−½ log|K|`` grows without bound while a constant ``y``
keeps ``yᵀK⁻¹y`` small — the fit then "learns" a flat GP (seen on highway: λ ≈ 1e-8 after the fit).
``length_scale_prior=s`` adds a log-normal prior ``−Σ_k (log λ_k − log λ⁰_k)² / 2s²`` around the
data scale ``λ⁰_k = 1 / var(F_k)``, which bounds that direction (the log-determinant gain is linear
in ``log λ``, the prior quadratic).

The fit starts from a linear CIOC solution, in one of two ways (:meth:`GPCIOC.initial_params`):
on ``[φ_gp, φ_lin]``, ``y`` at the inducing points is that linear reward and ``w`` its linear-part
weights; or, when ``φ_lin`` already holds every feature the GP sees (a linear mean, as in Rasmussen
& Williams §2.7), a linear solution on ``φ_lin`` alone is taken as it is and ``y = 0``: the GP is a
residual that starts at exactly the linear optimum (where ``H`` is negative definite) instead of an
interpolant of it (whose wiggles need not be concave). The reward is nonlinear in ``(λ, β)``, so every evaluation
rebuilds the stage model (the dynamics derivatives are cached) and differentiates through the
structured solver with autograd.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from irl_gym.cioc.dynamics import Dynamics, Linearisation, linearise
from irl_gym.cioc.laplace import Demo, StageFeatures, expansion_from_stage, horizon_groups, stack_demos, stage_derivatives
from irl_gym.cioc.linear import LinearCIOC, check_demos, per_demo
from irl_gym.cioc.optim import maximize_regularised
from irl_gym.cioc.result import CIOCResult, GPParams
from irl_gym.cioc.structured import homogeneous, stage_lift, structured_solve


def ard_kernel(Fa: Tensor, Fb: Tensor, log_lambda: Tensor, log_beta: Tensor, sigma: float, same: bool = False) -> Tensor:
    """Eq. 7 between ``Fa (a, d)`` and ``Fb (b, d)``: ``(a, b)``.

    ``same=True`` marks ``Fa`` and ``Fb`` as the same points, so the diagonal (``i = j``) has no
    ``σ²`` term; otherwise every pair counts as ``i ≠ j`` (reward evaluation at new points).
    """
    lam = torch.exp(log_lambda)
    sq = (((Fa.unsqueeze(1) - Fb.unsqueeze(0)) ** 2) * lam).sum(-1)
    noise = sigma**2 * lam.sum()
    if same:
        noise = noise * (1.0 - torch.eye(Fa.shape[0], dtype=Fa.dtype))
    return torch.exp(log_beta - 0.5 * (sq + noise))


def gp_stage_reward(
    params: GPParams,
    gp_features: StageFeatures,
    linear_features: StageFeatures | None = None,
    weights: Tensor | None = None,
    jitter: float = 1e-8,
) -> StageFeatures:
    """The learned stage reward ``(R, 1)`` of a GP fit (for :mod:`~irl_gym.cioc.trajopt`)."""
    y, log_lambda, log_beta = params.values, params.log_lambda, torch.tensor(params.log_beta, dtype=torch.float64)
    alpha = _alpha(params.inducing, y, log_lambda, log_beta, params.sigma, jitter)[0]
    return _reward(params.inducing, alpha, log_lambda, log_beta, params.sigma, gp_features, linear_features, weights)


def _alpha(F: Tensor, y: Tensor, log_lambda: Tensor, log_beta: Tensor, sigma: float, jitter: float) -> tuple[Tensor, Tensor]:
    """``K⁻¹y (M,)`` and the Cholesky factor of ``K + jitter·β·I``."""
    K = ard_kernel(F, F, log_lambda, log_beta, sigma, same=True)
    L = torch.linalg.cholesky(K + jitter * torch.exp(log_beta) * torch.eye(F.shape[0], dtype=F.dtype))
    return torch.cholesky_solve(y.unsqueeze(-1), L).squeeze(-1), L


def _reward(F, alpha, log_lambda, log_beta, sigma, gp_features, linear_features, weights) -> StageFeatures:
    def reward(X: Tensor, U: Tensor, t: Tensor) -> Tensor:
        out = ard_kernel(gp_features(X, U, t), F, log_lambda, log_beta, sigma) @ alpha
        if linear_features is not None:
            out = out + linear_features(X, U, t) @ weights
        return out.unsqueeze(-1)

    return reward


def farthest_points(points: Tensor, count: int, rng: torch.Generator) -> Tensor:
    """``count`` rows of ``points (P, d)`` spread out by greedy farthest-point selection.

    Distances use standardised columns; the first point is drawn with ``rng``.
    """
    count = min(count, points.shape[0])
    z = (points - points.mean(0)) / points.std(0).clamp(min=1e-12)
    chosen = [int(torch.randint(points.shape[0], (1,), generator=rng))]
    dist = ((z - z[chosen[0]]) ** 2).sum(-1)
    for _ in range(count - 1):
        chosen.append(int(torch.argmax(dist)))
        dist = torch.minimum(dist, ((z - z[chosen[-1]]) ** 2).sum(-1))
    return points[chosen]


class GPCIOC:
    """The GP-reward CIOC objective over a set of demos.

    Args:
        dynamics: ``f(x, u) -> x_next``.
        gp_features: ``φ_gp(X, U, t) -> (R, d)``, the GP inputs (or one callable per demo).
        demos: the demonstrations.
        linear_features: optional ``φ_lin -> (R, K)`` with learned linear weights (same form).
        gp_feature_names / linear_feature_names: names (default ``f0..``, ``phi0..``).
        num_inducing: inducing points ``M`` picked from the demos' GP features.
        sigma: the noise ``σ`` of eq. 7, in GP-feature units.
        seed: seeds the inducing-point selection.
        jitter: added to ``K``'s diagonal, relative to ``β``.
        beta_prior: inverse-gamma ``(a, b)`` on the kernel scale ``β`` (reward units squared; the
            reward's scale is absolute, set by the demos' noise). Its mode ``b/(a+1)``.
        length_scale_prior: std ``s > 0`` of a log-normal prior on each ``λ_k`` around the data
            scale ``1 / var(F_k)`` (module docstring), or None (the authors' prior only).
        beta: a fixed kernel scale ``β > 0`` (not learned; its prior is then a constant), or None
            (learned). ``β`` is the prior variance of the reward values ``y``, i.e. the GP's capacity:
            small ``β`` keeps the reward near its linear part (see :func:`select_capacity`).
        linear_l2: a Gaussian prior ``−½ linear_l2 ‖w‖²`` on the linear part's weights (the prior on
            a GP's explicit mean functions, Rasmussen & Williams §2.7), e.g. the same one as the
            linear fit the GP starts from, so that the GP family at ``β → 0`` is that linear fit.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        gp_features: StageFeatures | Sequence[StageFeatures],
        demos: Sequence[Demo],
        *,
        linear_features: StageFeatures | Sequence[StageFeatures] | None = None,
        gp_feature_names: Sequence[str] | None = None,
        linear_feature_names: Sequence[str] | None = None,
        num_inducing: int = 64,
        sigma: float = 0.1,
        seed: int = 0,
        jitter: float = 1e-8,
        beta_prior: tuple[float, float] = (1.0, 1.0),
        length_scale_prior: float | None = None,
        beta: float | None = None,
        linear_l2: float = 0.0,
    ) -> None:
        if not linear_l2 >= 0:
            raise ValueError(f"linear_l2 must be >= 0, got {linear_l2}")
        self.linear_l2 = float(linear_l2)
        if beta is not None and not beta > 0:
            raise ValueError(f"beta must be a fixed kernel scale > 0 or None (learned), got {beta}")
        self.beta = None if beta is None else float(beta)
        if length_scale_prior is not None and not length_scale_prior > 0:
            raise ValueError(f"length_scale_prior must be a log-std > 0 or None, got {length_scale_prior}")
        self.length_scale_prior = None if length_scale_prior is None else float(length_scale_prior)
        if num_inducing < 2:
            raise ValueError(f"num_inducing must be >= 2, got {num_inducing}")
        if sigma < 0:
            raise ValueError(f"sigma must be >= 0, got {sigma}")
        if len(beta_prior) != 2 or not (beta_prior[0] > 0 and beta_prior[1] > 0):
            raise ValueError(f"beta_prior must be an inverse-gamma (a > 0, b > 0), got {beta_prior}")
        self.beta_prior = (float(beta_prior[0]), float(beta_prior[1]))
        self.dynamics, self.demos = dynamics, check_demos(demos)
        gp_feats = per_demo(gp_features, len(self.demos), "gp_features")
        lin_feats = None if linear_features is None else per_demo(linear_features, len(self.demos), "linear_features")
        self.sigma, self.jitter = float(sigma), float(jitter)
        # The features' own derivatives do not depend on the GP parameters: computed once here.
        self.groups: list[_GroupData] = []
        for idx in horizon_groups(self.demos):
            x0, actions = stack_demos([self.demos[i] for i in idx])
            lin = linearise(dynamics, x0, actions)
            gp_d = _stage_derivatives_per_demo(gp_feats, idx, lin, actions, shared=callable(gp_features))
            lin_d = None if lin_feats is None else _stage_derivatives_per_demo(lin_feats, idx, lin, actions, shared=callable(linear_features))
            self.groups.append(_GroupData(idx, lin, stage_lift(lin.A, lin.B), gp_d, lin_d))
        points = torch.cat([grp.gp[0].reshape(-1, grp.gp[0].shape[-1]) for grp in self.groups])
        self.gp_dim = points.shape[1]
        self.inducing = farthest_points(points, num_inducing, torch.Generator().manual_seed(seed))
        self.log_lambda0 = -torch.log(self.inducing.var(0).clamp(min=1e-6))
        self.num_linear = 0 if lin_feats is None else self.groups[0].linear[0].shape[-1]
        self._stacked = [_concat_features(gp_feats[i], None if lin_feats is None else lin_feats[i]) for i in range(len(self.demos))]
        self.gp_feature_names = tuple(gp_feature_names or [f"f{k}" for k in range(self.gp_dim)])
        self.linear_feature_names = tuple(linear_feature_names or [f"phi{k}" for k in range(self.num_linear)])
        if len(self.gp_feature_names) != self.gp_dim or len(self.linear_feature_names) != self.num_linear:
            raise ValueError(
                f"need {self.gp_dim} gp_feature_names and {self.num_linear} linear_feature_names, "
                f"got {len(self.gp_feature_names)} and {len(self.linear_feature_names)}"
            )

    @property
    def num_params(self) -> int:
        """``M + d + 1 + K``: values ``y``, ``log λ``, ``log β``, linear weights ``w``."""
        return self.inducing.shape[0] + self.gp_dim + 1 + self.num_linear

    def split(self, params: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(y (M,), log_lambda (d,), log_beta (), w (K,))`` views of a flat parameter vector."""
        M, d = self.inducing.shape
        if params.shape != (self.num_params,):
            raise ValueError(f"params must have shape ({self.num_params},), got {tuple(params.shape)}")
        return params[:M], params[M : M + d], params[M + d], params[M + d + 1 :]

    def log_prior(self, params: Tensor) -> Tensor:
        """Eq. 6: ``log P(y, λ, β | F)`` with the hyper-priors of the module docstring (and ``linear_l2``'s prior on ``w``)."""
        y, log_lambda, log_beta, _ = self.split(params)
        alpha, L = _alpha(self.inducing, y, log_lambda, log_beta, self.sigma, self.jitter)
        M = y.shape[0]
        prior = -0.5 * (y * alpha).sum() - torch.log(torch.diagonal(L)).sum() - 0.5 * M * math.log(2 * math.pi)
        a, b = self.beta_prior
        prior = prior - torch.log1p(torch.exp(log_lambda)).sum() - (a + 1.0) * log_beta - b * torch.exp(-log_beta)
        if self.length_scale_prior is not None:
            prior = prior - 0.5 * (((log_lambda - self.log_lambda0) / self.length_scale_prior) ** 2).sum()
        if self.linear_l2 > 0:
            w = self.split(params)[3]
            prior = prior - 0.5 * self.linear_l2 * (w * w).sum()
        return prior

    def loglik(self, params: Tensor, rho: float | Tensor = 0.0) -> Tensor:
        """Per-demo Laplace log-likelihood ``(N,)`` of the GP reward; ``-inf`` where undefined."""
        y, log_lambda, log_beta, w = self.split(params)
        alpha, _ = _alpha(self.inducing, y, log_lambda, log_beta, self.sigma, self.jitter)
        index, values = [], []
        for grp in self.groups:
            r, J, H = _gp_stage_derivatives(grp.gp, self.inducing, alpha, log_lambda, log_beta, self.sigma)
            if grp.linear is not None:
                r = r + grp.linear[0] @ w
                J = J + torch.einsum("k,ntkm->ntm", w, grp.linear[1])
                H = H + torch.einsum("k,ntkab->ntab", w, grp.linear[2])
            ex = expansion_from_stage(grp.lin, r.unsqueeze(2), J.unsqueeze(2), H.unsqueeze(2))
            solve = structured_solve(grp.lift, homogeneous(ex.C[:, :, 0], ex.c[:, :, 0], grp.lin.A.shape[-1]), rho)
            index += grp.index
            values.append(solve.loglik)
        order = torch.argsort(torch.tensor(index))
        return torch.cat(values)[order]

    def objective(self, params: Tensor, rho: float | Tensor = 0.0) -> Tensor:
        """``Σ_i ℒ_i + log P(y, λ, β | F)`` (differentiable in ``params`` and ``rho``); ``-inf`` if undefined."""
        return self.loglik(params, rho).sum() + self.log_prior(params)

    def value_and_grad(self, params: np.ndarray, rho: float) -> tuple[float, np.ndarray, float]:
        """``(objective, ∂/∂params, ∂/∂ρ)`` as numpy/floats; ``-inf`` and ``nan`` where undefined."""
        p = torch.tensor(params, dtype=torch.float64, requires_grad=True)
        r = torch.tensor(float(rho), dtype=torch.float64, requires_grad=True)
        try:
            value = self.objective(p, r)
        except torch.linalg.LinAlgError:  # K not positive definite at extreme hyper-parameters
            return -math.inf, np.full(self.num_params, np.nan), math.nan
        if not bool(torch.isfinite(value)):
            return -math.inf, np.full(self.num_params, np.nan), math.nan
        gp, gr = torch.autograd.grad(value, (p, r))
        if self.beta is not None:  # fixed β: L-BFGS never moves a coordinate whose gradient is always 0
            gp[self.inducing.shape[0] + self.gp_dim] = 0.0
        return float(value.detach()), gp.numpy(), float(gr)

    def initial_params(self, linear: CIOCResult | None = None) -> np.ndarray:
        """Start from a linear CIOC fit (fitted here on ``[φ_gp, φ_lin]`` when ``linear`` is None).

        ``linear`` over ``[φ_gp, φ_lin]`` (``d + K`` weights): ``y`` = its GP-feature part at the
        inducing points (centred), ``w`` its ``φ_lin`` part. ``linear`` over ``φ_lin`` only (``K``
        weights; ``φ_lin`` is then the GP's linear mean): ``w`` = its weights and ``y = 0``, i.e.
        exactly that linear reward. Either way ``λ`` starts at the data scale ``1 / var(F)``.
        """
        if linear is None:
            linear = LinearCIOC(self.dynamics, self._stacked, self.demos).fit()
        log_lambda = self.log_lambda0.clone()
        a, b = self.beta_prior
        if self.num_linear > 0 and linear.weights.shape == (self.num_linear,):
            y = torch.zeros(self.inducing.shape[0], dtype=torch.float64)
            log_beta = torch.tensor([math.log(b / (a + 1.0) if self.beta is None else self.beta)], dtype=torch.float64)
            return torch.cat([y, log_lambda, log_beta, torch.as_tensor(linear.weights, dtype=torch.float64)]).numpy()
        if linear.weights.shape != (self.gp_dim + self.num_linear,):
            raise ValueError(
                f"linear init must have {self.gp_dim + self.num_linear} weights ([gp, linear] features) or "
                f"{self.num_linear} (linear features only, a residual GP), got {linear.weights.shape[0]}"
            )
        w_gp, w_lin = linear.weights[: self.gp_dim], linear.weights[self.gp_dim :]
        centred = self.inducing - self.inducing.mean(0)
        y = centred @ w_gp
        log_beta = torch.log(y.var().clamp(min=b / (a + 1.0))).reshape(1)
        if self.beta is not None:
            log_beta = torch.tensor([math.log(self.beta)], dtype=torch.float64)
        return torch.cat([y, log_lambda, log_beta, w_lin]).numpy()

    def fit(self, init: CIOCResult | None = None, *, rho0: float = 1.0, **optim_kwargs) -> CIOCResult:
        """Maximise the objective from :meth:`initial_params` (``ρ`` driven to 0 as in the linear fit)."""
        x0 = self.initial_params(init)
        if not math.isfinite(self.value_and_grad(x0, rho0)[0]):
            raise ValueError(f"the GP objective is undefined at the linear initialisation with rho0={rho0}: increase rho0")
        res = maximize_regularised(self.value_and_grad, x0, rho0=rho0, **optim_kwargs)
        y, log_lambda, log_beta, w = self.split(torch.as_tensor(res.x))
        gp = GPParams(self.gp_feature_names, self.inducing, y, log_lambda, float(log_beta), self.sigma)
        return CIOCResult(
            weights=w,
            feature_names=self.linear_feature_names,
            loglik=res.value,
            converged=res.converged,
            rho=res.rho,
            iterations=res.iterations,
            gp=gp,
            extra={"num_demos": len(self.demos), "jitter": self.jitter, "beta_fixed": self.beta, "al_rounds": res.rounds, "rho_last_round": res.rho_last_round},
        )


DEFAULT_BETA_GRID: tuple[float, ...] = (0.0, 0.01, 0.1, 1.0, 10.0)
"""Capacities tried by :func:`select_capacity`: fixed kernel scales ``β`` (``0``: the linear reward)."""


def capacity_folds(groups: Sequence) -> list[tuple[list[int], list[int]]]:
    """Leave-one-group-out ``(fit indices, validation indices)`` over ``groups`` (one label per demo,
    e.g. the scene or seed it was cut from, so that neighbouring windows never straddle a fold)."""
    labels = list(dict.fromkeys(groups))
    if len(labels) < 2:
        raise ValueError(f"capacity selection needs demos from at least 2 groups (e.g. scenes), got {len(labels)}")
    return [([i for i, g in enumerate(groups) if g != lab], [i for i, g in enumerate(groups) if g == lab]) for lab in labels]


def select_capacity(
    fit: Callable[[list[int], float], object],
    score: Callable[[object, list[int]], Tensor],
    groups: Sequence,
    grid: Sequence[float] = DEFAULT_BETA_GRID,
    tie: float = 1e-3,
) -> tuple[float, list[dict]]:
    """Choose the GP's capacity (its fixed kernel scale ``β``) by held-out likelihood on the training demos.

    For each fold of :func:`capacity_folds` and each ``β`` in ``grid``: ``fit(fit_indices, β)`` (``β = 0``
    must give the linear reward) and ``score(model, validation_indices)``, the per-demo Laplace
    log-likelihood ``(n,)`` of the validation demos (``-inf`` where the reward is not concave at the
    demo). A fit that raises ``ValueError``/``LinAlgError`` scores ``-inf`` on all its validation demos.

    The choice: fewest ``-inf`` validation demos first (a reward with zero probability at a demo of
    its own expert does not generalise), then the highest mean finite validation ℒ per demo, where
    means within ``tie`` (nats per demo; a numerical tie, e.g. a residual the fit leaves at ``y ≈ 0``)
    of the best count as equal and the smallest such ``β`` wins. Only the demos given through ``fit``/``score`` are looked at, so the caller's
    evaluation demos stay out of it.

    Returns ``(β, table)``: one row per ``β`` with ``beta``, ``val_loglik`` (mean finite validation ℒ
    per demo, ``None`` if none is finite), ``val_undefined`` (``-inf`` count), ``val_windows``,
    ``selected``.
    """
    grid = sorted(dict.fromkeys(float(b) for b in grid))
    if not grid or grid[0] < 0:
        raise ValueError(f"the capacity grid needs kernel scales >= 0, got {grid}")
    folds = capacity_folds(groups)
    scores: dict[float, list[Tensor]] = {b: [] for b in grid}
    for fit_idx, val_idx in folds:
        for b in grid:
            try:
                ll = torch.as_tensor(score(fit(fit_idx, b), val_idx), dtype=torch.float64).detach()
            except (ValueError, torch.linalg.LinAlgError):
                ll = torch.full((len(val_idx),), -math.inf, dtype=torch.float64)
            scores[b].append(ll.reshape(-1))
    table = []
    for b in grid:
        ll = torch.cat(scores[b])
        finite = torch.isfinite(ll)
        table.append({"beta": b, "val_loglik": float(ll[finite].mean()) if bool(finite.any()) else None,
                      "val_undefined": int((~finite).sum()), "val_windows": int(ll.numel()), "selected": False})
    fewest = min(r["val_undefined"] for r in table)
    rows = [r for r in table if r["val_undefined"] == fewest]
    top = max(-math.inf if r["val_loglik"] is None else r["val_loglik"] for r in rows)
    best = min((r for r in rows if top == -math.inf or (r["val_loglik"] is not None and r["val_loglik"] >= top - tie)), key=lambda r: r["beta"])
    best["selected"] = True
    return best["beta"], table


@dataclass(frozen=True)
class _GroupData:
    """Cached per-horizon data: dynamics derivatives and the features' stage derivatives."""

    index: list[int]
    lin: Linearisation
    lift: Tensor  # (N, T, d_x+1, m+1)
    gp: tuple[Tensor, Tensor, Tensor]  # φ_gp (N, T, d), ∂ (N, T, d, m), ∂² (N, T, d, m, m)
    linear: tuple[Tensor, Tensor, Tensor] | None  # φ_lin (N, T, K), ∂, ∂²


def _stage_derivatives_per_demo(feats, idx, lin, actions, shared) -> tuple[Tensor, Tensor, Tensor]:
    if shared:
        return stage_derivatives(feats[idx[0]], lin.states, actions)
    parts = [stage_derivatives(feats[i], lin.states[j : j + 1], actions[j : j + 1]) for j, i in enumerate(idx)]
    return tuple(torch.cat([p[k] for p in parts]) for k in range(3))


def _concat_features(gp_feats: StageFeatures, lin_feats: StageFeatures | None) -> StageFeatures:
    if lin_feats is None:
        return gp_feats
    return lambda X, U, t: torch.cat([gp_feats(X, U, t), lin_feats(X, U, t)], -1)


def _gp_stage_derivatives(gp, F, alpha, log_lambda, log_beta, sigma) -> tuple[Tensor, Tensor, Tensor]:
    """The GP mean and its derivatives in the stage variables, by the chain rule through ``φ_gp``.

    With ``a_j = α_j k(f, F_j)`` and ``e_j = λ ⊙ (f − F_j)``: ``∇_f r = −Σ_j a_j e_j``,
    ``∇²_f r = Σ_j a_j (e_j e_jᵀ − diag λ)``. Returns ``r (N, T)``, ``∂r (N, T, m)``, ``∂²r (N, T, m, m)``.
    """
    f, Jf, Hf = gp  # (N, T, d), (N, T, d, m), (N, T, d, m, m)
    lam = torch.exp(log_lambda)
    diff = f.unsqueeze(-2) - F  # (N, T, M, d)
    a = torch.exp(log_beta - 0.5 * ((diff**2) * lam).sum(-1) - 0.5 * sigma**2 * lam.sum()) * alpha
    e = diff * lam
    value = a.sum(-1)
    grad_f = -(a.unsqueeze(-1) * e).sum(-2)
    hess_f = torch.einsum("ntm,ntmi,ntmj->ntij", a, e, e) - value[..., None, None] * torch.diag(lam)
    J = torch.einsum("nti,ntim->ntm", grad_f, Jf)
    H = torch.einsum("ntia,ntij,ntjb->ntab", Jf, hess_f, Jf) + torch.einsum("nti,ntiab->ntab", grad_f, Hf)
    return value, J, H
