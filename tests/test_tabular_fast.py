"""The fast (numba, float32-probability) backend against the exact float64 path, on tiny random MDPs."""

import numpy as np
import pytest

from irl_gym.tabular import (
    FiniteMDP,
    MaxEntConfig,
    feature_counts,
    maxent_gradient,
    maxent_irl,
    occupancy,
    random_mdp,
    sample_paths,
    soft_policy,
    soft_value_iteration,
)
from irl_gym.tabular import _fast
from irl_gym.tabular.planning import forward_visitation, state_action_visitation

pytestmark = pytest.mark.skipif(not _fast.HAVE_NUMBA, reason="numba not installed")

# Relative tolerance on expected counts / feature counts. The fast path's only approximation is float32
# transition probabilities (~6e-8 relative), so it lands near 1e-7; a wrong kernel (a dropped entry, a
# mis-assigned action row, an off-by-one step) moves counts by >= 1e-3.
RTOL = 1e-5


def with_panel(mdp: FiniteMDP, panel: int | None) -> FiniteMDP:
    """Install a layout with small panels, so the kernels cross panel (and thread-part) boundaries."""
    if panel is not None:
        _fast._LAYOUTS[mdp] = _fast.build_layout(mdp.transitions, mdp.n_actions, panel=panel, tpanel=panel + 4)
    return mdp


def rel_err(a, b) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_polynomial_exp_and_log():
    x = np.concatenate([-np.geomspace(1e-12, 700, 5000), [0.0]])
    z = np.geomspace(1e-300, 1e300, 5000)
    ex, lz = np.empty_like(x), np.empty_like(z)
    _fast._exp_log_check(x, z, ex, lz)
    assert np.abs(ex / np.exp(x) - 1).max() < 1e-14
    assert np.abs(lz - np.log(z)).max() < 1e-12


def test_layout_holds_every_entry():
    mdp = random_mdp(50, 3, 4, 5, np.random.default_rng(0))
    lay = _fast.build_layout(mdp.transitions, 3, panel=8, tpanel=12)
    back, fwd = lay.back, lay.fwd
    assert lay.n_panels == 7 and back.panel_entry[-1] == mdp.nnz
    panel = np.repeat(np.arange(lay.n_panels), np.diff(back.panel_entry))
    a, i = np.divmod(back.local.astype(np.int64), 8)
    rebuilt = np.zeros((3 * 50, 50))
    np.add.at(rebuilt, (a * 50 + panel * 8 + i, back.key), back.prob)
    assert np.abs(rebuilt - mdp.transitions.toarray()).max() < 1e-7
    for b in range(lay.n_panels):  # ascending successors within each panel
        assert np.all(np.diff(back.key[back.panel_entry[b]: back.panel_entry[b + 1]]) >= 0)
    # the transposed (forward) copy: 5 panels of 12 successors, ascending source state-action within each
    assert fwd.panel_entry.shape == (6,) and fwd.panel_entry[-1] == mdp.nnz
    tpanel = np.repeat(np.arange(5), np.diff(fwd.panel_entry))
    a, s = np.divmod(fwd.key, 50)
    rebuilt = np.zeros((3 * 50, 50))
    np.add.at(rebuilt, (a * 50 + s, tpanel * 12 + fwd.local), fwd.prob)
    assert np.abs(rebuilt - mdp.transitions.toarray()).max() < 1e-7
    for b in range(5):
        assert np.all(np.diff(fwd.key[fwd.panel_entry[b]: fwd.panel_entry[b + 1]]) >= 0)


@pytest.mark.parametrize("panel", [None, 7])
@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("per_action_reward", [False, True])
def test_fast_matches_exact_planning(panel, parallel, per_action_reward):
    rng = np.random.default_rng(1)
    mdp = with_panel(random_mdp(120, 4, 4, 9, rng, discount=0.9), panel)
    reward = rng.normal(size=(120, 4) if per_action_reward else 120)
    V, _, pi = soft_value_iteration(mdp, reward)
    lay = _fast.layout(mdp)
    from irl_gym.tabular.planning import reward_as

    pol, v0 = _fast.backward(lay, reward_as(mdp, reward), 0.9, mdp.horizon, np.float64, parallel=parallel)
    assert np.abs(v0 - V[0]).max() < 1e-5 * (1 + np.abs(V[0]).max())
    assert np.abs(pol.transpose(0, 2, 1) - pi).max() < 1e-5
    D, _ = occupancy(mdp, pi)
    exact = state_action_visitation(D, pi, 4)
    counts = _fast.forward(lay, pol, mdp.initial_dist, per_action=True, parallel=parallel)
    assert rel_err(counts.T, exact) < RTOL
    state = _fast.forward(lay, pol, mdp.initial_dist, per_action=False, parallel=parallel)
    assert rel_err(state[0], exact.sum(axis=1)) < RTOL
    assert abs(state.sum() - mdp.horizon) < 1e-5


def test_public_functions_take_backend():
    rng = np.random.default_rng(2)
    mdp = random_mdp(80, 3, 3, 7, rng)
    reward = rng.normal(size=80)
    pf, vf = soft_policy(mdp, reward, backend="fast")
    pe, ve = soft_policy(mdp, reward, backend="exact")
    assert pf.shape == pe.shape == (7, 80, 3) and pf.dtype == np.float32
    assert np.abs(pf - pe).max() < 1e-5 and np.abs(vf - ve).max() < 1e-5
    start = rng.dirichlet(np.ones(80))
    assert rel_err(forward_visitation(mdp, pe, start, backend="fast"), forward_visitation(mdp, pe, start)) < RTOL
    with pytest.raises(ValueError, match="causal"):
        soft_policy(mdp, reward, causal=False, backend="fast")
    with pytest.raises(ValueError, match="backend"):
        soft_policy(mdp, reward, backend="gpu")


@pytest.mark.parametrize("panel", [None, 5])
@pytest.mark.parametrize("state_action_features", [False, True])
def test_fast_gradient_matches_exact(panel, state_action_features):
    rng = np.random.default_rng(3)
    S, A, d = 150, 5, 6
    mdp = random_mdp(S, A, 5, 12, rng, n_features=d)
    if state_action_features:
        mdp = mdp.replace(features=rng.normal(size=(S, A, d)))
    mdp = with_panel(mdp, panel)
    w, phi_demo = rng.normal(size=d), rng.normal(size=d)
    start = rng.dirichlet(np.ones(S))
    g_fast, e_fast = maxent_gradient(mdp, w, phi_demo, beta=0.7, start_dist=start, backend="fast")
    g_ex, e_ex = maxent_gradient(mdp, w, phi_demo, beta=0.7, start_dist=start, backend="exact")
    # the exact reference with a float64 policy too
    _, _, pi = soft_value_iteration(mdp, -0.7 * mdp.linear_cost(w))
    e_64 = feature_counts(mdp, forward_visitation(mdp, pi, start, backend="exact"))
    assert rel_err(e_fast, e_64) < RTOL and rel_err(e_ex, e_64) < RTOL
    assert rel_err(g_fast, g_ex) < RTOL


def test_maxent_irl_fast_backend_learns_the_same_weights():
    rng = np.random.default_rng(4)
    mdp = random_mdp(60, 3, 3, 8, rng, n_features=4)
    _, _, pi = soft_value_iteration(mdp, -mdp.linear_cost(np.array([1.0, -1.0, 0.5, 0.0])))
    paths = sample_paths(mdp, pi, 100, rng)
    cfg = dict(max_iter=40, learning_rate=0.1)
    fast = maxent_irl(mdp, paths, MaxEntConfig(backend="fast", **cfg))
    exact = maxent_irl(mdp, paths, MaxEntConfig(backend="exact", **cfg))
    assert fast.n_iter == exact.n_iter and fast.converged == exact.converged
    assert np.abs(fast.cost_weights - exact.cost_weights).max() < 1e-4
    assert np.allclose(fast.history["log_likelihood"], exact.history["log_likelihood"], rtol=1e-5)
    assert rel_err(fast.expected_features, exact.expected_features) < RTOL
    with pytest.raises(ValueError, match="backend"):
        MaxEntConfig(backend="cuda")


def test_auto_backend_keeps_small_mdps_exact():
    rng = np.random.default_rng(5)
    mdp = random_mdp(40, 3, 3, 6, rng)
    reward = rng.normal(size=40)
    pa, _ = soft_policy(mdp, reward)
    pe, _ = soft_policy(mdp, reward, backend="exact")
    assert np.array_equal(pa, pe)
    assert mdp not in _fast._LAYOUTS


def test_parallel_and_serial_kernels_are_cached_apart():
    # numba's on-disk cache names entries by function and line, not by ``parallel``: when both builds shared one
    # entry, the "parallel" kernels loaded the serial code and ran on one thread
    from irl_gym.tabular import _adjoint

    kernels = list(zip(_fast._KERNELS[True], _fast._KERNELS[False])) + [(_adjoint._KERNELS[True], _adjoint._KERNELS[False])]
    for par, ser in kernels:
        assert par.targetoptions.get("parallel") and not ser.targetoptions.get("parallel")
        assert par._cache._cache_file._index_path != ser._cache._cache_file._index_path
        assert par.py_func.__code__ is ser.py_func.__code__  # the same kernel source


def test_packed_layout_blocks_share_the_high_bits():
    rng = np.random.default_rng(5)
    S = 3 * 2**_fast.LOW_BITS + 17  # several blocks per panel
    mdp = random_mdp(S, 2, 3, 2, rng)
    lay = _fast.build_layout(mdp.transitions, 2)
    assert lay.nbytes < 8.2 * mdp.nnz * 2  # 8 bytes per entry and copy, plus the block tables
    for copy in (lay.back, lay.fwd):
        assert copy.code.dtype == np.uint32 and copy.prob.dtype == np.float32
        blk = np.repeat(np.arange(copy.block_base.shape[0]), np.diff(copy.block_entry))
        assert np.all(copy.key >> _fast.LOW_BITS == copy.block_base[blk].astype(np.int64) >> _fast.LOW_BITS)
        # (near-)equal panels whose count is a multiple of the thread count: the last one is short by < n_panels
        assert copy.n_panels * copy.panel >= S > copy.n_panels * copy.panel - copy.n_panels
        assert copy.n_panels % _fast.numba.config.NUMBA_NUM_THREADS == 0
