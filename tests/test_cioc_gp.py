"""GP reward CIOC: kernel (eq. 7), analytic stage derivatives, gradients of the objective."""

import math

import numpy as np
import pytest
import torch

from irl_gym.cioc import Demo, GPCIOC, GPParams, Unicycle, gp_stage_reward
from irl_gym.cioc.gp import ard_kernel, farthest_points
from irl_gym.cioc.laplace import expand
from irl_gym.cioc.structured import structured_loglik


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def gp_features(X, U, t):
    """Nonlinear in the state, so the chain rule through φ_gp's Hessian is exercised."""
    return torch.stack([X[:, 0], X[:, 1], torch.sin(X[:, 2]) * X[:, 3]], dim=-1)


def cost_features(X, U, t):
    return torch.stack([-(U**2).sum(-1), -(X[:, 3] - 1.0) ** 2], dim=-1)


@pytest.fixture(scope="module")
def problem():
    rng = torch.Generator().manual_seed(5)
    demos = [
        Demo(torch.tensor([0.1 * i, 0.0, 0.2, 1.0], dtype=torch.float64), 0.3 * torch.randn(8, 2, generator=rng, dtype=torch.float64))
        for i in range(4)
    ]
    gp = GPCIOC(Unicycle(dt=0.1), gp_features, demos, linear_features=cost_features, num_inducing=10, sigma=0.2, seed=1)
    M, d = gp.inducing.shape
    params = torch.cat(
        [
            torch.randn(M, generator=rng, dtype=torch.float64),  # y
            torch.full((d,), -0.5, dtype=torch.float64),  # log λ
            torch.tensor([0.3], dtype=torch.float64),  # log β
            torch.tensor([2.0, 0.5], dtype=torch.float64),  # w
        ]
    )
    return gp, demos, params


def test_kernel_is_equation_7():
    Fa = torch.tensor([[0.0, 0.0], [1.0, 2.0]], dtype=torch.float64)
    log_lambda = torch.log(torch.tensor([0.5, 2.0], dtype=torch.float64))
    log_beta, sigma = torch.tensor(math.log(3.0), dtype=torch.float64), 0.1
    K = ard_kernel(Fa, Fa, log_lambda, log_beta, sigma, same=True)
    off = 3.0 * math.exp(-0.5 * (0.5 * (1.0 + 0.01) + 2.0 * (4.0 + 0.01)))
    torch.testing.assert_close(K, torch.tensor([[3.0, off], [off, 3.0]], dtype=torch.float64))
    # At new points every pair counts as i ≠ j: the σ² term is always there.
    k_new = ard_kernel(Fa[:1], Fa[:1], log_lambda, log_beta, sigma)
    assert float(k_new) == pytest.approx(3.0 * math.exp(-0.5 * 2.5 * 0.01))


def test_analytic_gp_derivatives_match_torch_func_route(problem):
    gp, demos, params = problem
    y, log_lambda, log_beta, w = gp.split(params)
    reward = gp_stage_reward(GPParams(("a", "b", "c"), gp.inducing, y, log_lambda, float(log_beta), gp.sigma), gp_features, cost_features, w)
    ex = expand(gp.dynamics, reward, demos)
    reference = structured_loglik(ex.A, ex.B, ex.C[:, :, 0], ex.c[:, :, 0], 0.5).loglik
    assert torch.isfinite(reference).all()
    torch.testing.assert_close(gp.loglik(params, 0.5), reference, rtol=0, atol=1e-10)


def test_objective_gradient_matches_finite_differences(problem):
    gp, _, params = problem
    x, rho, eps = params.numpy(), 0.5, 1e-6
    value, grad, grad_rho = gp.value_and_grad(x, rho)
    assert math.isfinite(value)
    M = gp.inducing.shape[0]
    for i in [0, 3, M, M + 2, M + 3, M + 4]:  # y, log λ, log β, w
        e = np.zeros_like(x)
        e[i] = eps
        fd = (gp.value_and_grad(x + e, rho)[0] - gp.value_and_grad(x - e, rho)[0]) / (2 * eps)
        assert fd == pytest.approx(grad[i], rel=1e-5, abs=1e-6)
    fd_rho = (gp.value_and_grad(x, rho + eps)[0] - gp.value_and_grad(x, rho - eps)[0]) / (2 * eps)
    assert fd_rho == pytest.approx(grad_rho, rel=1e-5)


def test_objective_is_minus_inf_where_the_reward_is_not_concave_enough(problem):
    gp, _, params = problem
    bad = params.clone()
    bad[-2] = -2.0  # rewards large actions
    value, grad, _ = gp.value_and_grad(bad.numpy(), 0.0)
    assert value == -math.inf and np.isnan(grad).all()


def test_farthest_points_are_spread_and_seeded():
    pts = torch.tensor([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0], [0.0, 5.0], [5.0, 0.0]], dtype=torch.float64)
    a = farthest_points(pts, 4, torch.Generator().manual_seed(0))
    b = farthest_points(pts, 4, torch.Generator().manual_seed(0))
    torch.testing.assert_close(a, b)
    corners = {(0.0, 5.0), (5.0, 5.0), (5.0, 0.0)}
    assert corners <= {tuple(p) for p in a.tolist()}


def test_bad_gp_inputs_raise_value_errors(problem):
    gp, demos, params = problem
    with pytest.raises(ValueError, match="num_inducing"):
        GPCIOC(gp.dynamics, gp_features, demos, num_inducing=1)
    with pytest.raises(ValueError, match="beta_prior"):
        GPCIOC(gp.dynamics, gp_features, demos, beta_prior=(1.0, 0.0))
    with pytest.raises(ValueError, match="gp_feature_names"):
        GPCIOC(gp.dynamics, gp_features, demos, gp_feature_names=("x",))
    with pytest.raises(ValueError, match="params"):
        gp.loglik(params[:-1])


def test_residual_start_is_exactly_the_linear_reward(problem):
    """A linear init over φ_lin only gives y = 0: the GP objective's likelihood is the linear one's."""
    from irl_gym.cioc import CIOCResult, LinearCIOC

    gp, demos, _ = problem
    w = torch.tensor([2.0, 0.5], dtype=torch.float64)
    init = CIOCResult(w, ("u", "v"), 0.0, True)
    x0 = torch.as_tensor(gp.initial_params(init))
    y, log_lambda, log_beta, w0 = gp.split(x0)
    assert torch.equal(y, torch.zeros_like(y)) and torch.equal(w0, w)
    torch.testing.assert_close(log_lambda, -torch.log(gp.inducing.var(0)))
    linear = LinearCIOC(gp.dynamics, cost_features, demos).loglik(w, 0.5)
    torch.testing.assert_close(gp.loglik(x0, 0.5), linear, rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="linear init must have"):
        gp.initial_params(CIOCResult(torch.ones(3, dtype=torch.float64), ("a", "b", "c"), 0.0, True))


def test_length_scale_prior_bounds_the_flat_gp_direction(problem):
    """λ → 0 makes K rank one: −½ log|K| grows without bound unless the length-scale prior is on."""
    gp, demos, params = problem
    bounded = GPCIOC(gp.dynamics, gp_features, demos, linear_features=cost_features, num_inducing=10, sigma=0.2, seed=1,
                     length_scale_prior=1.0)
    M, d = gp.inducing.shape
    flat = params.clone()
    flat[:M] = 0.1  # constant y: yᵀK⁻¹y stays small as K → β11ᵀ
    priors = {}
    for shift in (0.0, -6.0, -12.0):
        p = flat.clone()
        p[M : M + d] = gp.log_lambda0 + shift
        priors[shift] = (float(gp.log_prior(p)), float(bounded.log_prior(p)))
    assert priors[-12.0][0] > priors[-6.0][0] > priors[0.0][0] + 10.0  # unbounded: collapse is rewarded
    assert priors[-12.0][1] < priors[-6.0][1] < priors[0.0][1]  # bounded: the prior wins
    with pytest.raises(ValueError, match="length_scale_prior"):
        GPCIOC(gp.dynamics, gp_features, demos, length_scale_prior=0.0)


def test_capacity_folds_leave_one_group_out():
    from irl_gym.cioc.gp import capacity_folds

    folds = capacity_folds(["a", "a", "b", "c", "b"])
    assert folds == [([2, 3, 4], [0, 1]), ([0, 1, 3], [2, 4]), ([0, 1, 2, 4], [3])]
    with pytest.raises(ValueError, match="at least 2 groups"):
        capacity_folds([0, 0, 0])


def test_select_capacity_prefers_no_undefined_windows_then_the_best_mean():
    """Fewest −∞ validation windows first, then the highest mean finite ℒ; failed fits count as −∞."""
    from irl_gym.cioc.gp import select_capacity

    seen = []

    def fit(idx, beta):
        seen.append((tuple(idx), beta))
        if beta == 3.0:
            raise ValueError("undefined at the start")
        return beta

    def score(beta, idx):
        # β = 2 has the best mean but one −∞ window per fold; β = 1 beats the linear β = 0.
        ll = {0.0: 1.0, 1.0: 2.0, 2.0: 9.0}[beta]
        out = torch.full((len(idx),), ll, dtype=torch.float64)
        if beta == 2.0:
            out[0] = -math.inf
        return out

    beta, table = select_capacity(fit, score, groups=[0, 0, 1, 1], grid=(2.0, 0.0, 1.0, 3.0))
    assert beta == 1.0
    assert [r["beta"] for r in table] == [0.0, 1.0, 2.0, 3.0]
    assert [r["val_undefined"] for r in table] == [0, 0, 2, 4] and all(r["val_windows"] == 4 for r in table)
    assert table[2]["val_loglik"] == 9.0 and table[3]["val_loglik"] is None
    assert [r["selected"] for r in table] == [False, True, False, False]
    # Every fit sees one fold's fit demos only, scored on the other fold.
    assert {s[0] for s in seen} == {(2, 3), (0, 1)}
    # With the residual no better than linear the selection falls back to β = 0 (ties: smaller β).
    assert select_capacity(lambda idx, b: b, lambda b, idx: torch.zeros(len(idx)), [0, 1], (0.0, 1.0))[0] == 0.0
    # ... and so it does when the residual's gain is a numerical tie (below `tie` nats per window).
    assert select_capacity(lambda idx, b: b, lambda b, idx: torch.full((len(idx),), 1e-6 * b), [0, 1], (0.0, 1.0, 10.0))[0] == 0.0
    assert select_capacity(lambda idx, b: b, lambda b, idx: torch.full((len(idx),), 1e-6 * b), [0, 1], (0.0, 1.0, 10.0), tie=0.0)[0] == 10.0
    with pytest.raises(ValueError, match="grid"):
        select_capacity(fit, score, [0, 1], grid=(-1.0,))


def test_fixed_beta_stays_fixed_in_the_fit(problem):
    from irl_gym.cioc import CIOCResult

    gp, demos, _ = problem
    fixed = GPCIOC(gp.dynamics, gp_features, demos, linear_features=cost_features, num_inducing=10, sigma=0.2, seed=1, beta=0.05)
    res = fixed.fit(CIOCResult(torch.tensor([2.0, 0.5], dtype=torch.float64), ("u", "v"), 0.0, True), max_iter=30)
    assert res.gp.log_beta == pytest.approx(math.log(0.05), abs=0) and res.extra["beta_fixed"] == 0.05
    with pytest.raises(ValueError, match="beta"):
        GPCIOC(gp.dynamics, gp_features, demos, beta=0.0)


def test_linear_l2_is_a_gaussian_prior_on_the_linear_weights(problem):
    gp, demos, params = problem
    l2 = GPCIOC(gp.dynamics, gp_features, demos, linear_features=cost_features, num_inducing=10, sigma=0.2, seed=1, linear_l2=3.0)
    w = gp.split(params)[3]
    assert float(l2.log_prior(params)) == pytest.approx(float(gp.log_prior(params)) - 1.5 * float(w @ w), rel=1e-12)
    with pytest.raises(ValueError, match="linear_l2"):
        GPCIOC(gp.dynamics, gp_features, demos, linear_l2=-1.0)
