"""What the trajectory-level learner needs from an env family, as a small protocol.

:func:`irl_gym.trajectory.learn.learn` replays demos, rolls out proposal controllers and plans from each
demo's start state. Everything that depends on the env family comes through a :class:`TrajectoryDomain`:

- ``make_env(env_config)``: a fresh env (deterministic given ``reset(seed, options)`` and the actions);
- ``env_config_of(demos)``: the env config a dataset was recorded in;
- ``signature(env, action)``: a small tuple of ints describing a step (highway: the ego's lane and
  target-speed index after it; the generic domain: the action). It is MMP's loss (:func:`irl_gym.trajectory.mmp.margin_loss`: the fraction of steps whose
  signature differs from the demo's) and how a replayed drive is checked against the drive itself;
- ``proposals(demo_actions, k, rng)``: ``k`` controller specs (plain data) to roll out from a demo's start;
- ``controller(spec)``: the domain's own controller kinds (``None`` for the generic ones: ``actions``,
  ``perturbed``, ``random``, see :mod:`irl_gym.trajectory.rollout`);
- ``plan(job)``: a plan under a cost (loss-augmented for MMP) from a start state, for constraint generation;
- ``drive(agent, demos, env_config, horizon)``: an agent's deterministic drives from each demo's start, as
  ``(actions, signatures)`` (policy-in-the-loop candidates).

A domain is named by ``"module:attribute"`` (:attr:`TrajectoryDomain.name`), so that jobs stay plain data that
pickle into worker processes and hash into cache keys. Packages declare their domains as ``irl_gym.domains``
entry points (:func:`domain_for_env` finds the one for a dataset's env id; a domain whose ``env_ids`` is
``("*",)`` takes any env no other domain claims).

Optional members: ``has_planner`` (default true; a domain without a planner runs ``policy_round`` instead of
``plan`` each constraint-generation round), ``policy_round(...)``, ``demo_policies(...)`` (proposal policies
learned from the demos), ``check_replay(demos, env_config)`` (refuse an env that does not replay exactly),
``default_crash`` (the ``LearnConfig.crash`` it needs when none is given) and ``default_action``.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

DOMAIN_ENTRY_POINTS = "irl_gym.domains"
"""Entry-point group of trajectory domains (value: ``"module:attribute"`` of a :class:`TrajectoryDomain`)."""

Controller = Callable[[int, Any, Any], Any]
"""``controller(t, obs, env) -> action``: step ``t``'s action."""


@runtime_checkable
class TrajectoryDomain(Protocol):
    """An env family the trajectory-level learner can work in (see the module docstring)."""

    name: str
    env_ids: tuple[str, ...]

    def make_env(self, env_config: dict | None) -> Any: ...

    def env_config_of(self, demos: Any) -> dict | None: ...

    def signature(self, env: Any, action: Any) -> tuple[int, ...]: ...

    def proposals(self, demo_actions: np.ndarray, k: int, rng: np.random.Generator) -> list[dict]: ...

    def controller(self, spec: dict) -> Controller | None: ...

    def plan(self, job: dict) -> Any: ...

    def drive(self, agent: str, demos: Any, env_config: dict | None, horizon: int) -> list[tuple[list, list]]: ...


def resolve_domain(domain: "TrajectoryDomain | str") -> TrajectoryDomain:
    """The domain object for ``"module:attribute"`` (a domain object is returned as it is).

    Raises:
        ValueError: ``domain`` is not of the form ``module:attribute`` or names nothing importable.
    """
    if not isinstance(domain, str):
        return domain
    module, _, attr = domain.partition(":")
    if not module or not attr:
        raise ValueError(f"trajectory domain {domain!r}: expected 'module:attribute'")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"trajectory domain {domain!r} cannot be loaded: {e}") from None


def domain_for_env(env_id: str | None) -> TrajectoryDomain:
    """The installed domain (``irl_gym.domains`` entry points) whose ``env_ids`` hold ``env_id``.

    Raises:
        ValueError: no installed domain handles ``env_id``.
    """
    known, fallback = [], None
    for ep in entry_points(group=DOMAIN_ENTRY_POINTS):
        dom = resolve_domain(ep.value)
        known += list(dom.env_ids)
        if env_id in dom.env_ids:
            return dom
        if "*" in dom.env_ids:
            fallback = dom
    if fallback is not None and env_id is not None:
        return fallback
    raise ValueError(f"no trajectory-learner domain for env {env_id!r}; installed domains handle {sorted(known)}")
