"""Trajectory-level MaxEnt IRL and Maximum Margin Planning over candidate sets, on any env a domain describes.

Modules, in reading order: :mod:`~irl_gym.trajectory.maxent` (the likelihood over candidate sets and its fit),
:mod:`~irl_gym.trajectory.mmp` (the margin, eq. 13.10), :mod:`~irl_gym.trajectory.domain` (what the learner needs
from an env family: the :class:`~irl_gym.trajectory.domain.TrajectoryDomain` protocol),
:mod:`~irl_gym.trajectory.rollout` (candidate rollouts as plain-data jobs, their cache) and
:mod:`~irl_gym.trajectory.learn` (candidate sets, constraint generation, :func:`~irl_gym.trajectory.learn.learn`).
Domains: :data:`irl_gym.highway.domain.HIGHWAY`, and :data:`irl_gym.gym_domain.GYM` for any other Gymnasium env.
"""
