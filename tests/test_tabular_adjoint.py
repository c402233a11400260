"""The adjoint (backward-only) expected feature counts against the exact forward path."""

import numpy as np
import pytest

from irl_gym.tabular import (
    FiniteMDP,
    MaxEntConfig,
    feature_counts,
    maxent_gradient,
    maxent_irl,
    random_mdp,
    sample_paths,
    soft_value_iteration,
)
from irl_gym.tabular import _adjoint, _fast
from irl_gym.tabular.planning import forward_visitation, reward_as

pytestmark = pytest.mark.skipif(not _fast.HAVE_NUMBA, reason="numba not installed")

# float32 transition probabilities put the adjoint near 1e-7 (as the fast path); a wrong recursion (a missing
# phi term, an off-by-one horizon, discounted counts, a dropped entry) moves feature counts by >= 1e-3
RTOL = 1e-5


def rel_err(a, b) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


def exact_expected(mdp, reward, start):
    """``E phi`` from the full float64 arrays: soft VI, forward visitation, contraction."""
    _, _, pi = soft_value_iteration(mdp, reward, engine="scipy")
    return feature_counts(mdp, forward_visitation(mdp, pi, start, backend="exact"))


def test_state_major_layout_holds_every_entry():
    mdp = random_mdp(40, 3, 4, 5, np.random.default_rng(0))
    lay = _adjoint.build_layout(mdp.transitions, 3)
    assert lay.indptr[-1] == mdp.nnz and lay.indptr.shape == (121,)
    dense = np.zeros((40 * 3, 40))
    rows = np.repeat(np.arange(120), np.diff(lay.indptr))
    np.add.at(dense, (rows, lay.succ), lay.prob)
    ref = mdp.transitions.toarray().reshape(3, 40, 40).transpose(1, 0, 2).reshape(120, 40)
    assert np.abs(dense - ref).max() < 1e-7


@pytest.mark.parametrize("state_action_features", [False, True])
@pytest.mark.parametrize("gamma", [1.0, 0.85])
@pytest.mark.parametrize("per_action_reward", [False, True])
@pytest.mark.parametrize("parallel", [False, True])
def test_adjoint_matches_exact_forward(state_action_features, gamma, per_action_reward, parallel):
    rng = np.random.default_rng(int(state_action_features) + 2 * int(per_action_reward) + int(10 * gamma))
    S, A, d = 2 * _adjoint.CHUNK + 37, 4, 6  # several parallel chunks, the last one partial
    mdp = random_mdp(S, A, 4, 11, rng, n_features=d, discount=gamma)
    if state_action_features:
        mdp = mdp.replace(features=rng.normal(size=(S, A, d)))
    reward = 2.0 * rng.normal(size=(S, A) if per_action_reward else S)
    start = rng.dirichlet(np.ones(S))
    e, _ = _adjoint.expected_features(_adjoint.layout(mdp), reward_as(mdp, reward), gamma, mdp.horizon,
                                      mdp.features, start, parallel=parallel)
    assert rel_err(e, exact_expected(mdp, reward, start)) < RTOL


@pytest.mark.parametrize("d", [1, 15, 16, 20])  # one block of 16 values, exactly full, two blocks
def test_feature_widths(d):
    rng = np.random.default_rng(d)
    mdp = random_mdp(90, 3, 3, 9, rng, n_features=d)
    reward = rng.normal(size=90)
    e, _ = _adjoint.expected_features(_adjoint.layout(mdp), reward_as(mdp, reward), 1.0, 9, mdp.features,
                                      mdp.initial_dist)
    assert e.shape == (d,) and rel_err(e, exact_expected(mdp, reward, mdp.initial_dist)) < RTOL


def test_edge_cases_single_state_horizon_one_absorbing():
    rng = np.random.default_rng(5)
    # S = 1, A = 3: every path stays in state 0, so E phi = H phi(0) for state features
    one = FiniteMDP.from_dense(np.ones((1, 3, 1)), np.ones(1), 7, features=np.array([[2.0, -1.0]]))
    e, _ = _adjoint.expected_features(_adjoint.layout(one), reward_as(one, np.zeros(1)), 1.0, 7, one.features,
                                      one.initial_dist)
    np.testing.assert_allclose(e, [14.0, -7.0], rtol=1e-12)
    # state-action features on S = 1: E phi = H * softmax(r) . phi(0, :)
    r = np.array([[0.3, -1.0, 2.0]])
    phi = rng.normal(size=(1, 3, 2))
    one = one.replace(features=phi)
    e, _ = _adjoint.expected_features(_adjoint.layout(one), reward_as(one, r), 1.0, 7, phi, one.initial_dist)
    pi = np.exp(r[0] - r[0].max()) / np.exp(r[0] - r[0].max()).sum()
    np.testing.assert_allclose(e, 7 * pi @ phi[0], rtol=1e-7)  # F stored as float32 between steps
    # H = 1: E phi = sum_s D0(s) sum_a pi(a|s) phi(s, a), no transitions used
    mdp = random_mdp(30, 3, 3, 1, rng, n_features=4).replace(features=rng.normal(size=(30, 3, 4)))
    rew = rng.normal(size=(30, 3))
    e, _ = _adjoint.expected_features(_adjoint.layout(mdp), reward_as(mdp, rew), 1.0, 1, mdp.features,
                                      mdp.initial_dist)
    assert rel_err(e, exact_expected(mdp, rew, mdp.initial_dist)) < 1e-12
    # absorbing states (self-loops under every action) and a large reward scale
    S, A = 50, 3
    nxt = rng.integers(0, S, size=(S, A, 2))
    nxt[:4] = np.arange(4)[:, None, None]
    mdp = FiniteMDP.from_sparse(nxt, rng.dirichlet(np.ones(2), size=(S, A)), rng.dirichlet(np.ones(S)), 20,
                                features=rng.normal(size=(S, 5)))
    assert mdp.absorbing_states()[:4].all()
    rew = 50.0 * rng.normal(size=S)
    e, _ = _adjoint.expected_features(_adjoint.layout(mdp), reward_as(mdp, rew), 1.0, 20, mdp.features,
                                      mdp.initial_dist)
    assert rel_err(e, exact_expected(mdp, rew, mdp.initial_dist)) < RTOL


def test_log_policy_queries():
    rng = np.random.default_rng(6)
    mdp = random_mdp(200, 4, 4, 8, rng, n_features=3, discount=0.9)
    reward = rng.normal(size=(200, 4))
    _, _, pi = soft_value_iteration(mdp, reward)
    t, s, a = rng.integers(0, 8, 300), rng.integers(0, 200, 300), rng.integers(0, 4, 300)
    _, logp = _adjoint.expected_features(_adjoint.layout(mdp), reward_as(mdp, reward), 0.9, 8, mdp.features,
                                         mdp.initial_dist, queries=(t, s, a))
    np.testing.assert_allclose(logp, np.log(pi[t, s, a]), atol=1e-5)


@pytest.mark.parametrize("state_action_features", [False, True])
def test_maxent_gradient_adjoint_backend(state_action_features):
    rng = np.random.default_rng(7)
    S, A, d = 150, 5, 6
    mdp = random_mdp(S, A, 5, 12, rng, n_features=d, discount=0.95)
    if state_action_features:
        mdp = mdp.replace(features=rng.normal(size=(S, A, d)))
    w, phi_demo, start = rng.normal(size=d), rng.normal(size=d), rng.dirichlet(np.ones(S))
    g_adj, e_adj = maxent_gradient(mdp, w, phi_demo, beta=0.7, start_dist=start, backend="adjoint")
    g_ex, e_ex = maxent_gradient(mdp, w, phi_demo, beta=0.7, start_dist=start, backend="exact")
    assert rel_err(e_adj, e_ex) < RTOL and rel_err(g_adj, g_ex) < RTOL
    with pytest.raises(ValueError, match="causal"):
        maxent_gradient(mdp, w, phi_demo, causal=False, backend="adjoint")


def test_maxent_irl_adjoint_backend_learns_the_same_weights():
    rng = np.random.default_rng(8)
    mdp = random_mdp(60, 3, 3, 8, rng, n_features=4)
    _, _, pi = soft_value_iteration(mdp, -mdp.linear_cost(np.array([1.0, -1.0, 0.5, 0.0])))
    paths = sample_paths(mdp, pi, 100, rng)
    cfg = dict(max_iter=40, learning_rate=0.1)
    adj = maxent_irl(mdp, paths, MaxEntConfig(backend="adjoint", **cfg))
    exact = maxent_irl(mdp, paths, MaxEntConfig(backend="exact", **cfg))
    assert adj.n_iter == exact.n_iter and adj.converged == exact.converged
    assert np.abs(adj.cost_weights - exact.cost_weights).max() < 1e-4
    assert np.allclose(adj.history["log_likelihood"], exact.history["log_likelihood"], rtol=1e-5)
    assert rel_err(adj.expected_features, exact.expected_features) < RTOL
