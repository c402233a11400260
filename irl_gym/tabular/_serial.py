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

Both products run on copies of the matrix (``T``, ``T^T``) with the rows grouped by length (:class:`Grouped`),
so that they vectorise without padding and keep each row's order; the copies are built once per MDP and
cached with it (:func:`layout`; ``~(24 nnz + 4 A S + 4 S)`` bytes).
No fast-math in the backups and the occupancy (no fused multiply-adds, no reassociation). ``exp`` is the polynomial
:func:`irl_gym.tabular._fast.exp_neg` (relative error ``< 1e-15`` on ``[-700, 0]``, and vectorisable, which
libm's ``exp`` is not in numba); arguments below ``-700`` give ``~1e-304`` instead of numpy's ``0`` or
subnormal, i.e. absolute differences ``< 1e-300``; ``log`` the polynomial :func:`~irl_gym.tabular._fast.log_pos`
(absolute error ``~1e-15``, vectorisable: 6 % faster than libm here). The tests check V, Q, policy and D
against the scipy path to ``1e-10`` (measured ~1e-13); the scipy path stays the reference and the
fallback without numba, for ``causal=False`` and via ``engine="scipy"``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from irl_gym.tabular._fast import HAVE_NUMBA

_LAYOUTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()



@dataclass(frozen=True, eq=False)
class Grouped:
    """A CSR matrix's rows grouped by their length ``L`` (one group per distinct length, rows ascending within).

    Group ``g`` holds rows ``rows[group_rows[g]:group_rows[g+1]]`` and their entries from ``group_entry[g]`` on,
    *entry-major*: the ``k``-th entry of the group's ``i``-th row at ``group_entry[g] + k * n_g + i``, each row's
    entries in CSR order. A product ``y = M x`` is then ``L`` fixed-length, vectorised sweeps per group, with no
    padding and each row's sum in CSR order (so bit-for-bit a sequential CSR product).

    Attributes:
        group_len, group_rows, group_entry: int64 ``(G,)``, ``(G + 1,)``, ``(G + 1,)``.
        rows: uint32 row ids in group order; idx, dat: ``(nnz,)`` uint32 columns and float64 values.
    """

    group_len: np.ndarray
    group_rows: np.ndarray
    group_entry: np.ndarray
    rows: np.ndarray
    idx: np.ndarray
    dat: np.ndarray

    @property
    def arrays(self) -> tuple:
        return self.group_len, self.group_rows, self.group_entry, self.rows, self.idx, self.dat


def group_rows(M) -> Grouped:
    """:class:`Grouped` copy of a CSR matrix (sorted indices not required: each row keeps its stored order)."""
    lens = np.diff(M.indptr).astype(np.int64)
    rows = np.argsort(lens, kind="stable")
    group_len, counts = np.unique(lens[rows], return_counts=True)
    g_rows = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    g_entry = np.concatenate([[0], np.cumsum(counts * group_len)]).astype(np.int64)
    src = np.empty(M.nnz, dtype=np.int64)  # CSR position of each entry of the grouped copy
    starts = M.indptr[:-1].astype(np.int64)
    for g, L in enumerate(group_len):
        r = rows[g_rows[g]: g_rows[g + 1]]
        src[g_entry[g]: g_entry[g + 1]] = (starts[r][None, :] + np.arange(L)[:, None]).ravel()
    ind = np.uint32 if max(M.shape) < 2**32 else np.uint64  # unsigned: see _product
    return Grouped(group_len.astype(np.int64), g_rows, g_entry, rows.astype(ind), M.indices[src].astype(ind),
                   np.ascontiguousarray(M.data[src], dtype=np.float64))


@dataclass(frozen=True, eq=False)
class SerialLayout:
    """Copies of an MDP's transitions for the serial kernels (built once per MDP, cached with it).

    Attributes:
        back: :class:`Grouped` ``T`` (rows ``a*S + s``) for the backups.
        fwd: :class:`Grouped` ``T^T`` (rows: successors; each row's entries in ascending source row ``a*S + s``):
            the occupancy step is a gather whose sums run in the order of scipy's scatter (``csc_matvec`` on
            ``T.T``), so ``D`` comes out bit-for-bit as on the scipy path for the same policy.
    """

    back: Grouped
    fwd: Grouped


def build_layout(T) -> SerialLayout:
    """The :class:`SerialLayout` of an action-major ``(A*S, S)`` CSR."""
    Tt = T.T.tocsr()
    Tt.has_sorted_indices = False
    Tt.sort_indices()  # sources ascending within each successor's row
    return SerialLayout(group_rows(T), group_rows(Tt))


def layout(mdp) -> SerialLayout:
    """The cached :class:`SerialLayout` of ``mdp`` (freed with the MDP)."""
    lay = _LAYOUTS.get(mdp)
    if lay is None:
        lay = _LAYOUTS[mdp] = build_layout(mdp.transitions)
    return lay


if HAVE_NUMBA:
    from numba import njit

    from irl_gym.tabular._fast import exp_neg, log_pos

    _OPTS = dict(cache=True, boundscheck=False, error_model="numpy", nogil=True)

    @njit(**_OPTS)
    def _product(group_len, group_rows, group_entry, rows, idx, dat, vn, q, tmp):
        """``q = M vn`` for a :class:`Grouped` ``M``, group by group (each row's sum in CSR order); ``tmp``: scratch
        of at least the largest group's row count."""
        for g in range(group_len.shape[0]):
            L = group_len[g]
            r0 = group_rows[g]
            n = group_rows[g + 1] - r0
            e0 = group_entry[g]
            for i in range(n):
                tmp[i] = 0.0
            for k in range(L):
                # slices indexed from 0 and unsigned indices: numba then emits no negative-index wraparound test
                # per load (1.7x faster at S = 1000)
                d = dat[e0 + k * n: e0 + (k + 1) * n]
                ix = idx[e0 + k * n: e0 + (k + 1) * n]
                for i in range(n):
                    tmp[i] += d[i] * vn[ix[i]]
            rr = rows[r0: r0 + n]
            for i in range(n):
                q[rr[i]] = tmp[i]

    @njit(**_OPTS)
    def _soft_vi(group_len, group_rows, group_entry, rows, idx, dat, R, rstride, g, V, Q, pol):
        """Fill ``V (H, S)``, ``Q (H, A, S)``, ``pol (H, A, S)`` (action-major) for reward ``R (1 or A, S)``;
        the first six arguments: the :class:`Grouped` ``T``."""
        H, A, S = Q.shape
        m = np.empty(S)
        z = np.empty(S)
        tmp = np.empty(A * S)
        for t in range(H - 1, -1, -1):
            q = Q[t]
            qf = q.reshape(A * S)
            # (row views q[a], R[a] in the loops: 1-D, 0-based, so no per-element index arithmetic or checks)
            if t == H - 1:
                for a in range(A):
                    qa, ra = q[a], R[a * rstride]
                    for s in range(S):
                        qa[s] = ra[s]
            else:
                _product(group_len, group_rows, group_entry, rows, idx, dat, V[t + 1], qf, tmp)
                if g != 1.0:
                    for r in range(A * S):
                        qf[r] *= g
                for a in range(A):
                    qa, ra = q[a], R[a * rstride]
                    for s in range(S):
                        qa[s] += ra[s]
            q0 = q[0]
            for s in range(S):
                m[s] = q0[s]
            for a in range(1, A):
                qa = q[a]
                for s in range(S):
                    x = qa[s]
                    m[s] = x if x > m[s] else m[s]
            _softmax(q, m, z, pol[t], V[t])

    @njit(cache=True, boundscheck=False, error_model="numpy", nogil=True, fastmath={"contract"})
    def _softmax(q, m, z, p, v):
        """``p = exp(q - m) / z``, ``v = log z + m`` with ``z = sum_a exp(q - m)`` (the only fused multiply-adds
        are inside the polynomial ``exp`` and ``log``: no other arithmetic here to contract); ``z`` is left as
        ``1 / z``."""
        A, S = q.shape
        for s in range(S):
            z[s] = 0.0
        for a in range(A):
            qa, pa = q[a], p[a]
            for s in range(S):
                e = exp_neg(qa[s] - m[s])
                pa[s] = e
                z[s] += e
        for s in range(S):
            v[s] = log_pos(z[s]) + m[s]
            z[s] = 1.0 / z[s]
        for a in range(A):
            pa = p[a]
            for s in range(S):
                pa[s] = pa[s] * z[s]

    @njit(**_OPTS)
    def _occupancy(group_len, group_rows, group_entry, rows, idx, dat, pol, D):
        """``D[t+1] = T^T (D[t] pi[t])`` for ``pol (H, A, S)`` (action-major), ``D (H+1, S)`` with ``D[0]`` set;
        the first six arguments: the :class:`Grouped` ``T^T``."""
        H, A, S = pol.shape
        x = np.empty(A * S)
        tmp = np.empty(S)
        for t in range(H):
            d, p = D[t], pol[t]
            for a in range(A):
                xa, pa = x[a * S: (a + 1) * S], p[a]
                for s in range(S):
                    xa[s] = d[s] * pa[s]
            _product(group_len, group_rows, group_entry, rows, idx, dat, x, D[t + 1], tmp)

    @njit(**_OPTS)
    def _occupancy_greedy(group_len, group_rows, group_entry, rows, idx, dat, act, A, D):
        """As :func:`_occupancy` for an ``(H, S)`` int policy (one action per state)."""
        H, S = act.shape
        x = np.zeros(A * S)
        tmp = np.empty(S)
        for t in range(H):
            d = D[t]
            for s in range(S):
                x[act[t, s] * S + s] = d[s]
            _product(group_len, group_rows, group_entry, rows, idx, dat, x, D[t + 1], tmp)
            for s in range(S):
                x[act[t, s] * S + s] = 0.0


def soft_value_iteration(mdp, R: np.ndarray, g: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``V (H, S)``, ``Q (H, A, S)``, ``policy (H, A, S)`` (action-major) for ``R (1 or A, S)`` float64."""
    H, A, S = mdp.horizon, mdp.n_actions, mdp.n_states
    lay = layout(mdp)
    # one allocation for the three: with glibc's adaptive thresholds a single large block is reused by the next
    # call instead of being handed back to the kernel and faulted in again (~0.3 ms of 1.5 at S = 1000)
    buf = np.empty(H * S * (1 + 2 * A))
    V = buf[: H * S].reshape(H, S)
    Q = buf[H * S: H * S * (1 + A)].reshape(H, A, S)
    pol = buf[H * S * (1 + A):].reshape(H, A, S)
    R = np.ascontiguousarray(R, dtype=np.float64)
    _soft_vi(*lay.back.arrays, R, 0 if R.shape[0] == 1 else 1, float(g), V, Q, pol)
    return V, Q, pol


def occupancy(mdp, pol_as: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``D (H+1, S)`` from an action-major float64 ``(H, A, S)`` policy or an ``(H, S)`` int64 policy."""
    lay = layout(mdp)
    D = np.empty((pol_as.shape[0] + 1, mdp.n_states))
    D[0] = start
    if pol_as.ndim == 3:
        _occupancy(*lay.fwd.arrays, pol_as, D)
    else:
        _occupancy_greedy(*lay.fwd.arrays, pol_as, mdp.n_actions, D)
    return D
