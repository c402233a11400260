"""irl-gym against imitation 1.0.1: BC, DAgger, GAIL, AIRL (and its reward re-optimised by a fresh agent), SQIL and
preference comparisons on the same expert demos, envs and env-step budgets, seeds 0..2.

    python scripts/bench_imitation.py [--envs CartPole-v1 MountainCar-v0 Pendulum-v1] [--algos bc dagger ...]
        [--seeds 0 1 2] [--out runs/bench-imitation] [--workers 2] [--quick] [--report docs/experiments/...]
        [--resume-from docs/experiments/.../results.json] [--table-only]

What it does:

1. Per env, records the scripted expert's demos once (``irl-gym record --env ENV --policy
   irl_gym.envs.experts:NAME``, reset seeds 0..N-1) into ``OUT/ENV/demos`` (Minari) and exports the same arrays to
   ``OUT/ENV/demos.npz``, which imitation's side reads (``scripts/crosscheck/demos_npz.py``).
2. Measures the random policy's and the expert's return on the evaluation seeds (100..109), in this venv.
3. Runs every (env, algo, seed, toolkit) cell as its own process: ``scripts/crosscheck/irl_gym_algos.py`` in this
   venv, ``scripts/crosscheck/imitation_algos.py`` in imitation's venv (``--venv``, built once: it pins gymnasium
   0.29 and SB3 2.2), with the shared settings of ``scripts/crosscheck/imitation_settings.py``. ``--workers`` cells
   at a time, each with one torch / BLAS thread. A finished cell (``OUT/ENV/TOOLKIT/ALGO-seedS.json``) is kept, so
   a killed run resumes where it stopped.
4. Prints the table of normalised returns (agent - random) / (expert - random) on the env's reward: mean and
   [min, max] over seeds, and the mean training wall time, irl-gym beside imitation, with the bar per row (irl-gym's
   mean within imitation's range or above it, and its wall time not above imitation's); ``--report`` writes its rows
   and every cell's returns and timings as ``results.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from crosscheck.demos_npz import export_npz  # noqa: E402
from crosscheck.imitation_settings import SETTINGS  # noqa: E402
from crosscheck.peer import DEFAULT_VENV, ensure_venv, venv_python  # noqa: E402

from irl_gym.agents import load_agent  # noqa: E402
from irl_gym.atomic import write_json_atomic  # noqa: E402
from irl_gym.envspec import make_env  # noqa: E402
from irl_gym.recording import record_demos  # noqa: E402
from irl_gym.sb3 import evaluate  # noqa: E402

ALGOS = ("bc", "dagger", "gail", "airl", "sqil", "preferences")
TOOLKITS = ("irl-gym", "imitation")
RUNNERS = {"irl-gym": ROOT / "scripts" / "crosscheck" / "irl_gym_algos.py",
           "imitation": ROOT / "scripts" / "crosscheck" / "imitation_algos.py"}


def prepare_env(env_id: str, out: pathlib.Path) -> dict:
    """Record the expert demos (once), export them for imitation, and measure random and expert returns."""
    s = SETTINGS[env_id]
    d = out / env_id
    d.mkdir(parents=True, exist_ok=True)
    base = d / "baselines.json"
    if base.is_file():
        return json.loads(base.read_text())
    demos_dir = d / "demos"
    expert = f"irl_gym.envs.experts:{s['expert']}"
    if not demos_dir.exists():
        record_demos(env_id, expert, episodes=int(s["demos"]), seed=0, out=demos_dir)
    export_npz(demos_dir, d / "demos.npz")
    ev = s.get("eval", {"episodes": 10, "seed": 100})
    cfg = {"id": env_id, "kwargs": {}}
    env = make_env(cfg)
    out_base = {}
    for name, spec in (("random", "random"), ("expert", expert)):
        policy = load_agent(spec, env, seed=ev["seed"])
        res = evaluate(policy, cfg, episodes=int(ev["episodes"]), seed=int(ev["seed"]))
        out_base[name] = res["env_return"]["per_episode"]
    env.close()
    write_json_atomic(base, out_base)
    return out_base


def run_cell(toolkit: str, env_id: str, algo: str, seed: int, out: pathlib.Path, venv: pathlib.Path, quick: bool) -> dict:
    """One (toolkit, env, algo, seed) cell, in its own process; its JSON is kept for resuming."""
    path = out / env_id / toolkit / f"{algo}-seed{seed}.json"
    if path.is_file():
        return json.loads(path.read_text())
    path.parent.mkdir(parents=True, exist_ok=True)
    py = sys.executable if toolkit == "irl-gym" else str(venv_python(venv))
    demos = out / env_id / ("demos" if toolkit == "irl-gym" else "demos.npz")
    cmd = ["nice", "-n", "5", py, str(RUNNERS[toolkit]), "--demos", str(demos), "--env", env_id, "--algo", algo,
           "--seed", str(seed), "--out", str(path)] + (["--quick"] if quick else [])
    env = dict(os.environ) | {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    t0 = time.time()
    log = path.with_suffix(".log")
    with open(log, "w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT).returncode
    if rc != 0 or not path.is_file():
        tail = log.read_text()[-1500:]
        print(f"FAILED {toolkit} {env_id} {algo} seed {seed} (rc {rc}, {time.time() - t0:.0f} s):\n{tail}", file=sys.stderr)
        return {"failed": True, "toolkit": toolkit, "env": env_id, "algo": algo, "seed": seed}
    print(f"done {toolkit:9s} {env_id:15s} {algo:12s} seed {seed} in {time.time() - t0:.0f} s", flush=True)
    return json.loads(path.read_text())


def restore_cells(results: pathlib.Path, out: pathlib.Path, quick: bool) -> int:
    """Write an earlier report's cells back as finished cell files (those not already there), so a run on a new
    machine resumes from them. The report must be of the same kind (``--quick`` or full)."""
    try:
        rep = json.loads(results.read_text())
        cells = rep["cells"]
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"--resume-from: {results} is not a bench_imitation results.json ({e})")
    if bool(rep.get("quick")) != quick:
        raise SystemExit(f"--resume-from: {results} holds {'quick' if rep.get('quick') else 'full'} cells; "
                         f"this run is {'quick' if quick else 'full'}")
    n = 0
    for c in cells:
        path = out / c["env"] / c["toolkit"] / f"{c['algo']}-seed{c['seed']}.json"
        if not path.is_file() and not c.get("failed"):
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(path, c)
            n += 1
    return n


def normalised(returns, base: dict) -> float:
    lo, hi = float(np.mean(base["random"])), float(np.mean(base["expert"]))
    return (float(np.mean(returns)) - lo) / (hi - lo)


def rows(cells: list[dict], bases: dict) -> list[dict]:
    """Table rows: per env and algo (AIRL twice: its generator and its reward re-optimised), per toolkit the normalised
    return over seeds (mean, min, max) and the mean training wall time."""
    out = []
    for env_id in bases:
        for algo in ALGOS:
            for variant, key in ((algo, "returns"),) + ((("airl (reward re-optimised)", "retrain_returns"),) if algo == "airl" else ()):
                row = {"env": env_id, "algo": variant}
                for tk in TOOLKITS:
                    got = [c for c in cells if c.get("env") == env_id and c.get("algo") == algo and c.get("toolkit") == tk
                           and not c.get("failed") and c.get(key) is not None]
                    if not got:
                        continue
                    ns = [normalised(c[key], bases[env_id]) for c in got]
                    retrain = key == "retrain_returns"
                    wall = [c["wall_s"] + (c.get("retrain_wall_s", 0.0) if retrain else 0.0) for c in got]
                    cpu = [c["cpu_s"] + (c.get("retrain_cpu_s", 0.0) if retrain else 0.0) for c in got if c.get("cpu_s") is not None]
                    row[tk] = {"mean": float(np.mean(ns)), "min": float(np.min(ns)), "max": float(np.max(ns)),
                               "seeds": [c["seed"] for c in got], "per_seed": ns, "wall_s": float(np.mean(wall)),
                               "cpu_s": float(np.mean(cpu)) if len(cpu) == len(got) else None}
                if "irl-gym" in row and "imitation" in row:
                    ours, peer = row["irl-gym"], row["imitation"]
                    row["return_ok"] = ours["mean"] >= peer["min"] - 1e-9
                    row["wall_ok"] = ours["wall_s"] <= peer["wall_s"]
                if len(row) > 2:
                    out.append(row)
    return out


def table(rs: list[dict]) -> str:
    def cell(x):
        if x is None:
            return "—", "—"
        cpu = "" if x.get("cpu_s") is None else f" ({x['cpu_s']:.0f})"
        return f"{x['mean']:.2f} [{x['min']:.2f}, {x['max']:.2f}] ({len(x['seeds'])})", f"{x['wall_s']:.0f}{cpu}"

    lines = ["| env | algorithm | irl-gym normalised return [min, max] (seeds) | imitation normalised return | irl-gym wall s (CPU s) | imitation wall s (CPU s) | bar |",
             "|---|---|---|---|---:|---:|---|"]
    for r in rs:
        (a, aw), (b, bw) = cell(r.get("irl-gym")), cell(r.get("imitation"))
        bar = "—" if "return_ok" not in r else ("met" if r["return_ok"] and r["wall_ok"] else
                                                 "return behind" if not r["return_ok"] and r["wall_ok"] else
                                                 "slower" if r["return_ok"] else "behind, slower")
        lines.append(f"| {r['env']} | {r['algo']} | {a} | {b} | {aw} | {bw} | {bar} |")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=list(SETTINGS))
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--toolkits", nargs="+", default=list(TOOLKITS), choices=TOOLKITS)
    p.add_argument("--out", type=pathlib.Path, default=ROOT / "runs" / "bench-imitation")
    p.add_argument("--venv", type=pathlib.Path, default=DEFAULT_VENV, help="imitation 1.0.1's venv (built if missing)")
    p.add_argument("--workers", type=int, default=2, help="cells run at a time (each one process, one thread)")
    p.add_argument("--quick", action="store_true", help="budgets cut to a smoke test (the table is then not a result)")
    p.add_argument("--report", type=pathlib.Path, default=None, help="write results.json (the rows, each cell's returns and timings) into this folder")
    p.add_argument("--table-only", action="store_true", help="tabulate the finished cells only (train nothing)")
    p.add_argument("--resume-from", type=pathlib.Path, default=None, metavar="RESULTS_JSON",
                   help="restore the finished cells of an earlier report's results.json (a new machine resumes there)")
    args = p.parse_args()
    bad = [e for e in args.envs if e not in SETTINGS]
    if bad:
        p.error(f"--envs: no settings for {bad}; known: {list(SETTINGS)}")
    if "imitation" in args.toolkits and not args.table_only:
        ensure_venv(args.venv)
    out = args.out / ("quick" if args.quick else "full")
    if args.resume_from is not None:
        print(f"restored {restore_cells(args.resume_from, out, args.quick)} cells from {args.resume_from}")
    bases = {e: prepare_env(e, out) for e in args.envs}
    jobs = [(tk, e, a, s) for s in args.seeds for e in args.envs for a in args.algos for tk in args.toolkits]
    t0 = time.time()
    if args.table_only:
        paths = [out / e / tk / f"{a}-seed{s}.json" for tk, e, a, s in jobs]
        cells = [json.loads(q.read_text()) for q in paths if q.is_file()]
        jobs = [None] * len(cells)
    else:
        with ThreadPoolExecutor(max(1, args.workers)) as pool:
            cells = list(pool.map(lambda j: run_cell(*j, out, args.venv, args.quick), jobs))
    rs = rows(cells, bases)
    text = table(rs)
    print(text)
    print(f"{len(jobs)} cells, {sum(bool(c.get('failed')) for c in cells)} failed, {time.time() - t0:.0f} s this run")
    if args.report is not None:
        args.report.mkdir(parents=True, exist_ok=True)
        keep = ("toolkit", "env", "algo", "seed", "returns", "retrain_returns", "wall_s", "cpu_s", "retrain_wall_s",
                "retrain_cpu_s", "error")
        small = [{k: c[k] for k in keep if k in c} for c in cells]  # the settings are in imitation_settings.py
        write_json_atomic(args.report / "results.json", {"baselines": bases, "rows": rs, "cells": small, "quick": args.quick})
    return 1 if any(c.get("failed") for c in cells) else 0


if __name__ == "__main__":
    raise SystemExit(main())
