"""The serial numba float64 kernels of soft_value_iteration / occupancy against the scipy path (1e-10)."""

import numpy as np
import pytest

from irl_gym.tabular import (
    FiniteMDP,
    hard_value_iteration,
    occupancy,
    random_mdp,
    soft_policy,
    soft_value_iteration,
)
from irl_gym.tabular import _fast, _serial

pytestmark = pytest.mark.skipif(not _fast.HAVE_NUMBA, reason="numba not installed")

TOL = 1e-10


def _compare(mdp, reward, **kw):
    ours = soft_value_iteration(mdp, reward, engine="numba", **kw)
    ref = soft_value_iteration(mdp, reward, engine="scipy", **kw)
    for name, a, b in zip(("V", "Q", "pi"), ours, ref):
        assert a.shape == b.shape
        scale = 1.0 + np.abs(b).max() if name != "pi" else 1.0
        assert np.abs(a - b).max() <= TOL * scale, name
    D, D_cum = occupancy(mdp, ours[2], engine="numba")
    D_ref, D_cum_ref = occupancy(mdp, ref[2], engine="scipy")
    assert np.abs(D - D_ref).max() <= TOL and np.abs(D_cum - D_cum_ref).max() <= TOL * mdp.horizon
    # the same policy: the gather runs each sum in the scipy scatter's order, so D is bit-for-bit equal
    D_same, _ = occupancy(mdp, ref[2], engine="numba")
    assert np.array_equal(D_same, D_ref)
    return ours


@pytest.mark.parametrize("S, A, B, H, gamma, per_sa, scale", [
    (1, 1, 1, 1, 1.0, False, 1.0),
    (1, 3, 1, 5, 0.9, True, 1.0),
    (2, 2, 2, 7, 1.0, True, 3.0),
    (37, 4, 5, 12, 0.9, False, 3.0),
    (200, 5, 5, 50, 1.0, True, 1.0),
    (200, 5, 5, 20, 0.95, False, 1e3),  # exp arguments far below -700
])
def test_numba_matches_scipy(S, A, B, H, gamma, per_sa, scale):
    rng = np.random.default_rng(S * 7 + A)
    mdp = random_mdp(S, A, B, H, rng, discount=gamma)
    V, _, pi = _compare(mdp, scale * rng.normal(size=(S, A) if per_sa else S))
    assert np.all(np.isfinite(V)) and np.allclose(pi.sum(axis=2), 1.0, atol=1e-12)


def test_discount_override_and_absorbing_states():
    rng = np.random.default_rng(1)
    S, A = 30, 3
    nxt = rng.integers(0, S, size=(S, A, 2))
    nxt[:5] = np.arange(5)[:, None, None]  # states 0..4 absorbing under every action
    prob = rng.dirichlet(np.ones(2), size=(S, A))
    mdp = FiniteMDP.from_sparse(nxt, prob, rng.dirichlet(np.ones(S)), 15)
    assert mdp.absorbing_states()[:5].all()
    _compare(mdp, rng.normal(size=(S, A)), discount=0.8)
    _compare(mdp, rng.normal(size=S))


def test_rows_of_many_lengths():
    """Skewed rows (one dense row, one-successor rows, and everything between): one group per length."""
    rng = np.random.default_rng(2)
    S, A = 60, 2
    T = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            k = 1 + (s * A + a) % 13 if s else S
            T[s, a, rng.choice(S, size=k, replace=False)] = rng.dirichlet(np.ones(k))
    mdp = FiniteMDP.from_dense(T, np.eye(S)[3], 9)
    back = _serial.layout(mdp).back
    assert back.group_len.tolist() == list(range(1, 14)) + [S]
    assert back.group_entry[-1] == mdp.nnz and sorted(back.rows.tolist()) == list(range(S * A))
    _compare(mdp, rng.normal(size=(S, A)))
    _compare(mdp, rng.normal(size=S), discount=0.7)


def test_occupancy_of_other_policies():
    rng = np.random.default_rng(3)
    mdp = random_mdp(80, 4, 4, 10, rng, discount=0.9)
    _, _, greedy = hard_value_iteration(mdp, rng.normal(size=(80, 4)))
    for pi in (greedy, soft_policy(mdp, rng.normal(size=80))[0]):  # (H, S) int; float32 view
        D, D_cum = occupancy(mdp, pi, engine="numba")
        D_ref, D_cum_ref = occupancy(mdp, pi, engine="scipy")
        assert np.array_equal(D, D_ref) and np.abs(D_cum - D_cum_ref).max() < 1e-14
    start = rng.dirichlet(np.ones(80))
    D, _ = occupancy(mdp, greedy, start_dist=start, discount=0.5)
    assert np.array_equal(D, occupancy(mdp, greedy, start_dist=start, engine="scipy")[0])


def test_engine_selection():
    rng = np.random.default_rng(4)
    mdp = random_mdp(20, 3, 3, 6, rng)
    r = rng.normal(size=20)
    a = soft_value_iteration(mdp, r, causal=False)  # auto: the scipy path for the non-causal backup
    b = soft_value_iteration(mdp, r, causal=False, engine="scipy")
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    with pytest.raises(ValueError, match="causal"):
        soft_value_iteration(mdp, r, causal=False, engine="numba")
    with pytest.raises(ValueError, match="engine"):
        soft_value_iteration(mdp, r, engine="gpu")
    with pytest.raises(ValueError, match="engine"):
        occupancy(mdp, soft_value_iteration(mdp, r)[2], engine="fast")
