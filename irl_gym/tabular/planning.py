"""Planning on a :class:`FiniteMDP`: soft (MCE / MaxEnt) and hard value iteration, occupancy measures.

Sign conventions: :func:`soft_value_iteration` takes a **reward** (maximised), as imitation does;
:func:`hard_value_iteration` and :func:`loss_augmented_plan` take a **cost** (minimised), as MMP does.

Shapes (``H`` horizon, ``S`` states, ``A`` actions), all float64 unless stated:

* reward / cost: ``(S,)`` per state or ``(S, A)`` per state-action, the same at every step;
* ``V (H, S)``, ``Q (H, S, A)``, soft policy ``(H, S, A)`` (rows sum to 1), greedy policy ``(H, S)`` int;
* occupancy ``D (H+1, S)``: ``D[t, s] = P(s_t = s)``, so each row sums to 1 and ``D`` to ``H+1``;
  ``D_cum (S,) = sum_t discount**t * D[t]``.

The recursions are imitation 1.0.1's (``mce_partition_fh``, ``mce_occupancy_measures``):
``Q[H-1] = R``, ``Q[t] = R + discount * T V[t+1]``, ``V[t] = logsumexp_a Q[t]``, ``pi = exp(Q - V)``;
``D[0] = initial_dist``, ``D[t+1] = sum_{s,a} D[t, s] pi[t, s, a] T[s, a, :]``.

**Engines and backends.** :func:`soft_value_iteration` and :func:`occupancy` are always exact float64; their
``engine`` is ``"numba"`` (one serial compiled call on cached copies of the transitions,
:mod:`irl_gym.tabular._serial`; the default ``"auto"`` picks it when numba is importable and the backup is
causal) or ``"scipy"`` (per-step sparse products: the reference and the fallback; the two agree to ~1e-13).
The hard planners use scipy. :func:`soft_policy`, :func:`forward_visitation` and :func:`soft_visitation` (and so
:func:`irl_gym.tabular.maxent_gradient` / :func:`~irl_gym.tabular.maxent_irl`) take ``backend``:
``"exact"`` (that path), ``"fast"`` (fused numba kernels, :mod:`irl_gym.tabular._fast`: float32 transition
probabilities, float64 accumulation; expected counts agree to ~1e-7 relative) or ``"auto"`` (the default:
``"fast"`` when ``mdp.nnz >= FAST_MIN_NNZ``, numba is importable and the backup is causal; else ``"exact"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from irl_gym.tabular import _fast, _serial
from irl_gym.tabular.mdp import FiniteMDP

FAST_MIN_NNZ = 2**20
"""``backend="auto"`` uses the fast kernels from this many stored transitions on (``S ~ 7e4`` at ``A = 5``,
3 successors per state-action); smaller MDPs keep the exact path, whose results tests compare at 1e-8."""


# ------------------------------------------------------------------------------------------ helpers
# Internally every per-step array is (A, S) (action-major, like the stored transitions), so reductions
# over actions run along contiguous rows; the public arrays are (..., S, A) views or copies of them.
def reward_as(mdp: FiniteMDP, reward: np.ndarray, name: str = "reward") -> np.ndarray:
    """Validate a ``(S,)`` or ``(S, A)`` reward/cost; returns it as ``(1, S)`` or contiguous ``(A, S)``."""
    r = np.asarray(reward, dtype=np.float64)
    S, A = mdp.n_states, mdp.n_actions
    if r.shape == (S,):
        r = r[None, :]
    elif r.shape == (S, A):
        r = np.ascontiguousarray(r.T)
    else:
        raise ValueError(f"{name} must have shape (S,) = ({S},) or (S, A) = ({S}, {A}), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"{name} must be finite")
    return r


def _discount(mdp: FiniteMDP, discount: float | None) -> float:
    g = mdp.discount if discount is None else float(discount)
    if not 0.0 < g <= 1.0:
        raise ValueError(f"discount must lie in (0, 1], got {discount!r}")
    return g


def start_distribution(mdp: FiniteMDP, start_dist: np.ndarray | None) -> np.ndarray:
    """``(S,)`` start distribution: ``start_dist`` checked to be one, or the MDP's initial distribution."""
    if start_dist is None:
        return mdp.initial_dist
    p0 = np.asarray(start_dist, dtype=np.float64)
    if p0.shape != (mdp.n_states,) or p0.min() < 0 or abs(p0.sum() - 1.0) > 1e-8:
        raise ValueError(f"start_dist must be a ({mdp.n_states},) probability vector")
    return p0


def use_fast(mdp: FiniteMDP, backend: str, causal: bool = True) -> bool:
    """Resolve ``backend`` (``"auto"``, ``"exact"`` or ``"fast"``) for ``mdp``; see the module docstring."""
    if backend == "exact":
        return False
    if backend == "fast":
        if not causal:
            raise ValueError('backend="fast" implements the causal (MCE) backup only; use backend="exact"')
        if not _fast.HAVE_NUMBA:
            raise ValueError('backend="fast" needs numba (pip install numba)')
        return True
    if backend == "auto":
        return causal and _fast.HAVE_NUMBA and mdp.nnz >= FAST_MIN_NNZ
    raise ValueError(f'backend must be "auto", "exact" or "fast", got {backend!r}')


def use_numba(engine: str, causal: bool = True) -> bool:
    """Resolve ``engine`` (``"auto"``, ``"numba"`` or ``"scipy"``) of the full-array functions."""
    if engine == "scipy":
        return False
    if engine == "numba":
        if not causal:
            raise ValueError('engine="numba" implements the causal (MCE) backup only; use engine="scipy"')
        if not _fast.HAVE_NUMBA:
            raise ValueError('engine="numba" needs numba (pip install numba)')
        return True
    if engine == "auto":
        return causal and _fast.HAVE_NUMBA
    raise ValueError(f'engine must be "auto", "numba" or "scipy", got {engine!r}')


def expected_next_value(mdp: FiniteMDP, next_value: np.ndarray, causal: bool = True) -> np.ndarray:
    """``(A, S)`` backup of a next-step value ``(S,)`` (note: action-major).

    ``causal=True`` (MCE): ``sum_s' P(s'|s,a) V(s')``. ``causal=False`` (MaxEnt, Ziebart 2008):
    ``log sum_s' P(s'|s,a) exp V(s')``, the trajectory-level partition over stochastic successors,
    stabilised by the row-wise max. The two agree on deterministic MDPs.
    """
    T = mdp.transitions
    shape = (mdp.n_actions, mdp.n_states)
    if causal:
        return (T @ next_value).reshape(shape)
    starts = T.indptr[:-1]
    succ_v = next_value[T.indices]
    row_max = np.maximum.reduceat(succ_v, starts)
    mass = np.add.reduceat(T.data * np.exp(succ_v - np.repeat(row_max, np.diff(T.indptr))), starts)
    return (row_max + np.log(mass)).reshape(shape)


def _q_step(mdp: FiniteMDP, R: np.ndarray, next_value: np.ndarray | None, g: float, causal: bool) -> np.ndarray:
    """``(A, S)`` ``Q_t = R + g * backup(V_{t+1})`` (``Q_{H-1} = R``), in a fresh array."""
    if next_value is None:
        return np.broadcast_to(R, (mdp.n_actions, mdp.n_states)).copy()
    q = expected_next_value(mdp, next_value, causal)
    if g != 1.0:
        q *= g
    q += R
    return q


def _logsumexp_actions(q: np.ndarray, policy_out: np.ndarray | None = None) -> np.ndarray:
    """``V = logsumexp_a q`` for ``q (A, S)``, stable by the max; overwrites ``q``.

    Writes ``exp(q - V)`` into ``policy_out`` (``(A, S)``, any float dtype) if given.
    """
    m = q.max(axis=0)
    q -= m
    np.exp(q, out=q)
    z = q.sum(axis=0)
    if policy_out is not None:
        if policy_out.dtype == q.dtype:
            np.divide(q, z, out=policy_out)
        else:  # divide in float64, then one casting copy (a mixed-dtype ufunc loop is slower)
            q /= z
            policy_out[...] = q
    v = np.log(z)
    v += m
    return v


# -------------------------------------------------------------------------------------- soft planning
def soft_value_iteration(
    mdp: FiniteMDP, reward: np.ndarray, *, discount: float | None = None, causal: bool = True,
    engine: str = "auto",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Finite-horizon soft value iteration (reward maximised).

    Args:
        mdp: the MDP (its ``horizon`` and, by default, its ``discount``).
        reward: ``(S,)`` or ``(S, A)`` reward per step.
        discount: overrides ``mdp.discount``.
        causal: MCE backup (``True``, imitation's ``mce_partition_fh``) or MaxEnt log-expectation backup.
        engine: ``"auto"`` (default: ``"numba"`` when numba is importable and ``causal``), ``"numba"`` (one
            serial compiled float64 call, :mod:`irl_gym.tabular._serial`; agrees with ``"scipy"`` to ~1e-13)
            or ``"scipy"`` (per-step sparse products, the reference).

    Returns:
        ``V (H, S)``, ``Q (H, S, A)``, ``policy (H, S, A)``, float64 (``Q`` and ``policy`` are views of
        action-major ``(H, A, S)`` buffers). Memory is ``~16 H S A`` bytes: for large ``S`` use
        :func:`soft_policy` (float32 policy only).
    """
    R = reward_as(mdp, reward)
    g = _discount(mdp, discount)
    H, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    if use_numba(engine, causal):
        V, Q, policy = _serial.soft_value_iteration(mdp, R, g)
        return V, Q.transpose(0, 2, 1), policy.transpose(0, 2, 1)
    V = np.empty((H, S))
    Q = np.empty((H, A, S))
    policy = np.empty((H, A, S))
    for t in range(H - 1, -1, -1):
        q = _q_step(mdp, R, V[t + 1] if t < H - 1 else None, g, causal)
        Q[t] = q
        V[t] = _logsumexp_actions(q, policy[t])
    return V, Q.transpose(0, 2, 1), policy.transpose(0, 2, 1)


def soft_policy(
    mdp: FiniteMDP,
    reward: np.ndarray,
    *,
    discount: float | None = None,
    causal: bool = True,
    dtype: type = np.float32,
    backend: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """The soft-optimal policy alone, stored in ``dtype`` (memory-lean form of :func:`soft_value_iteration`).

    Only one step of ``Q`` lives at a time, in float64; the policy is kept in ``dtype``
    (float32: ``4 H S A`` bytes, 1 GB at ``S = 1e6, A = 5, H = 50``). ``backend``: see the module docstring
    (``"fast"`` builds and caches a 10-bytes-per-entry copy of the transitions on first use).

    Returns:
        ``policy (H, S, A)`` in ``dtype`` (a view of an action-major ``(H, A, S)`` buffer) and
        ``V0 (S,)`` float64, the soft value at ``t = 0``.
    """
    R = reward_as(mdp, reward)
    g = _discount(mdp, discount)
    H, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    if use_fast(mdp, backend, causal):
        buf, v0 = _fast.backward(_fast.layout(mdp), R, g, H, dtype)
        return buf.transpose(0, 2, 1), v0
    buf = np.empty((H, A, S), dtype=dtype)
    v = None
    for t in range(H - 1, -1, -1):
        v = _logsumexp_actions(_q_step(mdp, R, v, g, causal), buf[t])
    return buf.transpose(0, 2, 1), v


# -------------------------------------------------------------------------------------- hard planning
def hard_value_iteration(
    mdp: FiniteMDP, cost: np.ndarray, *, discount: float | None = None, tie_tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Finite-horizon value iteration minimising a cost.

    ``Q[H-1] = C``, ``Q[t] = C + discount * T V[t+1]``, ``V[t] = min_a Q[t]``.

    Args:
        cost: ``(S,)`` or ``(S, A)`` cost per step.
        tie_tol: actions within ``tie_tol * (1 + |V|)`` of the minimum count as tied; the lowest index wins,
            so costs that differ only by a positive scale (or float rounding) give the same greedy policy.

    Returns:
        ``V (H, S)``, ``Q (H, S, A)`` float64 and the greedy ``policy (H, S)`` int64.
    """
    C = reward_as(mdp, cost, "cost")
    g = _discount(mdp, discount)
    H, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    V = np.empty((H, S))
    Q = np.empty((H, S, A))
    policy = np.empty((H, S), dtype=np.int64)
    for t in range(H - 1, -1, -1):
        q = _q_step(mdp, C, V[t + 1] if t < H - 1 else None, g, True)
        Q[t] = q.T
        V[t] = q.min(axis=0)
        policy[t] = np.argmax(q <= V[t] + tie_tol * (1.0 + np.abs(V[t])), axis=0)
    return V, Q, policy


@dataclass(frozen=True)
class Plan:
    """Result of :func:`loss_augmented_plan`.

    Attributes:
        value: ``min_xi E[sum_t cost - loss]`` from the start distribution (scalar).
        policy: greedy ``(H, S)`` int64 policy.
        visitation: ``(S, A)`` expected state-action counts over ``t < H`` under ``policy``.
        occupancy: ``(H+1, S)`` state occupancy under ``policy``.
    """

    value: float
    policy: np.ndarray
    visitation: np.ndarray
    occupancy: np.ndarray


def loss_augmented_plan(
    mdp: FiniteMDP, cost: np.ndarray, loss: np.ndarray, *, start_dist: np.ndarray | None = None
) -> Plan:
    """MMP's inner problem ``xi* = argmin_xi [w^T phi(xi) - l(xi, xi_D)]`` (lecture eq. 13.8).

    Args:
        cost: ``(S,)`` or ``(S, A)`` cost per step, e.g. ``features @ w``.
        loss: ``(S,)`` or ``(S, A)`` margin per step (see :func:`irl_gym.tabular.mmp.hamming_loss`),
            subtracted from the cost, so paths unlike the demonstration look cheaper.
        start_dist: ``(S,)`` start distribution (default ``mdp.initial_dist``).
    """
    C = reward_as(mdp, cost, "cost") - reward_as(mdp, loss, "loss")  # (A, S) or (1, S)
    V, _, policy = hard_value_iteration(mdp, np.broadcast_to(C, (mdp.n_actions, mdp.n_states)).T)
    p0 = start_distribution(mdp, start_dist)
    D, _ = occupancy(mdp, policy, start_dist=p0)
    return Plan(float(p0 @ V[0]), policy, state_action_visitation(D, policy, mdp.n_actions), D)


# ------------------------------------------------------------------------------------------ occupancy
def _policy_as(policy: np.ndarray, t: int, A: int) -> np.ndarray:
    """``(A, S)`` action probabilities at step ``t`` (a view for soft_policy's buffers)."""
    if policy.ndim == 3:
        return policy[t].T
    S = policy.shape[1]
    onehot = np.zeros((A, S))
    onehot[policy[t], np.arange(S)] = 1.0
    return onehot


def _check_policy(mdp: FiniteMDP, policy: np.ndarray) -> np.ndarray:
    pi = np.asarray(policy)
    H, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    if pi.shape == (H, S) and np.issubdtype(pi.dtype, np.integer):
        if pi.min() < 0 or pi.max() >= A:
            raise ValueError(f"policy: actions must lie in [0, {A})")
        return pi
    if pi.shape != (H, S, A):
        raise ValueError(f"policy must be (H, S, A) = {(H, S, A)} probabilities or (H, S) int actions, got {pi.shape}")
    return pi


def occupancy(
    mdp: FiniteMDP,
    policy: np.ndarray,
    *,
    start_dist: np.ndarray | None = None,
    discount: float | None = None,
    engine: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """State occupancy of a policy (imitation's ``mce_occupancy_measures`` with ``pi`` given).

    Args:
        policy: ``(H, S, A)`` action probabilities, or ``(H, S)`` int actions.
        start_dist: ``(S,)`` (default ``mdp.initial_dist``).
        discount: weight ``discount**t`` in ``D_cum`` (default ``mdp.discount``).
        engine: ``"auto"``, ``"numba"`` or ``"scipy"``, as in :func:`soft_value_iteration` (the numba kernel
            reads a float64 policy in place when it is a view of an action-major buffer, as
            :func:`soft_value_iteration` returns; other float policies are copied to that layout once).

    Returns:
        ``D (H+1, S)`` (each row sums to 1) and ``D_cum (S,) = sum_{t<=H} discount**t D[t]``.
    """
    pi = _check_policy(mdp, policy)
    g = _discount(mdp, discount)
    H, A = mdp.horizon, mdp.n_actions
    if use_numba(engine):
        pol = pi.transpose(0, 2, 1) if pi.ndim == 3 else pi
        pol = np.ascontiguousarray(pol, dtype=np.float64 if pi.ndim == 3 else np.int64)
        D = _serial.occupancy(mdp, pol, start_distribution(mdp, start_dist))
        D_cum = np.polynomial.polynomial.polyval(g, D) if g != 1.0 else D.sum(axis=0)
        return D, D_cum
    Tt = mdp.transitions.T  # a free CSC view: the product scatters each (s, a) mass onto its successors
    D = np.empty((H + 1, mdp.n_states))
    D[0] = start_distribution(mdp, start_dist)
    for t in range(H):
        D[t + 1] = Tt @ (D[t][None, :] * _policy_as(pi, t, A)).ravel()
    D_cum = np.polynomial.polynomial.polyval(g, D) if g != 1.0 else D.sum(axis=0)
    return D, D_cum


def state_action_visitation(D: np.ndarray, policy: np.ndarray, n_actions: int) -> np.ndarray:
    """``(S, A)`` expected counts ``sum_{t<H} D[t, s] pi[t, s, a]`` from an occupancy ``D (H+1, S)``."""
    out = np.zeros((n_actions, D.shape[1]))
    for t in range(D.shape[0] - 1):
        out += D[t][None, :] * _policy_as(policy, t, n_actions)
    return out.T


def forward_visitation(
    mdp: FiniteMDP, policy: np.ndarray, start_dist: np.ndarray | None = None, *, backend: str = "auto"
) -> np.ndarray:
    """``(S, A)`` expected counts ``sum_{t<H} D[t, s] pi[t, s, a]``, keeping one occupancy row at a time.

    Args:
        policy: ``(H, S, A)`` probabilities in any float dtype (float32 from :func:`soft_policy` is fine);
            ``(H, S)`` int policies always take the exact path.
        backend: see the module docstring.
    """
    d = start_distribution(mdp, start_dist)
    if np.ndim(policy) == 3 and use_fast(mdp, backend):
        pi = _check_policy(mdp, policy)
        return _fast.forward(_fast.layout(mdp), pi.transpose(0, 2, 1), d, per_action=True).T
    Tt = mdp.transitions.T
    A, S = mdp.n_actions, mdp.n_states
    counts = np.zeros((A, S))
    x = np.empty((A, S))
    for t in range(mdp.horizon):
        np.multiply(d[None, :], _policy_as(policy, t, A), out=x)
        counts += x
        if t + 1 < mdp.horizon:
            d = Tt @ x.ravel()
    return counts.T


def soft_visitation(
    mdp: FiniteMDP,
    reward: np.ndarray,
    *,
    start_dist: np.ndarray | None = None,
    causal: bool = True,
    dtype: type = np.float32,
    backend: str = "auto",
) -> np.ndarray:
    """``(S, A)`` expected state-action counts over ``t < H`` under the soft-optimal policy for ``reward``.

    One backward pass (:func:`soft_policy`, policy kept in ``dtype``) and one forward pass
    (:func:`forward_visitation`): peak memory ``~4 H S A + 40 S A`` bytes with float32.
    """
    policy, _ = soft_policy(mdp, reward, causal=causal, dtype=dtype, backend=backend)
    return forward_visitation(mdp, policy, start_dist, backend=backend)


# ------------------------------------------------------------------------------------------- rollouts
def greedy_path(mdp: FiniteMDP, policy: np.ndarray, start: int) -> tuple[np.ndarray, np.ndarray]:
    """Follow an ``(H, S)`` int policy from ``start`` on a deterministic MDP.

    Returns:
        ``(states (H+1,), actions (H,))`` int64.

    Raises:
        ValueError: if a visited state-action pair has more than one successor.
    """
    pi = _check_policy(mdp, policy)
    if pi.ndim != 2:
        raise ValueError("greedy_path needs an (H, S) int policy; use sample_paths for stochastic policies")
    T = mdp.transitions
    states = np.empty(mdp.horizon + 1, dtype=np.int64)
    actions = np.empty(mdp.horizon, dtype=np.int64)
    states[0] = int(start)
    for t in range(mdp.horizon):
        a = int(pi[t, states[t]])
        row = a * mdp.n_states + states[t]
        lo, hi = T.indptr[row], T.indptr[row + 1]
        if hi - lo != 1:
            raise ValueError(f"greedy_path: (s={states[t]}, a={a}) is stochastic; use sample_paths")
        actions[t], states[t + 1] = a, T.indices[lo]
    return states, actions


def sample_paths(
    mdp: FiniteMDP, policy: np.ndarray, n: int, rng: np.random.Generator, *, start_dist: np.ndarray | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Sample ``n`` paths ``(states (H+1,), actions (H,))`` from an ``(H, S, A)`` or ``(H, S)`` policy."""
    pi = _check_policy(mdp, policy)
    T = mdp.transitions
    H, S, A = mdp.horizon, mdp.n_states, mdp.n_actions
    s = rng.choice(S, size=n, p=start_distribution(mdp, start_dist))
    states = np.empty((n, H + 1), dtype=np.int64)
    actions = np.empty((n, H), dtype=np.int64)
    states[:, 0] = s
    for t in range(H):
        if pi.ndim == 2:
            a = pi[t, s]
        else:
            cdf = np.cumsum(pi[t, s], axis=1)
            a = np.minimum((rng.random((n, 1)) * cdf[:, -1:] > cdf).sum(axis=1), A - 1)
        rows = a * S + s
        lo, cnt = T.indptr[rows], np.diff(T.indptr)[rows]
        u = rng.random(n)
        nxt = np.empty(n, dtype=np.int64)
        for i in range(n):  # per-path inverse-CDF over the (few) successors of its row
            seg = T.data[lo[i]: lo[i] + cnt[i]]
            j = min(int(np.searchsorted(np.cumsum(seg), u[i] * seg.sum(), side="right")), cnt[i] - 1)
            nxt[i] = T.indices[lo[i] + j]
        actions[:, t], s = a, nxt
        states[:, t + 1] = s
    return [(states[i], actions[i]) for i in range(n)]
