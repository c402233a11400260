"""Reward learning from pairwise preferences between trajectory fragments, with an SB3 agent in the loop.

Christiano, Leike, Brown, Martic, Legg, Amodei (2017), "Deep reinforcement learning from human preferences",
NeurIPS. A reward net ``r`` is fitted so that the Bradley-Terry model
``P(fragment 1 preferred) = exp(R1) / (exp(R1) + exp(R2))``, ``Ri`` the sum of ``r`` over fragment ``i``,
predicts which of two fragments is preferred (cross-entropy on the labels), while an unmodified SB3 agent (PPO for
Discrete actions, SAC for Box) is trained on the current ``r`` and generates the trajectories that new fragments are
cut from. The labels come from a synthetic oracle (Bradley-Terry on the env's own reward sums, as imitation's
``SyntheticGatherer``) or from a file of labels given by people (:class:`PreferenceDataset`, whose format is
documented in ``docs/algorithms/preferences.md``).

- :func:`learn_preferences`: the whole loop; returns a :class:`PreferenceResult` whose ``reward`` is an
  :class:`irl_gym.rewards.NeuralReward` (saved with ``.save(path)``; :func:`irl_gym.sb3.train_on_reward` and
  :class:`wrappers.LearnedReward` drive an agent with it).
- :func:`cut_fragments`, :func:`synthetic_preferences`, :func:`fit_reward`, :func:`predicted_returns`: its parts.

**Episodes that end early** are continued in their absorbing state, as :class:`wrappers.LearnedReward` with
``terminal="absorbing"`` values them: the steps of a fragment past a terminal step are absorbing (the env pays 0 for
them, the reward net sees :meth:`irl_gym.features.ObservationActionFeatures.absorbing` features, with the
``absorbing`` indicator set), so a CartPole fragment that falls after 20 steps is compared with one that balances
for all of its steps, and the net learns what ending an episode is worth.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from irl_gym.atomic import save_npz_atomic
from irl_gym.demos import Demonstrations, check_spaces
from irl_gym.envspec import horizon_of, make_env
from irl_gym.features import ObservationActionFeatures, absorbing_features, make_feature_map
from irl_gym.rewards import NeuralReward
from irl_gym.sb3 import check_algo_fits, sb3_class

#: Schema of the preferences file; files with a newer schema are refused.
PREFERENCES_SCHEMA_VERSION = 1
#: ``kind`` in a preferences file's ``__meta__``.
PREFERENCES_KIND = "preferences"
#: How the oracle's comparisons are spread over the iterations (imitation's ``QUERY_SCHEDULES``): each maps the
#: iteration's place ``t`` in ``[0, 1]`` to an unnormalised share.
QUERY_SCHEDULES = {
    "constant": lambda t: 1.0,
    "hyperbolic": lambda t: 1.0 / (1.0 + t),
    "inverse_quadratic": lambda t: 1.0 / (1.0 + t * t),
}
AGENT_ALGOS = ("auto", "ppo", "sac")

_FRAGMENT_KEYS = ("obs1", "acts1", "next_obs1", "obs2", "acts2", "next_obs2")


class PreferenceFileError(ValueError):
    """A preferences file (or dataset) that cannot be used: names the file and the problem."""


# --------------------------------------------------------------------------------------------------- config


@dataclass
class PreferenceConfig:
    """Options of :func:`learn_preferences` (defaults as imitation 1.0.1's ``train_preference_comparisons`` where it
    has one, see ``docs/algorithms/preferences.md``).

    Attributes:
        steps: agent (SB3) env steps in total, over all rounds (``0``: no agent training; fragments then come
            from the untrained agent).
        comparisons: preference queries to the synthetic oracle, in total (``0``: the pairs of ``preferences``
            only).
        fragment_length: steps per fragment ``L``.
        iterations: reward/agent alternations after the initial round (``iterations + 1`` rounds in all).
        initial_comparison_frac: share of ``comparisons`` asked in the initial round (from the untrained agent),
            at least one.
        initial_epoch_multiplier: the first reward fit runs this many times ``reward_epochs`` epochs (imitation:
            200 times its 3).
        query_schedule: how the other comparisons are spread over the iterations: ``"hyperbolic"``
            (``1 / (1 + t)``), ``"constant"`` or ``"inverse_quadratic"`` (``1 / (1 + t^2)``), ``t`` from 0 to 1.
        transition_oversampling: a round gathers ``ceil(oversampling * 2 * pairs * L)`` agent steps to cut its
            fragments from.
        algo: the agent: ``"auto"`` (PPO for Discrete actions, SAC for Box), ``"ppo"`` or ``"sac"``.
        n_envs: the agent's parallel envs (``None``: 8 for PPO, 1 for SAC).
        hyperparameters: SB3 keyword arguments over the defaults (PPO: ``n_steps = 2048 // n_envs``, else SB3's).
        net_arch: hidden sizes of the agent's networks (``None``: SB3's default of the algorithm).
        terminal: how the agent values a terminal step (:class:`wrappers.LearnedReward`): ``"absorbing"``
            (default; the fragments treat ending the same way) or ``"plain"``.
        normalize_reward: the agent gets ``(r - mean) / sqrt(var + 1e-5)``, running statistics of the learned
            reward (imitation's ``RunningNorm`` output layer), restarted after each fit from the dataset's steps.
        reward_epochs: epochs of each reward fit (imitation's script: 3; 20 here: with 3, a refit on 200 pairs is
            some 20 AdamW steps, the reward stays what the first fit on the random agent's pairs made it, and a fresh
            PPO trained on it reached 70 on CartPole-v1 where it reaches 500 with 20, see the docs).
        reward_batch_size: pairs per minibatch.
        reward_lr: AdamW learning rate.
        reward_weight_decay: AdamW weight decay.
        hidden: hidden sizes of the reward net.
        activation: its activation (``"relu"``, as imitation's ``BasicRewardNet``; ``"tanh"``, ``"elu"``).
        actions: the reward also sees the action (one-hot if Discrete); default ``False``: a state-only reward
            ``r(s')``, see ``docs/algorithms/preferences.md``.
        noise_prob: the preference model's chance of a uniformly random answer (the paper: 0.1; imitation: 0).
        oracle_temperature: Bradley-Terry temperature of the synthetic oracle on env returns (0: the better
            fragment, 0.5 on ties).
        oracle_sample: the oracle's label is a 0/1 draw from its probability (``True``) or the probability itself.
        use_demos: demo fragments join the pool that fragments are cut from.
        demo_fraction: with demos in the pool, the chance that a fragment is cut from the demos.
        seed: seeds SB3, the envs, the reward net, the fragments and the oracle.
        torch_threads: torch threads while learning (``None``: torch's setting).
    """

    steps: int = 100_000
    comparisons: int = 200
    fragment_length: int = 50
    iterations: int = 5
    initial_comparison_frac: float = 0.1
    initial_epoch_multiplier: float = 10.0
    query_schedule: str = "hyperbolic"
    transition_oversampling: float = 1.0
    algo: str = "auto"
    n_envs: int | None = None
    hyperparameters: dict | None = None
    net_arch: tuple[int, ...] | None = None
    terminal: str = "absorbing"
    normalize_reward: bool = True
    reward_epochs: int = 20
    reward_batch_size: int = 32
    reward_lr: float = 1e-3
    reward_weight_decay: float = 0.01
    hidden: tuple[int, ...] = (32, 32)
    activation: str = "relu"
    actions: bool = False
    noise_prob: float = 0.0
    oracle_temperature: float = 1.0
    oracle_sample: bool = True
    use_demos: bool = True
    demo_fraction: float = 0.5
    seed: int = 0
    torch_threads: int | None = 1

    def __post_init__(self):
        def bad(name, want):
            raise ValueError(f"PreferenceConfig.{name} must be {want}, got {getattr(self, name)!r}")

        def integer(name, low):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                bad(name, f"an integer ≥ {low}")

        def number(name, ok, want):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not math.isfinite(v) or not ok(v):
                bad(name, want)

        for name, low in (("steps", 0), ("comparisons", 0), ("fragment_length", 1), ("iterations", 1),
                          ("reward_epochs", 1), ("reward_batch_size", 1)):
            integer(name, low)
        number("initial_comparison_frac", lambda v: 0 <= v <= 1, "a number in [0, 1]")
        number("initial_epoch_multiplier", lambda v: v > 0, "a positive number")
        number("transition_oversampling", lambda v: v > 0, "a positive number")
        number("reward_lr", lambda v: v > 0, "a positive number")
        number("reward_weight_decay", lambda v: v >= 0, "a number ≥ 0")
        number("noise_prob", lambda v: 0 <= v < 1, "a number in [0, 1)")
        number("oracle_temperature", lambda v: v >= 0, "a number ≥ 0")
        number("demo_fraction", lambda v: 0 <= v <= 1, "a number in [0, 1]")
        if self.query_schedule not in QUERY_SCHEDULES:
            bad("query_schedule", f"one of {tuple(QUERY_SCHEDULES)}")
        if self.algo not in AGENT_ALGOS:
            bad("algo", f"one of {AGENT_ALGOS}")
        if self.n_envs is not None:
            integer("n_envs", 1)
        if self.terminal not in ("absorbing", "plain"):
            bad("terminal", "'absorbing' or 'plain'")
        if self.activation not in ("relu", "tanh", "elu"):
            bad("activation", "'relu', 'tanh' or 'elu'")
        try:
            self.hidden = tuple(int(h) for h in self.hidden)
        except (TypeError, ValueError):
            bad("hidden", "a sequence of positive layer sizes")
        if any(h < 1 for h in self.hidden):
            bad("hidden", "a sequence of positive layer sizes")
        if self.net_arch is not None:
            try:
                self.net_arch = tuple(int(h) for h in self.net_arch)
            except (TypeError, ValueError):
                bad("net_arch", "a sequence of positive layer sizes or None")
            if any(h < 1 for h in self.net_arch):
                bad("net_arch", "a sequence of positive layer sizes or None")
        if self.hyperparameters is not None and not isinstance(self.hyperparameters, dict):
            bad("hyperparameters", "a dict of SB3 keyword arguments or None")
        if self.hyperparameters and "replay_buffer_class" in self.hyperparameters:
            raise ValueError("PreferenceConfig.hyperparameters: replay_buffer_class is the learner's own (it relabels "
                             "the replay buffer with each new reward); leave it out")
        for name in ("oracle_sample", "use_demos", "actions", "normalize_reward"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                bad(name, "True or False")
        integer("seed", 0)
        if self.torch_threads is not None:
            integer("torch_threads", 1)


def query_schedule(comparisons: int, iterations: int, initial_frac: float = 0.1, schedule: str = "hyperbolic") -> list[int]:
    """Comparisons per round: ``[initial] + shares``, ``initial = max(1, int(comparisons * initial_frac))`` (0
    without comparisons) and the rest spread over ``iterations`` in proportion to ``schedule(t)`` at ``t =
    linspace(0, 1, iterations)``, rounded so that they sum up exactly (largest remainders first).

    Example:
        >>> query_schedule(200, 5)
        [20, 51, 41, 34, 29, 25]
    """
    if comparisons <= 0:
        return [0] * (iterations + 1)
    initial = min(comparisons, max(1, int(comparisons * initial_frac)))
    rest = comparisons - initial
    fn = QUERY_SCHEDULES[schedule]
    w = np.array([fn(float(t)) for t in np.linspace(0.0, 1.0, iterations)])
    x = w / w.sum() * rest
    shares = np.floor(x).astype(int)
    short = rest - int(shares.sum())
    order = np.argsort(-(x - shares), kind="stable")
    shares[order[:short]] += 1
    return [initial] + shares.tolist()


# --------------------------------------------------------------------------------------------------- data


@dataclass
class Trajectory:
    """One episode (or the part of one) to cut fragments from.

    Attributes:
        observations: ``(T+1, *obs_shape)``, the observation after the last step included.
        actions: ``(T, *act_shape)``.
        rewards: ``(T,)`` the env's rewards (what the synthetic oracle sums).
        terminated: the episode ended in a terminal state (its fragments may run on into the absorbing state).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool = False

    def __post_init__(self):
        self.observations = np.asarray(self.observations)
        self.actions = np.asarray(self.actions)
        self.rewards = np.asarray(self.rewards, dtype=np.float64).reshape(-1)
        T = len(self.actions)
        if len(self.observations) != T + 1 or len(self.rewards) != T:
            raise ValueError(f"Trajectory: {T} actions need {T + 1} observations and {T} rewards, "
                             f"got {len(self.observations)} and {len(self.rewards)}")
        self.terminated = bool(self.terminated)

    def __len__(self) -> int:
        return len(self.actions)

    def starts(self, fragment_length: int) -> int:
        """How many fragments of ``fragment_length`` start in it: every step of a terminated episode (the steps past
        its end are absorbing), ``T - L + 1`` of any other."""
        if self.terminated:
            return len(self)
        return max(len(self) - fragment_length + 1, 0)


def trajectories_from_demos(demos: Demonstrations) -> list[Trajectory]:
    """The demos' episodes as :class:`Trajectory` objects (their recorded rewards, terminated flags)."""
    return [Trajectory(ep.observations, ep.actions, ep.rewards, ep.terminated) for ep in demos.episodes if len(ep)]


@dataclass
class Fragments:
    """``n`` fragments of ``L`` steps: ``obs, acts, next_obs`` ``(n, L, ...)``, ``absorbing (n, L) bool`` (the step
    lies past its episode's terminal step; its ``obs`` and ``next_obs`` are the terminal observation, its action the
    last one taken) and ``returns (n,)`` (the env's reward summed over the fragment; absorbing steps pay 0)."""

    obs: np.ndarray
    acts: np.ndarray
    next_obs: np.ndarray
    absorbing: np.ndarray
    returns: np.ndarray

    def __len__(self) -> int:
        return len(self.returns)

    def take(self, idx: np.ndarray) -> "Fragments":
        return Fragments(self.obs[idx], self.acts[idx], self.next_obs[idx], self.absorbing[idx], self.returns[idx])


def cut_fragments(trajectories: Sequence[Trajectory], count: int, fragment_length: int,
                  rng: np.random.Generator) -> Fragments:
    """``count`` fragments of ``fragment_length`` steps, drawn with replacement uniformly among all the fragments the
    trajectories hold (:meth:`Trajectory.starts`): a trajectory is picked in proportion to its number of starts,
    then a start uniformly. A terminated episode's fragment that runs past its end continues in the absorbing state.

    Raises:
        ValueError: no trajectory holds a fragment of this length (all too short and none terminated).
    """
    L = int(fragment_length)
    trajs = [t for t in trajectories if t.starts(L) > 0]
    if count > 0 and not trajs:
        longest = max((len(t) for t in trajectories), default=0)
        raise ValueError(f"fragment_length={L}: no trajectory is long enough to cut a fragment from (the longest of "
                         f"{len(trajectories)} has {longest} steps and none ended in a terminal state); "
                         "use a shorter fragment_length")
    if count <= 0:
        t0 = trajectories[0] if trajectories else None
        shape_o = t0.observations.shape[1:] if t0 is not None else ()
        shape_a = t0.actions.shape[1:] if t0 is not None else ()
        od = t0.observations.dtype if t0 is not None else np.float64
        ad = t0.actions.dtype if t0 is not None else np.float64
        return Fragments(np.zeros((0, L, *shape_o), od), np.zeros((0, L, *shape_a), ad), np.zeros((0, L, *shape_o), od),
                         np.zeros((0, L), bool), np.zeros(0))
    weights = np.array([t.starts(L) for t in trajs], dtype=np.float64)
    which = rng.choice(len(trajs), size=count, p=weights / weights.sum())
    obs, acts, nxt, absorbing, returns = [], [], [], [], []
    for k in which:
        t = trajs[k]
        s = int(rng.integers(0, t.starts(L)))
        T = len(t)
        real = min(L, T - s)
        idx = np.arange(s, s + real)
        o, a, n = t.observations[idx], t.actions[idx], t.observations[idx + 1]
        mask = np.zeros(L, bool)
        if real < L:  # past a terminal step: the absorbing state, at the terminal observation
            pad = L - real
            mask[real:] = True
            last_o = t.observations[T][None].repeat(pad, axis=0)
            o = np.concatenate([o, last_o])
            n = np.concatenate([n, last_o])
            a = np.concatenate([a, t.actions[T - 1][None].repeat(pad, axis=0)])
        obs.append(o)
        acts.append(a)
        nxt.append(n)
        absorbing.append(mask)
        returns.append(float(t.rewards[idx].sum()))
    return Fragments(np.stack(obs), np.stack(acts), np.stack(nxt), np.stack(absorbing), np.array(returns))


def synthetic_preferences(returns1: np.ndarray, returns2: np.ndarray, *, temperature: float = 1.0, sample: bool = True,
                          rng: np.random.Generator | None = None, threshold: float = 50.0) -> np.ndarray:
    """The synthetic oracle: ``P(1 preferred) = 1 / (1 + exp((R2 - R1) / temperature))`` on the env returns
    (the difference clipped to ``±threshold``), a 0/1 draw from it when ``sample``; temperature 0 prefers the
    larger return (0.5 on ties).

    Example:
        >>> synthetic_preferences(np.array([3.0, 1.0, 2.0]), np.array([1.0, 3.0, 2.0]), temperature=0).tolist()
        [1.0, 0.0, 0.5]
    """
    r1, r2 = np.asarray(returns1, np.float64), np.asarray(returns2, np.float64)
    if temperature == 0:
        return (np.sign(r1 - r2) + 1.0) / 2.0
    p = 1.0 / (1.0 + np.exp(np.clip((r2 - r1) / temperature, -threshold, threshold)))
    if not sample:
        return p
    if rng is None:
        raise ValueError("synthetic_preferences: sample=True needs rng")
    return rng.binomial(1, p).astype(np.float64)


def _serialize(space: gym.Space | None) -> str | None:
    from minari.serialization import serialize_space  # lazy: heavy dependency, imported where used

    return None if space is None else serialize_space(space)


def _deserialize(text: str | None, where: str) -> gym.Space | None:
    from minari.serialization import deserialize_space  # lazy: heavy dependency, imported where used

    if text is None:
        return None
    try:
        return deserialize_space(text)
    except Exception as e:
        raise PreferenceFileError(f"{where}: cannot read its space {text!r} ({type(e).__name__}: {e})") from None


def _space_shape(space: gym.Space) -> tuple[int, ...]:
    if isinstance(space, gym.spaces.Discrete):
        return ()
    if isinstance(space, gym.spaces.Box):
        return tuple(space.shape)
    raise PreferenceFileError(f"preferences support Box and Discrete spaces, got {space}")


@dataclass
class PreferenceDataset:
    """Pairs of trajectory fragments with a preference in ``[0, 1]`` (1: the first is preferred, 0: the second, 0.5:
    equally good).

    Attributes:
        obs1, acts1, next_obs1: the first fragments, ``(N, L, *obs_shape)``, ``(N, L, *act_shape)``,
            ``(N, L, *obs_shape)``; a Discrete space's entries are integers ``(N, L)``.
        obs2, acts2, next_obs2: the second fragments, the same shapes.
        preference: ``(N,)`` in ``[0, 1]``.
        absorbing1, absorbing2: ``(N, L) bool``, the steps past the episode's terminal step (a suffix of the
            fragment); ``None``: none.
        returns1, returns2: ``(N,)`` the env's return of each fragment (what the synthetic oracle compared; ``nan``
            where unknown), or ``None`` (labels from people).
        observation_space, action_space: the env's spaces (checked against the env the reward is learned in), or
            ``None``.

    :meth:`save` writes the preferences file, :meth:`load` reads and validates one (format:
    ``docs/algorithms/preferences.md``).

    Raises:
        PreferenceFileError: missing arrays, shapes that disagree, preferences outside ``[0, 1]``, NaN or inf.
    """

    obs1: np.ndarray
    acts1: np.ndarray
    next_obs1: np.ndarray
    obs2: np.ndarray
    acts2: np.ndarray
    next_obs2: np.ndarray
    preference: np.ndarray
    absorbing1: np.ndarray | None = None
    absorbing2: np.ndarray | None = None
    returns1: np.ndarray | None = None
    returns2: np.ndarray | None = None
    observation_space: gym.Space | None = None
    action_space: gym.Space | None = None
    source: str = field(default="preference dataset", repr=False, compare=False)

    def __post_init__(self):
        where = self.source
        for k in _FRAGMENT_KEYS:
            v = getattr(self, k)
            if v is None:
                raise PreferenceFileError(f"{where}: {k} is missing")
            setattr(self, k, np.asarray(v))
        if self.obs1.ndim < 2:
            raise PreferenceFileError(f"{where}: obs1 must have shape (N, L, ...), got {self.obs1.shape}")
        N, L = self.obs1.shape[:2]
        pref = np.asarray(self.preference)
        if pref.dtype.kind not in "fiub" or pref.shape != (N,):
            raise PreferenceFileError(f"{where}: preference must be numbers of shape (N,) = ({N},), got {pref.dtype} {pref.shape}")
        pref = pref.astype(np.float64)
        if not np.all(np.isfinite(pref)) or np.any((pref < 0) | (pref > 1)):
            bad = pref[~(np.isfinite(pref) & (pref >= 0) & (pref <= 1))][:3]
            raise PreferenceFileError(f"{where}: preference must lie in [0, 1] (1: the first fragment is preferred), got {bad.tolist()}")
        self.preference = pref
        for i in ("1", "2"):
            o, a, n = getattr(self, "obs" + i), getattr(self, "acts" + i), getattr(self, "next_obs" + i)
            if o.shape[:2] != (N, L) or a.shape[:2] != (N, L) or n.shape[:2] != (N, L):
                raise PreferenceFileError(f"{where}: obs{i} {o.shape}, acts{i} {a.shape}, next_obs{i} {n.shape} must all "
                                          f"start with (N, L) = ({N}, {L}) as obs1 does")
            if n.shape != o.shape or o.shape[2:] != self.obs1.shape[2:] or a.shape[2:] != self.acts1.shape[2:]:
                raise PreferenceFileError(f"{where}: obs{i} {o.shape}, next_obs{i} {n.shape}, acts{i} {a.shape} disagree "
                                          f"with obs1 {self.obs1.shape}, acts1 {self.acts1.shape}")
            for name, arr in (("obs", o), ("acts", a), ("next_obs", n)):
                if arr.dtype.kind not in "fiub":
                    raise PreferenceFileError(f"{where}: {name}{i} must be numeric, got dtype {arr.dtype}")
                if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                    raise PreferenceFileError(f"{where}: {name}{i} contains NaN or inf")
            m = getattr(self, "absorbing" + i)
            m = np.zeros((N, L), bool) if m is None else np.asarray(m)
            if m.shape != (N, L) or m.dtype.kind not in "bui":
                raise PreferenceFileError(f"{where}: absorbing{i} must be booleans of shape (N, L) = ({N}, {L}), got {m.dtype} {m.shape}")
            m = m.astype(bool)
            if np.any(m[:, :-1] & ~m[:, 1:]):
                raise PreferenceFileError(f"{where}: absorbing{i} must be a suffix of each fragment (once absorbing, "
                                          "every later step is)")
            setattr(self, "absorbing" + i, m)
        r1, r2 = self.returns1, self.returns2
        if (r1 is None) != (r2 is None):
            raise PreferenceFileError(f"{where}: returns1 and returns2 go together (give both or neither)")
        if r1 is not None:
            r1, r2 = np.asarray(r1, np.float64), np.asarray(r2, np.float64)
            if r1.shape != (N,) or r2.shape != (N,):
                raise PreferenceFileError(f"{where}: returns1 {r1.shape} and returns2 {r2.shape} must have shape (N,) = ({N},)")
            self.returns1, self.returns2 = r1, r2
        self.check_spaces(self.observation_space, self.action_space)

    def __len__(self) -> int:
        return len(self.preference)

    @property
    def fragment_length(self) -> int:
        return int(self.obs1.shape[1])

    def check_spaces(self, observation_space: gym.Space | None, action_space: gym.Space | None, what: str | None = None) -> None:
        """Raise :class:`PreferenceFileError` if the fragments' shapes (or integer ranges) do not fit these spaces."""
        where = what or self.source
        for name, space, keys in (("observation", observation_space, ("obs1", "next_obs1", "obs2", "next_obs2")),
                                  ("action", action_space, ("acts1", "acts2"))):
            if space is None:
                continue
            shape = _space_shape(space)
            for k in keys:
                arr = getattr(self, k)
                if arr.shape[2:] != shape:
                    raise PreferenceFileError(f"{where}: {k} has per-step shape {arr.shape[2:]}, the {name} space {space} "
                                              f"needs {shape}")
                if isinstance(space, gym.spaces.Discrete) and arr.size:
                    lo, hi = int(space.start), int(space.start) + int(space.n) - 1
                    if arr.dtype.kind == "f" and not np.all(arr == np.round(arr)) or arr.min() < lo or arr.max() > hi:
                        raise PreferenceFileError(f"{where}: {k} must hold integers in [{lo}, {hi}] for the {name} space {space}")

    def fragments(self, which: int) -> Fragments:
        """The first (``which=1``) or second fragments (returns ``nan`` where unknown)."""
        i = str(which)
        r = getattr(self, "returns" + i)
        return Fragments(getattr(self, "obs" + i), getattr(self, "acts" + i), getattr(self, "next_obs" + i),
                         getattr(self, "absorbing" + i), np.full(len(self), np.nan) if r is None else r)

    @classmethod
    def from_fragments(cls, first: Fragments, second: Fragments, preference: np.ndarray, *,
                       observation_space: gym.Space | None = None, action_space: gym.Space | None = None) -> "PreferenceDataset":
        """Pairs ``(first[k], second[k])`` with their preferences (returns kept unless all are unknown)."""
        known = np.any(np.isfinite(first.returns)) or np.any(np.isfinite(second.returns))
        return cls(first.obs, first.acts, first.next_obs, second.obs, second.acts, second.next_obs, preference,
                   first.absorbing, second.absorbing, first.returns if known else None, second.returns if known else None,
                   observation_space, action_space)

    def concat(self, other: "PreferenceDataset") -> "PreferenceDataset":
        """The pairs of both (``self``'s first); returns that only one of them has are ``nan`` (unknown) for the
        other's pairs."""
        if other.fragment_length != self.fragment_length:
            raise PreferenceFileError(f"cannot join preferences with fragments of {self.fragment_length} and "
                                      f"{other.fragment_length} steps")
        cat = lambda k: np.concatenate([getattr(self, k), getattr(other, k)])  # noqa: E731
        any_returns = self.returns1 is not None or other.returns1 is not None
        ret = lambda ds, k: getattr(ds, k) if getattr(ds, k) is not None else np.full(len(ds), np.nan)  # noqa: E731
        returns = [np.concatenate([ret(self, k), ret(other, k)]) if any_returns else None for k in ("returns1", "returns2")]
        return PreferenceDataset(*(cat(k) for k in _FRAGMENT_KEYS), cat("preference"), cat("absorbing1"), cat("absorbing2"),
                                 *returns, self.observation_space or other.observation_space,
                                 self.action_space or other.action_space)

    def subset(self, idx: Any) -> "PreferenceDataset":
        """The pairs at ``idx`` (an index array, a slice or a boolean mask)."""
        return PreferenceDataset(*(getattr(self, k)[idx] for k in _FRAGMENT_KEYS), self.preference[idx], self.absorbing1[idx],
                                 self.absorbing2[idx], None if self.returns1 is None else self.returns1[idx],
                                 None if self.returns2 is None else self.returns2[idx], self.observation_space, self.action_space)

    # ------------------------------------------------------------------------------------------ file
    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write the preferences file ``path`` (``.npz`` appended if missing) atomically; returns the path.

        Arrays: ``obs1, acts1, next_obs1, obs2, acts2, next_obs2, preference, absorbing1, absorbing2`` and, when
        known, ``returns1, returns2``; ``__meta__``: a JSON string with ``schema_version``, ``kind``
        (``"preferences"``), ``n_pairs``, ``fragment_length`` and the spaces (minari's serialisation, or ``null``).
        Read back with ``numpy.load(path, allow_pickle=False)`` or :meth:`load`.
        """
        path = pathlib.Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        meta = {"schema_version": PREFERENCES_SCHEMA_VERSION, "kind": PREFERENCES_KIND, "n_pairs": len(self),
                "fragment_length": self.fragment_length, "observation_space": _serialize(self.observation_space),
                "action_space": _serialize(self.action_space)}
        arrays = {k: getattr(self, k) for k in _FRAGMENT_KEYS + ("preference", "absorbing1", "absorbing2")}
        if self.returns1 is not None:
            arrays |= {"returns1": self.returns1, "returns2": self.returns2}
        return save_npz_atomic(path, {"__meta__": np.array(json.dumps(meta))} | arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PreferenceDataset":
        """Read and validate a preferences file written by :meth:`save` (or by hand, see the docs).

        Raises:
            FileNotFoundError: no such file.
            PreferenceFileError: not an npz file, no or a bad ``__meta__``, a newer schema, a missing array, shapes
                that disagree with each other or with the recorded spaces, preferences outside ``[0, 1]``.
        """
        path = pathlib.Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"preferences file {str(path)!r} does not exist")
        where = str(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except Exception as e:
            raise PreferenceFileError(f"{where}: not a readable preferences file (.npz without pickles): "
                                      f"{type(e).__name__}: {e}") from None
        if "__meta__" not in arrays:
            raise PreferenceFileError(f"{where}: not a preferences file (no __meta__ entry: a JSON string with "
                                      f"schema_version and kind {PREFERENCES_KIND!r})")
        try:
            meta = json.loads(str(arrays.pop("__meta__")))
        except json.JSONDecodeError as e:
            raise PreferenceFileError(f"{where}: __meta__ is not JSON ({e})") from None
        if not isinstance(meta, dict) or meta.get("kind") != PREFERENCES_KIND:
            raise PreferenceFileError(f"{where}: __meta__ kind must be {PREFERENCES_KIND!r}, got "
                                      f"{meta.get('kind') if isinstance(meta, dict) else meta!r}")
        version = meta.get("schema_version")
        if not isinstance(version, int) or version < 1:
            raise PreferenceFileError(f"{where}: __meta__ schema_version must be a positive integer, got {version!r}")
        if version > PREFERENCES_SCHEMA_VERSION:
            raise PreferenceFileError(f"{where}: preferences schema version {version} is newer than this irl-gym reads "
                                      f"({PREFERENCES_SCHEMA_VERSION}); upgrade irl-gym")
        missing = [k for k in _FRAGMENT_KEYS + ("preference",) if k not in arrays]
        if missing:
            raise PreferenceFileError(f"{where}: missing array(s) {missing}; a preferences file holds "
                                      f"{list(_FRAGMENT_KEYS) + ['preference']} (absorbing1/2, returns1/2 optional)")
        known = set(_FRAGMENT_KEYS) | {"preference", "absorbing1", "absorbing2", "returns1", "returns2"}
        extra = sorted(set(arrays) - known)
        if extra:
            raise PreferenceFileError(f"{where}: unknown array(s) {extra}; known: {sorted(known)}")
        obs_space = _deserialize(meta.get("observation_space"), where)
        act_space = _deserialize(meta.get("action_space"), where)
        ds = cls(*(arrays[k] for k in _FRAGMENT_KEYS), arrays["preference"], arrays.get("absorbing1"), arrays.get("absorbing2"),
                 arrays.get("returns1"), arrays.get("returns2"), obs_space, act_space, source=where)
        for key, value in (("n_pairs", len(ds)), ("fragment_length", ds.fragment_length)):
            if key in meta and meta[key] != value:
                raise PreferenceFileError(f"{where}: __meta__ says {key}={meta[key]!r}, the arrays hold {value}")
        ds.source = "preference dataset"
        return ds


# --------------------------------------------------------------------------------------------------- reward fit


def reward_features(reward: NeuralReward, obs: np.ndarray, acts: np.ndarray, next_obs: np.ndarray,
                    absorbing: np.ndarray) -> np.ndarray:
    """``(n, L, d)`` feature vectors of fragments (``(n, L, ...)`` arrays) under the reward's feature map, the
    absorbing steps mapped by :func:`irl_gym.features.absorbing_features`."""
    phi_map = make_feature_map(reward.feature_map)
    n, L = absorbing.shape
    flat = lambda x: x.reshape(n * L, *x.shape[2:])  # noqa: E731
    if hasattr(phi_map, "batch"):
        X = phi_map.batch(flat(obs), flat(acts), flat(next_obs))
    else:
        X = np.stack([phi_map(o, a, s) for o, a, s in zip(flat(obs), flat(acts), flat(next_obs))])
    X = np.asarray(X, dtype=np.float64)
    for k in np.flatnonzero(absorbing.reshape(-1)):
        X[k] = absorbing_features(phi_map, X[k])
    return X.reshape(n, L, -1)


def predicted_returns(reward: NeuralReward, dataset: PreferenceDataset) -> tuple[np.ndarray, np.ndarray]:
    """The reward's return of each fragment of ``dataset``: ``(R1 (N,), R2 (N,))``."""
    out = []
    for i in (1, 2):
        f = dataset.fragments(i)
        X = reward_features(reward, f.obs, f.acts, f.next_obs, f.absorbing)
        out.append(reward(X.reshape(-1, X.shape[-1])).reshape(X.shape[:2]).sum(axis=1) if len(f) else np.zeros(0))
    return out[0], out[1]


def _bt_loss(delta: torch.Tensor, y: torch.Tensor, noise_prob: float) -> torch.Tensor:
    """Mean cross-entropy of the labels ``y`` under ``P1 = noise/2 + (1 - noise) sigmoid(delta)``, in log space."""
    lsig1, lsig2 = torch.nn.functional.logsigmoid(delta), torch.nn.functional.logsigmoid(-delta)
    if noise_prob > 0:
        lo, keep = math.log(noise_prob / 2), math.log(1 - noise_prob)
        lsig1 = torch.logaddexp(torch.full_like(delta, lo), keep + lsig1)
        lsig2 = torch.logaddexp(torch.full_like(delta, lo), keep + lsig2)
    return -(y * lsig1 + (1 - y) * lsig2).mean()


def _metrics(delta: np.ndarray, y: np.ndarray, noise_prob: float) -> dict[str, float]:
    with torch.no_grad():
        loss = float(_bt_loss(torch.from_numpy(delta), torch.from_numpy(y), noise_prob))
    decided = y != 0.5
    acc = float(np.mean((delta[decided] > 0) == (y[decided] > 0.5))) if decided.any() else float("nan")
    return {"loss": loss, "accuracy": acc}


def fit_reward(reward: NeuralReward, dataset: PreferenceDataset, *, epochs: int = 3, batch_size: int = 32, lr: float = 1e-3,
               weight_decay: float = 0.01, noise_prob: float = 0.0, seed: int = 0,
               rng: np.random.Generator | None = None) -> dict[str, Any]:
    """Fit ``reward`` (in place) to the pairs of ``dataset`` by the Bradley-Terry cross-entropy.

    For a pair with fragment returns ``R1, R2`` under the net and label ``y`` (1: the first preferred), ``delta =
    R1 - R2``, ``P1 = noise_prob / 2 + (1 - noise_prob) sigmoid(delta)`` and the loss is
    ``-(y log P1 + (1 - y) log(1 - P1))``, averaged over a minibatch; AdamW over ``epochs`` shuffled passes.

    The net is trained on standardised inputs ``(x - mean) / std`` (the dataset's steps; a constant feature keeps
    std 1), and the standardisation is folded into its first layer before returning, so ``reward`` (and the file
    ``reward.save`` writes) is the trained function of the raw features.

    Args:
        reward: a :class:`irl_gym.rewards.NeuralReward` with its feature map.
        dataset: the pairs.
        epochs: passes over the pairs.
        batch_size: pairs per minibatch.
        lr: AdamW's learning rate.
        weight_decay: AdamW's weight decay.
        noise_prob: the preference model's chance of a random answer.
        seed: seeds the minibatch order (unless ``rng`` is given).
        rng: the generator of the minibatch order.

    Returns:
        ``{"loss", "accuracy", "epochs", "input_mean", "input_std"}``: the loss and accuracy of the trained net on
        the whole dataset (accuracy over the pairs not labelled 0.5: the sign of ``delta`` agrees with the label).
    """
    if not isinstance(reward, NeuralReward):
        raise ValueError(f"fit_reward needs a NeuralReward, got {type(reward).__name__}")
    if len(dataset) == 0:
        raise ValueError("fit_reward: the dataset holds no pairs")
    rng = rng if rng is not None else np.random.default_rng(seed)
    X1 = reward_features(reward, dataset.obs1, dataset.acts1, dataset.next_obs1, dataset.absorbing1)
    X2 = reward_features(reward, dataset.obs2, dataset.acts2, dataset.next_obs2, dataset.absorbing2)
    d = X1.shape[-1]
    if d != reward.dim:
        raise ValueError(f"fit_reward: the feature map gives {d} features, the reward takes {reward.dim}")
    steps = np.concatenate([X1.reshape(-1, d), X2.reshape(-1, d)])
    mu = steps.mean(axis=0)
    sd = steps.std(axis=0)
    sd = np.where(sd > 1e-8, sd, 1.0)
    first = reward.module.net[0]
    mu_t, sd_t = torch.from_numpy(mu), torch.from_numpy(sd)
    with torch.no_grad():  # the same function, parametrised for standardised inputs
        first.bias.add_(first.weight @ mu_t)
        first.weight.mul_(sd_t)
    T1 = torch.from_numpy((X1 - mu) / sd)
    T2 = torch.from_numpy((X2 - mu) / sd)
    y = torch.from_numpy(dataset.preference)
    L = X1.shape[1]
    net = reward.module
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    N = len(dataset)

    def deltas(idx):
        r1 = net(T1[idx].reshape(-1, d)).reshape(-1, L).sum(dim=1)
        r2 = net(T2[idx].reshape(-1, d)).reshape(-1, L).sum(dim=1)
        return r1 - r2

    try:
        net.train()
        for _ in range(int(epochs)):
            perm = rng.permutation(N)
            for s in range(0, N, batch_size):
                idx = torch.from_numpy(perm[s : s + batch_size])
                loss = _bt_loss(deltas(idx), y[idx], noise_prob)
                opt.zero_grad()
                loss.backward()
                opt.step()
        with torch.no_grad():
            final = deltas(torch.arange(N)).numpy().copy()
    finally:
        with torch.no_grad():  # fold the standardisation back into the first layer
            first.weight.div_(sd_t)
            first.bias.sub_(first.weight @ mu_t)
        net.eval()
    return _metrics(final, dataset.preference, noise_prob) | {"epochs": int(epochs), "input_mean": mu, "input_std": sd}


# --------------------------------------------------------------------------------------------------- the loop


class RunningNorm:
    """Running mean and variance of a stream of rewards (imitation's ``RunningNorm`` update: batch moments merged by
    count); ``normalize(r) = (r - mean) / sqrt(var + eps)``."""

    def __init__(self, eps: float = 1e-5):
        self.eps = float(eps)
        self.mean, self.var, self.count = 0.0, 1.0, 0.0

    def reset(self, values: np.ndarray) -> None:
        """Restart the statistics from ``values``."""
        v = np.asarray(values, np.float64).reshape(-1)
        self.mean, self.var, self.count = (float(v.mean()), float(v.var()), float(len(v))) if len(v) else (0.0, 1.0, 0.0)

    def update(self, values: np.ndarray) -> None:
        v = np.asarray(values, np.float64).reshape(-1)
        if not len(v):
            return
        bm, bv, bc = float(v.mean()), float(v.var()), float(len(v))
        tot = self.count + bc
        delta = bm - self.mean
        self.mean += delta * bc / tot
        self.var = (self.var * self.count + bv * bc + delta * delta * self.count * bc / tot) / tot
        self.count = tot

    def normalize(self, values: np.ndarray) -> np.ndarray:
        return (np.asarray(values, np.float64) - self.mean) / math.sqrt(self.var + self.eps)


class _AgentReward:
    """What the agent is paid for a batch of steps: the learned reward (normalised), plus the absorbing state's for
    the rest of the horizon on a terminal step."""

    def __init__(self, reward: NeuralReward, features: ObservationActionFeatures, norm: RunningNorm | None):
        self.reward, self.features, self.norm = reward, features, norm

    def __call__(self, phi: np.ndarray, rest: np.ndarray, update: bool) -> np.ndarray:
        r = self.reward(phi)
        if self.norm is not None:
            if update:
                self.norm.update(r)
            r = self.norm.normalize(r)
        ends = np.flatnonzero(rest > 0)
        if len(ends):
            abs_phi = np.stack([absorbing_features(self.features, phi[k]) for k in ends])
            r_abs = self.reward(abs_phi)
            if self.norm is not None:
                r_abs = self.norm.normalize(r_abs)
            r = r.copy()
            r[ends] += r_abs * rest[ends]
        return r


def _reward_venv(venv, pay: _AgentReward, *, terminal: str, gamma: float, horizon: int):
    """``venv`` (SB3) with its reward replaced by ``pay`` and its finished episodes kept (env rewards) for
    :meth:`pop`."""
    from stable_baselines3.common.vec_env import VecEnvWrapper  # lazy: heavy dependency, imported where used

    class PreferenceRewardVecEnv(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.finished: list[Trajectory] = []
            self.episode_returns: list[float] = []
            n = self.num_envs
            self._t = np.zeros(n, dtype=np.int64)
            self._eps: list[dict] = [self._new(None) for _ in range(n)]
            self._last_obs = None
            self._actions = None

        @staticmethod
        def _new(obs):
            return {"obs": [] if obs is None else [np.array(obs)], "acts": [], "rews": []}

        def reset(self):
            obs = self.venv.reset()
            self._last_obs = obs
            self._t[:] = 0
            self._eps = [self._new(o) for o in obs]
            return obs

        def step_async(self, actions):
            self._actions = np.asarray(actions)
            self.venv.step_async(actions)

        def step_wait(self):
            obs, env_rews, dones, infos = self.venv.step_wait()
            next_obs = np.array(obs, copy=True)
            for i, (done, info) in enumerate(zip(dones, infos)):
                if done and info.get("terminal_observation") is not None:
                    next_obs[i] = info["terminal_observation"]
            phi = np.asarray(pay.features.batch(self._last_obs, self._actions, next_obs), dtype=np.float64)
            self._t += 1
            terminated = np.array([bool(d) and not info.get("TimeLimit.truncated", False) for d, info in zip(dones, infos)])
            rest = np.zeros(self.num_envs)
            if terminal == "absorbing":
                for i in np.flatnonzero(terminated):
                    remaining = max(horizon - int(self._t[i]), 0)
                    rest[i] = float(remaining) if gamma == 1.0 else float((gamma - gamma ** (remaining + 1)) / (1 - gamma))
            rews = pay(phi, rest, update=True)
            for i, info in enumerate(infos):
                ep = self._eps[i]
                ep["acts"].append(np.array(self._actions[i]))
                ep["rews"].append(float(env_rews[i]))
                ep["obs"].append(np.array(next_obs[i]))
                info["env_reward"] = float(env_rews[i])
                info["features"] = phi[i]
                info["absorbing_rest"] = float(rest[i])
                if dones[i]:
                    self.finished.append(Trajectory(np.stack(ep["obs"]), np.stack(ep["acts"]), np.array(ep["rews"]),
                                                    bool(terminated[i])))
                    self.episode_returns.append(float(np.sum(ep["rews"])))
                    self._eps[i] = self._new(obs[i])
                    self._t[i] = 0
            self._last_obs = obs
            return obs, rews.astype(np.float32), dones, infos

        def pop(self, steps: int) -> list[Trajectory]:
            """The most recent finished episodes, enough for ``steps`` steps (all of them if fewer); the buffer is
            emptied."""
            out, total = [], 0
            for traj in reversed(self.finished):
                if total >= steps:
                    break
                out.append(traj)
                total += len(traj)
            self.finished = []
            return out

        def usable(self, fragment_length: int) -> bool:
            """Whether the episodes kept (finished or under way) hold a fragment of ``fragment_length`` steps."""
            return any(t.starts(fragment_length) > 0 for t in self.finished) or any(
                len(ep["acts"]) >= fragment_length for ep in self._eps)

        def partial(self) -> list[Trajectory]:
            """The episodes under way, as trajectories that have not ended."""
            return [Trajectory(np.stack(ep["obs"]), np.stack(ep["acts"]), np.array(ep["rews"]), False)
                    for ep in self._eps if ep["acts"]]

    return PreferenceRewardVecEnv(venv)


def _relabel_buffer_class():
    """An SB3 ``ReplayBuffer`` that keeps each step's features and absorbing factor, so that its rewards can be
    recomputed with a new reward (imitation relabels off-policy replay with the current reward net too)."""
    from stable_baselines3.common.buffers import ReplayBuffer  # lazy: heavy dependency, imported where used

    class RelabelledReplayBuffer(ReplayBuffer):
        def __init__(self, *args, feature_dim: int = 1, **kwargs):
            super().__init__(*args, **kwargs)
            self.phi = np.zeros((self.buffer_size, self.n_envs, int(feature_dim)))
            self.rest = np.zeros((self.buffer_size, self.n_envs))

        def add(self, obs, next_obs, action, reward, done, infos):
            self.phi[self.pos] = np.stack([info["features"] for info in infos])
            self.rest[self.pos] = [info["absorbing_rest"] for info in infos]
            super().add(obs, next_obs, action, reward, done, infos)

        def relabel(self, pay: _AgentReward) -> None:
            n = self.buffer_size if self.full else self.pos
            if n:
                d = self.phi.shape[-1]
                r = pay(self.phi[:n].reshape(-1, d), self.rest[:n].reshape(-1), update=False)
                self.rewards[:n] = r.reshape(n, self.n_envs).astype(self.rewards.dtype)

    return RelabelledReplayBuffer


@dataclass
class PreferenceResult:
    """What :func:`learn_preferences` returns.

    Attributes:
        reward: the learned :class:`irl_gym.rewards.NeuralReward` over
            :class:`irl_gym.features.ObservationActionFeatures` (``.env`` = the env config), ready for ``.save``.
        policy: the SB3 agent trained in the loop on the learned reward (its training envs are closed; give it an
            env with ``set_env`` to train it further).
        dataset: every comparison, the given ones first, then the oracle's in the order asked.
        history: one dict per round: ``round``, ``new_comparisons``, ``comparisons`` (in the dataset),
            ``oracle_comparisons`` (so far), ``reward_loss``, ``reward_accuracy``, ``reward_epochs`` (of this
            round's fit; ``None`` without one), ``agent_steps`` (so far), ``agent_env_return`` (mean env return of
            the agent's episodes that ended during this round's training; ``None`` without any),
            ``agent_episodes``, ``elapsed_s``.
        timings_s: wall seconds of ``sampling`` (extra rollouts), ``reward_fit``, ``agent`` and ``total``.
    """

    reward: NeuralReward
    policy: Any
    dataset: PreferenceDataset
    history: list[dict]
    timings_s: dict = field(default_factory=dict)


def _agent_algo(algo: str, action_space: gym.Space) -> str:
    if algo == "auto":
        return "ppo" if isinstance(action_space, gym.spaces.Discrete) else "sac"
    check_algo_fits(algo, action_space)
    return algo


def learn_preferences(demos: Demonstrations | None, env_config: dict, config: PreferenceConfig | None = None, *,
                      preferences: PreferenceDataset | str | os.PathLike | None = None,
                      progress: bool = False) -> PreferenceResult:
    """Learn a reward from preferences between trajectory fragments, training an SB3 agent on it in the loop.

    Round 0 cuts fragments from the untrained agent's rollouts (and the demos), asks the oracle about
    ``initial_comparison_frac`` of the comparisons and fits the reward ``initial_epoch_multiplier`` times longer;
    each of the ``iterations`` rounds after it cuts fragments from the agent's most recent episodes, asks its share
    of the comparisons (``query_schedule``) and refits on all pairs so far. After each round's fit the agent trains
    (``model.learn(..., reset_num_timesteps=False)``) on the current reward; ``steps`` are spread evenly over the
    ``iterations + 1`` rounds. SAC's replay buffer is relabelled with each new reward.

    Args:
        demos: demonstrations whose episodes join the pool of fragments (``use_demos``), or ``None``.
        env_config: the env (:mod:`irl_gym.envspec`); its reward is the synthetic oracle's.
        config: the options (:class:`PreferenceConfig`).
        preferences: labelled pairs (a :class:`PreferenceDataset` or a preferences file) trained on from round 0,
            e.g. people's labels; with ``comparisons=0`` the reward is learned from them alone.
        progress: show a progress bar over the agent's steps.

    Raises:
        ValueError: a bad config, nothing to learn from (no comparisons and no preferences), spaces of the demos or
            the preferences that differ from the env's, fragments of a length other than ``fragment_length``.
        FileNotFoundError, PreferenceFileError: a missing or malformed preferences file.
    """
    from stable_baselines3.common.callbacks import BaseCallback  # lazy: heavy dependency, imported where used
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor  # lazy: heavy dependency, imported where used

    cfg = config or PreferenceConfig()
    if not isinstance(cfg, PreferenceConfig):
        raise ValueError(f"config must be a PreferenceConfig, got {type(cfg).__name__}")
    t_start = time.perf_counter()
    probe = make_env(env_config)
    obs_space, act_space = probe.observation_space, probe.action_space
    horizon = horizon_of(probe, 1000)
    if demos is not None:
        check_spaces(demos.observation_space, demos.action_space, probe, what="demonstrations")
    probe.close()
    algo = _agent_algo(cfg.algo, act_space)
    given = None
    if preferences is not None:
        given = preferences if isinstance(preferences, PreferenceDataset) else PreferenceDataset.load(preferences)
        where = "preferences" if isinstance(preferences, PreferenceDataset) else str(preferences)
        given.check_spaces(obs_space, act_space, what=f"{where} (against the env's spaces)")
        for name, mine, theirs in (("observation_space", given.observation_space, obs_space),
                                   ("action_space", given.action_space, act_space)):
            if mine is not None and _serialize(mine) != _serialize(theirs):
                raise PreferenceFileError(f"{where}: {name} {mine} does not match the env's {theirs}")
        if cfg.comparisons > 0 and given.fragment_length != cfg.fragment_length:
            raise ValueError(f"PreferenceConfig.fragment_length is {cfg.fragment_length}, the preferences' fragments "
                             f"have {given.fragment_length} steps: set fragment_length={given.fragment_length} to add "
                             "the oracle's comparisons to them")
        if len(given) == 0:
            given = None
    if cfg.comparisons == 0 and given is None:
        raise ValueError("PreferenceConfig.comparisons is 0 and no preferences are given: nothing to learn from")

    phi = ObservationActionFeatures(obs_space, act_space, use_next_obs=True, absorbing_indicator=True, actions=cfg.actions)
    reward = NeuralReward(phi.names, cfg.hidden, cfg.activation, feature_map=phi.config(), seed=cfg.seed)
    reward.env = env_config
    norm = RunningNorm() if cfg.normalize_reward else None
    pay = _AgentReward(reward, phi, norm)
    rng = np.random.default_rng(cfg.seed)
    demo_trajs = trajectories_from_demos(demos) if (cfg.use_demos and demos is not None) else []
    schedule = query_schedule(cfg.comparisons, cfg.iterations, cfg.initial_comparison_frac, cfg.query_schedule)
    rounds = cfg.iterations + 1

    hyper = dict(cfg.hyperparameters or {})
    gamma = float(hyper.get("gamma", 0.99))
    n_envs = cfg.n_envs or (8 if algo == "ppo" else 1)
    if algo == "ppo":
        hyper.setdefault("n_steps", max(2048 // n_envs, 2))
    else:
        hyper["replay_buffer_class"] = _relabel_buffer_class()
        hyper["replay_buffer_kwargs"] = {"feature_dim": phi.dim}

    def make(i):
        def thunk():
            env = make_env(env_config)
            env.reset(seed=cfg.seed + i)
            return env
        return thunk

    venv = _reward_venv(VecMonitor(DummyVecEnv([make(i) for i in range(n_envs)])), pay, terminal=cfg.terminal,
                        gamma=gamma, horizon=horizon)
    sampler = _reward_venv(DummyVecEnv([make(10_000 + i) for i in range(n_envs)]), pay, terminal=cfg.terminal,
                           gamma=gamma, horizon=horizon)
    policy_kwargs = {} if cfg.net_arch is None else {"net_arch": list(cfg.net_arch)}
    timings = {"sampling": 0.0, "reward_fit": 0.0, "agent": 0.0}
    bar = tqdm(total=cfg.steps, desc="preferences", unit="step", disable=not progress)

    class Bar(BaseCallback):
        def _on_step(self) -> bool:
            bar.update(self.training_env.num_envs)
            return True

    def sample(model, need: int) -> list[Trajectory]:
        """Rollouts of the agent (stochastic) in the sampling envs, at least ``need`` steps and at least one fragment."""
        t0 = time.perf_counter()
        sampler.seed(int(rng.integers(2**31 - 1)))
        obs = sampler.reset()
        taken = 0
        while taken < need or not sampler.usable(cfg.fragment_length):
            if taken >= need + n_envs * max(horizon, cfg.fragment_length):
                raise ValueError(f"PreferenceConfig.fragment_length={cfg.fragment_length}: the agent's episodes are too "
                                 f"short to cut a fragment from ({taken} steps sampled); use a shorter fragment_length")
            actions, _ = model.predict(obs, deterministic=False)
            obs, _, _, _ = sampler.step(actions)
            taken += n_envs
        out = sampler.pop(10**18) + sampler.partial()
        timings["sampling"] += time.perf_counter() - t0
        return out

    def fragments_for(model, n_pairs: int) -> PreferenceDataset:
        need = math.ceil(cfg.transition_oversampling * 2 * n_pairs * cfg.fragment_length)
        trajs = venv.pop(need)
        have = sum(len(t) for t in trajs)
        if have < need or not any(t.starts(cfg.fragment_length) for t in trajs):
            trajs = trajs + sample(model, need - have if have < need else need)
        from_demos = rng.random(2 * n_pairs) < cfg.demo_fraction if demo_trajs else np.zeros(2 * n_pairs, bool)
        fa = cut_fragments(trajs, int((~from_demos).sum()), cfg.fragment_length, rng)
        fd = cut_fragments(demo_trajs, int(from_demos.sum()), cfg.fragment_length, rng)
        order = np.empty(2 * n_pairs, dtype=np.int64)  # positions in the concatenation [fa, fd]
        order[~from_demos] = np.arange(len(fa))
        order[from_demos] = len(fa) + np.arange(len(fd))
        parts = [f for f in (fa, fd) if len(f)]
        both = Fragments(*(np.concatenate([getattr(f, k) for f in parts])
                           for k in ("obs", "acts", "next_obs", "absorbing", "returns")))
        both = both.take(order)
        first, second = both.take(np.arange(0, 2 * n_pairs, 2)), both.take(np.arange(1, 2 * n_pairs, 2))
        labels = synthetic_preferences(first.returns, second.returns, temperature=cfg.oracle_temperature,
                                       sample=cfg.oracle_sample, rng=rng)
        return PreferenceDataset.from_fragments(first, second, labels, observation_space=obs_space, action_space=act_space)

    history: list[dict] = []
    dataset = given
    oracle = 0
    fitted = False
    model = None
    threads = torch.get_num_threads()
    try:
        if cfg.torch_threads:
            torch.set_num_threads(int(cfg.torch_threads))
        cls = sb3_class(algo)
        try:
            model = cls("MlpPolicy", venv, seed=cfg.seed, verbose=0, device="cpu", policy_kwargs=policy_kwargs, **hyper)
        except TypeError as e:
            raise ValueError(f"PreferenceConfig.hyperparameters: {algo.upper()} refused them: {e}") from None
        for i, n_pairs in enumerate(schedule):
            row: dict[str, Any] = {"round": i, "new_comparisons": int(n_pairs)}
            if n_pairs > 0:
                new = fragments_for(model, n_pairs)
                dataset = new if dataset is None else dataset.concat(new)
                oracle += n_pairs
            if n_pairs > 0 or not fitted:
                t0 = time.perf_counter()
                epochs = max(1, round(cfg.reward_epochs * (1.0 if fitted else cfg.initial_epoch_multiplier)))
                m = fit_reward(reward, dataset, epochs=epochs, batch_size=cfg.reward_batch_size, lr=cfg.reward_lr,
                               weight_decay=cfg.reward_weight_decay, noise_prob=cfg.noise_prob, rng=rng)
                fitted = True
                if norm is not None:  # the new reward's own scale, on the steps of the dataset
                    r1, r2 = predicted_steps(reward, dataset)
                    norm.reset(np.concatenate([r1[~dataset.absorbing1], r2[~dataset.absorbing2]]))
                buf = getattr(model, "replay_buffer", None)
                if buf is not None and hasattr(buf, "relabel"):
                    buf.relabel(pay)
                timings["reward_fit"] += time.perf_counter() - t0
                row |= {"reward_loss": m["loss"], "reward_accuracy": m["accuracy"], "reward_epochs": m["epochs"]}
            else:
                row |= {"reward_loss": None, "reward_accuracy": None, "reward_epochs": None}
            target = round(cfg.steps * (i + 1) / rounds)
            before = len(venv.episode_returns)
            todo = target - model.num_timesteps
            if todo > 0:
                t0 = time.perf_counter()
                model.learn(todo, reset_num_timesteps=False, callback=Bar(), progress_bar=False)
                timings["agent"] += time.perf_counter() - t0
            rets = venv.episode_returns[before:]
            row |= {"comparisons": len(dataset), "oracle_comparisons": oracle, "agent_steps": int(model.num_timesteps),
                    "agent_env_return": float(np.mean(rets)) if rets else None, "agent_episodes": len(rets),
                    "elapsed_s": time.perf_counter() - t_start}
            history.append(row)
            bar.set_postfix(round=i, pairs=len(dataset), acc=f"{row['reward_accuracy'] or float('nan'):.2f}",
                            ret=f"{row['agent_env_return'] or float('nan'):.1f}")
    finally:
        bar.close()
        venv.close()
        sampler.close()
        torch.set_num_threads(threads)
    if algo == "sac":  # a saved agent names plain SB3 classes only
        model.replay_buffer_class = None
        model.replay_buffer_kwargs = {}
    timings["total"] = time.perf_counter() - t_start
    return PreferenceResult(reward=reward, policy=model, dataset=dataset, history=history, timings_s=timings)


def predicted_steps(reward: NeuralReward, dataset: PreferenceDataset) -> tuple[np.ndarray, np.ndarray]:
    """The reward of every step of the first and of the second fragments: ``((N, L), (N, L))``."""
    out = []
    for i in (1, 2):
        f = dataset.fragments(i)
        X = reward_features(reward, f.obs, f.acts, f.next_obs, f.absorbing)
        out.append(reward(X.reshape(-1, X.shape[-1])).reshape(X.shape[:2]))
    return out[0], out[1]
