"""One small executor interface for parallel rollouts (candidates, recording, evaluation).

``parallel_map(fn, items, workers=W)`` runs ``fn(item)`` in ``W`` local worker processes (``W = 1`` runs
in-process, which is also what tests and debuggers want) and returns the results in item order, with an
optional progress bar. ``fn`` and the items must pickle (module-level functions, plain data).
Worker processes are started with ``fork`` where available (no re-import cost) and keep per-process
caches (e.g. one env per config) between items.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar
from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


def default_workers() -> int:
    """The number of CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (macOS)
        return os.cpu_count() or 1


def _init_worker() -> None:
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
) -> list[R]:
    """``[fn(x) for x in items]``, computed by ``workers`` processes; results keep the item order.

    Args:
        fn: a picklable function of one item.
        items: the work items.
        workers: worker processes (1 = in this process).
        progress: show a tqdm progress bar.
        desc / unit: progress-bar labels.

    Raises:
        ValueError: ``workers`` < 1. An exception in a worker is re-raised here.
    """
    items = list(items)
    if workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {workers}")
    bar = None
    if progress:

        bar = tqdm(total=len(items), desc=desc or None, unit=unit)
    try:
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
        with ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=ctx, initializer=_init_worker) as ex:
            futures = {ex.submit(fn, x): i for i, x in enumerate(items)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                if bar is not None:
                    bar.update(1)
        return results
    finally:
        if bar is not None:
            bar.close()
