"""Trajectory-level MaxEnt IRL over candidate sets (lecture §13.2.3, eqs. 13.12–13.13).

For demo i with feature sum phi_Di and candidates xi_ij from the same start state (the demo is included,
j = 0), the model is

    p(xi_ij | w) = exp(-beta w.phi_ij + lw_ij) / sum_k exp(-beta w.phi_ik + lw_ik)

with ``lw`` optional log importance weights (0: the candidate set is taken as the support). We minimise
the convex negative log-likelihood

    NLL(w) = sum_i [beta w.phi_Di + logsumexp_k(-beta w.phi_ik + lw_ik)] + l2/2 ||w||^2,
    grad   = sum_i beta [phi_Di - E_p phi_i] + l2 w                      (eq. 13.13, negated)

with L-BFGS to a gradient tolerance. Features are standardised per column before fitting (``scale``), so
the L2 term treats every feature alike; the returned cost weights are in the original units.
:func:`fit_maxent_neural` is the same likelihood with a torch reward per step (Adam to tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.special import logsumexp


@dataclass
class FitResult:
    """A fitted cost.

    Attributes:
        cost_weights: ``(d,)`` w of the cost U = w.phi, in original feature units (``None`` for neural fits).
        objective: per-iteration objective (MaxEnt: mean NLL per demo; MMP: mean hinge per demo).
        gap: per-iteration mean feature-expectation gap ||phi_D - E phi|| (standardised units).
        converged: the solver met its tolerance.
        iterations: iterations taken.
    """

    cost_weights: np.ndarray | None
    objective: list[float] = field(default_factory=list)
    gap: list[float] = field(default_factory=list)
    converged: bool = False
    iterations: int = 0


def feature_scale(demo_phi: np.ndarray, cand_phi: list[np.ndarray]) -> np.ndarray:
    """Per-feature standard deviation over all demos and candidates (1 where a feature is constant)."""
    allphi = np.concatenate([demo_phi] + list(cand_phi))
    s = allphi.std(axis=0)
    return np.where(s > 1e-9, s, 1.0)


def stack_candidates(demo_phi: np.ndarray, cand_phi: list[np.ndarray], log_w: list[np.ndarray] | None):
    """Pad candidate sets to one (N, K+1, d) array with the demo at index 0 and a validity mask."""
    n, d = demo_phi.shape
    kmax = max(len(c) for c in cand_phi) if cand_phi else 0
    phi = np.zeros((n, kmax + 1, d))
    lw = np.full((n, kmax + 1), -np.inf)
    phi[:, 0] = demo_phi
    lw[:, 0] = 0.0
    for i, c in enumerate(cand_phi):
        phi[i, 1 : 1 + len(c)] = c
        lw[i, 1 : 1 + len(c)] = 0.0 if log_w is None else log_w[i]
    return phi, lw


def maxent_nll(w: np.ndarray, phi: np.ndarray, lw: np.ndarray, beta: float, l2: float):
    """NLL, gradient and mean gap for stacked ``phi (N, K+1, d)`` (demo at 0) and log-weights ``lw``."""
    logits = -beta * phi @ w + lw  # (N, K+1)
    lse = logsumexp(logits, axis=1)
    p = np.exp(logits - lse[:, None])
    expected = np.einsum("nk,nkd->nd", p, phi)
    diff = phi[:, 0] - expected
    nll = float(np.sum(beta * phi[:, 0] @ w + lse) + 0.5 * l2 * w @ w)
    grad = beta * diff.sum(axis=0) + l2 * w
    return nll, grad, float(np.linalg.norm(diff, axis=1).mean())


def fit_maxent(
    demo_phi: np.ndarray,
    cand_phi: list[np.ndarray],
    *,
    beta: float = 1.0,
    l2: float = 1e-2,
    log_weights: list[np.ndarray] | None = None,
    w0: np.ndarray | None = None,
    tol: float = 1e-6,
    max_iter: int = 500,
) -> FitResult:
    """Fit linear cost weights by maximum likelihood over candidate sets.

    Args:
        demo_phi: ``(N, d)`` demo feature sums.
        cand_phi: N arrays ``(K_i, d)`` of candidate feature sums (the demo itself need not be among them).
        beta: rationality (inverse temperature) of the demonstrator.
        l2: L2 regularisation on the standardised weights.
        log_weights: optional N arrays ``(K_i,)`` of log importance weights.
        w0: initial cost weights in original units.
        tol: L-BFGS gradient tolerance (on the per-demo mean objective).
        max_iter: iteration cap.
    """
    demo_phi = np.asarray(demo_phi, dtype=np.float64)
    if demo_phi.ndim != 2 or len(cand_phi) != len(demo_phi):
        raise ValueError(f"demo_phi must be (N, d) with one candidate set per demo; got {demo_phi.shape} and {len(cand_phi)} sets")
    if beta <= 0 or l2 < 0:
        raise ValueError(f"beta must be > 0 and l2 ≥ 0, got beta={beta}, l2={l2}")
    scale = feature_scale(demo_phi, cand_phi)
    phi, lw = stack_candidates(demo_phi / scale, [np.asarray(c) / scale for c in cand_phi], log_weights)
    n = len(demo_phi)
    res = FitResult(cost_weights=None)

    def f(wt):
        nll, g, gap = maxent_nll(wt, phi, lw, beta, l2 * n)
        return nll / n, g / n

    def record(wt):
        nll, _, gap = maxent_nll(wt, phi, lw, beta, l2 * n)
        res.objective.append(nll / n)
        res.gap.append(gap)

    x0 = np.zeros(phi.shape[2]) if w0 is None else np.asarray(w0, dtype=np.float64) * scale
    record(x0)
    opt = minimize(f, x0, jac=True, method="L-BFGS-B", callback=record,
                   options={"gtol": tol, "ftol": 1e-12, "maxiter": max_iter})
    res.cost_weights = opt.x / scale
    res.converged = bool(opt.success)
    res.iterations = int(opt.nit)
    return res


def log_likelihoods(cost_weights: np.ndarray, demo_phi: np.ndarray, cand_phi: list[np.ndarray], beta: float = 1.0) -> np.ndarray:
    """``(N,)`` log p(xi_D | w) of each demo among its candidates (held-out evaluation)."""
    phi, lw = stack_candidates(np.asarray(demo_phi, float), [np.asarray(c, float) for c in cand_phi], None)
    logits = -beta * phi @ np.asarray(cost_weights, float) + lw
    return logits[:, 0] - logsumexp(logits, axis=1)


def demo_ranks(cost_weights: np.ndarray, demo_phi: np.ndarray, cand_phi: list[np.ndarray]) -> np.ndarray:
    """``(N,)`` rank of each demo's cost among its candidates (0 = cheapest; ties count against the demo)."""
    w = np.asarray(cost_weights, float)
    return np.array([int(np.sum(np.asarray(c) @ w <= d @ w - 1e-12)) for d, c in zip(np.asarray(demo_phi), cand_phi)])


def fit_maxent_neural(
    demo_feats: np.ndarray,
    cand_feats: list[np.ndarray],
    model,
    *,
    beta: float = 1.0,
    l2: float = 1e-3,
    lr: float = 1e-2,
    tol: float = 1e-5,
    max_iter: int = 2000,
    seed: int = 0,
) -> FitResult:
    """MaxEnt with a neural per-step reward r(phi_t) (``irl_gym.rewards.NeuralReward``); cost = -sum_t r.

    Args:
        demo_feats: ``(N, H, d)`` per-step demo features.
        cand_feats: N arrays ``(K_i, H, d)``.
        model: a ``NeuralReward``; its module is trained in place.
        l2: weight decay on the network parameters.
        tol: stop when the objective changes by less than this (relative) over 50 iterations.
    """
    import torch  # lazy: heavy dependency, imported where used

    torch.manual_seed(seed)
    n = len(demo_feats)
    sets = [torch.from_numpy(np.concatenate([np.asarray(demo_feats[i])[None], np.asarray(cand_feats[i])]).astype(np.float64)) for i in range(n)]
    opt = torch.optim.Adam(model.module.parameters(), lr=lr, weight_decay=l2)
    res = FitResult(cost_weights=None)
    for it in range(max_iter):
        opt.zero_grad()
        loss = 0.0
        gaps = []
        for s in sets:
            cost = -model.module(s.reshape(-1, s.shape[-1])).reshape(s.shape[0], s.shape[1]).sum(dim=1)
            logits = -beta * cost
            loss = loss + (beta * cost[0] + torch.logsumexp(logits, dim=0))
            with torch.no_grad():
                p = torch.softmax(logits, 0)
                gaps.append(float(torch.linalg.norm(s[0].sum(0) - (p[:, None] * s.sum(1)).sum(0))))
        loss = loss / n
        loss.backward()
        opt.step()
        res.objective.append(float(loss.detach()))
        res.gap.append(float(np.mean(gaps)))
        if it >= 50 and abs(res.objective[-51] - res.objective[-1]) < tol * max(1.0, abs(res.objective[-1])):
            res.converged = True
            break
    res.iterations = len(res.objective)
    return res
