"""Resuming a run: a finished stage in ``OUT/work`` is reused only when it was made with this run's settings.

:func:`check_work` checks every finished stage (demos, BC policies, rewards, SB3 agents) against the run's
config before any work starts; a difference raises :class:`StageMismatch` naming the stage, each setting that
differs and the way out (remove the stage, or another ``--out``).
"""

from __future__ import annotations

import json
import pathlib

from irl_gym import demos as demos_mod
from irl_gym.highway.agents import agent_observation, observation_of, read_agent
from irl_gym.highway.training import resolve_terminal, rollout_per_env, sb3_hyperparameters
from irl_gym.highway.crash import CRASH_RULE, CRASH_RULE_CAPPED, resolve_reward_scale
from irl_gym.highway.env import canonical_observation, highway_config, observation_config
from irl_gym.highway.run_config import RunConfig, agent_dir, learn_settings, rl_reward_scale, rl_seeds_of
from irl_gym.rewards import load_reward


class StageMismatch(ValueError):
    """A finished stage in a run's work folder was made with other settings than the resuming run's."""


def check_reuse(path: pathlib.Path, expected: dict, recorded: dict) -> None:
    """Refuse to resume from a finished stage made with other settings than this run's.

    Raises:
        StageMismatch: naming the stage's path, each setting that differs (recorded and asked for), and the way out.
    """
    diff = {}
    for k, v in expected.items():
        old = recorded.get(k)
        if _norm(old) == _norm(v):
            continue
        if isinstance(old, dict) and isinstance(v, dict):  # name the entries that differ, not the whole dict
            for kk in sorted(set(old) | set(v), key=str):
                if _norm(old.get(kk)) != _norm(v.get(kk)):
                    diff[f"{k}.{kk}"] = (old.get(kk), v.get(kk))
        else:
            diff[k] = (old, v)
    if diff:
        what = "; ".join(f"{k}={old!r}, this run asks for {new!r}" for k, (old, new) in diff.items())
        raise StageMismatch(f"{path} was made with {what}. A run resumes only from its own settings: "
                            f"remove {path} to redo it, or pass another --out")


def check_work(work: pathlib.Path, cfg: RunConfig) -> None:
    """Check every finished stage in ``work`` against ``cfg`` (:func:`check_reuse`): the demos' episode count
    and observation, each BC policy's observation, each reward's learner settings (rewards from before runs
    recorded them are taken as they are) and each SB3 agent (:func:`check_agent_reuse`). Raises
    :class:`StageMismatch` on the first difference."""

    obs = canonical_observation(observation_config(cfg.env_config))  # what this run's demos and agents see
    for style in cfg.styles:
        ds = work / f"demos-{style}"
        if ds.exists():
            d = demos_mod.load(ds)
            check_reuse(ds, {"episodes": cfg.demos, "observation": obs}, {"episodes": len(d), "observation": canonical_observation(observation_of(d))})
        bc = work / f"bc-{style}"
        if (bc / "agent.json").is_file():
            check_reuse(bc, {"observation": obs}, {"observation": canonical_observation(agent_observation(read_agent(bc)))})
        for algo in cfg.algos:
            rpath = work / f"reward-{style}-{algo}.npz"
            if not rpath.is_file():
                continue
            rep = rpath.with_suffix(".json")
            if not rep.is_file():  # a reward saved without its report is unfinished: the run learns it again
                continue
            rec = json.loads(rep.read_text()).get("run_learn_config")
            if rec is not None:
                check_reuse(rpath, learn_settings(cfg, algo), rec)
            for rl_seed in rl_seeds_of(cfg):
                adir = agent_dir(work, style, algo, rl_seed, cfg)
                if (adir / "agent.json").is_file():
                    check_agent_reuse(adir, cfg, load_reward(rpath), rpath, seed=rl_seed)


def _norm(v):
    return json.loads(json.dumps(v)) if v is not None else None  # tuples vs lists, as stored in JSON


def _traffic(env_config: dict | None) -> dict:
    """The highway config an env config resolves to, less the observation (compared on its own): configs
    spelled otherwise that make the same env compare equal."""

    return {k: v for k, v in highway_config(env_config).items() if k != "observation"}


def check_agent_reuse(adir: pathlib.Path, cfg: RunConfig, reward, reward_file: pathlib.Path, *, seed: int | None = None) -> None:
    """Check that the SB3 agent in ``adir`` was trained with this run's settings (see :func:`check_reuse`);
    ``seed``: the SB3 seed it should have (default: the run's ``seed``; see :func:`rl_seeds_of`).

    Compared: the algorithm, steps, envs, seed, env config (as resolved: spelled otherwise, the same env
    passes), the observation the policy sees, SB3 hyper-parameters (highway-env's reference with
    ``rl_hyperparameters`` on top), the reward scale (the Huber factor recomputed for ``"huber"``, unless demos
    are in the buffer or set the crash value: their rewards enter the bound, so only its presence is checked),
    the demos, the crash risk and the rule that set the crash value from it, keep-best, the teacher's episodes, share and margin (or its fraction of the spread), and
    that the agent's copy of the reward is the run's ``reward_file`` byte for byte.
    """

    rec = read_agent(adir)
    tc = cfg.train
    hyper = rollout_per_env(tc.algo, sb3_hyperparameters(tc.algo, tc.hyperparameters), tc.n_envs)
    expected = {"algo": tc.algo, "steps": tc.steps, "n_envs": tc.n_envs, "seed": cfg.seed if seed is None else seed,
                "env_config": _traffic(cfg.env_config), "observation": canonical_observation(observation_config(cfg.env_config)),
                "hyperparameters": hyper, "demos": cfg.rl_demos, "crash_risk": tc.crash_risk, "overlap": tc.overlap,
                "keep_best": tc.keep_best, "teacher_episodes": tc.teacher_episodes,
                "teacher_share": tc.teacher_share, "teacher_margin": tc.teacher_margin,
                "teacher_margin_spread": tc.teacher_margin_spread, "teacher_pretrain": tc.teacher_pretrain}
    recorded = dict(rec, demos=rec.get("demo_transitions", 0) > 0, env_config=_traffic(rec.get("env_config")), overlap=rec.get("overlap", False),
                    keep_best="best_eval" in rec, teacher_episodes=(rec.get("teacher") or {}).get("episodes", 0),
                    teacher_share=(rec.get("kept_prefill") or {}).get("share", 0.0),
                    teacher_margin=0.0 if (rec.get("kept_prefill") or {}).get("margin_spread")
                    else (rec.get("kept_prefill") or {}).get("margin", 0.0),
                    teacher_margin_spread=(rec.get("kept_prefill") or {}).get("margin_spread", 0.0),
                    teacher_pretrain=(rec.get("kept_prefill") or {}).get("pretrain", 0),
                    observation=canonical_observation(agent_observation(rec)))
    if tc.crash_risk is not None:  # how the crash risk set the crash value
        expected["crash_rule"] = CRASH_RULE
        recorded["crash_rule"] = rec.get("crash_rule", CRASH_RULE_CAPPED if rec.get("crash_risk") is not None else None)
    expected["reward"] = f"the same as {reward_file.name}"
    same = (adir / rec.get("reward", "reward.npz")).is_file() and \
        (adir / rec.get("reward", "reward.npz")).read_bytes() == reward_file.read_bytes()
    recorded["reward"] = expected["reward"] if same else f"another than {reward_file.name}"
    scale = rl_reward_scale(cfg)
    if scale is None:
        expected["reward_scale"], recorded["reward_scale"] = 1.0, rec.get("reward_scale", 1.0)
    elif scale != "huber" or not (cfg.rl_demos or tc.crash_risk is not None):
        terminal = resolve_terminal("auto", reward)
        expected["reward_scale"] = resolve_reward_scale(scale, tc.algo, reward, terminal, hyper["gamma"])
    elif "reward_scale" not in rec:
        expected["reward_scale"] = "huber"
    if isinstance(recorded.get("reward_scale"), float) and isinstance(expected.get("reward_scale"), float) \
            and abs(recorded["reward_scale"] - expected["reward_scale"]) <= 1e-9 * abs(expected["reward_scale"]):
        recorded["reward_scale"] = expected["reward_scale"]
    check_reuse(adir, expected, recorded)
