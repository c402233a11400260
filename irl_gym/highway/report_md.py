"""``report.md`` of an ``irl-gym run``: flagship table, shift table, metric tables, weights, pictures."""

from __future__ import annotations

import pathlib
from typing import Any

from irl_gym.atomic import write_text_atomic
from irl_gym.highway.run_config import resolve_rl_reward_scale
from irl_gym.highway.metrics import metrics_to_markdown
from irl_gym.highway.bar import KEY_METRIC_TOLERANCE, MAX_COLLISION_RATE
from irl_gym.highway.diagnostic import format_diagnostic


def _fmt(x: float, d: int = 2) -> str:
    return f"{x:.{d}f}"


def _pct(x: float | None) -> str:
    """``+3``, ``−40`` (per cent, signed), ``?`` for no value."""
    if x is None or x != x:
        return "?"
    v = round(100 * x)
    return f"+{v}" if v > 0 else ("0" if v == 0 else f"−{-v}")


def nearest_table(table: dict[str, dict]) -> str:
    """Markdown: one row per agent — nearest expert, distance to its own, key-metric error, collisions."""
    rows = ["| agent | nearest expert | own-style distance | distances (agg / eva / tail) "
            "| key metric rel. error [signed 95 % CI, paired over seeds] | collision rate | bar |",
            "|---|---|---:|---|---|---:|---|"]
    for name, r in table.items():
        d = r["distances"]
        ci = r.get("key_metric_rel_diff_ci95", {})
        key = ", ".join(f"{k} {100 * v:.0f} %" + (f" [{_pct(ci[k][0])}, {_pct(ci[k][1])}]" if k in ci else "")
                        for k, v in r["key_metric_rel_error"].items())
        mark = "✓" if r["correct"] else "✗"
        rows.append(f"| {name} | {r['nearest_expert']} {mark} | {_fmt(r['distance_to_own_expert'])} | "
                    f"{_fmt(d['aggressive'])} / {_fmt(d['evasive'])} / {_fmt(d['tailgating'])} | {key} | {_fmt(r['collision_rate'])} | "
                    f"{'✓' if r.get('meets_bar') else '✗'} |")
    return "\n".join(rows)


def seeds_table(seeds: dict[str, dict]) -> str:
    """Markdown: one row per ``STYLE/irl-ALGO`` of a run with several SB3 seeds."""
    rows = ["| agent | SB3 seeds | nearest own expert | meet the bar | own-style distance mean [min, max] |",
            "|---|---|---:|---:|---|"]
    for name, r in seeds.items():
        rows.append(f"| {name} | {', '.join(map(str, r['seeds']))} | {r['nearest_own']}/{r['n']} | {r['meets_bar']}/{r['n']} | "
                    f"{_fmt(r['distance_mean'])} [{_fmt(r['distance_min'])}, {_fmt(r['distance_max'])}] |")
    return "\n".join(rows)


def _rl_options(cfg: dict) -> str:
    """`` (reward scale huber, ...)`` for the SB3 options a run set, else ``""`` (``cfg``: the results' config)."""
    opts = []
    train = cfg["train"]
    scale = resolve_rl_reward_scale(train.get("reward_scale"), train.get("algo", "dqn"))
    if scale is not None:
        opts.append(f"reward scale {scale}")
    if train.get("hyperparameters"):
        opts.append(", ".join(f"{k} {v}" for k, v in train["hyperparameters"].items()))
    if cfg.get("rl_demos"):
        opts.append("demos in the replay buffer")
    if train.get("crash_risk") is not None:
        opts.append(f"crash risk {train['crash_risk']}")
    return f" ({'; '.join(opts)})" if opts else ""


def write_report(out: pathlib.Path, results: dict[str, Any], evals: dict, agents: dict) -> pathlib.Path:

    cfg = results["config"]
    lines = [
        "# irl-gym run report", "",
        f"Styles {', '.join(cfg['styles'])}; IRL {', '.join(cfg['algos'])}; {cfg['demos']} demos per style, "
        f"{cfg['learn']['candidates']} candidates per demo, {cfg['learn']['rounds']} constraint-generation rounds; "
        f"SB3 {cfg['train']['algo']} for {cfg['train']['steps']} steps{_rl_options(cfg)}; held-out seeds from {cfg['eval_seed']} "
        f"({cfg['eval_episodes']} episodes, {cfg['shift_episodes']} in shifted traffic"
        + (f"; the planner agents {cfg.get('planner_episodes') or cfg['eval_episodes']} and "
           f"{cfg.get('planner_shift_episodes') or cfg['shift_episodes']}" if cfg.get("planner_agents", True) else "; no planner agents")
        + (f"; {cfg['rl_seeds']} SB3 seeds per reward" if cfg.get("rl_seeds", 1) > 1 else "") + "). "
        f"Wall time {results['timings_s']['total']:.0f} s "
        f"({', '.join(f'{k} {v:.0f} s' for k, v in results['timings_s'].items() if k != 'total')}).", "",
        "Distances are normalised style-metric distances (see `irl_gym.highway.comparison`): RMS over the style metrics of",
        "(agent − expert) / (spread of the three experts). An agent reproduces its style when its nearest expert is its own.", "",
        f"The bar: nearest its own expert, each key metric within {100 * KEY_METRIC_TOLERANCE:.0f} % of the expert's, "
        f"collision rate ≤ {MAX_COLLISION_RATE:.2f}.", "",
        "## Held-out seeds, default traffic", "", nearest_table(results["styles"]["table"]), "",
    ]
    if results["styles"].get("seeds"):
        lines += ["### Across SB3 seeds (default traffic)", "", seeds_table(results["styles"]["seeds"]), ""]
    for cname, block in results["shift"].items():
        lines += [f"## Shift: {cname}", "", nearest_table(block["table"]), ""]
        if block.get("seeds"):
            lines += [f"### Across SB3 seeds ({cname})", "", seeds_table(block["seeds"]), ""]
    for cname, ev in evals.items():
        lines += [f"## Style metrics — {cname}", "", metrics_to_markdown({k: v["metrics"] for k, v in ev.items()}), ""]
    if results.get("diagnostic"):
        lines += ["## Diagnostic: the learned rewards against their style", "",
                  "Per learned reward: the style's expert, the training demos, the planner under the reward and the SB3 "
                  "agents trained on it, from the same held-out starts (features: the 8 with the planner's largest error).", ""]
        for key, diag in results["diagnostic"].items():
            lines += [f"### {key}", "", format_diagnostic(diag, max_features=8), ""]
    lines += ["## Learned reward weights (reward = −cost, per step)", ""]
    for style, per_algo in results["weights"].items():
        algos = list(per_algo)
        lines += [f"### {style}", "", "| feature | " + " | ".join(algos) + " |", "|---|" + "---:|" * len(algos)]
        names = list(next(iter(per_algo.values())))
        for n in names:
            lines.append(f"| {n} | " + " | ".join(f"{per_algo[a][n]:+.3f}" for a in algos) + " |")
        lines.append("")
    lines += ["## Pictures", "", "![weights](weights.png)", "", "![style metrics](style_metrics.png)", "",
              "![training curves](training_curves.png)", ""]
    for name, gif in results.get("gifs", {}).items():
        lines.append(f"- {name}: `{pathlib.Path(gif).relative_to(out) if pathlib.Path(gif).is_relative_to(out) else gif}`")
    return write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
