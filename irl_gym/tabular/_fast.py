"""Fast backend for large MDPs: fused numba kernels on a panel-blocked, column-sorted float32 layout.

Used by :func:`~irl_gym.tabular.planning.soft_policy`, :func:`~irl_gym.tabular.planning.forward_visitation`,
:func:`~irl_gym.tabular.maxent.maxent_gradient` and :func:`~irl_gym.tabular.maxent.maxent_irl` with
``backend="fast"`` (or ``"auto"`` on large MDPs). It computes the same MCE recursions as the exact path, with
these differences:

* transition probabilities are stored as **float32** (relative rounding ``<= 6e-8`` per entry, so a row sums
  to 1 only to ``~1e-7``); values, ``Q``, occupancies and counts are accumulated in float64;
* ``exp`` / ``log`` are vectorisable polynomial versions (relative error ``~1e-15``);
* the soft policy is stored in the requested dtype (float32 by default, as on the exact path);
* the forward pass sums its per-thread occupancy parts in a fixed order (deterministic for a thread count).

Expected feature counts agree with the exact float64 path to ``~1e-7`` relative (the tests check ``1e-5``).

Layout (:func:`layout`, built once per MDP and cached): the states are cut into *panels* of ``P`` consecutive
states (``P * A <= 2**16``); a panel's entries (all its actions) are stored together, **sorted by successor**,
each as (successor int32, probability float32, local row ``a * P + i`` uint16): 10 bytes. On a random MDP
the successors of one step are spread over all ``S`` states with no locality, so a row-ordered gather
``V[succ]`` is a random access into an ``8 S``-byte vector (8 MB at ``S = 1e6``, beyond a 2 MB L2): the
cost is cache misses, not bandwidth. Sorting a panel's ~``15 P`` entries by successor turns those accesses
into one ascending sweep the hardware prefetcher follows, and moves the random access to the panel's
``A * P`` float64 accumulator (512 KB, L2-resident). The backward step (:func:`_backward_step`) gathers, adds the
reward and writes ``V`` and the policy per panel in one pass; the forward step (:func:`_forward_step`)
scatters ``D[t, s] pi[t, s, a] P(s' | s, a)`` in the same ascending order into one private occupancy buffer
per thread part (no atomics) and adds ``D[t] pi[t]`` to the visitation counts.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

try:  # numba is a declared dependency; the exact path works without it
    import numba
    from llvmlite import ir
    from numba import njit, prange, types
    from numba.extending import intrinsic

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

def panel_size(n_actions: int) -> int:
    """States per panel: ``2**16 // A`` (the most a uint16 local row allows; accumulator ``8 A P`` = 512 KB)."""
    return max(1, 2**16 // int(n_actions))


@dataclass(frozen=True, eq=False)
class Layout:
    """Panel-blocked copy of an MDP's transitions (see the module docstring).

    Attributes:
        panel: ``P``, states per panel; panel ``b`` holds states ``[b P, min((b+1) P, S))``.
        panel_entry: ``(n_panels + 1,)`` int64 offsets of each panel's entries.
        succ: ``(nnz,)`` int32 successor, ascending within a panel; ``prob``: ``(nnz,)`` float32;
        row: ``(nnz,)`` uint16 local row ``a * P + (s - b P)`` of the entry's state-action.
    """

    n_states: int
    n_actions: int
    panel: int
    panel_entry: np.ndarray
    succ: np.ndarray
    prob: np.ndarray
    row: np.ndarray

    @property
    def n_panels(self) -> int:
        return self.panel_entry.shape[0] - 1

    @property
    def nbytes(self) -> int:
        return self.panel_entry.nbytes + self.succ.nbytes + self.prob.nbytes + self.row.nbytes

    def parts(self, n_parts: int) -> np.ndarray:
        """``(n_parts+1,)`` panel boundaries splitting the entries into near-equal contiguous parts."""
        nnz = self.succ.shape[0]
        cuts = np.searchsorted(self.panel_entry[:-1], np.arange(1, n_parts) * nnz / n_parts)
        return np.unique(np.concatenate([[0], cuts, [self.n_panels]])).astype(np.int64)


def build_layout(transitions, n_actions: int, panel: int | None = None) -> Layout:
    """The :class:`Layout` of an action-major ``(A*S, S)`` CSR (vectorised numpy; a few seconds at nnz = 15M).

    ``panel`` overrides :func:`panel_size` (the tests use small panels to cross panel boundaries).
    """
    T = transitions
    A, S = int(n_actions), T.shape[1]
    P = min(panel_size(A), max(S, 1)) if panel is None else int(panel)
    if not 1 <= P * A <= 2**16:
        raise ValueError(f"panel * n_actions must lie in [1, 65536], got {P} * {A}")
    lens = np.diff(T.indptr)
    r = np.repeat(np.arange(A * S, dtype=np.int64), lens)  # CSR row a*S + s of each entry
    a, s = np.divmod(r, S)
    del r
    panel = s // P
    key = panel * S + T.indices  # (panel, successor), both ascending
    order = np.argsort(key, kind="stable")
    del key
    row = (a * P + (s - panel * P)).astype(np.uint16)[order]
    del a, s
    n_panels = -(-S // P)
    panel_entry = np.searchsorted(panel[order], np.arange(n_panels + 1)).astype(np.int64)
    del panel
    succ = T.indices[order].astype(np.int32)
    prob = T.data[order].astype(np.float32)
    return Layout(S, A, P, panel_entry, succ, prob, row)


_LAYOUTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def layout(mdp) -> Layout:
    """The cached :class:`Layout` of ``mdp`` (built on first use; freed with the MDP)."""
    lay = _LAYOUTS.get(mdp)
    if lay is None:
        lay = build_layout(mdp.transitions, mdp.n_actions)
        _LAYOUTS[mdp] = lay
    return lay


# ------------------------------------------------------------------------------------------- kernels
if HAVE_NUMBA:

    @intrinsic
    def _i2f(typingctx, x):
        def codegen(context, builder, sig, args):
            return builder.bitcast(args[0], ir.DoubleType())

        return types.float64(types.int64), codegen

    @intrinsic
    def _f2i(typingctx, x):
        def codegen(context, builder, sig, args):
            return builder.bitcast(args[0], ir.IntType(64))

        return types.int64(types.float64), codegen

    _LOG2E = 1.4426950408889634
    _LN2HI = 6.93147180369123816490e-01
    _LN2LO = 1.90821492927058770002e-10
    _SQRT2 = 1.4142135623730951
    _LN2 = 0.6931471805599453

    @njit(inline="always")
    def _exp_neg(x):
        """``exp(x)`` for ``x <= 0`` (clamped at -700): Cody-Waite reduction, degree-12 Taylor; rel. err ~1e-15."""
        x = max(x, -700.0)
        k = math.floor(x * _LOG2E + 0.5)
        r = (x - k * _LN2HI) - k * _LN2LO
        p = 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        return p * _i2f((np.int64(k) + 1023) << 52)

    @njit(inline="always")
    def _log_pos(z):
        """``log(z)`` for a normal ``z > 0``: exponent split, ``2 atanh((m-1)/(m+1))`` series; abs. err ~1e-15."""
        b = _f2i(z)
        e = (b >> 52) - 1023
        m = _i2f((b & 0xFFFFFFFFFFFFF) | (1023 << 52))
        big = m > _SQRT2
        m = m * 0.5 if big else m
        e = e + 1 if big else e
        f = (m - 1.0) / (m + 1.0)
        f2 = f * f
        p = 1.0 / 19.0
        p = p * f2 + 1.0 / 17.0
        p = p * f2 + 1.0 / 15.0
        p = p * f2 + 1.0 / 13.0
        p = p * f2 + 1.0 / 11.0
        p = p * f2 + 1.0 / 9.0
        p = p * f2 + 1.0 / 7.0
        p = p * f2 + 1.0 / 5.0
        p = p * f2 + 1.0 / 3.0
        p = p * f2 + 1.0
        return 2.0 * f * p + e * _LN2

    @njit(cache=True)
    def _exp_log_check(x, z, out_x, out_z):  # for the tests
        for i in range(x.shape[0]):
            out_x[i] = _exp_neg(x[i])
        for i in range(z.shape[0]):
            out_z[i] = _log_pos(z[i])

    def _backward_step(P, panel_entry, succ, prob, row, R, rstride, w, c, g, pol, vout, wout, c_out, vsum):
        """One soft backup. ``Q = R + g * (T w + c)`` with ``w`` the next value minus its centre ``c`` in float32
        (``w`` empty: ``Q = R``); ``vout = logsumexp_a Q`` (float64), ``pol[a] = exp(Q[a] - vout)``,
        ``wout = vout - c_out`` (float32) and ``vsum[b]`` the sum of ``vout`` over panel ``b``."""
        A, S = pol.shape
        has_next = w.shape[0] > 0
        gc = g * c if has_next else 0.0
        for b in prange(panel_entry.shape[0] - 1):
            s0 = b * P
            n = min(P, S - s0)
            q = np.zeros((A, P))
            qf = q.reshape(A * P)
            m = np.empty(P)
            z = np.zeros(P)
            if has_next:
                for e in range(panel_entry[b], panel_entry[b + 1]):
                    qf[row[e]] += prob[e] * w[succ[e]]
            for i in range(n):
                m[i] = -np.inf
            for a in range(A):
                ra = R[a * rstride]
                for i in range(n):
                    x = ra[s0 + i] + (g * q[a, i] + gc)
                    q[a, i] = x
                    m[i] = max(m[i], x)
            for a in range(A):
                for i in range(n):
                    e = _exp_neg(q[a, i] - m[i])
                    q[a, i] = e
                    z[i] += e
            acc = 0.0
            for i in range(n):
                v = m[i] + _log_pos(z[i])
                vout[s0 + i] = v
                wout[s0 + i] = v - c_out
                acc += v
                z[i] = 1.0 / z[i]
            vsum[b] = acc
            for a in range(A):
                pa = pol[a]
                for i in range(n):
                    pa[s0 + i] = q[a, i] * z[i]

    def _forward_step(P, panel_entry, succ, prob, row, parts, pol, d_cur, d_next, counts, scatter):
        """One occupancy step. ``D[t] = sum_k d_cur[k]`` (then zeroed); ``counts[a] += D[t] pi[t, a]`` (or, with
        one row, ``sum_a``); if ``scatter``, part ``k`` adds ``D[t, s] pi[t, s, a] P(s'|s, a)`` to ``d_next[k]``."""
        A, S = pol.shape
        n_sum = d_cur.shape[0]
        per_action = counts.shape[0] > 1
        for part in prange(parts.shape[0] - 1):
            out = d_next[part]
            x = np.zeros((A, P))
            xf = x.reshape(A * P)
            d = np.empty(P)
            for b in range(parts[part], parts[part + 1]):
                s0 = b * P
                n = min(P, S - s0)
                for i in range(n):
                    d[i] = 0.0
                for k in range(n_sum):
                    dk = d_cur[k]
                    for i in range(n):
                        d[i] += dk[s0 + i]
                        dk[s0 + i] = 0.0
                for a in range(A):
                    pa = pol[a]
                    for i in range(n):
                        x[a, i] = d[i] * pa[s0 + i]
                if per_action:
                    for a in range(A):
                        ca = counts[a]
                        for i in range(n):
                            ca[s0 + i] += x[a, i]
                else:
                    c0 = counts[0]
                    for a in range(A):
                        for i in range(n):
                            c0[s0 + i] += x[a, i]
                if scatter:
                    for e in range(panel_entry[b], panel_entry[b + 1]):
                        out[succ[e]] += xf[row[e]] * prob[e]


    # a parallel and a serial build of each step: below PARALLEL_MIN_NNZ the thread start-up and barrier
    # (which can take milliseconds on a loaded machine) would cost more than the step itself
    _KERNELS = {
        par: (
            njit(parallel=par, cache=True, boundscheck=False, error_model="numpy")(_backward_step),
            njit(parallel=par, cache=True, boundscheck=False, error_model="numpy")(_forward_step),
        )
        for par in (True, False)
    }

PARALLEL_MIN_NNZ = 2**20
"""Layouts with fewer entries run the serial kernels (override with ``parallel=``)."""


# ------------------------------------------------------------------------------------------- drivers
def _args(lay: Layout) -> tuple:
    return lay.panel, lay.panel_entry, lay.succ, lay.prob, lay.row


def _parallel(lay: Layout, parallel: bool | None) -> bool:
    return lay.succ.shape[0] >= PARALLEL_MIN_NNZ if parallel is None else bool(parallel)


def backward(
    lay: Layout, R: np.ndarray, g: float, horizon: int, dtype=np.float32, parallel: bool | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Soft backward pass.

    The next-step value is gathered as float32 *centred* values ``V - c`` (``c``: the mean of the previous
    step's ``V``, so ``|V - c|`` is a spread, not the ``O(H |r|)`` size of ``V``), and the backup adds ``c``
    back (``sum_s' P(s'|s,a) = 1``, as :class:`FiniteMDP` validates to 1e-8). This halves the gathered bytes
    and keeps the rounding relative to the spread of ``V``.

    Args:
        R: ``(1, S)`` or ``(A, S)`` float64 reward (action-major, as :func:`planning.reward_as` returns).

    Returns:
        ``policy (H, A, S)`` in ``dtype`` and ``V0 (S,)`` float64.
    """
    A, S = lay.n_actions, lay.n_states
    R = np.ascontiguousarray(R, dtype=np.float64)
    rstride = 0 if R.shape[0] == 1 else 1
    pol = np.empty((horizon, A, S), dtype=dtype)
    v = np.empty(S)
    w_next, w = np.empty(0, dtype=np.float32), np.empty(S, dtype=np.float32)
    vsum = np.empty(lay.n_panels)
    c_next, c_out = 0.0, float(R.mean())
    step = _KERNELS[_parallel(lay, parallel)][0]
    for t in range(horizon - 1, -1, -1):
        step(*_args(lay), R, rstride, w_next, c_next, float(g), pol[t], v, w, c_out, vsum)
        c_next, c_out = c_out, float(vsum.sum()) / S
        w_next, w = w, (np.empty(S, dtype=np.float32) if w_next.shape[0] == 0 else w_next)
    return pol, v


def forward(
    lay: Layout, pol: np.ndarray, start: np.ndarray, per_action: bool, parallel: bool | None = None
) -> np.ndarray:
    """Visitation counts ``sum_{t<H} D[t] pi[t]``: ``(A, S)``, or ``(1, S)`` summed over actions.

    Args:
        pol: ``(H, A, S)`` policy (any float dtype; each ``pol[t]`` C-contiguous).
        start: ``(S,)`` float64 start distribution.
    """
    A, S = lay.n_actions, lay.n_states
    H = pol.shape[0]
    par = _parallel(lay, parallel)
    step = _KERNELS[par][1]
    parts = lay.parts(max(1, numba.get_num_threads()) if par else 1)
    n_parts = parts.shape[0] - 1
    d_cur = np.zeros((n_parts, S))
    d_next = np.zeros((n_parts, S))
    d_cur[0] = start
    counts = np.zeros((A if per_action else 1, S))
    for t in range(H):
        step(*_args(lay), parts, np.ascontiguousarray(pol[t]), d_cur, d_next, counts, t + 1 < H)
        d_cur, d_next = d_next, d_cur
    return counts
