"""Demonstrations as state/action paths of a :class:`~irl_gym.tabular.mdp.FiniteMDP`: checks, visitation counts,
feature counts, and paths from recorded Gymnasium episodes (:func:`paths_from_demonstrations`)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from irl_gym.tabular.mdp import FiniteMDP, Path

def paths_from_demonstrations(demos, mdp: FiniteMDP) -> list[Path]:
    """``(states, actions)`` paths of :class:`irl_gym.demos.Demonstrations` recorded in a tabular env.

    Observations must be Discrete state ids (``(T+1,)`` integers, as FrozenLake/Taxi/CliffWalking give) and
    actions ints. An episode of ``T = H`` steps is taken as is; a terminated one with ``T < H`` steps whose
    final state is absorbing in ``mdp`` (:meth:`FiniteMDP.from_gymnasium` makes terminal states absorbing) is
    padded to ``H`` steps by staying there with action 0, which is where the env's episode leaves the
    occupancy.

    Args:
        demos: :class:`irl_gym.demos.Demonstrations` or a sequence of :class:`irl_gym.demos.Episode`.
        mdp: the MDP the episodes ran in (its ``horizon`` fixes the path length).

    Returns:
        One path per episode: ``states (H+1,)``, ``actions (H,)`` int64, for :func:`irl_gym.tabular.maxent_irl`
        or :func:`irl_gym.tabular.mmp`.

    Raises:
        ValueError: non-integer observations or actions, ids out of range, an episode longer than ``H``, one
            shorter than ``H`` that was not terminated in an absorbing state, or a step that has probability 0
            under ``mdp`` (the demonstrations come from another env).
    """
    S, A, H = mdp.n_states, mdp.n_actions, mdp.horizon
    absorbing = mdp.absorbing_states()
    T = mdp.transitions
    paths: list[Path] = []
    for i, ep in enumerate(demos):
        where = f"episode {getattr(ep, 'id', i)}"
        obs, act = np.asarray(ep.observations), np.asarray(ep.actions)
        for what, arr, n in (("observations", obs, S), ("actions", act, A)):
            if arr.ndim != 1 or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.bool_)):
                raise ValueError(
                    f"{where}: {what} must be a 1-D array of Discrete ids, got dtype {arr.dtype} shape {arr.shape}"
                )
            if arr.size and (arr.min() < 0 or arr.max() >= n):
                raise ValueError(f"{where}: {what} must lie in [0, {n}), got range [{arr.min()}, {arr.max()}]")
        obs, act = obs.astype(np.int64), act.astype(np.int64)
        n = len(act)
        if n > H:
            raise ValueError(f"{where}: {n} steps exceed the MDP's horizon H = {H}; build it with horizon >= {n}")
        if n:
            p = np.asarray(T[act * S + obs[:-1], obs[1:]]).ravel()
            if (p <= 0).any():
                t = int(np.flatnonzero(p <= 0)[0])
                raise ValueError(
                    f"{where}: step {t} (s={obs[t]}, a={act[t]}) -> s'={obs[t + 1]} has probability 0 in the MDP"
                )
        if n < H:
            if not (getattr(ep, "terminated", False) and absorbing[obs[-1]]):
                raise ValueError(
                    f"{where}: {n} < H = {H} steps, and it did not terminate in an absorbing state (state "
                    f"{obs[-1]}, terminated={bool(getattr(ep, 'terminated', False))}); a path needs H steps"
                )
            obs = np.concatenate([obs, np.full(H - n, obs[-1])])
            act = np.concatenate([act, np.zeros(H - n, dtype=np.int64)])
        paths.append((obs, act))
    return paths


def check_path(mdp: FiniteMDP, path: Path, name: str = "path") -> tuple[np.ndarray, np.ndarray]:
    """Validate one ``(states, actions)`` path; returns int64 ``states[:H]`` and ``actions`` (both ``(H,)``)."""
    try:
        states, actions = path
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (states, actions) pair") from None
    states, actions = np.asarray(states), np.asarray(actions)
    H = mdp.horizon
    if actions.shape != (H,) or states.shape not in ((H,), (H + 1,)):
        raise ValueError(
            f"{name}: expected states of length H+1 = {H + 1} (or H) and actions of length H = {H}, "
            f"got {states.shape} and {actions.shape}"
        )
    if not (np.issubdtype(states.dtype, np.integer) and np.issubdtype(actions.dtype, np.integer)):
        raise ValueError(f"{name}: states and actions must be integer arrays")
    if states.min() < 0 or states.max() >= mdp.n_states or actions.min() < 0 or actions.max() >= mdp.n_actions:
        raise ValueError(f"{name}: states must lie in [0, {mdp.n_states}) and actions in [0, {mdp.n_actions})")
    return states[:H].astype(np.int64), actions.astype(np.int64)


def demo_visitation(mdp: FiniteMDP, paths: Sequence[Path]) -> tuple[np.ndarray, np.ndarray]:
    """Empirical state-action counts and start distribution of some paths on one MDP.

    Returns:
        ``(counts (S, A), start_dist (S,))``: ``counts[s, a]`` is the mean over paths of the number of steps
        ``t < H`` with ``(s_t, a_t) = (s, a)`` (each path contributes ``H``); ``start_dist`` is the
        empirical distribution of ``s_0``.
    """
    if len(paths) == 0:
        raise ValueError("paths: need at least one demonstration path")
    counts = np.zeros((mdp.n_states, mdp.n_actions))
    start = np.zeros(mdp.n_states)
    for i, path in enumerate(paths):
        s, a = check_path(mdp, path, f"paths[{i}]")
        np.add.at(counts, (s, a), 1.0)
        start[s[0]] += 1.0
    return counts / len(paths), start / len(paths)


def feature_counts(mdp: FiniteMDP, sa_counts: np.ndarray) -> np.ndarray:
    """``(d,)`` feature counts from ``(S, A)`` state-action visitation counts."""
    if mdp.features is None:
        raise ValueError("this FiniteMDP has no features")
    if mdp.features.ndim == 2:
        return sa_counts.sum(axis=1) @ mdp.features
    return np.einsum("sa,sad->d", sa_counts, mdp.features)


def path_features(mdp: FiniteMDP, path: Path) -> np.ndarray:
    """``phi(xi) = sum_{t<H} phi(s_t[, a_t])``, ``(d,)``."""
    counts, _ = demo_visitation(mdp, [path])
    return feature_counts(mdp, counts)
