"""Fast backend for large MDPs: fused numba kernels on panel-blocked, sorted float32 copies of the transitions.

Used by :func:`~irl_gym.tabular.planning.soft_policy`, :func:`~irl_gym.tabular.planning.forward_visitation`,
:func:`~irl_gym.tabular.maxent.maxent_gradient` and :func:`~irl_gym.tabular.maxent.maxent_irl` with
``backend="fast"`` (or ``"auto"`` on large MDPs). (:mod:`irl_gym.tabular._adjoint` is the backward-only
alternative for gradients: it gathers ``d + 1`` values per successor instead of one and is slower on large
random MDPs on this hardware, see its docstring.) It computes the same MCE recursions as the exact path, with
these differences:

* transition probabilities are stored as **float32** (relative rounding ``<= 6e-8`` per entry); ``Q``, ``V``,
  occupancies and counts are accumulated in float64;
* the next-step value is gathered as float32 ``V - c`` (``c`` its mean) and ``c`` added back, i.e. rows are
  taken to sum to exactly 1 (:class:`FiniteMDP` validates them to 1e-8);
* the forward pass carries ``D[t] pi[t]`` as float32 between its two kernels;
* ``exp`` / ``log`` are vectorisable polynomial versions (relative error ``~1e-15``; fused multiply-adds
  allowed, no other fast-math); ``exp(Q_a - V) < e**-80``
  is flushed to 0, and so are state-action masses ``< 1e-250`` in the counts and ``< 1e-37`` in the float32
  mass carried to the next step (this keeps subnormals, which cost a microcode assist each, out of the loops);
* the soft policy is stored in the requested dtype (float32 by default, as on the exact path).

Results are deterministic (every sum has a fixed order). Expected feature counts agree with the exact float64
path to ``~1e-7`` relative (measured 2e-8 to 1e-7 on random MDPs up to ``S = 1e6``; the tests check 1e-5).

Layout (:func:`layout`, built once per MDP and cached with it: ``~16 bytes`` per transition, 229 MB at
nnz = 15M). On a random MDP the successors of one step are spread over all ``S`` states with no locality, so a
row-ordered gather ``V[succ]`` is a random access into an ``8 S``-byte vector (8 MB at ``S = 1e6``, beyond a
2 MB L2): the cost is cache misses, not arithmetic. Both passes therefore work on *panels* of states whose
entries are sorted so that the big vector is swept in ascending order (the hardware prefetcher follows it)
and the random access lands in a panel-sized accumulator that stays in L2. Each entry is *packed* into 8 bytes
(float32 probability, ``uint32`` code = 17-bit accumulator row and the low 15 bits of the swept index, whose
high bits are stored once per block of entries that share them):

* backward copy: panels of ``P <= 2**16 // A`` source states; a panel's entries (all its actions), sorted by
  successor. :func:`_backward_step` gathers the centred float32 next value (4 MB at ``S = 1e6``) into the
  panel's ``A * P`` float64 accumulator (512 KB), adds the reward and writes ``V`` and the policy, in one pass;
* forward copy: panels of ``<= 2**17`` *successor* states; entries sorted by source state-action ``a * S + s``.
  :func:`_push_step` gathers ``D[t+1]`` panel by panel from ``x = D[t] pi[t]`` (float32, action-major; no
  scatter, so no atomics and no per-thread copies) and forms the next ``x`` and the counts from it.

Panels are equal in size and their number a multiple of the thread count (:func:`balanced_panel`).
Per step at ``S = 1e6, A = 5``, nnz = 15M, that is ~120 MB of entries plus ~80 ascending sweeps of the 4 MB value
vector backward, ~120 MB of entries plus 8 sweeps of the 20 MB ``x`` forward, and the 20 MB policy written and
read: ``scripts/bench_tabular.py`` measures ~2 s per MaxEnt iteration (``H = 50``) on both cores of the 2-core
benchmark machine, memory-bound (the unpacked 22-byte layout took ~2.5 s).
"""

from __future__ import annotations

import math
import types as types_module
import weakref
from dataclasses import dataclass, field

import numpy as np

try:  # numba is a declared dependency; the exact path works without it
    import numba
    from llvmlite import ir
    from numba import njit, prange, types
    from numba.extending import intrinsic

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

LOW_BITS = 15
"""Low bits of a successor (backward copy) or source state-action (forward copy) kept in an entry's ``uint32``
code; the high bits are shared by a *block* of consecutive entries (:class:`Layout`). The other
``32 - LOW_BITS = 17`` bits hold the entry's local accumulator row."""
LOCAL_MAX = 2 ** (32 - LOW_BITS)
"""Rows of a panel's accumulator (``A P`` backward, ``tpanel`` forward) an entry code can address: ``2**17``."""
_LOW_MASK = (1 << LOW_BITS) - 1


def panel_size(n_actions: int) -> int:
    """Largest states per backward panel: ``2**16 // A`` (accumulator ``8 A P`` = 512 KB, a quarter of a core's L2
    here; the 17-bit local row would allow twice that, measured ~5-10 % slower at ``S = 1e6``)."""
    return max(1, (LOCAL_MAX // 2) // int(n_actions))


@dataclass(frozen=True, eq=False)
class PackedCopy:
    """One panel-blocked, packed copy of the transitions (the backward or the forward one of a :class:`Layout`).

    Each entry is 8 bytes: a float32 probability and a ``uint32`` code ``(local << LOW_BITS) | (key & mask)``,
    where ``key`` is the gathered index (successor backward, source state-action ``a * S + s`` forward) and
    ``local`` the entry's accumulator row in its panel. Within a panel the entries are sorted by ``key``, and runs
    of entries with the same ``key >> LOW_BITS`` form *blocks*, whose base ``key`` is stored once.

    Attributes:
        panel: states per panel; panel ``b`` holds states ``[b panel, min((b+1) panel, S))`` (source states
            backward, successor states forward).
        panel_block: ``(n_panels + 1,)`` int64 offsets of each panel's blocks; ``block_entry`` ``(n_blocks + 1,)``
            int64 entry offsets of the blocks; ``block_base`` ``(n_blocks,)`` uint32 base key of each block.
        code: ``(nnz,)`` uint32 codes; ``prob``: ``(nnz,)`` float32 probabilities.
    """

    panel: int
    panel_block: np.ndarray
    block_entry: np.ndarray
    block_base: np.ndarray
    code: np.ndarray
    prob: np.ndarray

    @property
    def arrays(self) -> tuple:
        """The kernels' arguments: ``(panel, panel_block, block_entry, block_base, code, prob)``."""
        return self.panel, self.panel_block, self.block_entry, self.block_base, self.code, self.prob

    @property
    def n_panels(self) -> int:
        return self.panel_block.shape[0] - 1

    @property
    def nbytes(self) -> int:
        return sum(x.nbytes for x in self.arrays[1:])

    # decoded views (for inspection and the tests; the kernels read the packed arrays)
    @property
    def panel_entry(self) -> np.ndarray:
        """``(n_panels + 1,)`` entry offsets of the panels."""
        return self.block_entry[self.panel_block]

    @property
    def key(self) -> np.ndarray:
        """``(nnz,)`` int64 gathered index of each entry (ascending within a panel)."""
        base = np.repeat(self.block_base.astype(np.int64), np.diff(self.block_entry))
        return base + (self.code & np.uint32(_LOW_MASK)).astype(np.int64)

    @property
    def local(self) -> np.ndarray:
        """``(nnz,)`` accumulator row of each entry in its panel."""
        return self.code >> np.uint32(LOW_BITS)


@dataclass(frozen=True, eq=False)
class Layout:
    """The two packed copies of an MDP's transitions (see the module docstring).

    Attributes:
        back: the backward copy: panels of source states, all their actions; ``key`` the successor, ``local``
            the row ``a * P + (s - b P)``.
        fwd: the forward (transposed) copy: panels of successor states; ``key`` the source state-action
            ``a * S + s``, ``local`` the successor's offset in its panel.
    """

    n_states: int
    n_actions: int
    back: PackedCopy
    fwd: PackedCopy
    scratch: dict = field(default_factory=dict, repr=False)
    """Reusable buffers (see :func:`workspace`)."""

    @property
    def n_panels(self) -> int:
        return self.back.n_panels

    @property
    def nbytes(self) -> int:
        return self.back.nbytes + self.fwd.nbytes


def _pack(panel: int, n_states: int, state: np.ndarray, lead, key: np.ndarray, prob: np.ndarray) -> PackedCopy:
    """Pack entries into panels of ``panel`` states by their ``state``, sorted by ``(panel, key)`` (stable), with
    the accumulator row ``lead * panel + state % panel`` (:class:`PackedCopy`)."""
    panel_of = state // panel
    local = lead * panel + (state - panel_of * panel)
    n_panels = -(-n_states // panel)
    n_keys = int(key.max()) + 1 if key.size else 1
    order = np.argsort(panel_of * n_keys + key, kind="stable")
    key, panel_of = key[order], panel_of[order]
    code = (local[order].astype(np.uint32) << np.uint32(LOW_BITS)) | (key & _LOW_MASK).astype(np.uint32)
    prob32 = prob[order].astype(np.float32)
    hi = key >> LOW_BITS
    new_block = np.ones(key.shape[0], dtype=bool)
    new_block[1:] = (hi[1:] != hi[:-1]) | (panel_of[1:] != panel_of[:-1])
    starts = np.flatnonzero(new_block)
    block_entry = np.concatenate([starts, [key.shape[0]]]).astype(np.int64)
    block_base = (hi[starts] << LOW_BITS).astype(np.uint32)
    panel_block = np.searchsorted(panel_of[starts], np.arange(n_panels + 1)).astype(np.int64)
    return PackedCopy(int(panel), panel_block, block_entry, block_base, code, prob32)


TPANEL = LOCAL_MAX
"""Successor states per forward panel: ``2**17`` (float64 accumulator: 1 MB)."""


def balanced_panel(n_states: int, largest: int) -> int:
    """A panel size ``<= largest`` that splits ``n_states`` into equal panels, their number a multiple of numba's
    thread count (the parallel loops hand each thread a contiguous run of panels: a short last panel or an odd
    count would leave a thread idle at each step's barrier). Sizes do not change any result: a row's sum runs
    in the same order whatever the panel holding it."""
    S = max(int(n_states), 1)
    n = -(-S // largest)
    threads = numba.config.NUMBA_NUM_THREADS if HAVE_NUMBA else 1
    if n > 1 or S >= largest // 2:
        n = -(-n // threads) * threads
    return -(-S // n)


def build_layout(transitions, n_actions: int, panel: int | None = None, tpanel: int | None = None) -> Layout:
    """The :class:`Layout` of an action-major ``(A*S, S)`` CSR (vectorised numpy; a few seconds at nnz = 15M).

    ``panel`` / ``tpanel`` override :func:`panel_size` / :data:`TPANEL` (the tests use small panels).
    """
    T = transitions
    A, S = int(n_actions), T.shape[1]
    if A * S >= 2**32:
        raise ValueError(f"the fast backend indexes state-actions in 32 bits: S * A must be < 2**32, got {S} * {A}")
    P = balanced_panel(S, panel_size(A)) if panel is None else int(panel)
    if not 1 <= P * A <= LOCAL_MAX:
        raise ValueError(f"panel * n_actions must lie in [1, {LOCAL_MAX}], got {P} * {A}")
    P2 = balanced_panel(S, TPANEL) if tpanel is None else int(tpanel)
    if not 1 <= P2 <= LOCAL_MAX:
        raise ValueError(f"tpanel must lie in [1, {LOCAL_MAX}], got {P2}")
    lens = np.diff(T.indptr)
    r = np.repeat(np.arange(A * S, dtype=np.int64), lens)  # CSR row a*S + s of each entry
    a, s = np.divmod(r, S)
    del r
    col = T.indices.astype(np.int64)
    back = _pack(P, S, s, a, col, T.data)  # panels of P source states (all actions), entries by successor
    fwd = _pack(P2, S, col, 0, a * S + s, T.data)  # panels of P2 successors, entries by source a*S + s
    return Layout(S, A, back, fwd)


_LAYOUTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def layout(mdp) -> Layout:
    """The cached :class:`Layout` of ``mdp`` (built on first use; freed with the MDP, or by :func:`release`)."""
    lay = _LAYOUTS.get(mdp)
    if lay is None:
        lay = build_layout(mdp.transitions, mdp.n_actions)
        _LAYOUTS[mdp] = lay
    return lay


def release(mdp) -> None:
    """Drop ``mdp``'s cached layout and its workspace buffers."""
    _LAYOUTS.pop(mdp, None)


def workspace(lay: Layout, shape: tuple, dtype) -> np.ndarray:
    """A buffer kept with the layout and handed out again on the next call with the same shape and dtype.

    Fresh large arrays are paid for in page faults on first touch (about 2 s per GB on the benchmark VM, more
    than the passes themselves), so the MaxEnt loops reuse one policy buffer across iterations. The caller
    must be done with the previous contents.
    """
    key = (tuple(shape), np.dtype(dtype).str)
    buf = lay.scratch.get(key)
    if buf is None:
        lay.scratch.clear()  # one buffer at a time: a new horizon or dtype replaces the old one
        buf = lay.scratch[key] = np.empty(shape, dtype=dtype)
    return buf


# ------------------------------------------------------------------------------------------- kernels
def jit_variant(fn, parallel: bool, **options):
    """``njit(parallel=parallel, **options)(fn)``, with the parallel build cached apart from the serial one.

    numba's on-disk cache (``cache=True``) names its entries by the function's qualified name and line and
    keys them by signature, not by ``parallel``: a serial and a parallel build of one function share an
    entry, so whichever was compiled first is loaded for both, and the "parallel" kernels ran on one thread.
    The parallel build is therefore made from a copy of ``fn`` named ``<qualname>__parallel``.
    """
    if parallel:
        copy = types_module.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
        copy.__qualname__ = fn.__qualname__ + "__parallel"
        copy.__doc__, copy.__module__ = fn.__doc__, fn.__module__
        fn = copy
    return njit(parallel=parallel, **options)(fn)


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

    _LB = np.uint32(LOW_BITS)
    _LOW_MASK_U = np.uint32(_LOW_MASK)
    _LOG2E = 1.4426950408889634
    _LN2HI = 6.93147180369123816490e-01
    _LN2LO = 1.90821492927058770002e-10
    _SQRT2 = 1.4142135623730951
    _LN2 = 0.6931471805599453

    @njit(inline="always", fastmath={"contract"})
    def exp_neg(x):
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

    @njit(inline="always", fastmath={"contract"})
    def log_pos(z):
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
            out_x[i] = exp_neg(x[i])
        for i in range(z.shape[0]):
            out_z[i] = log_pos(z[i])

    def _backward_step(P, panel_block, block_entry, block_base, code, prob, R, rstride, w, c, g, pol, vout, wout,
                       c_out, vsum):
        """One soft backup. ``Q = R + g * (T w + c)`` with ``w`` the next value minus its centre ``c`` in float32
        (``w`` empty: ``Q = R``); ``vout = logsumexp_a Q`` (float64), ``pol[a] = exp(Q[a] - vout)``,
        ``wout = vout - c_out`` (float32) and ``vsum[b]`` the sum of ``vout`` over panel ``b``."""
        A, S = pol.shape
        has_next = w.shape[0] > 0
        gc = g * c if has_next else 0.0
        for b in prange(panel_block.shape[0] - 1):
            s0 = b * P
            n = min(P, S - s0)
            q = np.zeros((A, P))
            qf = q.reshape(A * P)
            m = np.empty(P)
            z = np.zeros(P)
            if has_next:
                for k in range(panel_block[b], panel_block[b + 1]):
                    # unsigned: no wraparound test per load; no slicing: a view's refcount is shared by the threads
                    base = np.uint64(block_base[k])
                    for e in range(block_entry[k], block_entry[k + 1]):
                        ce = code[e]
                        qf[ce >> _LB] += prob[e] * w[base + (ce & _LOW_MASK_U)]
            for i in range(n):
                m[i] = -np.inf
            for a in range(A):
                ra = R[a * rstride]
                for i in range(n):
                    x = ra[s0 + i] + (g * q[a, i] + gc)
                    q[a, i] = x
                    mi = m[i]
                    m[i] = x if x > mi else mi
            for a in range(A):
                for i in range(n):
                    x = q[a, i] - m[i]
                    # flush exp(x) < e**-80 (~2e-35) to 0: relative to z >= 1 it is below any rounding, and it
                    # keeps float32 policies out of subnormals (which take a slow microcode path)
                    e = exp_neg(x) if x > -80.0 else 0.0
                    q[a, i] = e
                    z[i] += e
            for i in range(n):
                v = m[i] + log_pos(z[i])
                m[i] = v
                vout[s0 + i] = v
                wout[s0 + i] = v - c_out
                z[i] = 1.0 / z[i]
            acc0, acc1, acc2, acc3 = 0.0, 0.0, 0.0, 0.0  # the sum apart, in 4 chains: keeps the loop above SIMD
            for i in range(0, n - 3, 4):
                acc0 += m[i]
                acc1 += m[i + 1]
                acc2 += m[i + 2]
                acc3 += m[i + 3]
            for i in range(n - n % 4, n):
                acc0 += m[i]
            vsum[b] = (acc0 + acc1) + (acc2 + acc3)
            for a in range(A):
                pa = pol[a]
                for i in range(n):
                    pa[s0 + i] = q[a, i] * z[i]

    def _mix_step(pol, d, x, counts):
        """``x[a*S + s] = D[t, s] pi[t, s, a]`` (float32, action-major, 0 below 1e-37) and ``counts +=`` it (float64,
        0 below 1e-250; ``counts`` ``(A, S)``, or one row: summed over actions, in action order). Only for
        ``t = 0``: later steps are fused into :func:`_push_step`."""
        A, S = pol.shape
        n_chunks = (S + 4095) // 4096
        for c in prange(n_chunks):
            s0 = c * 4096
            _mix_rows(pol, d, s0, min(4096, S - s0), s0, x, counts)

    @njit(inline="always", fastmath={"contract"})
    def _mix_rows(pol, d, s0, n, d0, x, counts):
        """:func:`_mix_step` for states ``s0 .. s0+n-1`` with ``D`` at ``d[d0 + i]``; action-outer loops, so that
        the state loops vectorise."""
        A, S = pol.shape
        per_action = counts.shape[0] > 1
        tot = np.zeros(1 if per_action else n)
        for a in range(A):
            pa = pol[a]
            xo = a * S + s0
            for i in range(n):
                xa = d[d0 + i] * pa[s0 + i]
                xa = xa if xa > 1e-250 else 0.0  # no subnormals (slow) downstream
                x[xo + i] = xa if xa > 1e-37 else 0.0  # float32: stay above its subnormals
                if per_action:
                    counts[a, s0 + i] += xa
                else:
                    tot[i] += xa
        if not per_action:
            for i in range(n):
                counts[0, s0 + i] += tot[i]

    def _push_step(P2, tpanel_block, tblock_entry, tblock_base, tcode, tprob, x, pol_next, x_next, counts):
        """``D[t+1, s'] = sum_{s, a} x[a*S + s] P(s'|s, a)``, one successor panel per task (a gather: no races),
        then, while the panel is in cache, :func:`_mix_step` for ``t+1``: ``x_next`` and ``counts``."""
        S = pol_next.shape[1]
        for b in prange(tpanel_block.shape[0] - 1):
            s0 = b * P2
            n = min(P2, S - s0)
            acc = np.zeros(P2)
            for k in range(tpanel_block[b], tpanel_block[b + 1]):
                base = np.uint64(tblock_base[k])
                for e in range(tblock_entry[k], tblock_entry[k + 1]):
                    ce = tcode[e]
                    acc[ce >> _LB] += x[base + (ce & _LOW_MASK_U)] * tprob[e]
            _mix_rows(pol_next, acc, s0, n, 0, x_next, counts)

    # fused multiply-add only (no reassociation, no finite-math assumptions): results stay deterministic
    _FM = {"contract"}
    # a parallel and a serial build of each step: below PARALLEL_MIN_NNZ the thread start-up and barrier
    # (which can take milliseconds on a loaded machine) would cost more than the step itself
    _KERNELS = {
        par: tuple(
            jit_variant(f, par, cache=True, boundscheck=False, error_model="numpy", fastmath=_FM)
            for f in (_backward_step, _mix_step, _push_step)
        )
        for par in (True, False)
    }

PARALLEL_MIN_NNZ = 2**20
"""Layouts with fewer entries run the serial kernels (override with ``parallel=``)."""


# ------------------------------------------------------------------------------------------- drivers
def _parallel(lay: Layout, parallel: bool | None) -> bool:
    return lay.back.code.shape[0] >= PARALLEL_MIN_NNZ if parallel is None else bool(parallel)


def backward(
    lay: Layout, R: np.ndarray, g: float, horizon: int, dtype=np.float32, parallel: bool | None = None,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Soft backward pass.

    The next-step value is gathered as float32 *centred* values ``V - c`` (``c``: the mean of the previous
    step's ``V``, so ``|V - c|`` is a spread, not the ``O(H |r|)`` size of ``V``), and the backup adds ``c``
    back (``sum_s' P(s'|s,a) = 1``, as :class:`FiniteMDP` validates to 1e-8). This halves the gathered bytes
    and keeps the rounding relative to the spread of ``V``.

    Args:
        R: ``(1, S)`` or ``(A, S)`` float64 reward (action-major, as :func:`planning.reward_as` returns).
        out: a C-contiguous ``(H, A, S)`` buffer for the policy (e.g. from :func:`workspace`); its dtype wins.

    Returns:
        ``policy (H, A, S)`` in ``dtype`` and ``V0 (S,)`` float64.
    """
    A, S = lay.n_actions, lay.n_states
    R = np.ascontiguousarray(R, dtype=np.float64)
    rstride = 0 if R.shape[0] == 1 else 1
    pol = np.empty((horizon, A, S), dtype=dtype) if out is None else out
    if pol.shape != (horizon, A, S) or not pol.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous {(horizon, A, S)} array")
    v = np.empty(S)
    w_next, w = np.empty(0, dtype=np.float32), np.empty(S, dtype=np.float32)
    vsum = np.empty(lay.n_panels)
    c_next, c_out = 0.0, float(R.mean())
    step = _KERNELS[_parallel(lay, parallel)][0]
    for t in range(horizon - 1, -1, -1):
        step(*lay.back.arrays, R, rstride, w_next, c_next, float(g), pol[t], v, w, c_out, vsum)
        c_next, c_out = c_out, float(vsum.sum()) / S
        w_next, w = w, (np.empty(S, dtype=np.float32) if w_next.shape[0] == 0 else w_next)
    return pol, v


def forward(
    lay: Layout, pol: np.ndarray, start: np.ndarray, per_action: bool, parallel: bool | None = None
) -> np.ndarray:
    """Visitation counts ``sum_{t<H} D[t] pi[t]``: ``(A, S)``, or ``(1, S)`` summed over actions.

    Each step gathers ``D[t+1]`` panel by panel from ``x = D[t] pi[t]`` (float32, state-major) along the
    transposed copy, whose entries within a panel run in ascending ``x`` order, and forms the next ``x``
    from it in the same task (``D`` itself is never stored).

    Args:
        pol: ``(H, A, S)`` policy (any float dtype; each ``pol[t]`` C-contiguous).
        start: ``(S,)`` float64 start distribution.
    """
    A, S = lay.n_actions, lay.n_states
    H = pol.shape[0]
    _, mix, push = _KERNELS[_parallel(lay, parallel)]
    x, x_next = np.empty(S * A, dtype=np.float32), np.empty(S * A, dtype=np.float32)
    counts = np.zeros((A if per_action else 1, S))
    mix(np.ascontiguousarray(pol[0]), np.asarray(start, dtype=np.float64), x, counts)
    for t in range(H - 1):
        push(*lay.fwd.arrays, x, np.ascontiguousarray(pol[t + 1]), x_next, counts)
        x, x_next = x_next, x
    return counts
