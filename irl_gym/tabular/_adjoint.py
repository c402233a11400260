"""Adjoint (backward-only) expected feature counts for MaxEnt / MCE gradients, fused into the soft backup.

The gradient needs only ``E phi = E[sum_{t<H} phi(s_t[, a_t])]``. With ``F_t(s)`` the expected features still
to come from state ``s`` at step ``t`` under the soft policy ``pi_t = exp(Q_t - V_t)``,

    F_{H-1}(s) = sum_a pi_{H-1}(a|s) phi(s, a),
    F_t(s)     = sum_a pi_t(a|s) [phi(s, a) + sum_s' P(s'|s, a) F_{t+1}(s')],
    E phi      = sum_s D_0(s) F_0(s)

(``phi(s, a) = phi(s)`` for state features, so ``F_t(s) = phi(s) + sum_a pi_t(a|s) (T_a F_{t+1})(s)``). Counts are
undiscounted, as :func:`~irl_gym.tabular.mdp.feature_counts` of the forward visitation is (the discount only
enters the backup of ``V``). One sweep per step over the transitions gathers, per successor, the ``d + 1`` values
``[V_{t+1}, F_{t+1}]`` stored contiguously (an ``(S, W)`` float32 array, ``W`` = ``d + 1`` rounded up to 16: one
64-byte cache line per successor for ``d <= 15``) and writes ``[V_t, F_t]``: no ``(H, A, S)`` policy buffer and no
forward pass. Memory: the state-major copy of the transitions (8 bytes per entry plus 8 per state-action) and
two ``(S, W)`` float32 arrays (128 MB at ``S = 1e6``).

Numerics are those of :mod:`irl_gym.tabular._fast`: float32 transition probabilities, float64 accumulation,
the gathered values stored centred (minus the previous step's mean, so float32 rounds the spread, not the
``O(H)`` size) and the centre added back (rows taken to sum to exactly 1), polynomial ``exp`` / ``log``
(``exp < e**-80`` relative to the row maximum flushed to 0). Expected features agree with the exact path to
``~1e-7`` relative.

Layout: the rows are visited state-major (``s * A + a``), in CSR order, so each state's ``A`` backups and its
softmax happen together and the output row is written once; the successors are gathered in CSR order (random
access on a random MDP). The ``queries=`` of :func:`expected_features`
evaluate ``log pi_t(a|s)`` at given steps during the same sweep (the demonstrations' log-likelihood) without
storing the policy.

**Measured cost** (``scripts/bench_tabular.py``, random MDP ``A = 5, H = 50``, ``d = 8``, 2-core VM under load
~2.5-3): one iteration runs at 0.08-0.3x the speed of the panel-blocked two-pass kernels of
:mod:`irl_gym.tabular._fast` (``S = 1e3``: 12 vs 2 ms; ``1e5``: 2.5 vs 0.33 s; ``1e6``: 48 vs 3.8 s) with about
a third of their memory at ``S = 1e6`` (540 MB vs 1.59 GB) and expected features a little closer to the exact
ones (3e-9 vs 3e-8 relative). Per successor it gathers and accumulates ``d + 1`` values instead of one: ~16
scalar fused multiply-adds (numba does not turn the 16 accumulators into SIMD), and beyond ``S ~ 1e5`` each
successor is a cache-line miss in a 64 MB array (a microbenchmark of the same gather with the entries sorted by
successor in panels of 8192 rows measured ~25 ns per entry at ``S = 1e6``, ~18 s per iteration: the lines
are still distinct), where the two-pass kernels stream one float32 per successor in ascending order. Hence
``backend="adjoint"`` is opt-in: for MDPs whose ``(H, S, A)`` policy buffer would not fit in memory.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np

from irl_gym.tabular._fast import HAVE_NUMBA

LANES = 16
"""Values per gathered row are padded to a multiple of this (16 float32 = one 64-byte line)."""

VALUE_DTYPE = np.float32
"""Storage of the gathered values between steps."""

CHUNK = 2048
"""States per parallel task."""

PARALLEL_MIN_NNZ = 2**20
"""Below this many transitions the serial build runs (thread start-up would cost more than a step)."""


@dataclass(frozen=True, eq=False)
class AdjointLayout:
    """State-major float32 copy of an MDP's transitions: row ``s * A + a`` holds ``P(. | s, a)``.

    Attributes:
        indptr: ``(S*A + 1,)`` int64 row offsets; succ: ``(nnz,)`` uint32; prob: ``(nnz,)`` float32.
    """

    n_states: int
    n_actions: int
    indptr: np.ndarray
    succ: np.ndarray
    prob: np.ndarray
    scratch: dict = field(default_factory=dict, repr=False)

    @property
    def nbytes(self) -> int:
        return self.indptr.nbytes + self.succ.nbytes + self.prob.nbytes


def build_layout(transitions, n_actions: int) -> AdjointLayout:
    """The :class:`AdjointLayout` of an action-major ``(A*S, S)`` CSR."""
    T = transitions
    A, S = int(n_actions), T.shape[1]
    lens = np.diff(T.indptr).astype(np.int64).reshape(A, S)
    starts = T.indptr[:-1].astype(np.int64).reshape(A, S)
    lens_sm = lens.T.ravel()  # state-major row lengths
    indptr = np.zeros(A * S + 1, dtype=np.int64)
    np.cumsum(lens_sm, out=indptr[1:])
    # the source position of every entry of the state-major copy
    src = np.repeat(starts.T.ravel() - indptr[:-1], lens_sm) + np.arange(T.nnz, dtype=np.int64)
    return AdjointLayout(S, A, indptr, T.indices[src].astype(np.uint32), T.data[src].astype(np.float32))


_LAYOUTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def layout(mdp) -> AdjointLayout:
    """The cached :class:`AdjointLayout` of ``mdp`` (freed with the MDP, or by :func:`release`)."""
    lay = _LAYOUTS.get(mdp)
    if lay is None:
        lay = _LAYOUTS[mdp] = build_layout(mdp.transitions, mdp.n_actions)
    return lay


def release(mdp) -> None:
    """Drop ``mdp``'s cached adjoint layout and its buffers."""
    _LAYOUTS.pop(mdp, None)


if HAVE_NUMBA:
    from numba import njit, prange

    from irl_gym.tabular._fast import exp_neg, log_pos, jit_variant

    def _adjoint_step(indptr, succ, prob, R, rstride, phi, per_action, X, c_in, g, Xout, c_out, sums, start, fin,
                      has_next, final, chunk):
        """One fused step of the adjoint recursion (see the module docstring), states in chunks of ``chunk``.

        ``X`` / ``Xout``: ``(W // 16, S, 16)`` float32 next / this step's centred ``[V, F, 0...]`` rows, in blocks of
        16 columns (one 64-byte line per state and block); ``c_in`` / ``c_out`` ``(W,)`` their centres. ``sums[ch]``: the chunk's sum of this step's
        uncentred rows; ``fin[ch]`` (when ``final``): their ``start``-weighted sum.
        """
        nb, S = X.shape[0], X.shape[1]
        W = 16 * nb
        A = (indptr.shape[0] - 1) // S
        d = phi.shape[1]
        for ch in prange((S + chunk - 1) // chunk):
            G = np.zeros(A * W)
            q = np.empty(A)
            f = np.empty(W)
            part = np.zeros(W)
            acc = np.zeros(W)
            for s in range(ch * chunk, min(S, (ch + 1) * chunk)):
                m = -np.inf
                for a in range(A):
                    r = s * A + a
                    if has_next:
                        for blk in range(nb):
                            c0 = 0.0
                            c1 = 0.0
                            c2 = 0.0
                            c3 = 0.0
                            c4 = 0.0
                            c5 = 0.0
                            c6 = 0.0
                            c7 = 0.0
                            c8 = 0.0
                            c9 = 0.0
                            c10 = 0.0
                            c11 = 0.0
                            c12 = 0.0
                            c13 = 0.0
                            c14 = 0.0
                            c15 = 0.0
                            for e in range(indptr[r], indptr[r + 1]):
                                p = np.float64(prob[e])
                                j = succ[e]
                                c0 += p * X[blk, j, 0]
                                c1 += p * X[blk, j, 1]
                                c2 += p * X[blk, j, 2]
                                c3 += p * X[blk, j, 3]
                                c4 += p * X[blk, j, 4]
                                c5 += p * X[blk, j, 5]
                                c6 += p * X[blk, j, 6]
                                c7 += p * X[blk, j, 7]
                                c8 += p * X[blk, j, 8]
                                c9 += p * X[blk, j, 9]
                                c10 += p * X[blk, j, 10]
                                c11 += p * X[blk, j, 11]
                                c12 += p * X[blk, j, 12]
                                c13 += p * X[blk, j, 13]
                                c14 += p * X[blk, j, 14]
                                c15 += p * X[blk, j, 15]
                            g0 = a * W + blk * 16
                            G[g0 + 0] = c0
                            G[g0 + 1] = c1
                            G[g0 + 2] = c2
                            G[g0 + 3] = c3
                            G[g0 + 4] = c4
                            G[g0 + 5] = c5
                            G[g0 + 6] = c6
                            G[g0 + 7] = c7
                            G[g0 + 8] = c8
                            G[g0 + 9] = c9
                            G[g0 + 10] = c10
                            G[g0 + 11] = c11
                            G[g0 + 12] = c12
                            G[g0 + 13] = c13
                            G[g0 + 14] = c14
                            G[g0 + 15] = c15
                        qa = R[a * rstride, s] + g * (G[a * W] + c_in[0])
                    else:
                        qa = R[a * rstride, s]
                    q[a] = qa
                    m = qa if qa > m else m
                z = 0.0
                for a in range(A):
                    x = q[a] - m
                    e = exp_neg(x) if x > -80.0 else 0.0
                    q[a] = e
                    z += e
                v = m + log_pos(z)
                iz = 1.0 / z
                for k in range(W):
                    f[k] = 0.0
                for a in range(A):
                    pa = q[a] * iz
                    if has_next:
                        for k in range(1, d + 1):
                            f[k] += pa * (G[a * W + k] + c_in[k])
                    if per_action:
                        for k in range(d):
                            f[k + 1] += pa * phi[s * A + a, k]
                if not per_action:
                    for k in range(d):
                        f[k + 1] += phi[s, k]
                f[0] = v
                for k in range(W):
                    Xout[k // 16, s, k % 16] = f[k] - c_out[k]
                    part[k] += f[k]
                if final:
                    w0 = start[s]
                    if w0 != 0.0:
                        for k in range(W):
                            acc[k] += w0 * f[k]
            for k in range(W):
                sums[ch, k] = part[k]
                fin[ch, k] = acc[k]

    @njit(cache=True, boundscheck=False, error_model="numpy", fastmath={"contract"})
    def _log_policy(indptr, succ, prob, R, rstride, X, c_in, g, has_next, qs, qa, out):
        """``out[i] = log pi_t(qa[i] | qs[i])``, recomputing the step's backups of the queried states from ``X``
        exactly as :func:`_adjoint_step` does."""
        S = R.shape[1]
        A = (indptr.shape[0] - 1) // S
        q = np.empty(A)
        for i in range(qs.shape[0]):
            s = qs[i]
            m = -np.inf
            for a in range(A):
                qa_ = R[a * rstride, s]
                if has_next:
                    r = s * A + a
                    acc = 0.0
                    for e in range(indptr[r], indptr[r + 1]):
                        acc += np.float64(prob[e]) * X[0, succ[e], 0]
                    qa_ = R[a * rstride, s] + g * (acc + c_in[0])
                q[a] = qa_
                m = qa_ if qa_ > m else m
            z = 0.0
            for a in range(A):
                x = q[a] - m
                z += exp_neg(x) if x > -80.0 else 0.0
            out[i] = q[qa[i]] - (m + log_pos(z))

    _OPTS = dict(cache=True, boundscheck=False, error_model="numpy", fastmath={"contract"})
    _KERNELS = {par: jit_variant(_adjoint_step, par, **_OPTS) for par in (True, False)}


def expected_features(
    lay: AdjointLayout,
    R: np.ndarray,
    g: float,
    horizon: int,
    features: np.ndarray,
    start: np.ndarray,
    *,
    queries: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    parallel: bool | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """``E phi (d,)`` under the soft-optimal policy for ``R``, by the adjoint recursion.

    Args:
        R: ``(1, S)`` or ``(A, S)`` float64 reward (action-major, as :func:`planning.reward_as` returns).
        features: ``(S, d)`` or ``(S, A, d)``.
        start: ``(S,)`` start distribution ``D_0``.
        queries: optional int arrays ``(t, s, a)`` of equal length: return ``log pi_t(a|s)`` at each.

    Returns:
        ``E phi (d,)`` float64 and the ``log pi`` at the queries (or None).
    """
    A, S = lay.n_actions, lay.n_states
    per_action = features.ndim == 3
    d = features.shape[-1]
    W = LANES * (-(-(d + 1) // LANES))
    phi = np.ascontiguousarray(features.reshape(S * A, d) if per_action else features, dtype=np.float64)
    R = np.ascontiguousarray(R, dtype=np.float64)
    rstride = 0 if R.shape[0] == 1 else 1
    start = np.ascontiguousarray(start, dtype=np.float64)
    key = (S, W)
    bufs = lay.scratch.get(key)
    if bufs is None:
        lay.scratch.clear()
        bufs = lay.scratch[key] = tuple(np.empty((W // LANES, S, LANES), dtype=VALUE_DTYPE) for _ in range(2))
    X, Xout = bufs
    n_chunks = -(-S // CHUNK)
    sums = np.empty((n_chunks, W))
    fin = np.zeros((n_chunks, W))
    c_in = np.zeros(W)
    c_out = np.zeros(W)  # the first output's centre: the mean reward and mean features
    c_out[0] = float(R.mean())
    c_out[1: d + 1] = phi.mean(axis=0)
    par = lay.succ.shape[0] >= PARALLEL_MIN_NNZ if parallel is None else bool(parallel)
    step = _KERNELS[par]
    if queries is not None:
        qt, qs, qa = (np.asarray(x, dtype=np.int64) for x in queries)
        order = np.argsort(qt, kind="stable")
        bounds = np.searchsorted(qt[order], np.arange(horizon + 1))
        logp = np.empty(qt.shape[0])
    for t in range(horizon - 1, -1, -1):
        has_next = t < horizon - 1
        if queries is not None and bounds[t + 1] > bounds[t]:
            sel = order[bounds[t]: bounds[t + 1]]
            out = np.empty(sel.shape[0])
            _log_policy(lay.indptr, lay.succ, lay.prob, R, rstride, X, c_in, float(g), has_next, qs[sel],
                        qa[sel], out)
            logp[sel] = out
        step(lay.indptr, lay.succ, lay.prob, R, rstride, phi, per_action, X, c_in, float(g), Xout, c_out, sums,
             start, fin, has_next, t == 0, CHUNK)
        c_in, c_out = c_out, sums.sum(axis=0) / S
        X, Xout = Xout, X
    expected = fin.sum(axis=0)[1: d + 1]
    return expected, (logp if queries is not None else None)
