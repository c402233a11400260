"""Serial numba float64 kernels for the full-array :func:`~irl_gym.tabular.soft_value_iteration` and
:func:`~irl_gym.tabular.occupancy` (their default ``engine`` when numba is installed).

At ``S = 1000, A = 5, H = 50`` the scipy path spends most of its ~4 ms in Python and scipy per-call
overhead (50 steps of a sparse product, a max, an exp, a sum, a log, a divide). These kernels do the same
recursions, in the same float64 arithmetic, in one compiled call each:

* the backup ``Q[t, a, s] = R + g * sum_e T[e] V[t+1, succ[e]]`` sums each row's entries in CSR order, as
  scipy's ``csr_matvec`` does (then ``* g``, then ``+ R``, the scipy path's order);
* ``V = m + log(sum_a exp(Q - m))`` with ``m = max_a Q``, ``pi = exp(Q - m) * (1 / sum)`` (a reciprocal and a
  multiply: within an ulp of numpy's divide, 8 % faster), the sum over actions in action order (as numpy's
  axis-0 reduction);
* the occupancy ``D[t+1] = T^T (D[t] pi[t])`` is a gather over a transposed copy whose sums run in the
  order of scipy's scatter, so for the same policy ``D`` is bit-for-bit the scipy path's.

Backups in the order above run on a padded (ELL) copy of the rows, so that they vectorise; both copies are
built once per MDP and cached with it (:func:`layout`; ``~(12 K A S + 12 nnz)`` bytes, ``K`` the longest row).
No fast-math in the backups and the occupancy (no fused multiply-adds, no reassociation). ``exp`` is the polynomial
:func:`irl_gym.tabular._fast._exp_neg` (relative error ``< 1e-15`` on ``[-700, 0]``, and vectorisable, which
libm's ``exp`` is not in numba); arguments below ``-700`` give ``~1e-304`` instead of numpy's ``0`` or
subnormal, i.e. absolute differences ``< 1e-300``. ``log`` is libm's. The tests check V, Q, policy and D
against the scipy path to ``1e-10`` (measured ~1e-13); the scipy path stays the reference and the
fallback without numba, for ``causal=False`` and via ``engine="scipy"``.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from irl_gym.tabular._fast import HAVE_NUMBA

_LAYOUTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()

ELL_MAX_PAD = 2.0
"""The backward pass uses the padded (ELL) copy when ``K * A * S <= ELL_MAX_PAD * nnz`` (``K``: the longest row)."""


@dataclass(frozen=True, eq=False)
class SerialLayout:
    """Copies of an MDP's transitions for the serial kernels (built once per MDP, cached with it).

    Attributes:
        K: the longest row (``0``: no ELL copy, the backward pass loops over the CSR rows).
        ell_idx, ell_dat: ``(K, A*S)`` int32 successor / float64 probability of each row's ``k``-th entry, in CSR
            order, padded with ``(0, 0.0)``: fixed-length rows, so the backup vectorises (adding ``0.0 * V[0]``
            leaves each row's sum bit-for-bit unchanged).
        tptr, tsrc, tdat: ``T^T`` as CSR (rows: successors; each row's entries in ascending source row
            ``a*S + s``): the occupancy step is a gather whose sums run in the order of scipy's scatter
            (``csc_matvec`` on ``T.T``), so ``D`` comes out bit-for-bit as on the scipy path for the same policy.
    """

    K: int
    ell_idx: np.ndarray
    ell_dat: np.ndarray
    tptr: np.ndarray
    tsrc: np.ndarray
    tdat: np.ndarray


def build_layout(T) -> SerialLayout:
    """The :class:`SerialLayout` of an action-major ``(A*S, S)`` CSR."""
    lens = np.diff(T.indptr)
    n_rows = T.shape[0]
    K = int(lens.max()) if n_rows else 0
    if K and K * n_rows <= ELL_MAX_PAD * max(T.nnz, 1):
        idx = np.zeros((K, n_rows), dtype=np.int32)
        dat = np.zeros((K, n_rows))
        rows = np.repeat(np.arange(n_rows), lens)
        pos = np.arange(T.nnz) - np.repeat(T.indptr[:-1].astype(np.int64), lens)
        idx[pos, rows] = T.indices
        dat[pos, rows] = T.data
    else:
        K, idx, dat = 0, np.zeros((0, 0), dtype=np.int32), np.zeros((0, 0))
    Tt = T.T.tocsr()
    Tt.has_sorted_indices = False
    Tt.sort_indices()  # sources ascending within each successor's row
    ind = np.int32 if n_rows < 2**31 else np.int64
    return SerialLayout(K, idx, dat, Tt.indptr.astype(np.int64), Tt.indices.astype(ind), Tt.data)


def layout(mdp) -> SerialLayout:
    """The cached :class:`SerialLayout` of ``mdp`` (freed with the MDP)."""
    lay = _LAYOUTS.get(mdp)
    if lay is None:
        lay = _LAYOUTS[mdp] = build_layout(mdp.transitions)
    return lay


if HAVE_NUMBA:
    from numba import njit

    from irl_gym.tabular._fast import _exp_neg

    _OPTS = dict(cache=True, boundscheck=False, error_model="numpy", nogil=True)

    @njit(**_OPTS)
    def _backup_csr(indptr, indices, data, vn, q):
        """``q[r] = sum_e T[r, e] vn[e]`` over the CSR rows (each row's entries in order)."""
        for r in range(q.shape[0]):
            acc = 0.0
            for e in range(indptr[r], indptr[r + 1]):
                acc += data[e] * vn[indices[e]]
            q[r] = acc

    @njit(**_OPTS)
    def _backup_ell(idx, dat, vn, q):
        """As :func:`_backup_csr` on the padded copy (same sums, in the same order)."""
        n = q.shape[0]
        for r in range(n):
            q[r] = 0.0
        for k in range(idx.shape[0]):
            ik, dk = idx[k], dat[k]
            for r in range(n):
                q[r] += dk[r] * vn[ik[r]]

    @njit(**_OPTS)
    def _soft_vi(indptr, indices, data, ell_idx, ell_dat, R, rstride, g, V, Q, pol):
        """Fill ``V (H, S)``, ``Q (H, A, S)``, ``pol (H, A, S)`` (action-major) for reward ``R (1 or A, S)``."""
        H, A, S = Q.shape
        m = np.empty(S)
        z = np.empty(S)
        for t in range(H - 1, -1, -1):
            q = Q[t]
            qf = q.reshape(A * S)
            if t == H - 1:
                for a in range(A):
                    for s in range(S):
                        q[a, s] = R[a * rstride, s]
            else:
                if ell_idx.shape[0] > 0:
                    _backup_ell(ell_idx, ell_dat, V[t + 1], qf)
                else:
                    _backup_csr(indptr, indices, data, V[t + 1], qf)
                if g != 1.0:
                    for r in range(A * S):
                        qf[r] *= g
                for a in range(A):
                    for s in range(S):
                        q[a, s] += R[a * rstride, s]
            for s in range(S):
                m[s] = q[0, s]
            for a in range(1, A):
                for s in range(S):
                    x = q[a, s]
                    m[s] = x if x > m[s] else m[s]
            _softmax(q, m, z, pol[t], V[t])

    @njit(cache=True, boundscheck=False, error_model="numpy", nogil=True, fastmath={"contract"})
    def _softmax(q, m, z, p, v):
        """``p = exp(q - m) / z``, ``v = log z + m`` with ``z = sum_a exp(q - m)`` (the only fused multiply-adds
        are inside the polynomial ``exp``: no other arithmetic here to contract); ``z`` is left as ``1 / z``."""
        A, S = q.shape
        for s in range(S):
            z[s] = 0.0
        for a in range(A):
            for s in range(S):
                e = _exp_neg(q[a, s] - m[s])
                p[a, s] = e
                z[s] += e
        for s in range(S):
            v[s] = math.log(z[s]) + m[s]
            z[s] = 1.0 / z[s]
        for a in range(A):
            for s in range(S):
                p[a, s] = p[a, s] * z[s]

    @njit(**_OPTS)
    def _push(tptr, tsrc, tdat, x, dn):
        """``dn = T^T x`` as a gather over the rows of ``T^T``, each row's sum in ascending source order."""
        for i in range(dn.shape[0]):
            acc = 0.0
            for e in range(tptr[i], tptr[i + 1]):
                acc += tdat[e] * x[tsrc[e]]
            dn[i] = acc

    @njit(**_OPTS)
    def _occupancy(tptr, tsrc, tdat, pol, D):
        """``D[t+1] = T^T (D[t] pi[t])`` for ``pol (H, A, S)`` (action-major), ``D (H+1, S)`` with ``D[0]`` set."""
        H, A, S = pol.shape
        x = np.empty(A * S)
        for t in range(H):
            d, p = D[t], pol[t]
            for a in range(A):
                for s in range(S):
                    x[a * S + s] = d[s] * p[a, s]
            _push(tptr, tsrc, tdat, x, D[t + 1])

    @njit(**_OPTS)
    def _occupancy_greedy(tptr, tsrc, tdat, act, A, D):
        """As :func:`_occupancy` for an ``(H, S)`` int policy (one action per state)."""
        H, S = act.shape
        x = np.zeros(A * S)
        for t in range(H):
            d = D[t]
            for s in range(S):
                x[act[t, s] * S + s] = d[s]
            _push(tptr, tsrc, tdat, x, D[t + 1])
            for s in range(S):
                x[act[t, s] * S + s] = 0.0


def soft_value_iteration(mdp, R: np.ndarray, g: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``V (H, S)``, ``Q (H, A, S)``, ``policy (H, A, S)`` (action-major) for ``R (1 or A, S)`` float64."""
    T, H, A, S = mdp.transitions, mdp.horizon, mdp.n_actions, mdp.n_states
    lay = layout(mdp)
    # one allocation for the three: with glibc's adaptive thresholds a single large block is reused by the next
    # call instead of being handed back to the kernel and faulted in again (~0.3 ms of 1.5 at S = 1000)
    buf = np.empty(H * S * (1 + 2 * A))
    V = buf[: H * S].reshape(H, S)
    Q = buf[H * S: H * S * (1 + A)].reshape(H, A, S)
    pol = buf[H * S * (1 + A):].reshape(H, A, S)
    R = np.ascontiguousarray(R, dtype=np.float64)
    _soft_vi(T.indptr, T.indices, T.data, lay.ell_idx, lay.ell_dat, R, 0 if R.shape[0] == 1 else 1, float(g),
             V, Q, pol)
    return V, Q, pol


def occupancy(mdp, pol_as: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``D (H+1, S)`` from an action-major float64 ``(H, A, S)`` policy or an ``(H, S)`` int64 policy."""
    lay = layout(mdp)
    D = np.empty((pol_as.shape[0] + 1, mdp.n_states))
    D[0] = start
    if pol_as.ndim == 3:
        _occupancy(lay.tptr, lay.tsrc, lay.tdat, pol_as, D)
    else:
        _occupancy_greedy(lay.tptr, lay.tsrc, lay.tdat, pol_as, mdp.n_actions, D)
    return D
