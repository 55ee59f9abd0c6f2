"""Benchmark of the Fokker-Planck solvers: quasi-stationary solve (sparse vs dense) and the joint fit.

Run: ``.venv/bin/python benchmarks/bench_fokker_planck.py [--dense-n 4000]``.  Prints the time of one
quasi-stationary solve on a 2 x n grid including grid construction and assembly, beside the same
problem solved with the dense LAPACK eigen-solver, their ratio, and the time of a five-outlet joint
flow-rate histogram fit.  Targets (2 cores): solve < 20 ms at n = 4000, joint fit < 5 s.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

if "--blas-threads" not in " ".join(sys.argv):
    # multi-threaded OpenBLAS is ~30x slower than one thread for these sizes on a loaded 2-core machine
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from hopperflow.fit.histograms import fit_flow_rate_histograms, synthetic_histograms
from hopperflow.model.first_passage import first_passage
from hopperflow.model.fokker_planck import assemble, make_grid, quasi_stationary
from hopperflow.model.presets import load_preset


def best_of(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), float(np.median(times)), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=4000, help="nodes per mode of the sparse solve")
    ap.add_argument("--dense-n", type=int, default=500,
                    help="nodes per mode of the dense comparison (4000 takes minutes: O(n^3))")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--blas-threads", action="store_true", help="leave the BLAS thread count at its default")
    args = ap.parse_args()
    par = load_preset("paper-D3.86")
    quasi_stationary(par, n=200)  # warm-up (imports, first LAPACK calls)

    print("preset paper-D3.86, quasi-stationary solve (grid + assembly + eigen-solve)")
    for n in sorted({1000, 2000, args.n, 8000}):
        b, med, q = best_of(lambda: quasi_stationary(par, n=n), args.repeat)
        print(f"  sparse  2 x {n:5d}: best {1e3 * b:7.2f} ms  median {1e3 * med:7.2f} ms  lambda_1 = {q.eigenvalue:.10f} 1/s")
    g = make_grid(par, args.n)
    b_asm, _, op = best_of(lambda: assemble(par, g), args.repeat)
    b_sol, _, _ = best_of(lambda: quasi_stationary(par, operator=op), args.repeat)
    print(f"  at 2 x {args.n}: assembly {1e3 * b_asm:.2f} ms, solve {1e3 * b_sol:.2f} ms")

    nd = args.dense_n
    b_sp, _, qs = best_of(lambda: quasi_stationary(par, n=nd), 5)
    b_de, _, qd = best_of(lambda: quasi_stationary(par, n=nd, method="dense"), 1)
    print(f"  same problem 2 x {nd}: sparse {1e3 * b_sp:.2f} ms, dense LAPACK eig {1e3 * b_de:.1f} ms, "
          f"ratio dense/sparse = {b_de / b_sp:.0f}x; |lambda_sparse/lambda_dense - 1| = "
          f"{abs(qs.eigenvalue / qd.eigenvalue - 1):.2e}")

    b_fp, _, fp = best_of(lambda: first_passage(par, n=args.n), 5)
    print(f"first passage (p, tau_F, tau_P, m_F, <T>) on 2 x {args.n}: {1e3 * b_fp:.1f} ms "
          f"(p = {fp.p:.5f}, tau_F = {fp.tau_f:.5f} s, tau_P = {fp.tau_p:.5f} s, m_F = {fp.m_f:.4f}, <T> = {fp.mean_clog_time:.4f} s)")

    D = np.array([3.2, 3.5, 3.86, 4.2, 4.6])
    hists, truth = synthetic_histograms(par, D, n_samples=20000, seed=1)
    t = time.perf_counter()
    fit = fit_flow_rate_histograms(hists, outlets=D, r1_over_r0=par.r1 / par.r0)
    dt_fit = time.perf_counter() - t
    print(f"five-outlet joint histogram fit (12 parameters, 2 x 800 grids): {dt_fit:.2f} s, {fit.nfev} evaluations, "
          f"deviance {fit.deviance:.1f} / dof {fit.dof}")
    print("  delta_tilde fitted:", np.array2string(fit.delta_tilde, precision=5),
          " true:", np.array2string(np.array([t["delta_tau0"] / t["x0"] ** 2 for t in truth]), precision=5))


if __name__ == "__main__":
    main()
