"""The Ray backend of :func:`irl_gym.parallel.parallel_map` (imported only when Ray is chosen).

Each item is one Ray task running ``fn(item)`` with ``num_cpus`` = ``cpus``; at most ``workers`` are in flight,
and results come back to the driver in item order. Ray keeps its worker processes between tasks, so the
per-process caches of the jobs (one env per config, loaded policies) live on as in the local pool. A task whose
worker process dies is resubmitted by Ray (``max_retries``); an exception raised by ``fn`` is raised here.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

MAX_RETRIES = 3
"""Times Ray resubmits a task whose worker died (killed, out of memory, node lost)."""

_INITIALISED: dict[str, Any] = {"address": None}


def connect(address: str | None = None) -> None:
    """Join the Ray cluster at ``address`` (``None``: ``ray.init()``'s default: ``$RAY_ADDRESS``, else a local Ray
    started for this process), once per process.

    Raises:
        RuntimeError: Ray is not installed (``pip install irl-gym[ray]``), or the cluster cannot be reached.
    """
    try:
        import ray  # lazy: heavy dependency, imported where used
    except ImportError:
        raise RuntimeError("the ray backend needs Ray: pip install 'irl-gym[ray]'") from None
    if ray.is_initialized():
        if address is not None and _INITIALISED["address"] not in (None, address):
            raise RuntimeError(f"already connected to the Ray cluster at {_INITIALISED['address']}, not {address}")
        return
    try:
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, include_dashboard=False,
                 configure_logging=False)
    except ConnectionError as e:
        raise RuntimeError(f"cannot reach the Ray cluster at {address or os.environ.get('RAY_ADDRESS')}: {e}") from None
    _INITIALISED["address"] = address


def _run(fn: Callable, item: Any, init: Callable[[], Any] | None) -> Any:
    if init is not None and not _INITIALISED.get("worker"):  # once per Ray worker process
        init()
        _INITIALISED["worker"] = True
    return fn(item)


def ray_map(fn: Callable, items: list, *, workers: int, address: str | None, cpus: float,
            on_done: Callable[[int], Any] | None = None, init: Callable[[], Any] | None = None) -> list:
    """``[fn(x) for x in items]`` as Ray tasks, at most ``workers`` in flight (see the module docstring)."""
    import ray  # lazy: heavy dependency, imported where used

    connect(address)
    task = ray.remote(num_cpus=cpus, max_retries=MAX_RETRIES, retry_exceptions=False)(_run)
    fn_ref = ray.put(fn)
    results: list[Any] = [None] * len(items)
    pending: dict[Any, int] = {}
    nxt = 0
    while nxt < len(items) or pending:
        while nxt < len(items) and len(pending) < workers:
            pending[task.remote(fn_ref, items[nxt], init)] = nxt
            nxt += 1
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            results[pending.pop(ref)] = ray.get(ref)
            if on_done is not None:
                on_done(1)
    return results
