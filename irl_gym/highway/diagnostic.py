"""Where a learned highway reward loses a style's size: the demos, the planner and SB3 agents side by side.

MaxEnt's defining property is that behaviour under the learned reward matches the demonstrations' feature
expectations. :func:`diagnose` checks it where it matters, from the same start states:

- the **reference**: the style's expert driving from held-out seeds (or, when the style is unknown, the training
  demos from their own seeds);
- the **planner** (:mod:`irl_gym.highway.planner`) driving under the learned reward from the same seeds;
- the **model**: the learned MaxEnt distribution over the reference's candidate set (proposals drawn from the
  reference's start as the learner draws them), its softmax-weighted feature expectations;
- optionally **SB3 agents** (agent directories) trained on the reward, and the **training demos** in-sample.

For each it gives the learned return per step (a crash valued at the reward's ``crash_reward`` to the horizon),
the feature expectations per step with the relative error of each feature against the reference, and the style
metrics with the style's key metrics' relative error. From these it tells apart three failures (:data:`FINDINGS`):

- ``reward_prefers_wrong_behaviour``: the planner scores at least the reference under the reward, yet misses a key
  metric by more than :data:`~irl_gym.highway.bar.KEY_METRIC_TOLERANCE`; the reward's optimum is not the style;
- ``planner_cannot_reach``: the reference scores above the planner's plans (paired by seed) under the reward; the
  planner does not find what the reward prefers;
- ``candidates_miss_behaviour``: the held-out reference is no likelier among its candidates under the reward than
  under a uniform choice (mean log-likelihood ≤ ``-log(K + 1)``); the candidate sets did not pin the reward down.
"""

from __future__ import annotations

import types
from collections.abc import Sequence

import numpy as np
from scipy.special import logsumexp

from irl_gym.highway.agents import horizon_of
from irl_gym.highway.bar import KEY_METRIC_TOLERANCE, KEY_METRICS
from irl_gym.highway.comparison import STYLE_KEYS
from irl_gym.highway.domain import HIGHWAY, policy_actions, proposal_library
from irl_gym.highway.env import make_highway_env
from irl_gym.highway.crash import learned_return
from irl_gym.highway.experts import STYLES
from irl_gym.highway.features import style_profiles
from irl_gym.highway.metrics import rollout_episodes, style_metrics
from irl_gym.highway.planner_eval import OpenLoop, plan_actions
from irl_gym.rewards import RewardModel
from irl_gym.trajectory.learn import action_list
from irl_gym.trajectory.rollout import Trajectory, cached_map

FINDINGS = {
    "reward_prefers_wrong_behaviour": "the reward prefers the wrong behaviour: the planner scores at least the reference "
                                      "under it and misses a key metric",
    "planner_cannot_reach": "the planner cannot reach what the reward prefers: the reference scores above the plans",
    "candidates_miss_behaviour": "the candidate set misses the behaviour: the held-out reference is no likelier among "
                                 "its candidates than a uniform choice",
}
"""The diagnostic's findings (code -> sentence)."""

FEATURE_FLOOR = 0.01
"""Relative feature errors are taken against ``max(|reference|, FEATURE_FLOOR)`` (features are mostly in [0, 1];
a bump the reference hardly visits would otherwise give huge relative errors)."""


def style_of(demos) -> str | None:
    """The style of a dataset ``irl-gym record --style`` wrote (its dataset id ``irl-gym/highway-STYLE-v0``), else
    ``None``."""
    did = str(getattr(demos, "metadata", {}).get("dataset_id", "") or "")
    for s in STYLES:
        if did == f"irl-gym/highway-{s}-v0":
            return s
    return None


def _replays(actions: list, starts: list, env_config, fmap: dict, H: int, cache_dir, workers: int) -> list[Trajectory]:
    jobs = [{"domain": HIGHWAY.name, "env_config": env_config, "seed": int(st.seed), "options": st.options,
             "controller": {"kind": "actions", "actions": action_list(np.asarray(a, dtype=np.int64))},
             "features": fmap, "horizon": H} for a, st in zip(actions, starts)]
    return cached_map("candidates", jobs, cache_dir, workers=workers)


def _metrics(actions: list, starts: list, env_config, H: int):
    env = make_highway_env(env_config)
    try:
        eps = []
        for a, st in zip(actions, starts):
            eps += rollout_episodes(env, OpenLoop(a), [int(st.seed)], max_steps=H)
        return style_metrics(eps)
    finally:
        env.close()


def _source(reward, trajs: list[Trajectory], metrics, ref: dict | None, keys: Sequence[str], H: int) -> dict:
    phi = np.mean([t.feature_sum for t in trajs], axis=0) / H
    ret = np.array([learned_return(reward, t) for t in trajs]) / H
    out = {"n_episodes": len(trajs), "learned_return_per_step": float(ret.mean()),
           "learned_return_per_episode": ret.tolist(), "feature_expectations": phi.tolist(),
           "crashed": int(sum(t.terminated for t in trajs))}
    if metrics is not None:
        out["metrics"] = {k: float(metrics.mean[k]) for k in metrics.mean}
    if ref is not None:
        rphi = np.asarray(ref["feature_expectations"])
        out["feature_rel_error"] = (np.abs(phi - rphi) / np.maximum(np.abs(rphi), FEATURE_FLOOR)).tolist()
        if metrics is not None and "metrics" in ref:
            out["key_metric_rel_error"] = {k: (abs(out["metrics"][k] - ref["metrics"][k]) / abs(ref["metrics"][k])
                                               if abs(ref["metrics"][k]) > 1e-9 else float("inf")) for k in keys}
    return out


def _support(ref: Trajectory, cands: list[Trajectory], crash: str) -> list[Trajectory]:
    """The candidates the learner compares ``ref`` with: not ``ref`` itself, and with crashes infeasible (and
    ``ref`` crash-free) no crashed ones."""
    cs = [c for c in cands if not np.array_equal(c.actions, ref.actions)]
    return [c for c in cs if not c.terminated] if crash == "infeasible" and not ref.terminated else cs


def _likelihood(reward, refs: list[Trajectory], cands: list[list[Trajectory]], beta: float, crash: str) -> dict:
    """Mean log-likelihood, rank and top-1 rate of each reference trajectory among its candidates (crashed candidates
    left out with crashes infeasible, as the learner does), and the uniform choice's mean log-likelihood."""
    ll, ranks, sizes = [], [], []
    for r, cs in zip(refs, cands):
        cs = _support(r, cs, crash)
        R = np.array([learned_return(reward, r)] + [learned_return(reward, c) for c in cs])
        ll.append(float(beta * R[0] - logsumexp(beta * R)))
        ranks.append(int(np.sum(R[1:] >= R[0] - 1e-12)))
        sizes.append(len(cs))
    return {"mean_log_likelihood": float(np.mean(ll)), "uniform_log_likelihood": float(np.mean(-np.log(np.add(sizes, 1)))),
            "mean_rank": float(np.mean(ranks)), "top1": float(np.mean(np.equal(ranks, 0))),
            "mean_candidates": float(np.mean(sizes))}


def _model_expectations(reward, refs, cands, beta: float, crash: str, H: int) -> np.ndarray:
    """The learned MaxEnt distribution's feature expectations per step over each reference's candidates (and the
    reference itself), averaged over the references."""
    out = []
    for r, cs in zip(refs, cands):
        allt = [r] + _support(r, cs, crash)
        R = np.array([learned_return(reward, t) for t in allt])
        p = np.exp(beta * R - logsumexp(beta * R))
        out.append(p @ np.stack([t.feature_sum for t in allt]) / H)
    return np.mean(out, axis=0)


def diagnose(reward: RewardModel, *, style: str | None = None, demos=None, seeds: Sequence[int] | None = None,
             env_config: dict | None = None, horizon: int | None = None, agents: Sequence[str] = (),
             planner_beam: int = 3, planner_reserve: int = 2, crash: str = "infeasible", candidates: int = 16,
             beta: float = 1.0, seed: int = 0, workers: int = 1, cache_dir: str | None = None,
             progress: bool = False) -> dict:
    """The diagnostic of ``reward`` (see the module docstring).

    Args:
        reward: a learned highway reward with its feature-map config.
        style: the demonstrated style; the reference is then its expert from ``seeds``. ``None``: the reference is
            ``demos`` from their own seeds.
        demos: the training demos (reported in-sample beside the reference); required when ``style`` is ``None``.
        seeds: the held-out reset seeds (with ``style``; default ``100..109``).
        env_config: the traffic (default: none, highway-env's).
        horizon: decision steps per episode (default: the demos' longest, else the env config's).
        agents: agent directories (SB3 agents, BC policies) driven from the same seeds.
        planner_beam / planner_reserve / crash: the planner's settings (those of the run's planner evaluation).
        candidates: proposals per reference start for the likelihood and the model row.
        beta: MaxEnt rationality of the likelihood.
        seed: seeds the proposals.
        workers / cache_dir: worker processes and the candidate cache.
        progress: progress bars for the plans and the candidates.

    Returns:
        ``{"reference", "style", "seeds", "feature_names", "sources": {name: {...}}, "paired", "likelihood",
        "findings", "verdict"}``; see :func:`format_diagnostic` for a table.

    Raises:
        ValueError: neither ``style`` nor ``demos``, an unknown style, or a reward without a feature-map config.
    """
    if reward.feature_map is None:
        raise ValueError("diagnose: the reward has no feature-map config to replay trajectories with")
    if style is None and demos is None:
        raise ValueError("diagnose: give the demonstrated style or the demos to compare with")
    if style is not None and style not in STYLES:
        raise ValueError(f"diagnose: unknown style {style!r}; valid styles: {', '.join(STYLES)}")
    fmap = reward.feature_map
    if horizon is None:
        horizon = max(len(ep) for ep in demos) if demos is not None else horizon_of(env_config)
    H = int(horizon)
    keys = KEY_METRICS[style] if style is not None else tuple(STYLE_KEYS)
    if style is not None:
        seeds = list(range(100, 110)) if seeds is None else [int(s) for s in seeds]
        starts = [types.SimpleNamespace(seed=s, options=None) for s in seeds]
        ref_actions = [a for a, _ in policy_actions(f"expert:{style}", starts, env_config, H)]
        reference = f"expert:{style}"
    else:
        starts = [types.SimpleNamespace(seed=int(ep.seed), options=ep.options) for ep in demos]
        seeds = [s.seed for s in starts]
        ref_actions = [np.asarray(ep.actions).astype(int).tolist() for ep in demos]
        reference = "demos"

    sources: dict[str, dict] = {}
    ref_trajs = _replays(ref_actions, starts, env_config, fmap, H, cache_dir, workers)
    ref = _source(reward, ref_trajs, _metrics(ref_actions, starts, env_config, H), None, keys, H)
    sources[reference] = ref
    if style is not None and demos is not None:  # the training demos, in-sample
        dstarts = [types.SimpleNamespace(seed=int(ep.seed), options=ep.options) for ep in demos]
        dacts = [np.asarray(ep.actions).astype(int).tolist() for ep in demos]
        sources["demos"] = _source(reward, _replays(dacts, dstarts, env_config, fmap, H, cache_dir, workers),
                                   _metrics(dacts, dstarts, env_config, H), ref, keys, H)
    plans = plan_actions(reward, seeds, env_config=env_config, horizon=H, beam=planner_beam, reserve=planner_reserve,
                         crash=crash, workers=workers, cache_dir=cache_dir, progress=progress,
                         options=[s.options for s in starts])
    plan_trajs = _replays(plans, starts, env_config, fmap, H, cache_dir, workers)
    sources["planner"] = _source(reward, plan_trajs, _metrics(plans, starts, env_config, H), ref, keys, H)
    for agent in agents:
        acts = [a for a, _ in policy_actions(str(agent), starts, env_config, H)]
        sources[f"agent:{agent}"] = _source(reward, _replays(acts, starts, env_config, fmap, H, cache_dir, workers),
                                            _metrics(acts, starts, env_config, H), ref, keys, H)

    rng = np.random.default_rng(seed)
    specs = [proposal_library(np.asarray(a), candidates, np.random.default_rng(rng.integers(2**31))) for a in ref_actions]
    jobs = [{"domain": HIGHWAY.name, "env_config": env_config, "seed": int(st.seed), "options": st.options,
             "controller": sp, "features": fmap, "horizon": H} for st, ss in zip(starts, specs) for sp in ss]
    flat = cached_map("candidates", jobs, cache_dir, workers=workers, progress=progress, desc="diagnostic candidates",
                      unit="traj")
    cands, i = [], 0
    for ss in specs:
        cands.append(flat[i : i + len(ss)])
        i += len(ss)
    lik = {"reference": _likelihood(reward, ref_trajs, cands, beta, crash)}
    model_phi = _model_expectations(reward, ref_trajs, cands, beta, crash, H)
    rphi = np.asarray(ref["feature_expectations"])
    sources["model"] = {"feature_expectations": model_phi.tolist(),
                        "feature_rel_error": (np.abs(model_phi - rphi) / np.maximum(np.abs(rphi), FEATURE_FLOOR)).tolist()}

    margin = np.array(sources["planner"]["learned_return_per_episode"]) - np.array(ref["learned_return_per_episode"])
    paired = {"planner_minus_reference_per_step": float(margin.mean()),
              "reference_beats_planner": float(np.mean(margin < -1e-9))}
    planner_keys_ok = all(e <= KEY_METRIC_TOLERANCE for e in sources["planner"]["key_metric_rel_error"].values())
    findings = findings_of(float(margin.mean()), planner_keys_ok, lik["reference"])
    verdict = findings[0] if findings else "ok"
    profiles = style_profiles(reward.weights, reward.feature_names, fmap) if hasattr(reward, "weights") else None
    return {"reference": reference, "style": style, "seeds": list(map(int, seeds)), "horizon": H,
            "feature_names": list(reward.feature_names), "key_metrics": list(keys), "sources": sources,
            "paired": paired, "likelihood": lik, "findings": findings, "verdict": verdict,
            "planner_key_metrics_ok": bool(planner_keys_ok)} | ({"profiles": profiles} if profiles else {})


def findings_of(planner_margin: float, planner_keys_ok: bool, likelihood: dict) -> list[str]:
    """The :data:`FINDINGS` codes shown by the planner's mean learned-return margin over the reference (per step,
    paired by seed), whether the planner meets every key metric, and the reference's likelihood among its candidates.

    Example:
        >>> findings_of(0.2, False, {"mean_log_likelihood": -1.0, "uniform_log_likelihood": -2.8})
        ['reward_prefers_wrong_behaviour']
        >>> findings_of(-0.1, True, {"mean_log_likelihood": -3.0, "uniform_log_likelihood": -2.8})
        ['planner_cannot_reach', 'candidates_miss_behaviour']
    """
    out = []
    if planner_margin >= -1e-9 and not planner_keys_ok:
        out.append("reward_prefers_wrong_behaviour")
    if planner_margin < -1e-9:
        out.append("planner_cannot_reach")
    if likelihood["mean_log_likelihood"] <= likelihood["uniform_log_likelihood"]:
        out.append("candidates_miss_behaviour")
    return out


def format_diagnostic(diag: dict, *, max_features: int | None = None) -> str:
    """The diagnostic as Markdown: the sources' learned return, key metrics and collisions; the feature expectations
    side by side with their relative error against the reference; the likelihood; the findings.
    ``max_features``: only the features with the largest planner error (default: all)."""
    src = diag["sources"]
    ref = diag["reference"]
    names = [n for n in src if n != "model"]
    keys = diag["key_metrics"]
    lines = [f"Reference: {ref} from seeds {diag['seeds'][0]}–{diag['seeds'][-1]} ({len(diag['seeds'])} starts, "
             f"{diag['horizon']} steps)", "",
             "| source | learned return / step | " + " | ".join(keys) + " | key metric error | crashed |",
             "|---|---:|" + "---:|" * len(keys) + "---|---:|"]
    for n in names:
        s = src[n]
        err = s.get("key_metric_rel_error")
        e = "reference" if err is None else ", ".join(f"{k} {100 * v:+.0f} %".replace("+", "") for k, v in err.items())
        vals = " | ".join(f"{s['metrics'][k]:.3g}" for k in keys)
        lines.append(f"| {n} | {s['learned_return_per_step']:.4f} | {vals} | {e} | {s['crashed']}/{s['n_episodes']} |")
    fn = diag["feature_names"]
    order = list(range(len(fn)))
    if max_features is not None:
        order = sorted(order, key=lambda i: -src["planner"]["feature_rel_error"][i])[:max_features]
    cols = [n for n in src]
    lines += ["", "Feature expectations per step (relative error against the reference):", "",
              "| feature | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for i in order:
        cells = []
        for n in cols:
            v = src[n]["feature_expectations"][i]
            e = src[n].get("feature_rel_error")
            cells.append(f"{v:.3f}" if e is None else f"{v:.3f} ({100 * e[i]:.0f} %)")
        lines.append(f"| {fn[i]} | " + " | ".join(cells) + " |")
    lk = diag["likelihood"]["reference"]
    p = diag["paired"]
    lines += ["", f"Planner − reference learned return per step (paired by seed): {p['planner_minus_reference_per_step']:+.4f}; "
              f"the reference scores above the plan at {100 * p['reference_beats_planner']:.0f} % of the starts.",
              f"Reference among {lk['mean_candidates']:.0f} candidates per start: mean log-likelihood "
              f"{lk['mean_log_likelihood']:.2f} (uniform {lk['uniform_log_likelihood']:.2f}), top-1 {100 * lk['top1']:.0f} %, "
              f"mean rank {lk['mean_rank']:.1f}.", ""]
    for name, unit in (("speed", "m/s"), ("headway", "s")):
        prof = (diag.get("profiles") or {}).get(name)
        if prof:
            lines.append(f"Learned reward per step over the {name} [{unit}]: "
                         + " ".join(f"{x:g}: {r:+.2f}" for x, r in prof) + ".")
    if diag.get("profiles"):
        lines.append("")
    if diag["findings"]:
        lines += ["Findings:"] + [f"- {FINDINGS[f]}" for f in diag["findings"]]
    else:
        lines.append("Findings: none (the planner under the reward matches the reference's key metrics)."
                     if diag["planner_key_metrics_ok"] else "Findings: none of the three, yet a key metric is missed.")
    return "\n".join(lines)
