"""Benchmark the Ray backend of ``parallel_map`` against the local process pool, on this machine.

    python scripts/bench_ray.py                  # 48 highway candidate rollouts, 1 and 2 workers, both backends
    python scripts/bench_ray.py --jobs 24 --repeats 1

Prints one table: candidate-rollout throughput (rollouts/s) of the learner's own jobs (highway-env, the
``highway_style`` feature map, 30-step horizon) for the local pool and for Ray at 1 and 2 workers, each backend's
ratio to the local pool's 1 worker, and Ray's overhead per task (a no-op task's round trip, ms, measured with
``--noop`` tasks in flight two at a time). Ray runs on a local head node started here (``ray.init`` with 2 CPUs);
its start-up is timed apart. Same jobs for every row, best of ``--repeats``.

The overhead per task and the rollout time per job are what the scale-out projection in
``docs/scaling.md`` is computed from.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time


def _noop(x):
    return x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=48, help="candidate rollouts per measurement")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--noop", type=int, default=400, help="no-op tasks for Ray's overhead per task")
    args = ap.parse_args()

    import numpy as np

    from irl_gym import demos
    from irl_gym.highway.domain import HIGHWAY, proposal_library
    from irl_gym.highway.recording import record_style
    from irl_gym.parallel import parallel_map
    from irl_gym.trajectory.learn import env_config_of
    from irl_gym.trajectory.rollout import rollout

    os.environ.setdefault("RAY_AUTH_MODE", "disabled")  # the local head node below is this script's own
    import ray

    tmp = tempfile.mkdtemp(prefix="bench-ray-")
    ds = os.path.join(tmp, "demos")
    record_style("tailgating", episodes=4, seed=0, out=ds, workers=1, progress=False)
    d = demos.load(ds)
    specs = proposal_library(d[0].actions, args.jobs, np.random.default_rng(0))
    jobs = [{"domain": HIGHWAY.name, "env_config": env_config_of(d), "seed": int(d[i % len(d)].seed), "options": None,
             "controller": s, "features": {"kind": "highway_style"}, "horizon": len(d[0])} for i, s in enumerate(specs)]

    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray_start = time.perf_counter() - t0
    parallel_map(rollout, jobs[:4], workers=2, backend="ray")  # warm-up: workers import irl-gym and build their envs
    parallel_map(rollout, jobs[:4], workers=2, backend="local")

    times: dict[tuple[str, int], list[float]] = {}
    for _ in range(args.repeats):
        for backend in ("local", "ray"):
            for w in (1, 2):
                t0 = time.perf_counter()
                out = parallel_map(rollout, jobs, workers=w, backend=backend)
                times.setdefault((backend, w), []).append(time.perf_counter() - t0)
                assert len(out) == len(jobs)
    ref = parallel_map(rollout, jobs[:6], workers=1, backend="local")
    same = all(np.array_equal(a.features, b.features) and np.array_equal(a.actions, b.actions)
               for a, b in zip(ref, parallel_map(rollout, jobs[:6], workers=2, backend="ray")))

    overhead = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        parallel_map(_noop, list(range(args.noop)), workers=2, backend="ray")
        overhead.append((time.perf_counter() - t0) / args.noop * 2 * 1e3)  # two in flight: per task, per slot
    ray.shutdown()

    base = len(jobs) / min(times[("local", 1)])
    print(f"\n{len(jobs)} highway candidate rollouts (horizon {len(d[0])}), best of {args.repeats}; "
          f"load average at the end {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores\n")
    print("| backend | workers | rollouts/s | ratio to local, 1 worker |")
    print("|---|---:|---:|---:|")
    for (backend, w), ts in sorted(times.items()):
        rate = len(jobs) / min(ts)
        print(f"| {backend} | {w} | {rate:.2f} | {rate / base:.2f} |")
    print(f"\nRay: start-up of a local head node {ray_start:.1f} s; overhead per task {min(overhead):.2f} ms "
          f"(no-op round trip, 2 in flight); one rollout {min(times[('local', 1)]) / len(jobs) * 1e3:.0f} ms; "
          f"Ray's rollouts equal the local pool's: {same}")


if __name__ == "__main__":
    main()
