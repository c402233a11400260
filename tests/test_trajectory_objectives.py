"""Trajectory-level MaxEnt and MMP objectives on synthetic candidate sets (exact properties)."""

import numpy as np
import pytest

from irl_gym.trajectory import maxent, mmp


def test_mmp_step_is_eq_13_10_lecture_example():
    w0 = np.array([0.3, -0.7])
    alpha, lam = 0.1, 0.5
    w1 = mmp.mmp_step(w0, phi_demo=[1.0, 0.0], phi_star=[0.0, 1.0], alpha=alpha, lam=lam)
    np.testing.assert_array_equal(w1, (1 - alpha * lam) * w0 - alpha * np.array([1.0, -1.0]))


def test_margin_loss():
    lanes, speeds = np.array([0, 0, 1, 1]), np.array([2, 2, 2, 3])
    sig = np.stack([lanes, speeds], axis=1)  # (H, 2) signature rows: lane, speed bin
    assert mmp.margin_loss(sig, sig) == 0.0
    assert mmp.margin_loss(np.stack([np.array([0, 1, 1, 1]), speeds], axis=1), sig) == 0.25
    with pytest.raises(ValueError, match="horizon"):
        mmp.margin_loss(sig[:3], sig)


def _synthetic(rng, n=40, k=30, d=4, beta=1.0):
    w_true = np.array([1.0, -0.5, 2.0, 0.0])
    demo, cands = [], []
    for _ in range(n):
        c = rng.normal(size=(k + 1, d)) * np.array([1, 2, 0.5, 1])
        logits = -beta * c @ w_true
        p = np.exp(logits - logits.max())
        j = rng.choice(k + 1, p=p / p.sum())  # the demonstrator samples from p(xi|w)
        demo.append(c[j])
        cands.append(np.delete(c, j, axis=0))
    return w_true, np.array(demo), cands


def test_maxent_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    _, demo, cands = _synthetic(rng, n=5, k=6)
    phi, lw = maxent.stack_candidates(demo, cands, None)
    w = rng.normal(size=4)
    _, g, _ = maxent.maxent_nll(w, phi, lw, beta=1.3, l2=0.2)
    eps = 1e-6
    fd = [(maxent.maxent_nll(w + eps * e, phi, lw, 1.3, 0.2)[0] - maxent.maxent_nll(w - eps * e, phi, lw, 1.3, 0.2)[0]) / (2 * eps) for e in np.eye(4)]
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)


def test_maxent_recovers_sampling_weights():
    rng = np.random.default_rng(1)
    w_true, demo, cands = _synthetic(rng, n=400, k=30)
    fit = maxent.fit_maxent(demo, cands, l2=1e-4, tol=1e-8)
    assert fit.converged
    cos = fit.cost_weights @ w_true / np.linalg.norm(fit.cost_weights) / np.linalg.norm(w_true)
    assert cos > 0.97
    np.testing.assert_allclose(fit.cost_weights, w_true, atol=0.35)  # beta=1 and weak L2: the scale too
    assert fit.objective[-1] < fit.objective[0]
    assert fit.gap[-1] < fit.gap[0]
    # held-out: the learned cost ranks fresh demos better than a random cost
    _, d2, c2 = _synthetic(np.random.default_rng(2), n=100, k=30)
    ll = maxent.log_likelihoods(fit.cost_weights, d2, c2).mean()
    ll_rand = maxent.log_likelihoods(np.random.default_rng(3).normal(size=4), d2, c2).mean()
    assert ll > ll_rand + 0.5
    assert maxent.demo_ranks(fit.cost_weights, d2, c2).mean() < maxent.demo_ranks(-fit.cost_weights, d2, c2).mean()


def test_mmp_separates_optimal_demos_by_margin():
    rng = np.random.default_rng(4)
    w_true = np.array([1.0, -1.0, 0.5])
    demo, cands, losses = [], [], []
    for _ in range(20):
        c = rng.normal(size=(15, 3))
        j = int(np.argmin(c @ w_true))  # an optimal demonstrator
        demo.append(c[j])
        cands.append(np.delete(c, j, axis=0))
        losses.append(np.full(14, 0.2))
    fit = mmp.fit_mmp(np.array(demo), cands, losses, lam=1e-3, alpha=0.5, iterations=400)
    w = fit.cost_weights
    cos = w @ w_true / np.linalg.norm(w) / np.linalg.norm(w_true)
    assert cos > 0.9
    # every demo is the cheapest in its set under the learned cost
    assert all(d @ w <= (c @ w).min() for d, c in zip(demo, cands))
    assert min(fit.objective) <= fit.objective[0]


def test_bad_inputs_named():
    with pytest.raises(ValueError, match="beta"):
        maxent.fit_maxent(np.zeros((1, 2)), [np.zeros((2, 2))], beta=0)
    with pytest.raises(ValueError, match="schedule"):
        mmp.fit_mmp(np.zeros((1, 2)), [np.zeros((2, 2))], [np.zeros(2)], schedule="cosine")
