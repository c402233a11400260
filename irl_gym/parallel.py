"""One small executor interface for parallel work (candidate rollouts and plans, recording, evaluation, training).

``parallel_map(fn, items, workers=W)`` runs ``fn(item)`` for every item and returns the results in item order,
with an optional progress bar. ``fn`` and the items must pickle (module-level functions, plain data). Two
backends:

- ``"local"`` (default): ``W`` local worker processes (``W = 1`` runs in-process, which is also what tests and
  debuggers want), started with ``fork`` where available (no re-import cost). Each keeps its per-process caches
  (e.g. one env per config) between items.
- ``"ray"``: each item is a `Ray <https://docs.ray.io>`_ task (``num_cpus`` = ``cpus``), at most ``W`` in flight,
  on the cluster at ``address`` (default: ``$RAY_ADDRESS``, else a local Ray started or joined by
  ``ray.init()``). Ray reuses its worker processes, so their per-process caches live on between tasks as in the
  local pool. A task whose worker dies (killed, out of memory, a node lost) is retried (``max_retries``, 3);
  an exception raised by ``fn`` is not retried and is re-raised here, as in the local pool. Needs the
  ``ray`` extra (``pip install irl-gym[ray]``).

The backend is chosen per call (``backend=``), else by :func:`set_backend` (what the command line's
``--backend`` / ``--ray-address`` do), else by ``$IRL_GYM_BACKEND`` (``local`` or ``ray``). The results do not
depend on it: a job's result depends only on the job (seeds are part of the jobs).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from tqdm import tqdm

from irl_gym import ray_backend  # imports Ray itself only when the Ray backend runs

T = TypeVar("T")
R = TypeVar("R")

BACKENDS = ("local", "ray")
_CHOSEN: dict[str, str | None] = {"backend": None, "address": None}


def default_workers() -> int:
    """The number of CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (macOS)
        return os.cpu_count() or 1


def set_backend(backend: str | None, address: str | None = None) -> None:
    """Choose the backend of every later :func:`parallel_map` call that names none (``None``: back to
    ``$IRL_GYM_BACKEND`` / local) and, for Ray, the cluster address (``None``: ``$RAY_ADDRESS`` or a local Ray).

    Raises:
        ValueError: an unknown backend.
    """
    if backend is not None and backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    _CHOSEN["backend"], _CHOSEN["address"] = backend, address


def current_backend() -> tuple[str, str | None]:
    """``(backend, address)`` that a :func:`parallel_map` call without ``backend=`` uses.

    Raises:
        ValueError: ``$IRL_GYM_BACKEND`` names an unknown backend.
    """
    backend = _CHOSEN["backend"] or os.environ.get("IRL_GYM_BACKEND") or "local"
    if backend not in BACKENDS:
        raise ValueError(f"IRL_GYM_BACKEND must be one of {BACKENDS}, got {backend!r}")
    return backend, _CHOSEN["address"] or os.environ.get("RAY_ADDRESS") or None


def init_worker() -> None:
    """Set a worker process up: one thread for torch and OpenMP (each worker uses one core)."""
    # Each worker uses one core: torch/numpy thread pools would fight each other.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch  # lazy: heavy dependency, imported where used

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def parallel_map(
    fn: Callable[[T], R],
    items: Sequence[T] | Iterable[T],
    *,
    workers: int = 1,
    progress: bool = False,
    desc: str = "",
    unit: str = "it",
    backend: str | None = None,
    address: str | None = None,
    cpus: float = 1,
) -> list[R]:
    """``[fn(x) for x in items]``, computed by ``workers`` processes or Ray tasks; results keep the item order.

    Args:
        fn: a picklable function of one item.
        items: the work items.
        workers: local worker processes (1 = in this process); with Ray, the most tasks in flight.
        progress: show a tqdm progress bar.
        desc / unit: progress-bar labels.
        backend: ``"local"`` or ``"ray"``; ``None``: :func:`current_backend`.
        address: the Ray cluster's address (``None``: :func:`current_backend`'s).
        cpus: CPUs each item needs (Ray's ``num_cpus``; the local pool runs ``workers`` items at a time).

    Raises:
        ValueError: ``workers`` < 1 or an unknown backend. An exception in a worker is re-raised here.
    """
    items = list(items)
    if workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {workers}")
    if backend is not None and backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    chosen, chosen_address = current_backend()
    backend = backend or chosen
    bar = tqdm(total=len(items), desc=desc or None, unit=unit) if progress else None
    try:
        if backend == "ray" and items:
            return ray_backend.ray_map(fn, items, workers=workers, address=address or chosen_address, cpus=cpus,
                                       on_done=bar.update if bar is not None else None, init=init_worker)
        if workers == 1 or len(items) <= 1:
            out = []
            for x in items:
                out.append(fn(x))
                if bar is not None:
                    bar.update(1)
            return out
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        results: list[Any] = [None] * len(items)
        with ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=ctx, initializer=init_worker) as ex:
            futures = {ex.submit(fn, x): i for i, x in enumerate(items)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                if bar is not None:
                    bar.update(1)
        return results
    finally:
        if bar is not None:
            bar.close()
