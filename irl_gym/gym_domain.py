"""Any Gymnasium env as a domain of the trajectory-level learner: the default for envs no other domain claims.

What the learner needs (:class:`irl_gym.trajectory.domain.TrajectoryDomain`), from nothing but the env:

- env: :func:`irl_gym.envspec.make_env` of the dataset's recorded env spec (``{"id", "kwargs"}``);
- replay check (:meth:`GymDomain.check_replay`): candidates are replayed from each demo's reset seed, so a replay
  of the demo's actions must reproduce its observations; an env that does not is refused with a clear error;
- signature: the action (Discrete: its index; Box: rounded to 0.1), so MMP's margin counts the steps at which a
  candidate acts otherwise than the demo;
- proposals: the demo's actions perturbed (Discrete: each replaced by a random one with probability ``p``; Box:
  Gaussian noise of ``p`` × half the action range), random actions, behaviour cloning of the demos with
  ε-random actions (:meth:`GymDomain.demo_policies`), and, each constraint-generation round, an SB3 agent trained
  on the current reward driving from every demo's start (:meth:`GymDomain.policy_round`: policy in the loop, so
  that a reward the agent can exploit is corrected in the next fit);
- no planner (``has_planner = False``): the policy rounds take the planner's place;
- episodes that end early are valued as absorbing (``default_crash = "absorbing"``): ending an episode is neither
  good nor bad in itself, the learned reward says which (use a feature map with an ``absorbing`` indicator,
  :class:`irl_gym.features.ObservationActionFeatures` ``absorbing_indicator=True``).
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import shutil
import tempfile
import zipfile
from typing import Any

import gymnasium as gym
import numpy as np

from irl_gym.agents import load_agent, save_bc_agent
from irl_gym.bc import BCConfig, train_bc
from irl_gym.demos import DemonstrationError
from irl_gym.envspec import env_config_of, make_env
from irl_gym.episodes import run_episode
from irl_gym.rewards import RewardModel
from irl_gym.sb3 import SB3Config, train_on_reward
from irl_gym.trajectory.learn import action_list

_POLICIES: dict[str, Any] = {}  # per process: loaded proposal policies by path


def digest(path: pathlib.Path) -> str:
    """A proposal policy's identity in the candidate cache: SHA-256 of its content.

    Zip archives (``.npz`` BC policies, SB3 ``.zip`` agents) are hashed member by member, not as bytes: a zip entry
    carries the time it was written, and SB3's ``data`` member the training's wall-clock times (``start_time``, the
    episode-info buffer), so the same seeded training saved twice would get two names and miss the cache. An SB3
    agent is its weights (``policy.pth`` and the other tensors); its ``data`` member is left out.
    """
    path = pathlib.Path(path)
    h = hashlib.sha256()
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            names = sorted(z.namelist())
            for name in names:
                if name == "data" and "policy.pth" in names:
                    continue
                h.update(name.encode() + b"\0" + z.read(name))
    else:
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _random_action(space: gym.Space, rng: np.random.Generator):
    if isinstance(space, gym.spaces.Discrete):
        return int(space.start + rng.integers(space.n))
    return rng.uniform(space.low, space.high).astype(space.dtype)


class GymDomain:
    """The generic domain object (see the module docstring); :data:`GYM` is the instance."""

    name = "irl_gym.gym_domain:GYM"
    env_ids = ("*",)
    has_planner = False
    default_crash = "absorbing"

    def make_env(self, env_config: dict | None) -> gym.Env:
        if env_config is None:
            raise ValueError("the generic domain needs an env config ({'id': ENV_ID, 'kwargs': {...}})")
        return make_env(env_config)

    def env_config_of(self, demos) -> dict | None:
        return env_config_of(demos)

    def signature(self, env: Any, action: Any) -> tuple[int, ...]:
        a = np.asarray(action)
        if np.issubdtype(a.dtype, np.integer) or a.ndim == 0:
            return (int(a),)
        return tuple(int(x) for x in np.round(a.reshape(-1) * 10))

    def proposals(self, demo_actions: np.ndarray, k: int, rng: np.random.Generator) -> list[dict]:
        """``k`` specs: perturbed replays of the demo (``p`` in 0.05–0.5) and random actions, 3 : 1."""
        acts = action_list(demo_actions)
        specs = []
        for j in range(k):
            s = int(rng.integers(2**31))
            if j % 4 == 3:
                specs.append({"kind": "random", "seed": s})
            else:
                specs.append({"kind": "perturbed", "actions": acts, "p": float(rng.choice([0.05, 0.1, 0.2, 0.35, 0.5])), "seed": s})
        return specs

    def controller(self, spec: dict):
        """The ``"policy"`` kind: ``{"kind": "policy", "agent": PATH, "digest": ..., "epsilon": e, "seed": s}``, an
        agent (BC directory, SB3 ``.zip``) with ε-random actions; ``None`` for the generic kinds."""
        if spec.get("kind") != "policy":
            return None
        rng = np.random.default_rng(spec["seed"])
        eps = float(spec.get("epsilon", 0.0))
        holder: dict = {}

        def policy(t, obs, env):
            if "p" not in holder:
                key = f"{spec['agent']}@{spec.get('digest')}"
                if key not in _POLICIES:
                    _POLICIES[key] = load_agent(spec["agent"], env, seed=int(spec["seed"]))
                holder["p"] = _POLICIES[key]
            a = holder["p"](obs)
            draw = rng.random()
            return _random_action(env.action_space, rng) if draw < eps else a

        return policy

    def plan(self, job: dict):
        raise NotImplementedError("the generic Gymnasium domain has no planner: its rounds are policy rounds")

    def drive(self, agent: str, demos, env_config: dict | None, horizon: int) -> list[tuple[list, list]]:
        """``agent``'s deterministic drive from each demo's start (reset seed and options), with its signatures."""
        env = self.make_env(env_config)
        policy = load_agent(agent, env)
        out = []
        try:
            for ep in demos:
                acts, sigs = [], []

                def on_step(s):
                    acts.append(s.action.tolist() if isinstance(s.action, np.ndarray) else s.action)
                    sigs.append(self.signature(env, s.action))

                if hasattr(policy, "reset"):
                    policy.reset(int(ep.seed))
                run_episode(env, lambda obs, _env: policy(obs), seed=int(ep.seed), options=ep.options, max_steps=horizon,
                            on_step=on_step)
                out.append((acts, sigs))
        finally:
            env.close()
        return out

    def check_replay(self, demos, env_config: dict | None, atol: float = 1e-6) -> None:
        """Refuse an env whose replay of a demo's actions from its reset seed does not reproduce the demo.

        Raises:
            DemonstrationError: naming the env, the demo, the step and the difference.
        """
        env = self.make_env(env_config)
        try:
            for ep in demos:
                acts = np.asarray(ep.actions)
                obs = [np.asarray(o, dtype=np.float64) for o in np.asarray(ep.observations)]
                seen: list = []
                run_episode(env, _Replay(acts), seed=int(ep.seed), options=ep.options, max_steps=len(acts),
                            on_reset=lambda o, info: seen.append(np.asarray(o, dtype=np.float64)),
                            on_step=lambda s: seen.append(np.asarray(s.next_obs, dtype=np.float64)))
                for t, (a, b) in enumerate(zip(obs, seen)):
                    if a.shape != b.shape or not np.allclose(a, b, atol=atol, rtol=0):
                        d = float(np.max(np.abs(a - b))) if a.shape == b.shape else float("inf")
                        raise DemonstrationError(
                            f"env {env_config.get('id') if env_config else '?'} is not deterministic enough for candidate "
                            f"replay: replaying demo {ep.id}'s actions from its reset seed gives another observation at "
                            f"step {t} (max |difference| {d:.3g}); the trajectory-level learners need reset(seed) + the "
                            f"same actions to reproduce an episode")
        finally:
            env.close()

    def demo_policies(self, demos, env_config: dict, *, seed: int, workdir: pathlib.Path, per_demo: int = 4) -> list[dict]:
        """Behaviour cloning of the demos as proposal policies: specs (the same for every demo) of the BC policy with
        ε-random actions, ε in 0, 0.1, 0.25, 0.5 (``per_demo`` of them)."""
        workdir = pathlib.Path(workdir)
        workdir.mkdir(parents=True, exist_ok=True)
        tmp = pathlib.Path(tempfile.mkdtemp(prefix=".bc-", dir=workdir))
        save_bc_agent(train_bc(demos, BCConfig(seed=seed)), tmp, env_config)
        d = digest(tmp / "policy.npz")
        bc_dir = _keep(tmp, workdir / f"bc-{d}")
        eps = [0.0, 0.1, 0.25, 0.5, 0.35, 0.05][:per_demo]
        return [{"kind": "policy", "agent": str(bc_dir), "digest": d, "epsilon": e, "seed": seed + k} for k, e in enumerate(eps)]

    def policy_round(self, reward: RewardModel, demos, env_config: dict, *, horizon: int, round_index: int, seed: int,
                     steps: int, algo: str, workdir: pathlib.Path, progress: bool = False,
                     hyperparameters: dict | None = None, n_envs: int = 1) -> list[list[dict]]:
        """An SB3 agent (``algo``, ``hyperparameters`` over SB3's defaults, ``n_envs`` envs) trained on ``reward`` for
        ``steps``; per demo, the specs of its drives from the demo's start (deterministic, and with ε-random actions
        0.1 and 0.3)."""
        model = train_on_reward(reward, env_config, SB3Config(algo=algo, steps=steps, seed=seed + round_index,
                                                              hyperparameters=hyperparameters, n_envs=n_envs), progress=progress)
        workdir = pathlib.Path(workdir)
        workdir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".policy-", suffix=".zip", dir=workdir)
        os.close(fd)
        model.save(tmp)
        d = digest(pathlib.Path(tmp))
        path = _keep(pathlib.Path(tmp), workdir / f"policy-{d}.zip")
        return [[{"kind": "policy", "agent": str(path), "digest": d, "epsilon": e, "seed": seed + 100 * round_index + k}
                 for k, e in enumerate((0.0, 0.1, 0.3))] for _ in demos]


class _Replay:
    """Replays recorded actions (for the replay check)."""

    def __init__(self, actions: np.ndarray):
        self.actions, self.t = actions, 0

    def __call__(self, obs, env):
        a = self.actions[self.t]
        self.t += 1
        return a.item() if np.ndim(a) == 0 else a


def _keep(tmp: pathlib.Path, final: pathlib.Path) -> pathlib.Path:
    """Rename ``tmp`` to its content-addressed name ``final`` (an existing one is the same content: keep it)."""
    if final.exists():
        shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()
    else:
        os.replace(tmp, final)
    return final


GYM = GymDomain()
"""The generic domain (``"irl_gym.gym_domain:GYM"``)."""
