"""Plain SB3 (no imitation learner) in this venv against imitation's venv (SB3 2.2, gymnasium 0.29), with the
imitation benchmark's SQIL settings: how much of a SQIL wall-time gap is the SB3 versions' own.

    python scripts/bench_sb3_versions.py [--envs CartPole-v1 MountainCar-v0 Pendulum-v1] [--repeats 2] [--steps N]

Each (env, venv, repeat) runs ``scripts/crosscheck/sb3_plain.py`` in its own process with one thread, one at a
time, alternating the venvs; the table gives the mean wall and CPU seconds and the ratio (this venv / imitation's).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from crosscheck.peer import DEFAULT_VENV, ensure_venv, venv_python  # noqa: E402

SCRIPT = ROOT / "scripts" / "crosscheck" / "sb3_plain.py"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=["CartPole-v1", "MountainCar-v0", "Pendulum-v1"])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--steps", type=int, default=None, help="env steps per run (default: the SQIL setting's)")
    ap.add_argument("--venv", type=pathlib.Path, default=DEFAULT_VENV)
    args = ap.parse_args()
    ensure_venv(args.venv)
    env = dict(os.environ) | {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    pythons = {"irl-gym venv": sys.executable, "imitation venv": str(venv_python(args.venv))}
    res: dict = {}
    for e in args.envs:
        for r in range(args.repeats):
            for name, py in (pythons.items() if r % 2 == 0 else reversed(pythons.items())):
                cmd = [py, str(SCRIPT), "--env", e] + (["--steps", str(args.steps)] if args.steps else [])
                out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, check=True).stdout
                row = json.loads(out.strip().splitlines()[-1])
                res.setdefault((e, name), []).append(row)
                print(f"{e} {name} (SB3 {row['sb3']}): {row['wall_s']:.1f} s", flush=True)
    print("\n| env | algo | steps | SB3 (this venv) wall s (CPU s) | SB3 (imitation venv) wall s (CPU s) | wall ratio | CPU ratio |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for e in args.envs:
        a, b = res[(e, "irl-gym venv")], res[(e, "imitation venv")]
        wa, wb = np.mean([x["wall_s"] for x in a]), np.mean([x["wall_s"] for x in b])
        ca, cb = np.mean([x["cpu_s"] for x in a]), np.mean([x["cpu_s"] for x in b])
        print(f"| {e} | {a[0]['algo']} | {a[0]['steps']} | {a[0]['sb3']}: {wa:.1f} ({ca:.1f}) | {b[0]['sb3']}: {wb:.1f} ({cb:.1f}) "
              f"| {wa / wb:.2f} | {ca / cb:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
