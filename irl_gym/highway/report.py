"""Report of an ``irl-gym run``: GIFs of agents, PNG plots and a Markdown summary.

Plots (matplotlib, Agg backend, no screen needed):

- ``weights.png``: learned reward weights per feature, one panel per style, one bar per algorithm;
- ``style_metrics.png``: each style metric, experts vs IRL agents vs BC, with 95 % CIs;
- ``training_curves.png``: IRL objective per fit iteration, and the SB3 agents' periodic evaluations.
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np

from irl_gym.episodes import run_episode
from irl_gym.highway.agents import check_agent_observation
from irl_gym.highway.env import make_highway_env


def write_gif(policy: Any, seed: int, env_config: dict | None, path: str | pathlib.Path, fps: int = 4, max_steps: int | None = None,
              name: str | None = None) -> pathlib.Path:
    """Drive ``policy`` (``predict`` or ``(obs, env)``) from ``seed`` with rendering and write a GIF. A policy whose
    observation space differs in shape from the env's is refused (:func:`irl_gym.highway.agents.check_agent_observation`;
    ``name``: the agent named in that error, default the GIF's path)."""
    import imageio.v2 as imageio  # lazy: heavy dependency, imported where used


    env = make_highway_env(env_config, render_mode="rgb_array")
    try:
        check_agent_observation(name or str(path), policy, env, env_config or {})
    except ValueError:
        env.close()
        raise
    frames: list = []
    run_episode(env, policy, seed=seed, max_steps=max_steps, on_reset=lambda obs, info: frames.append(env.render()),
                on_step=lambda s: frames.append(env.render()))
    env.close()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, [np.asarray(f) for f in frames], duration=1000 / fps, loop=0)
    return path


def _plt():
    import matplotlib  # lazy: heavy dependency, imported where used

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: heavy dependency, imported where used

    return plt


def plot_weights(weights: dict[str, dict[str, dict[str, float]]], path: pathlib.Path) -> pathlib.Path:
    """``weights[style][algo] = {feature: reward weight}`` -> grouped horizontal bars per style."""
    plt = _plt()
    styles = list(weights)
    fig, axes = plt.subplots(1, len(styles), figsize=(4.5 * len(styles), 5), squeeze=False, sharey=True)
    for ax, style in zip(axes[0], styles):
        algos = list(weights[style])
        names = list(next(iter(weights[style].values())))
        y = np.arange(len(names))
        h = 0.8 / max(len(algos), 1)
        for j, algo in enumerate(algos):
            ax.barh(y + j * h, [weights[style][algo][n] for n in names], height=h, label=algo)
        ax.set_yticks(y + h * (len(algos) - 1) / 2, names)
        ax.axvline(0, color="k", lw=0.6)
        ax.set_title(f"{style}: reward weights")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_style_metrics(metrics: dict[str, dict[str, Any]], path: pathlib.Path, keys: tuple[str, ...]) -> pathlib.Path:
    """``metrics[style][agent] = StyleMetrics`` -> one panel per metric, groups per style, bars per agent."""
    plt = _plt()
    styles = list(metrics)
    agents = sorted({a for s in styles for a in metrics[s]}, key=lambda a: (a != "expert", a))
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 3.6), squeeze=False)
    w = 0.8 / max(len(agents), 1)
    for ax, key in zip(axes[0], keys):
        for j, agent in enumerate(agents):
            xs, means, errs = [], [], [[], []]
            for i, s in enumerate(styles):
                if agent not in metrics[s]:
                    continue
                m = metrics[s][agent]
                lo, hi = m.ci95[key]
                mean = m.mean[key]
                xs.append(i + j * w)
                means.append(mean)
                errs[0].append(0 if not np.isfinite(lo) else max(mean - lo, 0))
                errs[1].append(0 if not np.isfinite(hi) else max(hi - mean, 0))
            ax.bar(xs, means, width=w, yerr=errs, capsize=2, label=agent)
        ax.set_xticks(np.arange(len(styles)) + w * (len(agents) - 1) / 2, styles, rotation=20)
        ax.set_title(key, fontsize=9)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_training_curves(irl_curves: dict[str, list[dict]], rl_history: dict[str, list[dict]], path: pathlib.Path) -> pathlib.Path:
    """IRL objective over fit iterations (rounds concatenated) and SB3 periodic evaluations."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    for label, curves in irl_curves.items():
        ys = [y for c in curves for y in c["objective"]]
        a.plot(ys, label=label)
    a.set_xlabel("fit iteration (constraint-generation rounds concatenated)")
    a.set_ylabel("objective (MaxEnt NLL / MMP hinge)")
    a.set_title("reward learning")
    a.legend(fontsize=7)
    for label, hist in rl_history.items():
        if hist:
            b.plot([h["timesteps"] for h in hist], [h.get("learned_return", np.nan) for h in hist], marker="o", label=label)
    b.set_xlabel("SB3 timesteps")
    b.set_ylabel("learned return (held-out seeds)")
    b.set_title("RL on the learned reward")
    if any(rl_history.values()):
        b.legend(fontsize=7)
    else:  # agents trained with eval_every=0 (e.g. by scripts/sb3_crash.py before it evaluated) have no curve
        b.text(0.5, 0.5, "no periodic evaluations recorded", ha="center", va="center", transform=b.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
