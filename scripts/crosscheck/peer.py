"""Run imitation 1.0.1 in its own venv (it pins gymnasium ~0.29 and SB3 2.2, so it cannot share ours)."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

DEFAULT_VENV = pathlib.Path("/tmp/imitation-venv")
SIDE_SCRIPT = pathlib.Path(__file__).with_name("imitation_side.py")


def venv_python(venv: pathlib.Path) -> pathlib.Path:
    return venv / "bin" / "python"


def has_imitation(venv: pathlib.Path) -> bool:
    py = venv_python(venv)
    if not py.exists():
        return False
    probe = "import imitation, sys; sys.exit(imitation.__version__ != '1.0.1')"
    return subprocess.run([str(py), "-c", probe], capture_output=True).returncode == 0


def ensure_venv(venv: pathlib.Path) -> None:
    """Create ``venv`` with imitation 1.0.1 and the CPU torch 2.13.0 wheel (a constraint, so pip keeps it)."""
    if has_imitation(venv):
        return
    print(f"building {venv} (imitation==1.0.1, torch==2.13.0) ...", file=sys.stderr)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as f:
        f.write("torch==2.13.0\n")
    subprocess.run([str(venv_python(venv)), "-m", "pip", "install", "-q", "imitation==1.0.1", "-c", f.name], check=True)


def run_imitation(venv: pathlib.Path, transition: np.ndarray, initial_dist: np.ndarray, reward: np.ndarray,
                  horizon: int, discount: float, repeat: int = 1, threads: int | None = None) -> dict[str, np.ndarray]:
    """imitation's V, Q, pi, D, D_cum and its best time (``seconds``) on the given dense MDP.

    ``threads``: BLAS / OpenMP threads of the peer process (``None``: its defaults, i.e. all cores)."""
    env = dict(os.environ)
    if threads is not None:
        env.update({k: str(int(threads)) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")})
    with tempfile.TemporaryDirectory() as tmp:
        inp, out = pathlib.Path(tmp, "in.npz"), pathlib.Path(tmp, "out.npz")
        np.savez(inp, transition=transition, initial_dist=initial_dist, reward=reward,
                 horizon=horizon, discount=discount)
        subprocess.run([str(venv_python(venv)), str(SIDE_SCRIPT), str(inp), str(out), "--repeat", str(repeat)],
                       check=True, env=env)
        with np.load(out) as data:
            return {k: data[k] for k in data.files}
