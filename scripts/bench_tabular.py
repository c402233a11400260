"""Benchmark irl_gym.tabular: MCE pass vs imitation 1.0.1, and one MaxEnt iteration from S = 1e2 to 1e6.

    python scripts/bench_tabular.py [--sizes 100 1000 10000 100000 1000000] [--imitation-sizes 1000 3000]

Random MDPs in seals' ``RandomTransitionEnv`` style (``A = 5``, ``H = 50``, up to 5 successors per
state-action). Two tables, each measured in one run on one machine:

1. *vs imitation*: our ``soft_value_iteration`` + ``occupancy`` (full float64 arrays; the default engine, the
   serial numba kernels of :mod:`irl_gym.tabular._serial` when numba is installed) against imitation's
   ``mce_partition_fh`` + ``mce_occupancy_measures`` on the same MDP (dense ``(S, A, S)`` for imitation),
   run in its own venv (``scripts/crosscheck/peer.py``); the ratio and the max abs differences of V and D;
   then the scipy engine's time in the same run, its ratio to imitation, and ``max|dV|`` / ``max|dD|`` between
   the two engines.
   Skipped, with a note, when that venv does not exist (build it with ``scripts/crosscheck_imitation.py``).
2. *scaling*: one full MaxEnt iteration (:func:`irl_gym.tabular.maxent_gradient`: soft backward pass with a
   float32 policy, forward occupancy pass, feature contraction) on the fast backend (numba kernels,
   :mod:`irl_gym.tabular._fast`): its best time on all numba threads and on one, the first call's time (which
   pays page faults on the fresh policy buffer it then keeps), the time per ``nnz * H``, the peak memory (the
   MDP's arrays plus the fast layout plus the peak traced during the first call by ``tracemalloc``; numba's
   per-task scratch, ``<= 1 MB`` per thread, is not traced), then the exact (scipy) path's time in the same
   run, the speed-up, and the relative difference of the expected feature counts of the two paths. One-time
   costs are printed apart: numba's first call (compile, or ``cache=True`` load) above the table, and the
   layout build per MDP in its own column; neither is in an iteration time. Then the same iteration on the
   ``"adjoint"`` backend (:mod:`irl_gym.tabular._adjoint`: one backward pass carrying the expected features,
   no policy buffer, no forward pass): its best time (``--adjoint-repeat`` tries; 1 above ``S = 1e5``), the
   ratio ``fast / adjoint`` (> 1: the adjoint is faster), its peak memory (MDP + its layout + traced peak)
   and the relative difference of its expected feature counts from the exact path's. ``--no-adjoint`` skips it.
"""

from __future__ import annotations

import argparse
import gc
import pathlib
import sys
import time
import tracemalloc

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from crosscheck.peer import DEFAULT_VENV, has_imitation, run_imitation  # noqa: E402

from irl_gym.tabular import _adjoint, _fast, maxent_gradient, occupancy, random_mdp, soft_value_iteration  # noqa: E402


def best_time(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def mdp_bytes(mdp) -> int:
    T = mdp.transitions
    return T.data.nbytes + T.indices.nbytes + T.indptr.nbytes + mdp.initial_dist.nbytes + mdp.features.nbytes


def bench_vs_imitation(args, rng) -> None:
    print(f"\n## MCE pass (soft VI + occupancy) vs imitation 1.0.1  (A={args.actions}, H={args.horizon}, "
          f"branch<={args.branch})")
    if not has_imitation(args.venv):
        print(f"(skipped: no imitation 1.0.1 venv at {args.venv}; run scripts/crosscheck_imitation.py to build it)")
        return
    print("'imitation s': the peer with its default BLAS threads (all cores); 'imit 1-thr': one thread, like our "
          "serial engine; 'speed-up' and '1-thr x' are the two ratios.")
    print(f"{'S':>6} {'nnz':>9} {'imitation s':>12} {'imit 1-thr':>11} {'ours s':>9} {'speed-up':>9} {'1-thr x':>8} "
          f"{'max|dV|':>9} {'max|dD|':>9} {'scipy s':>9} {'scipy x':>8} {'eng|dV|':>9} {'eng|dD|':>9}")
    for S in args.imitation_sizes:
        mdp = random_mdp(S, args.actions, args.branch, args.horizon, rng)
        reward = rng.standard_normal(S)
        repeat = 5 if S <= 1000 else 1
        peer = run_imitation(args.venv, mdp.to_dense(), mdp.initial_dist, reward, args.horizon, 1.0, repeat=repeat)
        peer1 = run_imitation(args.venv, mdp.to_dense(), mdp.initial_dist, reward, args.horizon, 1.0, repeat=repeat,
                              threads=1)

        def ours(engine="auto"):
            V, _, pi = soft_value_iteration(mdp, reward, engine=engine)
            D, _ = occupancy(mdp, pi, engine=engine)
            return V, D

        ours()  # numba's first call (compile or cache load) and the MDP's cached kernel layout
        t_ours = best_time(ours, 20)  # cheap: many tries find a quiet moment on a shared machine
        t_scipy = best_time(lambda: ours("scipy"), 20)
        V, D = ours()
        Vs, Ds = ours("scipy")
        t_peer, t_peer1 = float(peer["seconds"]), float(peer1["seconds"])
        print(f"{S:>6} {mdp.nnz:>9} {t_peer:>12.3f} {t_peer1:>11.3f} {t_ours:>9.4f} {t_peer / t_ours:>8.0f}x "
              f"{t_peer1 / t_ours:>7.0f}x "
              f"{np.abs(V - peer['V']).max():>9.1e} {np.abs(D - peer['D']).max():>9.1e} "
              f"{t_scipy:>9.4f} {t_peer / t_scipy:>7.0f}x {np.abs(V - Vs).max():>9.1e} {np.abs(D - Ds).max():>9.1e}")


def bench_scaling(args, rng) -> None:
    import numba

    n_threads = numba.get_num_threads()
    t0 = time.perf_counter()
    tiny = random_mdp(50, args.actions, args.branch, 3, np.random.default_rng(0), n_features=args.features)
    for parallel in (False, True):  # compile (or load from numba's cache) both builds of every kernel
        lay = _fast.build_layout(tiny.transitions, tiny.n_actions)
        pol, _ = _fast.backward(lay, np.zeros((1, 50)), 1.0, 3, parallel=parallel)
        _fast.forward(lay, pol, tiny.initial_dist, False, parallel=parallel)
        _adjoint.expected_features(_adjoint.build_layout(tiny.transitions, tiny.n_actions), np.zeros((1, 50)), 1.0,
                                   3, tiny.features, tiny.initial_dist, parallel=parallel)
    compile_s = time.perf_counter() - t0
    print(f"\n## One MaxEnt iteration (soft backward + forward + gradient), d={args.features} features")
    print(f"fast backend (numba, {n_threads} threads; '1-thr s': 1 thread). Not in the iteration times: numba's "
          f"first call (compile or cache load) {compile_s:.2f} s; the layout build per MDP ('build s'). "
          f"'first s': the first fast call, paying page faults on its fresh policy buffer (reused after).")
    print(f"{'S':>8} {'nnz':>10} {'fast s':>8} {'1-thr s':>8} {'first s':>8} {'ns/(nnz*H)':>11} {'peak MB':>8} "
          f"{'MDP MB':>7} {'layout MB':>9} {'build s':>8} {'exact s':>8} {'speed-up':>8} {'rel dE':>8}"
          + (f" {'adjoint s':>9} {'fast/adj':>8} {'adj MB':>7} {'adj dE':>8}" if args.adjoint else ""))
    for S in args.sizes:
        mdp = random_mdp(S, args.actions, args.branch, args.horizon, rng, n_features=args.features)
        w = rng.standard_normal(args.features)
        phi_demo = np.zeros(args.features)
        t0 = time.perf_counter()
        lay = _fast.layout(mdp)  # built once per MDP, cached
        build_s = time.perf_counter() - t0

        def iteration(backend):
            return maxent_gradient(mdp, w, phi_demo, backend=backend)

        repeat = 5 if S <= 10**4 else args.repeat
        gc.collect()
        tracemalloc.start()  # peak of the first call: it also allocates the reused policy buffer
        base, _ = tracemalloc.get_traced_memory()
        t0 = time.perf_counter()
        _, e_fast = iteration("fast")
        first_s = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        peak_mb = (peak - base + mdp_bytes(mdp) + lay.nbytes) / 2**20
        lay_mb = lay.nbytes / 2**20
        t_fast = best_time(lambda: iteration("fast"), repeat)
        numba.set_num_threads(1)
        t_one = best_time(lambda: iteration("fast"), repeat)
        numba.set_num_threads(n_threads)
        _fast.release(mdp)  # the exact path's own buffers only, from here on
        del lay
        gc.collect()
        t1 = time.perf_counter()
        _, e_exact = iteration("exact")
        t_exact = time.perf_counter() - t1
        if S <= 10**4:
            t_exact = min(t_exact, best_time(lambda: iteration("exact"), 3))
        rel = np.abs(e_fast - e_exact).max() / np.abs(e_exact).max()
        adj = ""
        if args.adjoint:
            alay = _adjoint.layout(mdp)
            tracemalloc.start()
            base, _ = tracemalloc.get_traced_memory()
            t0 = time.perf_counter()
            _, e_adj = iteration("adjoint")
            t_adj = time.perf_counter() - t0
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            adj_mb = (peak - base + mdp_bytes(mdp) + alay.nbytes) / 2**20
            t_adj = min(t_adj, best_time(lambda: iteration("adjoint"), args.adjoint_repeat if S <= 10**5 else 1))
            rel_adj = np.abs(e_adj - e_exact).max() / np.abs(e_exact).max()
            adj = f" {t_adj:>9.3f} {t_fast / t_adj:>7.2f}x {adj_mb:>7.0f} {rel_adj:>8.1e}"
            _adjoint.release(mdp)
            del alay
        print(f"{S:>8} {mdp.nnz:>10} {t_fast:>8.3f} {t_one:>8.3f} {first_s:>8.3f} "
              f"{t_fast / (mdp.nnz * args.horizon) * 1e9:>11.2f} {peak_mb:>8.0f} {mdp_bytes(mdp) / 2**20:>7.0f} "
              f"{lay_mb:>9.0f} {build_s:>8.2f} {t_exact:>8.3f} {t_exact / t_fast:>7.1f}x {rel:>8.1e}" + adj,
              flush=True)
        del mdp
        gc.collect()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--sizes", type=int, nargs="*", default=[100, 1000, 10_000, 100_000, 1_000_000])
    parser.add_argument("--imitation-sizes", type=int, nargs="*", default=[1000, 3000])
    parser.add_argument("--venv", type=pathlib.Path, default=DEFAULT_VENV)
    parser.add_argument("--actions", type=int, default=5)
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--branch", type=int, default=5)
    parser.add_argument("--features", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3, help="fast-path timing repeats for S > 1e4 (best kept)")
    parser.add_argument("--adjoint-repeat", type=int, default=3, help="adjoint timing repeats for S <= 1e5")
    parser.add_argument("--no-adjoint", dest="adjoint", action="store_false", help="skip the adjoint columns")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    if args.imitation_sizes:
        bench_vs_imitation(args, rng)
    if args.sizes:
        bench_scaling(args, rng)


if __name__ == "__main__":
    main()
