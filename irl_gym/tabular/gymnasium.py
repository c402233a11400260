"""Read a Gymnasium env's transition table ``P`` (the toy-text envs: FrozenLake, Taxi, CliffWalking) into arrays.

:meth:`irl_gym.tabular.FiniteMDP.from_gymnasium` builds the MDP from :func:`gymnasium_model`;
:func:`gymnasium_reward` is the env's true expected reward per state-action in the same layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import scipy.sparse as sp

def env_name(env) -> str:
    """The env's id (or its class name), for error messages."""
    spec = getattr(env, "spec", None)
    return getattr(spec, "id", None) or type(getattr(env, "unwrapped", env)).__name__


@dataclass(frozen=True)
class GymnasiumModel:
    """A Gymnasium env's transition table as arrays (see :meth:`irl_gym.tabular.FiniteMDP.from_gymnasium`)."""

    transitions: sp.csr_array  # action-major (A*S, S), terminal states absorbing (rows checked by FiniteMDP)
    reward: np.ndarray  # (S, A) expected reward of one step, 0 at terminal states
    initial_dist: np.ndarray  # (S,)
    terminal: np.ndarray  # (S,) bool
    dtype: np.dtype  # the dtype the env gave its probabilities in (sets the row-sum tolerance)


def discrete_n(space, what: str, name: str) -> int:
    """``space.n`` of a ``Discrete(n)`` space starting at 0 (else a clear error naming ``name``'s ``what``)."""
    if not isinstance(space, gym.spaces.Discrete) or int(space.start) != 0:
        raise ValueError(f"{name}: {what} must be Discrete with start=0 for a tabular model, got {space}")
    return int(space.n)


def gymnasium_model(env, initial_dist: np.ndarray | None = None) -> GymnasiumModel:
    """Read ``env.unwrapped.P`` into arrays; terminal states (see :meth:`irl_gym.tabular.FiniteMDP.from_gymnasium`) absorb."""
    name = env_name(env)
    base = getattr(env, "unwrapped", env)
    P = getattr(base, "P", None)
    if P is None:
        raise ValueError(
            f"{name}: the unwrapped env has no transition table P (P[s][a] = [(prob, next_state, reward, "
            "terminated), ...], as in FrozenLake, Taxi, CliffWalking); a tabular model needs one"
        )
    S = discrete_n(env.observation_space, "observation_space", name)
    A = discrete_n(env.action_space, "action_space", name)
    rows, succ, prob, rew, term = [], [], [], [], []
    for s in range(S):
        for a in range(A):
            try:
                outcomes = P[s][a]
            except (KeyError, IndexError, TypeError):
                raise ValueError(
                    f"{name}: P[{s}][{a}] is missing (P must cover all {S} states x {A} actions)"
                ) from None
            if len(outcomes) == 0:
                raise ValueError(f"{name}: P[{s}][{a}] has no outcomes")
            for o in outcomes:
                if len(o) != 4:
                    raise ValueError(
                        f"{name}: P[{s}][{a}] holds {o!r}; expected (prob, next_state, reward, terminated)"
                    )
                rows.append(a * S + s)
                succ.append(o[1])
                prob.append(o[0])
                rew.append(o[2])
                term.append(o[3])
    rows = np.asarray(rows, dtype=np.int64)
    succ = np.asarray(succ)
    prob_raw = np.asarray(prob)
    prob = prob_raw.astype(np.float64)
    rew = np.asarray(rew, dtype=np.float64)
    term = np.asarray(term, dtype=bool)
    if not np.issubdtype(succ.dtype, np.integer) or succ.min() < 0 or succ.max() >= S:
        raise ValueError(f"{name}: P's next states must be ints in [0, {S})")
    if initial_dist is None:
        initial_dist = getattr(base, "initial_state_distrib", None)
        if initial_dist is None:
            initial_dist = getattr(base, "isd", None)
        if initial_dist is None:
            raise ValueError(
                f"{name}: no start distribution on the unwrapped env (initial_state_distrib or isd); "
                "pass initial_dist=(S,) probabilities"
            )
    p0 = np.asarray(initial_dist)
    if p0.shape != (S,):
        raise ValueError(f"{name}: initial_dist must have shape ({S},), got {p0.shape}")

    # States reachable from the start without termination ("live"), then the states terminated outcomes enter.
    live = np.zeros(S, dtype=bool)
    live[p0 > 0] = True
    row_state = rows % S
    go = (prob > 0) & ~term
    while True:
        grown = live.copy()
        grown[succ[go & live[row_state]]] = True
        if np.array_equal(grown, live):
            break
        live = grown
    terminal = np.zeros(S, dtype=bool)
    terminal[succ[(prob > 0) & term & live[row_state]]] = True
    both = np.flatnonzero(terminal & live)
    if both.size:
        raise ValueError(
            f"{name}: state {int(both[0])} is entered both by terminated and by non-terminated outcomes from "
            "reachable states (or starts an episode), so it cannot be made absorbing; a tabular model of this "
            "env needs an extra absorbing state per such transition, which from_gymnasium does not build"
        )
    R = np.zeros(A * S)
    np.add.at(R, rows, prob * rew)
    R = R.reshape(A, S).T.copy()
    R[terminal] = 0.0
    keep = ~terminal[row_state]
    n_term = int(terminal.sum())
    t_rows = (np.arange(A)[:, None] * S + np.flatnonzero(terminal)[None, :]).ravel()
    t_succ = np.tile(np.flatnonzero(terminal), A)
    T = sp.coo_array(
        (
            np.concatenate([prob[keep], np.ones(A * n_term)]),
            (np.concatenate([rows[keep], t_rows]), np.concatenate([succ[keep], t_succ])),
        ),
        shape=(A * S, S),
    ).tocsr()
    dtype = prob_raw.dtype if np.issubdtype(prob_raw.dtype, np.floating) else np.float64
    return GymnasiumModel(transitions=T, reward=R, initial_dist=p0, terminal=terminal, dtype=np.dtype(dtype))


def gymnasium_reward(env, *, initial_dist: np.ndarray | None = None) -> np.ndarray:
    """The env's true expected reward per step ``R[s, a] = sum_o prob_o * reward_o`` over ``P[s][a]``.

    Laid out as :meth:`irl_gym.tabular.FiniteMDP.from_gymnasium`'s states (``(S, A)`` float64, 0 at its absorbing terminal
    states), so ``soft_value_iteration(mdp, gymnasium_reward(env))`` plans for the env's own return.

    Example:
        >>> import gymnasium as gym
        >>> R = gymnasium_reward(gym.make("FrozenLake-v1", is_slippery=False))
        >>> R.shape, float(R[14, 2])  # moving right from 14 enters the goal
        ((16, 4), 1.0)
    """
    return gymnasium_model(env, initial_dist).reward
