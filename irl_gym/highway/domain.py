"""highway-env as a domain of the trajectory-level learner (:class:`irl_gym.trajectory.domain.TrajectoryDomain`).

- env: :func:`irl_gym.highway.env.make_highway_env` (``highway-fast-v0`` with the shared action config);
- signature: the ego's (lane index, target-speed index) after each step — MMP's margin counts the steps at
  which a trajectory's lane or speed set-point differs from the demo's;
- proposals (:func:`proposal_library`): the three style experts, experts with varied parameters,
  randomised IDM/MOBIL-like drivers, perturbed replays of the demo and random actions;
- the ``"expert"`` controller kind: ``{"kind": "expert", "style": ..., "params": {...}|None, "noise": p,
  "seed": s}``, a :class:`irl_gym.highway.experts.StyleExpert` (``params`` overrides the style's);
- plan: the beam search of :mod:`irl_gym.highway.planner`;
- drive: an agent (SB3, BC, ``expert:STYLE``) from each demo's start (:func:`policy_actions`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from irl_gym.episodes import run_episode
from irl_gym.trajectory.learn import env_config_of
from irl_gym.highway.env import ACTIONS, ENV_ID, make_highway_env
from irl_gym.highway.scene import ego_signature
from irl_gym.highway.experts import LANE_CHOICES, STYLES, StyleExpert, StyleParams, style_params, vary_params
from irl_gym.highway.agents import open_agent
from irl_gym.highway.planner import plan


def proposal_library(demo_actions: np.ndarray, k: int, rng: np.random.Generator) -> list[dict]:
    """``k`` controller specs: style experts (default and varied), randomised drivers, perturbed replays
    of the demo and random action sequences (roughly 3 : 3 : 3 : 1).

    Example:
        >>> specs = proposal_library(np.ones(5, int), 4, np.random.default_rng(0))
        >>> " ".join(s["kind"] for s in specs)
        'expert expert expert expert'
    """
    specs: list[dict] = []
    for style in STYLES:  # the three default experts, noise-free
        specs.append({"kind": "expert", "style": style, "params": None, "noise": 0.0, "seed": 0})
    n_rest = max(k - len(specs), 0)
    kinds = ["varied", "driver", "perturbed", "varied", "driver", "perturbed", "perturbed", "varied", "driver", "random"]
    for j in range(n_rest):
        kind = kinds[j % len(kinds)]
        s = int(rng.integers(2**31))
        if kind == "varied":
            style = STYLES[j % 3]
            p = vary_params(style_params(style), rng, scale=0.3)
            specs.append({"kind": "expert", "style": style, "params": p.to_dict(), "noise": float(rng.choice([0.0, 0.05, 0.1])), "seed": s})
        elif kind == "driver":  # an IDM/MOBIL-like driver with random speed, headway, gaps and lane preference
            base = style_params(STYLES[int(rng.integers(3))])
            p = vary_params(base, rng, scale=0.5).to_dict() | {"lane_choice": LANE_CHOICES[int(rng.integers(3))]}
            specs.append({"kind": "expert", "style": "custom", "params": p, "noise": 0.05, "seed": s})
        elif kind == "perturbed":
            specs.append({"kind": "perturbed", "actions": [int(a) for a in demo_actions], "p": float(rng.choice([0.1, 0.2, 0.35, 0.5])), "seed": s})
        else:
            specs.append({"kind": "random", "seed": s})
    return specs[:k]


def policy_actions(agent: str, demos, env_config: dict | None, horizon: int) -> list[tuple[list[int], list[tuple[int, int]]]]:
    """The actions ``agent`` takes, deterministically, from each demo's start state (its reset seed and
    options) in ``env_config``'s traffic, seen through the observation the agent was trained on
    (:func:`irl_gym.highway.agents.agent_env_config`), for up to ``horizon`` steps or its episode's end; with
    each drive the ego's (lane, target-speed index) after every step, to check its replay by.

    Raises:
        ValueError: the agent's observation does not fit its env (:func:`irl_gym.highway.agents.check_agent_observation`).
    """

    policy, env, _ = open_agent(agent, env_config, use_agent_config=False)
    try:
        out = []
        for ep in demos:
            acts: list[int] = []
            sig: list[tuple[int, int]] = []

            def on_step(s):
                acts.append(int(np.asarray(s.action).reshape(-1)[0]))
                sig.append(ego_signature(env.unwrapped))

            run_episode(env, policy, seed=int(ep.seed), options=ep.options, max_steps=horizon, on_step=on_step)
            out.append((acts, sig))
        return out
    finally:
        env.close()


class HighwayDomain:
    """The highway domain object (see the module docstring); :data:`HIGHWAY` is the instance."""

    name = "irl_gym.highway.domain:HIGHWAY"
    env_ids = (ENV_ID,)
    default_action = ACTIONS["IDLE"]

    def make_env(self, env_config: dict | None) -> Any:
        return make_highway_env(env_config)

    default_crash = "infeasible"
    has_planner = True

    def env_config_of(self, demos) -> dict | None:
        return env_config_of(demos)

    def signature(self, env: Any, action: Any = None) -> tuple[int, int]:
        return ego_signature(env)

    def proposals(self, demo_actions: np.ndarray, k: int, rng: np.random.Generator) -> list[dict]:
        return proposal_library(demo_actions, k, rng)

    def controller(self, spec: dict):
        if spec.get("kind") != "expert":
            return None
        params = style_params(spec["style"]) if spec.get("params") is None else StyleParams(**spec["params"])
        expert = StyleExpert(params, noise=float(spec.get("noise", 0.0)), seed=spec.get("seed"))
        expert.reset(seed=spec.get("seed"))
        return lambda t, obs, env: expert(obs, env)

    def plan(self, job: dict):

        return plan(job)

    def drive(self, agent: str, demos, env_config: dict | None, horizon: int):
        return policy_actions(agent, demos, env_config, horizon)


HIGHWAY = HighwayDomain()
"""The highway domain (``"irl_gym.highway.domain:HIGHWAY"``)."""
