"""Scripted experts for Gymnasium's classic-control envs: short rules that solve them, as policy specs.

Each is a function of one observation to one action, so ``irl-gym record --policy irl_gym.envs.experts:cartpole``
(or :func:`irl_gym.recording.record_demos`) records demonstrations with it, and the benchmarks compare learned
rewards with them. Returns on 20 episodes from seed 1000 (``irl-gym evaluate irl_gym.envs.experts:NAME --env ENV``):
CartPole-v1 500 (the time limit), MountainCar-v0 -117, Pendulum-v1 -155 (random actions: 23, -200, -1257);
:func:`frozenlake_8x8` (optimal, from the env's own table) reaches the goal in 59 % of FrozenLake-v1's slippery 8×8
episodes (300 from seed 1000); :func:`lunarlander` (Gymnasium's heuristic) 223 on LunarLander-v3 (random -204).

Example:
    >>> import gymnasium as gym
    >>> env = gym.make("CartPole-v1")
    >>> obs, _ = env.reset(seed=0)
    >>> cartpole(obs) in (0, 1)
    True
"""

from __future__ import annotations

from functools import lru_cache

import gymnasium as gym
import numpy as np

from irl_gym.tabular import FiniteMDP, gymnasium_reward, hard_value_iteration


def cartpole(obs) -> int:
    """CartPole-v1: push the cart towards where the pole falls (angle and angular velocity, a little position)."""
    x, v, th, w = (float(o) for o in obs)
    return int(th + 0.5 * w + 0.01 * x + 0.1 * v > 0)


def mountaincar(obs) -> int:
    """MountainCar-v0: pump energy, pushing in the direction of motion (0: left, 2: right)."""
    return 2 if float(obs[1]) >= 0 else 0


def pendulum(obs) -> np.ndarray:
    """Pendulum-v1: pump energy in the direction of motion up to the upright energy, then a PD rule near the top."""
    c, s, w = (float(o) for o in obs)
    th = np.arctan2(s, c)
    if c > 0.85:  # near the top: PD on the angle
        return np.clip([-(10 * th + 2 * w)], -2, 2).astype(np.float32)
    energy = 0.5 * w * w + 15 * c  # 15 upright at rest
    return np.clip([2.0 * (1 if w >= 0 else -1) if energy < 15 else -0.3 * w], -2, 2).astype(np.float32)


@lru_cache(maxsize=1)
def _frozenlake_8x8_actions() -> tuple[int, ...]:
    env = gym.make("FrozenLake-v1", map_name="8x8", is_slippery=True)
    mdp = FiniteMDP.from_gymnasium(env)
    _, q, _ = hard_value_iteration(mdp, -gymnasium_reward(env))  # cost = -reward
    return tuple(int(a) for a in np.argmin(q[0], axis=1))


def frozenlake_8x8(obs) -> int:
    """FrozenLake-v1, ``map_name="8x8"``, slippery (the default map): the optimal action for the env's own reward,
    by value iteration on its transition table to the time limit (computed once per process)."""
    return _frozenlake_8x8_actions()[int(obs)]


class _Discrete:
    """What ``heuristic`` reads of the env: a discrete-action lander."""

    continuous = False

    @property
    def unwrapped(self):
        return self


def lunarlander(obs) -> int:
    """LunarLander-v3 (discrete actions): Gymnasium's own heuristic lander (``gymnasium.envs.box2d.lunar_lander.heuristic``,
    a PID rule on the angle and the hover height), mean return 223 on 20 episodes from seed 1000 (one crash);
    random actions -204. Needs Box2D (``pip install "irl-gym[box2d]"``)."""
    from gymnasium.envs.box2d.lunar_lander import heuristic  # lazy: Box2D is an optional dependency

    return int(heuristic(_Discrete(), np.asarray(obs, dtype=np.float64)))
