"""Trajectory-level Maximum Margin Planning over candidate sets (lecture §13.2.2, eqs. 13.8–13.10).

    C(w) = sum_D [ w.phi(xi_D) - min_xi ( w.phi(xi) - l(xi, xi_D) ) ] + lambda/2 ||w||^2          (13.8)

The min runs over the demo's candidate set, which always contains the demo itself (l = 0), so every hinge
term is ≥ 0. With xi*_D the loss-augmented optimum, the subgradient step is exactly eq. 13.10:

    w <- w (1 - alpha lambda) - alpha sum_D ( phi(xi_D) - phi(xi*_D) )

with a constant or a decaying (alpha_k = alpha / sqrt(k + 1)) step size. Constraint generation (new
loss-augmented plans joining the candidate sets each round) lives in :mod:`irl_gym.trajectory.learn`.
As in :mod:`~irl_gym.trajectory.maxent`, features are standardised per column before fitting; since the
subgradient method is not monotone, the iterate with the lowest objective is returned.

The margin :func:`margin_loss` is the fraction of steps at which a trajectory's signature (the domain's small
state summary per step; highway: lane and speed bin) differs from the demo's at the same time step — 0 for the demo, growing as the trajectory strays from it.
"""

from __future__ import annotations

import numpy as np

from irl_gym.trajectory.maxent import FitResult, feature_scale


def margin_loss(signature: np.ndarray, demo_signature: np.ndarray) -> float:
    """l(xi, xi_D): fraction of the ``H`` steps whose signature row (``(H, k)``, highway: lane and target-speed
    bin) differs from the demo's at the same step.

    Example:
        >>> margin_loss(np.array([[0, 1], [1, 1]]), np.array([[0, 1], [0, 1]]))
        0.5
    """
    sig, demo = np.asarray(signature), np.asarray(demo_signature)
    if sig.ndim == 1:
        sig = sig[:, None]
    if demo.ndim == 1:
        demo = demo[:, None]
    if sig.shape != demo.shape:
        raise ValueError(f"margin_loss: trajectories must share the horizon and signature size, got {sig.shape} and {demo.shape}")
    return float(np.mean(np.any(sig != demo, axis=1)))


def mmp_step(w: np.ndarray, phi_demo: np.ndarray, phi_star: np.ndarray, alpha: float, lam: float) -> np.ndarray:
    """Eq. 13.10: ``w (1 - alpha lambda) - alpha (phi_D - phi*)`` (``phi`` arrays may be summed over demos)."""
    return np.asarray(w, float) * (1.0 - alpha * lam) - alpha * (np.asarray(phi_demo, float) - np.asarray(phi_star, float))


def loss_augmented_argmin(w: np.ndarray, cand_phi: np.ndarray, cand_loss: np.ndarray) -> int:
    """Index of argmin_xi (w.phi(xi) - l(xi, xi_D)) within a candidate set."""
    return int(np.argmin(np.asarray(cand_phi) @ w - np.asarray(cand_loss)))


def hinge(w: np.ndarray, demo_phi: np.ndarray, cand_phi: list[np.ndarray], cand_loss: list[np.ndarray]) -> np.ndarray:
    """``(N,)`` hinge terms w.phi_D - min_xi (w.phi(xi) - l) (the demo, l = 0, is always a candidate)."""
    out = []
    for d, c, l in zip(demo_phi, cand_phi, cand_loss):
        aug = min(float(d @ w), float(np.min(c @ w - l))) if len(c) else float(d @ w)
        out.append(float(d @ w) - aug)
    return np.array(out)


def fit_mmp(
    demo_phi: np.ndarray,
    cand_phi: list[np.ndarray],
    cand_loss: list[np.ndarray],
    *,
    lam: float = 1e-2,
    alpha: float = 0.1,
    schedule: str = "sqrt",
    iterations: int = 300,
    w0: np.ndarray | None = None,
    margin_scale: float = 1.0,
) -> FitResult:
    """Fit linear cost weights by MMP's subgradient method.

    Args:
        demo_phi: ``(N, d)`` demo feature sums.
        cand_phi: N arrays ``(K_i, d)`` of candidate feature sums.
        cand_loss: N arrays ``(K_i,)`` of margins l(xi, xi_D) in [0, 1].
        lam: regulariser lambda.
        alpha: step size (per demo: the summed subgradient is divided by N, i.e. alpha/N per eq. 13.10 term).
        schedule: ``"constant"`` or ``"sqrt"`` (alpha_k = alpha / sqrt(k + 1)).
        iterations: subgradient steps.
        w0: initial cost weights (original units).
        margin_scale: multiplies the margins (the size of the required separation).
    """
    demo_phi = np.asarray(demo_phi, dtype=np.float64)
    if schedule not in ("constant", "sqrt"):
        raise ValueError(f"schedule must be 'constant' or 'sqrt', got {schedule!r}")
    if len(cand_phi) != len(demo_phi) or len(cand_loss) != len(demo_phi):
        raise ValueError("fit_mmp needs one candidate set and one margin array per demo")
    if alpha <= 0 or lam < 0:
        raise ValueError(f"alpha must be > 0 and lam ≥ 0, got alpha={alpha}, lam={lam}")
    scale = feature_scale(demo_phi, cand_phi)
    D = demo_phi / scale
    C = [np.asarray(c, float) / scale for c in cand_phi]
    L = [margin_scale * np.asarray(l, float) for l in cand_loss]
    n = len(D)
    w = np.zeros(D.shape[1]) if w0 is None else np.asarray(w0, float) * scale
    res = FitResult(cost_weights=None)
    best_obj, best_w = np.inf, w.copy()
    for k in range(iterations):
        star = []
        for d, c, l in zip(D, C, L):
            j = loss_augmented_argmin(w, c, l) if len(c) else -1
            # the demo (l = 0) is itself a candidate: use it when no candidate beats it
            star.append(c[j] if j >= 0 and c[j] @ w - l[j] < d @ w else d)
        star = np.array(star)
        obj = float(hinge(w, D, C, L).mean() + 0.5 * lam * w @ w)
        res.objective.append(obj)
        res.gap.append(float(np.linalg.norm(D - star, axis=1).mean()))
        if obj < best_obj:
            best_obj, best_w = obj, w.copy()
        a = alpha if schedule == "constant" else alpha / np.sqrt(k + 1)
        w = mmp_step(w, D.sum(axis=0) / n, star.sum(axis=0) / n, a, lam)
    obj = float(hinge(w, D, C, L).mean() + 0.5 * lam * w @ w)
    if obj < best_obj:
        best_obj, best_w = obj, w.copy()
    res.cost_weights = best_w / scale
    res.converged = True
    res.iterations = iterations
    return res
