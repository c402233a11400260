"""Beam search over discrete actions on deep-copied envs: plans under a learned cost (optionally
loss-augmented for MMP).

The env is deterministic given its reset seed and the actions, so an open-loop plan from the start state
is exactly executable: ``reset(seed)`` + the plan's actions reproduces the planned trajectory. Each depth
expands every beam node by every action on a deep copy of the unwrapped env (~1 ms per copy) and keeps
the ``beam`` cheapest nodes by accumulated cost

    sum_t [ w.phi_t - margin_scale * l_t ],   l_t = 1[(lane_t, speed_bin_t) != demo's at t] / H

(the demo's per-step (lane, speed bin) signature comes as the job's ``demo_signature``)

(``l`` only in loss-augmented mode). A node that terminates (crash) is completed at once, the absorbing state's
features (:func:`irl_gym.features.absorbing_features`) paid to the horizon, as in :mod:`irl_gym.trajectory.rollout`.
Nodes with the same ego (lane, speed bin, position to 0.5 m) are merged, keeping the cheaper.

A narrow beam of the cheapest nodes can run into a dead end: all of them fast and close behind slow traffic,
every continuation a crash, although a slightly more expensive node one step earlier had a way out. With
``reserve = k`` (job key, default 0) each depth also keeps the ``k`` cheapest *safe* nodes outside the
beam — safe meaning the ego can still shed its closing speed to the car ahead, and the car behind its
closing speed to the ego (:func:`irl_gym.highway.experts.can_shed`) — so a crash-free continuation stays in
the search. The reserve only adds candidates; the plan is still the cheapest completed node under the cost.

With ``crash = "infeasible"`` (job key; default ``"absorbing"``) crashed nodes are not plans: the result is the
cheapest crash-free completed node, and a crashed one (the cheapest) only when no crash-free node completes.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from irl_gym.features.base import absorbing_features
from irl_gym.highway.scene import ego_signature
from irl_gym.trajectory.rollout import Trajectory, get_env
from irl_gym.highway import scene
from irl_gym.highway.experts import can_shed
from irl_gym.features import make_feature_map
from irl_gym.rewards import reward_from_dict


@dataclass
class _Node:
    cost: float
    env: object
    phi: object
    obs: object
    actions: list
    feats: list
    sigs: list


def _available(u, n_actions: int) -> list[int]:
    """Actions that do something here (highway-env drops lane changes off the road and speed changes at
    the ends of the set-point range; those equal IDLE and need no expansion)."""
    try:
        return sorted(set(int(a) for a in u.action_type.get_available_actions()))
    except (AttributeError, NotImplementedError):
        return list(range(n_actions))


def _safe(u) -> bool:
    """Not crashed, and both the ego (to its leader) and its follower (to the ego) can still brake in time."""

    ego = u.vehicle
    if ego.crashed:
        return False
    view = scene.lane_view(u.road, ego, ego.lane_index)
    v = scene.forward_speed(ego)
    ok_front = not view.has_ahead or can_shed(view.ahead_gap, v - view.ahead_speed, min_gap=1.0)
    ok_rear = not view.has_behind or can_shed(view.behind_gap, view.behind_speed - v, min_gap=1.0)
    return ok_front and ok_rear


def plan(job: dict) -> Trajectory:
    """Beam-search plan. ``job``: ``domain`` (the highway domain's name), ``env_config, seed, options, features (map config), horizon, beam``, the
    cost as ``cost_weights`` (linear) or ``reward`` (a reward model's ``to_dict()``; cost = -reward), and,
    for loss-augmented planning, ``demo_signature`` (``(H, 2)`` lane and speed index per step) and ``margin_scale``."""

    env = get_env(job["domain"], job.get("env_config"))
    obs, _ = env.reset(seed=job["seed"], options=job.get("options"))
    root_env = copy.deepcopy(env.unwrapped)
    phi = make_feature_map(job["features"])
    phi.reset(root_env, obs)
    if "reward" in job:  # any reward model, as its to_dict(): cost = -reward

        model = reward_from_dict(job["reward"])
        step_cost = lambda x: -float(model(x[None])[0])  # noqa: E731
    else:
        w = np.asarray(job["cost_weights"], dtype=np.float64)
        step_cost = lambda x: float(w @ x)  # noqa: E731
    H, B, R = int(job["horizon"]), int(job.get("beam", 3)), int(job.get("reserve", 0))
    demo_sig = None if job.get("demo_signature") is None else [tuple(int(x) for x in row) for row in job["demo_signature"]]
    mscale = float(job.get("margin_scale", 1.0)) if demo_sig is not None else 0.0
    n_actions = int(env.action_space.n)

    def step_margin(t: int, sig: tuple[int, int]) -> float:
        if demo_sig is None:
            return 0.0
        return mscale * float(sig != demo_sig[t]) / H

    crash_mode = job.get("crash", "absorbing")
    if crash_mode not in ("absorbing", "infeasible"):
        raise ValueError(f"plan: job 'crash' must be 'absorbing' or 'infeasible', got {crash_mode!r}")
    infeasible = crash_mode == "infeasible"
    beam = [_Node(0.0, root_env, phi, obs, [], [], [])]
    done: list[_Node] = []
    crashed: list[_Node] = []
    for t in range(H):
        children: dict[tuple, _Node] = {}
        for node in beam:
            for a in _available(node.env, n_actions):
                e = copy.deepcopy(node.env)
                f = copy.deepcopy(node.phi)
                nobs, _, term, trunc, _ = e.step(a)
                x = f(node.obs, a, nobs, e)
                sig = ego_signature(e)
                c = node.cost + step_cost(x) - step_margin(t, sig)
                child = _Node(c, e, f, nobs, node.actions + [a], node.feats + [x], node.sigs + [sig])
                if term or trunc or t == H - 1:
                    if t + 1 < H:  # absorbing end: the absorbing state's features (and the last lane/speed) persist
                        c_abs = step_cost(absorbing_features(f, x) if term else x)
                        for k in range(t + 1, H):
                            child.cost += c_abs - step_margin(k, sig)
                    (crashed if infeasible and term else done).append(child)
                    continue
                key = (*sig, round(float(e.vehicle.position[0]) * 2) / 2, round(float(e.vehicle.position[1]), 1))
                if key not in children or children[key].cost > c:
                    children[key] = child
        ranked = sorted(children.values(), key=lambda n: n.cost)
        beam = ranked[:B]
        if R > 0:
            beam += [n for n in ranked[B:] if _safe(n.env)][:R]
        if not beam:
            break
    best = min(done or crashed, key=lambda n: n.cost)
    return Trajectory.from_steps(best.actions, best.feats, best.sigs, H, phi, len(best.actions) < H)
