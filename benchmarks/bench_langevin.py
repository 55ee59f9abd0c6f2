"""Benchmark of the Langevin ensemble simulator against a plain vectorised numpy EM reference.

Prints, in one run:

1. time to solution for an ensemble of flows (default 42,000, events only) with hopperflow's
   default step control, and for the numpy Euler-Maruyama reference at the step it needs for
   the same 1% accuracy (``--ref-dt``, default tau0 / 80 from the convergence study in
   ``docs/langevin.md``), with the statistics of both and the ratio;
2. trajectory-steps per second: the compiled kernel on plain Euler-Maruyama steps (the same work
   per step as the reference) and with the default scheme, on 1 and 2 threads, beside numpy;
3. with ``--convergence``: p, tau_F, tau_P and <T> of the default scheme at dt, dt/2, dt/4 and of
   Euler-Maruyama at several steps;
4. with ``--sensitivity``: how p, tau_F, tau_P react to the segmentation thresholds;
5. with ``--whole-process``: the wall time of the command ``hopperflow simulate`` for 20,000 flows
   as a user starts it from the shell (interpreter start, imports, compiled-kernel cache load,
   simulation, writing the event table) beside the numpy reference's simulation alone at the
   step it needs for the same accuracy (target: at least 5x).

Run as ``python benchmarks/bench_langevin.py [--flows N] [--convergence] [--sensitivity]``.
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from hopperflow.summary import summarize_events
from hopperflow.io.series import open_series
from hopperflow.model.langevin import default_step, demo_params, simulate, simulate_reference

KEYS = ("p", "tau_f", "tau_p", "mean_clog_time")


def whole_process(preset, params, ref_dt, n_flows=20_000, repeats=3):
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("hopperflow")
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(exe), "simulate", "--preset", preset, "--flows", str(n_flows), "--seed", "1",
               "--no-progress", "--out", str(Path(tmp) / "ev.parquet")]
        subprocess.run(cmd, check=True, capture_output=True)  # compile into the cache once
        walls = []
        for _ in range(repeats):
            t = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            walls.append(time.perf_counter() - t)
    simulate_reference(params, 20, seed=0, dt=1e-3)
    refs = []
    for _ in range(max(1, repeats - 1)):
        t = time.perf_counter()
        simulate_reference(params, n_flows, seed=2, dt=ref_dt)
        refs.append(time.perf_counter() - t)
    print(f"== whole process, {n_flows} flows (best of {repeats}) ==")
    print(f"`hopperflow simulate` from the shell: {min(walls):.2f} s wall (median {np.median(walls):.2f} s)")
    print(f"numpy EM reference (dt={ref_dt:.2e} s), simulation only: {min(refs):.2f} s")
    print(f"ratio: {min(refs) / min(walls):.1f}x (target 5x)")


def _fmt(s):
    return "  ".join(f"{k}={s[k]:.4f}+-{s[k + '_se']:.4f}" for k in KEYS)


def time_to_solution(params, n_flows, ref_dt, threads, repeats=2):
    simulate(params, 50, seed=0)  # compile
    simulate_reference(params, 20, seed=0, dt=1e-3)  # compile the segmentation
    # best of `repeats` for both (the machine is shared: the fastest repeat is the least disturbed)
    t_ours = c_ours = t_ref = c_ref = math.inf
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        ours = simulate(params, n_flows, seed=1, n_threads=threads)
        t_ours, c_ours = min(t_ours, time.perf_counter() - t), min(c_ours, time.process_time() - c)
        t, c = time.perf_counter(), time.process_time()
        ev, steps = simulate_reference(params, n_flows, seed=2, dt=ref_dt, return_steps=True)
        t_ref, c_ref = min(t_ref, time.perf_counter() - t), min(c_ref, time.process_time() - c)
    dt, m = default_step(params)
    print(f"== time to solution, {n_flows} flows, events only ({threads} threads, best of {repeats}) ==")
    print(f"hopperflow (dt={dt:.2e} s, pause sub-step {dt / m:.2e} s): {t_ours:8.2f} s  "
          f"{ours.n_steps / n_flows:7.0f} steps/flow   {_fmt(ours.summary())}")
    print(f"numpy EM   (dt={ref_dt:.2e} s)                       : {t_ref:8.2f} s  "
          f"{steps / n_flows:7.0f} steps/flow   {_fmt(summarize_events(ev))}")
    print(f"ratio numpy / hopperflow: {t_ref / t_ours:.1f}x wall time "
          f"(CPU time: hopperflow {c_ours:.2f} s over {threads} threads, numpy {c_ref:.2f} s, "
          f"ratio {c_ref / c_ours:.1f}x)")
    print(f"numpy EM reference: {steps / c_ref:.3g} steps per CPU-second over the whole run "
          f"(slots refilled at frame boundaries; segmentation and the shrinking end included)")
    return steps / c_ref


def numpy_full_width_rate(params, dt, width=8192, n_steps=400, seed=0) -> float:
    """Steps per CPU-second of the reference's vectorised numpy Euler-Maruyama step at full width.

    The very step of :func:`simulate_reference` (``hopperflow.model.reference._Slots``: in
    place, random numbers drawn into buffers, slots refilled at frame boundaries), timed on
    ``width`` slots that stay busy, so neither the end of a run (when fewer flows remain than
    slots) nor the segmentation is in it: the per-step figure to compare with the kernel's.
    """
    from hopperflow.model.reference import _Slots

    # more flows than the slots can finish in that time, so no slot ever falls idle
    slots = _Slots(params, 4 * width, np.random.Generator(np.random.SFC64(seed)), dt=dt, fps=130.0,
                   k_max=int(round(600.0 * 130.0)), width=width)
    frames = max(1, -(-n_steps // slots.n_sub))
    slots.frame()  # warm up
    best = 0.0
    for _ in range(3):  # best of three, as for the kernels
        s0, c = slots.steps, time.process_time()
        for _ in range(frames):
            slots.frame()
        best = max(best, (slots.steps - s0) / (time.process_time() - c))
    assert slots.next_id < slots.n_flows and slots.w == width
    return best


def steps_per_second(params, numpy_rate):
    print("== trajectory-steps per second ==")
    # large enough that the serial per-chunk bookkeeping does not hide the kernel's scaling
    # (at 3,000 flows the default scheme showed 1.1x from the second core, at 20,000 1.9x)
    n = 20_000
    out = {}
    for scheme, dt in (("em", params.tau0 / 160), ("cir", None)):
        for threads in (1, 2):
            if threads > numba.config.NUMBA_NUM_THREADS:
                continue
            simulate(params, 20, seed=0, scheme=scheme, dt=dt, n_threads=threads)
            # best of three: on a shared machine the fastest repeat is the one least disturbed
            el = cpu = math.inf
            for _ in range(3):
                t, c = time.perf_counter(), time.process_time()
                r = simulate(params, n, seed=3, scheme=scheme, dt=dt, n_threads=threads)
                el, cpu = min(el, time.perf_counter() - t), min(cpu, time.process_time() - c)
            out[(scheme, threads)] = r.n_steps / el
            out[(scheme, threads, "cpu")] = r.n_steps / cpu
            print(f"numba {scheme:3s} {threads} thread(s): {r.n_steps / el:10.3g} steps/s wall, "
                  f"{r.n_steps / cpu:10.3g} steps per CPU-second")
    print(f"numpy EM (1 core)    : {numpy_rate:10.3g} steps per CPU-second (the time-to-solution reference)")
    full = numpy_full_width_rate(params, params.tau0 / 80)
    print(f"numpy EM full width  : {full:10.3g} steps per CPU-second (8192 slots always busy)")
    if ("em", 1) in out:
        print(f"per core, numba EM / full-width numpy EM: {out[('em', 1, 'cpu')] / full:.2f}x; "
              f"default scheme: {out[('cir', 1, 'cpu')] / full:.2f}x")
    if ("em", 1) in out:
        print(f"per core, numba EM / numpy EM: {out[('em', 1, 'cpu')] / numpy_rate:.2f}x (per CPU-second)")
    if ("em", 2) in out:
        print(f"second core speed-up (EM): {out[('em', 2)] / out[('em', 1)]:.2f}x   "
              f"(default scheme: {out[('cir', 2)] / out[('cir', 1)]:.2f}x)")


def convergence(params, n_flows):
    print(f"== convergence, {n_flows} flows per run ==")
    dt, m = default_step(params)
    for f in (1, 2, 4):
        r = simulate(params, n_flows, seed=10 + f, dt=dt / f, pause_substeps=m)
        print(f"default scheme dt={dt / f:.2e}: {_fmt(r.summary())}")
    for dte in (params.tau0 / 20, params.tau0 / 40, params.tau0 / 80, params.tau0 / 320):
        r = simulate(params, n_flows, seed=20, dt=dte, scheme="em")
        print(f"Euler-Maruyama dt={dte:.2e}: {_fmt(r.summary())}")


def sensitivity(params, n_flows):
    print(f"== segmentation sensitivity ({n_flows} flows, one simulation re-segmented) ==")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.h5"
        simulate(params, n_flows, seed=5, series=path)
        with open_series(path) as sf:
            base = dict(w_zero=4.0, min_pause=0.1, min_flow_mass=3.0)
            for key, values in (("w_zero", (1.0, 2.0, 4.0, 8.0, 16.0)), ("min_pause", (0.02, 0.05, 0.1, 0.2, 0.4)),
                                ("min_flow_mass", (0.0, 1.0, 3.0, 6.0, 12.0))):
                for v in values:
                    opts = dict(base, **{key: v})
                    s = summarize_events(sf.segment(**opts))
                    print(f"{key}={v:<6g} p={s['p']:.3f} tau_f={s['tau_f']:.3f} s tau_p={s['tau_p']:.3f} s "
                          f"<T>={s['mean_clog_time']:.3f} s")


def memory(params, n_flows):
    import resource

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t = time.perf_counter()
    r = simulate(params, n_flows, seed=9)
    el = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rows = len(r.events)
    table = r.events.memory_usage(deep=False).sum() / 2**20
    print(f"== memory, {n_flows} flows events only: {el:.1f} s, {rows} rows, table {table:.0f} MiB, "
          f"peak RSS {peak:.0f} MiB (before {before:.0f} MiB); per flow {table * 2**20 / n_flows:.0f} B ==")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flows", type=int, default=42000)
    ap.add_argument("--ref-dt", type=float, default=None, help="step of the numpy reference, s")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--convergence", action="store_true")
    ap.add_argument("--convergence-flows", type=int, default=100_000,
                    help="flows per convergence run (20,000 resolve about 1.5%%, 200,000 about 0.4%%)")
    ap.add_argument("--sensitivity", action="store_true")
    ap.add_argument("--memory", type=int, default=0, help="also run this many flows and report peak memory")
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--whole-process", action="store_true", help="time the shell command against the reference")
    ap.add_argument("--preset", default="paper-D3.86",
                    help="parameter preset (falls back to demo_params() if it does not exist)")
    args = ap.parse_args()
    from hopperflow.model.presets import load_preset, preset_names

    params = load_preset(args.preset) if args.preset in preset_names() else demo_params()
    print(f"preset: {args.preset if args.preset in preset_names() else 'demo_params()'}")
    print(f"parameters: {params.to_dict()}  (numba threads available: {numba.config.NUMBA_NUM_THREADS})")
    ref_dt = params.tau0 / 80 if args.ref_dt is None else args.ref_dt
    if not args.skip_timing:
        numpy_rate = time_to_solution(params, args.flows, ref_dt, args.threads)
        steps_per_second(params, numpy_rate)
    if args.memory:
        memory(params, args.memory)
    if args.convergence:
        convergence(params, args.convergence_flows)
    if args.sensitivity:
        sensitivity(params, 3000)
    if args.whole_process:
        whole_process(args.preset if args.preset in preset_names() else "paper-D3.86", params, ref_dt)


if __name__ == "__main__":
    main()
