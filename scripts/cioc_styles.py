"""Nearest-style table of re-optimised highway CIOC rewards (linear and/or GP), on held-out starts.

For each reward kind and style: fit on the ``--train-seeds`` scenes of the style's expert, re-optimise
the learned reward (trajectory optimisation under the demo model, other cars replaying their
recording) from the starts of the ``--test-seeds`` windows, and compare its style metrics with the
experts' own held-out windows (:func:`irl_gym.highway.cioc.fit.evaluate_styles`; the protocol of the
slow test ``tests/test_cioc_highway.py``). Prints one markdown row per (reward, style).

    python scripts/cioc_styles.py                      # linear and GP, seeds 0-3 / 10-11, ~7 min on one core
    python scripts/cioc_styles.py --reward gp --json runs/cioc_styles.json
    python scripts/cioc_styles.py --reward gp --gp-beta learned    # the GP without capacity selection

The GP's capacity (kernel scale β) is chosen per style by leave-one-train-seed-out validation
likelihood (``fit_highway_gp(beta="select")``; the test seeds are never used for it); the selection
tables are printed after the style table.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

from irl_gym.highway.cioc.demos import scene_windows
from irl_gym.highway.cioc.evaluate import evaluate_styles
from irl_gym.highway.cioc.gp import window_loglik
from irl_gym.highway.experts import STYLES
from irl_gym.atomic import write_json_atomic


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reward", choices=("linear", "gp"), nargs="+", default=["linear", "gp"])
    p.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--test-seeds", type=int, nargs="+", default=[10, 11])
    p.add_argument("--gp-beta", default="select",
                   help="GP capacity: select (default; leave-one-train-seed-out), learned (β under its prior) or a fixed β >= 0")
    p.add_argument("--json", type=pathlib.Path, default=None, help="also write the rows here (JSON)")
    args = p.parse_args(argv)
    if set(args.train_seeds) & set(args.test_seeds):
        p.error(f"train and test seeds overlap: {sorted(set(args.train_seeds) & set(args.test_seeds))}")
    gp_beta = {"select": "select", "learned": None}.get(args.gp_beta)
    if gp_beta is None and args.gp_beta != "learned":
        try:
            gp_beta = float(args.gp_beta)
        except ValueError:
            p.error(f"--gp-beta must be select, learned or a number, got {args.gp_beta!r}")
    torch.set_num_threads(1)
    from irl_gym.highway.cioc.demos import record_scene

    scenes = {(s, k): record_scene(s, k) for s in STYLES for k in [*args.train_seeds, *args.test_seeds]}
    rows = []
    for kind in args.reward:
        t = time.perf_counter()
        out = evaluate_styles(args.train_seeds, args.test_seeds, reward=kind, scenes=scenes, gp_kwargs={"beta": gp_beta})
        seconds = time.perf_counter() - t
        for style in STYLES:
            nearest, dist = out["nearest"][style]
            fit = out["fits"][style]
            held = window_loglik(fit, [w for k in args.test_seeds for w in scene_windows(scenes[(style, k)], 25)])
            finite = torch.isfinite(held)
            rows.append({"reward": kind, "style": style, "nearest": nearest, "distances": dist,
                         "collision_rate": out["learned"][style].mean["collision_rate"],
                         "loglik_sum": fit.extra.get("loglik_sum", fit.loglik), "linear_loglik": fit.extra.get("linear_loglik"),
                         "held_out_loglik": float(held[finite].mean()) if bool(finite.any()) else float("-inf"), "held_out_undefined": int((~finite).sum()), "held_out_windows": len(held),
                         "beta": fit.extra.get("beta"), "capacity_selection": fit.extra.get("capacity_selection"),
                         "seconds": seconds})
    print("| reward | style | nearest | " + " | ".join(f"d({s})" for s in STYLES) + " | collisions | held-out ℒ per window (finite ones) | held-out ℒ = −∞ |")
    print("|---|---|---|" + "---:|" * (len(STYLES) + 3))
    for r in rows:
        d = " | ".join(f"**{r['distances'][s]:.3f}**" if s == r["style"] else f"{r['distances'][s]:.3f}" for s in STYLES)
        print(f"| {r['reward']} | {r['style']} | {r['nearest']} | {d} | {r['collision_rate']:.2f} | {r['held_out_loglik']:.1f} | "
              f"{r['held_out_undefined']}/{r['held_out_windows']} |")
    for kind in args.reward:
        hits = sum(r["nearest"] == r["style"] for r in rows if r["reward"] == kind)
        print(f"{kind}: {hits}/{len(STYLES)} styles reproduced")
    for r in rows:
        if r["capacity_selection"]:
            print(f"\nGP capacity selection, {r['style']} (leave-one-seed-out over train seeds {args.train_seeds}):\n")
            print("| β | validation ℒ per window (finite ones) | validation ℒ = −∞ | selected |")
            print("|---:|---:|---:|---|")
            for c in r["capacity_selection"]:
                ll = "—" if c["val_loglik"] is None else f"{c['val_loglik']:.2f}"
                print(f"| {c['beta']:g} | {ll} | {c['val_undefined']}/{c['val_windows']} | {'**yes**' if c['selected'] else ''} |")
    if args.json is not None:
        write_json_atomic(args.json, rows, indent=1)
    return rows


if __name__ == "__main__":
    main()
