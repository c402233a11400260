"""Finite MDPs with sparse transitions, and tabular demonstration paths.

A :class:`FiniteMDP` stores its dynamics as one CSR matrix ``T`` of shape ``(A*S, S)``: row ``a*S + s``
holds ``P(s' | s, a)`` (action-major, so a backup ``T @ V`` comes out as a contiguous ``(A, S)`` array and
the log-sum-exp over actions runs on contiguous rows). Only the non-zeros are stored, so memory and the
cost of a Bellman backup grow with ``nnz`` (about ``S * A * branch_factor``), not with ``S**2 * A``.
The public arrays (``Q``, policies, visitation counts) are indexed ``[..., s, a]`` as in imitation.

Conventions follow imitation 1.0.1's tabular MCE IRL so results compare directly:

* finite horizon ``H``: actions are taken at ``t = 0 .. H-1``; state occupancies have ``H+1`` rows
  (``t = 0 .. H``); there is no terminal flag, absorbing states are modelled in ``T``;
* reward or cost is per state ``(S,)`` or per state-action ``(S, A)``, the same at every step;
* ``discount`` multiplies the next-step value in backups (``1.0``: undiscounted).

A *path* (one demonstration) is a pair ``(states, actions)`` of int arrays, ``states`` of length ``H+1``
(or ``H``) and ``actions`` of length ``H``. Its feature counts are ``sum_{t<H} phi(s_t[, a_t])``: the
features of the states where an action is taken, matching the ``H`` reward terms of the soft backup.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from irl_gym.tabular.gymnasium import env_name, gymnasium_model

Path = tuple[np.ndarray, np.ndarray]
"""``(states (H+1,) int, actions (H,) int)``; a ``states`` array of length ``H`` is also accepted."""


PROB_TOL = 1e-8
"""Smallest allowed ``|sum - 1|`` of a probability row (and of ``initial_dist``), whatever its dtype."""


def prob_tolerance(dtype, n_terms) -> np.ndarray:
    """Allowed ``|sum - 1|`` for probability rows given in ``dtype`` with ``n_terms`` stored entries each.

    Rounding each of ``n`` probabilities to ``dtype`` moves their sum by up to ``n * eps / 2``, so a row is
    accepted within ``max(PROB_TOL, 4 * eps(dtype) * n)``: ``1e-8`` for float64 (unchanged from a fixed
    tolerance), ``~4.8e-7 * n`` for float32. Integer and bool probabilities are exact (``PROB_TOL``).

    Example:
        >>> float(prob_tolerance(np.float32, 4))
        1.9073486328125e-06
    """
    dt = np.dtype(dtype)
    eps = float(np.finfo(dt).eps) if np.issubdtype(dt, np.floating) else 0.0
    return np.maximum(PROB_TOL, 4.0 * eps * np.maximum(np.asarray(n_terms), 1))


def _check_rows(T: sp.csr_array, n_states: int, dtype) -> np.ndarray:
    """Row sums of an action-major ``(A*S, S)`` matrix; raises naming the first ``(s, a)`` row not summing to 1."""
    row_sums = np.asarray(T.sum(axis=1)).ravel()
    tol = prob_tolerance(dtype, np.diff(T.indptr))
    bad = np.flatnonzero(~(np.abs(row_sums - 1.0) <= tol))  # NaN sums are bad too
    if bad.size:
        r = int(bad[0])
        a, s = divmod(r, n_states)
        tol_r = float(np.broadcast_to(tol, row_sums.shape)[r])
        raise ValueError(
            f"transitions: P(. | s={s}, a={a}) sums to {row_sums[r]:.17g} (off by {row_sums[r] - 1.0:+.3g}), "
            f"expected 1 within {tol_r:.3g} for {np.dtype(dtype).name} probabilities "
            f"({bad.size} state-action rows are not normalised)"
        )
    return row_sums


def _as_csr(matrix, n_rows: int, n_states: int, source_dtype=None) -> sp.csr_array:
    """Float64 CSR of an action-major ``(A*S, S)`` matrix.

    ``source_dtype`` (default: ``matrix.dtype``) is the precision the probabilities were given in: rows of a
    lower-precision float (float32, float16) are checked against :func:`prob_tolerance` of that dtype and
    renormalised in float64, so the stored rows sum to 1 to float64 precision.
    """
    if source_dtype is None:
        source_dtype = getattr(matrix, "dtype", np.float64)
    out = sp.csr_array(matrix, dtype=np.float64)
    out.eliminate_zeros()
    out.sum_duplicates()
    if out.shape != (n_rows, n_states):
        raise ValueError(f"transitions: expected shape (S*A, S) = {(n_rows, n_states)}, got {out.shape}")
    if max(out.shape) < 2**31 and out.nnz < 2**31:  # int32 indices: less memory traffic per backup
        out.indices = out.indices.astype(np.int32, copy=False)
        out.indptr = out.indptr.astype(np.int32, copy=False)
    dt = np.dtype(source_dtype)
    if np.issubdtype(dt, np.floating) and np.finfo(dt).eps > np.finfo(np.float64).eps and out.nnz:
        if np.all(np.isfinite(out.data)) and out.data.min() >= 0:  # else __post_init__ names the problem
            row_sums = _check_rows(out, n_states, dt)
            out.data /= np.repeat(row_sums, np.diff(out.indptr))
    return out


def _state_to_action_major(matrix, n_actions: int) -> sp.csr_array:
    """Reorder rows ``s*A + a`` (state-major) to ``a*S + s`` (action-major)."""
    n_rows = matrix.shape[0]
    S = n_rows // n_actions
    order = (np.arange(S)[None, :] * n_actions + np.arange(n_actions)[:, None]).ravel()
    return sp.csr_array(matrix)[order]


@dataclass(frozen=True, eq=False)
class FiniteMDP:
    """A finite-horizon tabular MDP with sparse dynamics.

    Attributes:
        transitions: ``(A*S, S)`` float64 CSR, action-major: row ``a*S + s`` is ``P(. | s, a)`` and sums to 1.
        initial_dist: ``(S,)`` float64 start-state distribution (sums to 1).
        horizon: ``H``, the number of actions per episode (``>= 1``).
        n_actions: ``A``.
        features: optional ``(S, d)`` state or ``(S, A, d)`` state-action features, float64.
        feature_names: optional ``d`` names, one per feature column.
        discount: factor on the next-step value in backups, in ``(0, 1]``.

    Build one with :meth:`from_dense`, :meth:`from_sparse` (index/probability arrays) or
    :meth:`from_csr`; ``FiniteMDP(...)`` directly validates the same way.
    """

    transitions: sp.csr_array
    initial_dist: np.ndarray
    horizon: int
    n_actions: int
    features: np.ndarray | None = None
    feature_names: tuple[str, ...] | None = None
    discount: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.n_actions, (int, np.integer)) or self.n_actions < 1:
            raise ValueError(f"n_actions must be a positive int, got {self.n_actions!r}")
        if not isinstance(self.horizon, (int, np.integer)) or self.horizon < 1:
            raise ValueError(f"horizon must be a positive int (finite horizon H), got {self.horizon!r}")
        if not (0.0 < float(self.discount) <= 1.0):
            raise ValueError(f"discount must lie in (0, 1], got {self.discount!r}")
        T = self.transitions
        if not isinstance(T, (sp.csr_array, sp.csr_matrix)) or T.dtype != np.float64:
            raise ValueError("transitions must be a float64 scipy CSR array; use FiniteMDP.from_csr/from_dense")
        n_rows, n_states = T.shape
        if n_rows != n_states * self.n_actions:
            raise ValueError(
                f"transitions: shape {T.shape} is not (A*S, S) with A = n_actions = {self.n_actions}"
            )
        if T.nnz and (not np.all(np.isfinite(T.data)) or T.data.min() < 0):
            raise ValueError("transitions: probabilities must be finite and non-negative")
        _check_rows(T, n_states, np.float64)
        p0_raw = np.asarray(self.initial_dist)
        p0 = p0_raw.astype(np.float64)
        p0_tol = float(prob_tolerance(p0_raw.dtype, np.count_nonzero(p0_raw)))
        if (
            p0.shape != (n_states,) or not np.all(np.isfinite(p0)) or p0.min() < 0
            or not abs(p0.sum() - 1) <= p0_tol
        ):
            raise ValueError(
                f"initial_dist must be a ({n_states},) probability vector, got shape {p0.shape} "
                f"summing to {p0.sum() if p0.size else 0:.17g} (tolerance {p0_tol:.3g} for {p0_raw.dtype.name})"
            )
        if p0_tol > PROB_TOL:  # given in a lower precision: renormalise in float64
            p0 = p0 / p0.sum()
        object.__setattr__(self, "initial_dist", p0)
        object.__setattr__(self, "horizon", int(self.horizon))
        object.__setattr__(self, "n_actions", int(self.n_actions))
        object.__setattr__(self, "discount", float(self.discount))
        if self.features is not None:
            phi = np.asarray(self.features, dtype=np.float64)
            if phi.ndim not in (2, 3) or phi.shape[0] != n_states or (
                phi.ndim == 3 and phi.shape[1] != self.n_actions
            ):
                raise ValueError(
                    f"features must be (S, d) = ({n_states}, d) or (S, A, d) = ({n_states}, {self.n_actions}, d), "
                    f"got shape {phi.shape}"
                )
            if not np.all(np.isfinite(phi)):
                raise ValueError("features must be finite")
            object.__setattr__(self, "features", phi)
            if self.feature_names is not None:
                names = tuple(str(n) for n in self.feature_names)
                if len(names) != phi.shape[-1]:
                    raise ValueError(f"feature_names has {len(names)} names for {phi.shape[-1]} feature columns")
                object.__setattr__(self, "feature_names", names)
        elif self.feature_names is not None:
            raise ValueError("feature_names given without features")

    # ----------------------------------------------------------------------------------- constructors
    @classmethod
    def from_dense(cls, transition: np.ndarray, initial_dist: np.ndarray, horizon: int, **kwargs) -> "FiniteMDP":
        """From a dense ``(S, A, S)`` array ``transition[s, a, s'] = P(s' | s, a)``.

        ``kwargs`` are the remaining fields (``features``, ``feature_names``, ``discount``).
        """
        raw = np.asarray(transition)
        T = raw.astype(np.float64)
        if T.ndim != 3 or T.shape[0] != T.shape[2]:
            raise ValueError(f"transition must be a dense (S, A, S) array, got shape {T.shape}")
        S, A, _ = T.shape
        return cls(
            _as_csr(T.transpose(1, 0, 2).reshape(A * S, S), A * S, S, raw.dtype), initial_dist, horizon, A, **kwargs
        )

    @classmethod
    def from_sparse(
        cls, next_states: np.ndarray, next_probs: np.ndarray, initial_dist: np.ndarray, horizon: int, **kwargs
    ) -> "FiniteMDP":
        """From index/probability arrays of shape ``(S, A, B)`` (``B``: the branch factor).

        ``next_states[s, a, b]`` is a successor of ``(s, a)`` reached with probability ``next_probs[s, a, b]``;
        padding entries carry probability 0 (any valid index); repeated successors are summed.
        """
        idx = np.asarray(next_states)
        p_raw = np.asarray(next_probs)
        p = p_raw.astype(np.float64)
        if idx.ndim != 3 or p.shape != idx.shape:
            raise ValueError(
                f"next_states and next_probs must both be (S, A, B), got {idx.shape} and {p.shape}"
            )
        if not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"next_states must be integers, got dtype {idx.dtype}")
        S, A, B = idx.shape
        if idx.size and (idx.min() < 0 or idx.max() >= S):
            raise ValueError(f"next_states must lie in [0, {S}), got range [{idx.min()}, {idx.max()}]")
        indptr = np.arange(0, S * A * B + 1, B, dtype=np.int64)
        T = sp.csr_array((p.transpose(1, 0, 2).ravel(), idx.transpose(1, 0, 2).ravel(), indptr), shape=(A * S, S))
        return cls(_as_csr(T, S * A, S, p_raw.dtype), initial_dist, horizon, A, **kwargs)

    @classmethod
    def from_csr(cls, transitions, n_actions: int, initial_dist: np.ndarray, horizon: int, **kwargs) -> "FiniteMDP":
        """From a scipy sparse ``(S*A, S)`` matrix, state-major: row ``s*A + a`` = ``P(. | s, a)``.

        (This is ``transition.reshape(S*A, S)`` of a dense ``(S, A, S)`` array; it is reordered to the
        action-major storage.) With ``action_major=True`` in ``kwargs`` rows are taken as ``a*S + s``.
        """
        S, A = transitions.shape[1], int(n_actions)
        if transitions.shape[0] != S * A:
            raise ValueError(f"transitions: expected shape (S*A, S) = {(S * A, S)}, got {transitions.shape}")
        dtype = getattr(transitions, "dtype", np.float64)
        if not kwargs.pop("action_major", False):
            transitions = _state_to_action_major(transitions, A)
        return cls(_as_csr(transitions, S * A, S, dtype), initial_dist, horizon, A, **kwargs)

    @classmethod
    def from_gymnasium(
        cls,
        env,
        *,
        horizon: int | None = None,
        discount: float = 1.0,
        features: str | np.ndarray | None = "state",
        initial_dist: np.ndarray | None = None,
    ) -> "FiniteMDP":
        """The tabular model of a Gymnasium env that exposes its transition table ``P`` (the toy-text envs).

        ``env.unwrapped.P[s][a]`` is a list of ``(prob, next_state, reward, terminated)`` outcomes, as in
        FrozenLake, Taxi and CliffWalking; observations and actions must be ``Discrete`` (``start=0``), and
        MDP state ``s`` is observation ``s``.

        **Termination.** The MDP has no terminal flag, so each *terminal state* (one entered by a terminated
        outcome from a state reachable from the start distribution) is made absorbing: every action keeps it
        where it is with probability 1, and its true reward (:func:`irl_gym.tabular.gymnasium.gymnasium_reward`) is 0 there. The reward
        of the terminated step itself is paid on that step's ``(s, a)``, so the expected return over the
        ``H`` steps equals the env's expected episode return (episodes cut at ``H`` steps), and the occupancy
        of every non-terminal state is the env's. After termination the occupancy piles up on the terminal
        state, which keeps its features: a learned reward can tell a goal from a hole by them. A state that
        is entered both by terminated and by non-terminated outcomes from reachable states cannot be made
        absorbing this way and is refused. Unreachable states keep ``P``'s dynamics.

        Args:
            env: a Gymnasium env (wrappers allowed; ``P`` is read from ``env.unwrapped``).
            horizon: ``H``, steps per episode; default the env's time limit ``env.spec.max_episode_steps``
                (refused if it has none, e.g. CliffWalking).
            discount: in ``(0, 1]``.
            features: ``"state"`` (default: one-hot ``(S, S)``, names ``"s=i"``), ``"state_action"``
                (one-hot ``(S, A, S*A)``, names ``"s=i,a=j"``), an ``(S, d)`` / ``(S, A, d)`` array, or None.
            initial_dist: ``(S,)`` start distribution; default the env's ``initial_state_distrib`` (or
                ``isd``) on the unwrapped env.

        Returns:
            The :class:`FiniteMDP` (float64; probabilities given in float32 are accepted to their precision).

        Raises:
            ValueError: no ``P``, non-Discrete spaces, a malformed ``P``, no horizon or start distribution, or a
                state entered both terminally and not.

        Example:
            >>> import gymnasium as gym
            >>> mdp = FiniteMDP.from_gymnasium(gym.make("FrozenLake-v1", is_slippery=False))
            >>> mdp.n_states, mdp.n_actions, mdp.horizon, bool(mdp.absorbing_states()[15])
            (16, 4, 100, True)
        """
        model = gymnasium_model(env, initial_dist)
        S, A = model.reward.shape
        if horizon is None:
            spec = getattr(env, "spec", None)
            horizon = getattr(spec, "max_episode_steps", None)
            if horizon is None:
                raise ValueError(
                    f"horizon: {env_name(env)} has no time limit (env.spec.max_episode_steps is None); "
                    "pass horizon=H"
                )
        names = None
        if isinstance(features, str):
            if features == "state":
                phi, names = np.eye(S), tuple(f"s={i}" for i in range(S))
            elif features == "state_action":
                phi = np.eye(S * A).reshape(S, A, S * A)
                names = tuple(f"s={i},a={j}" for i in range(S) for j in range(A))
            else:
                raise ValueError(
                    f"features must be 'state', 'state_action', an (S, d) or (S, A, d) array or None, got {features!r}"
                )
        else:
            phi = features
        return cls(_as_csr(model.transitions, A * S, S, model.dtype), model.initial_dist, int(horizon), A, phi, names, discount)

    # ----------------------------------------------------------------------------------- properties
    @property
    def n_states(self) -> int:
        return self.transitions.shape[1]

    @property
    def nnz(self) -> int:
        """Stored successor entries (the cost unit of one backup)."""
        return int(self.transitions.nnz)

    @property
    def n_features(self) -> int:
        if self.features is None:
            raise ValueError("this FiniteMDP has no features")
        return self.features.shape[-1]

    def to_dense(self) -> np.ndarray:
        """``(S, A, S)`` dense transition array (small MDPs only: ``S*A*S*8`` bytes)."""
        return self.transitions.toarray().reshape(self.n_actions, self.n_states, self.n_states).transpose(1, 0, 2)

    def replace(self, **changes) -> "FiniteMDP":
        """A copy with some fields changed (validated again)."""
        fields = dict(
            transitions=self.transitions, initial_dist=self.initial_dist, horizon=self.horizon,
            n_actions=self.n_actions, features=self.features, feature_names=self.feature_names,
            discount=self.discount,
        )
        fields.update(changes)
        return FiniteMDP(**fields)

    def linear_cost(self, weights: np.ndarray) -> np.ndarray:
        """``features @ weights``: ``(S,)`` or ``(S, A)`` float64."""
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.n_features,):
            raise ValueError(f"weights must have shape ({self.n_features},), got {w.shape}")
        return self.features @ w

    def absorbing_states(self) -> np.ndarray:
        """``(S,)`` bool: states whose every action returns to themselves with probability 1."""
        T = self.transitions
        S, A = self.n_states, self.n_actions
        self_prob = T[np.arange(A * S), np.tile(np.arange(S), A)]
        return np.asarray(self_prob).reshape(A, S).min(axis=0) >= 1.0 - 1e-12

    def duplicate_action_counts(self) -> np.ndarray:
        """``(S, A)`` int: how many actions of ``s`` (itself included) share ``(s, a)``'s successor distribution.

        Used to count paths by states rather than by action labels (e.g. every action at an absorbing state,
        or two moves into a wall, are one choice). Rows are compared through an order-independent 64-bit hash
        of their (successor, probability) entries.
        """
        T = self.transitions
        with np.errstate(over="ignore"):
            entry = (T.indices.astype(np.uint64) + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
            entry ^= T.data.view(np.uint64) * np.uint64(0xBF58476D1CE4E5B9)
            key = np.add.reduceat(entry, T.indptr[:-1]).reshape(self.n_actions, self.n_states)
        return (key[:, None, :] == key[None, :, :]).sum(axis=1).T

    @staticmethod
    def union(mdps: Sequence["FiniteMDP"], weights: np.ndarray | None = None) -> tuple["FiniteMDP", np.ndarray]:
        """Disjoint union of MDPs with the same ``A``, ``H``, discount and feature layout.

        One backup over the union does the work of one backup per MDP, with one numpy call. The union's
        initial distribution is ``sum_i weights[i] * initial_dist_i`` (default: equal weights).

        Returns:
            ``(union, offsets)``: state ``s`` of ``mdps[i]`` is state ``offsets[i] + s`` of the union;
            ``offsets`` has ``len(mdps) + 1`` entries.
        """
        if len(mdps) == 0:
            raise ValueError("union needs at least one MDP")
        first = mdps[0]
        for i, m in enumerate(mdps):
            if (m.n_actions, m.horizon, m.discount) != (first.n_actions, first.horizon, first.discount):
                raise ValueError(f"mdps[{i}] differs from mdps[0] in n_actions, horizon or discount")
            if (m.features is None) != (first.features is None) or (
                m.features is not None and m.features.shape[1:] != first.features.shape[1:]
            ):
                raise ValueError(f"mdps[{i}] has a different feature layout from mdps[0]")
        w = np.full(len(mdps), 1.0 / len(mdps)) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (len(mdps),) or w.min() < 0 or abs(w.sum() - 1) > 1e-8:
            raise ValueError(f"weights must be {len(mdps)} non-negative numbers summing to 1, got {w}")
        offsets = np.concatenate([[0], np.cumsum([m.n_states for m in mdps])])
        A = first.n_actions
        T = sp.vstack(  # per action, the block-diagonal of that action's rows: action-major again
            [sp.block_diag([m.transitions[a * m.n_states: (a + 1) * m.n_states] for m in mdps]) for a in range(A)],
            format="csr",
        )
        p0 = np.concatenate([wi * m.initial_dist for wi, m in zip(w, mdps)])
        phi = None if first.features is None else np.concatenate([m.features for m in mdps])
        return (
            FiniteMDP(_as_csr(T, T.shape[0], T.shape[1]), p0 / p0.sum(), first.horizon, first.n_actions,
                      phi, first.feature_names, first.discount),
            offsets,
        )


def random_mdp(
    n_states: int,
    n_actions: int,
    branch_factor: int,
    horizon: int,
    rng: np.random.Generator,
    *,
    n_features: int | None = None,
    discount: float = 1.0,
) -> FiniteMDP:
    """A random MDP in the style of seals' ``RandomTransitionEnv`` (vectorised, so ``S = 1e6`` is quick).

    Each ``(s, a)`` draws ``k ~ U{1..branch_factor}`` successors uniformly (repeats merged, so at most ``k``
    distinct) with Dirichlet(1) probabilities; the start distribution is Dirichlet(1) over
    ``branch_factor`` random states. With ``n_features``, state features are iid N(0, 1), ``(S, d)``.
    """
    S, A, B = int(n_states), int(n_actions), int(branch_factor)
    if S < 1 or A < 1 or not 1 <= B <= S:
        raise ValueError(f"need n_states >= 1, n_actions >= 1, 1 <= branch_factor <= n_states; got {S}, {A}, {B}")
    k = rng.integers(1, B + 1, size=S * A)
    keep = np.arange(B)[None, :] < k[:, None]
    succ = rng.integers(0, S, size=(S * A, B), dtype=np.int32)[keep]
    prob = rng.exponential(size=(S * A, B))[keep]
    indptr = np.concatenate([[0], np.cumsum(k)])
    prob /= np.repeat(np.add.reduceat(prob, indptr[:-1]), k)
    T = sp.csr_array((prob, succ, indptr), shape=(S * A, S))
    p0 = np.zeros(S)
    p0[rng.choice(S, size=B, replace=False)] = rng.dirichlet(np.ones(B))
    phi = None if n_features is None else rng.standard_normal((S, int(n_features)))
    return FiniteMDP(_as_csr(T, S * A, S), p0, horizon, A, phi, None, discount)


