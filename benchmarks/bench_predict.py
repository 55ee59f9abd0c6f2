"""Benchmark of predict and calibrate for the laboratory's segmentation.

Run: ``.venv/bin/python benchmarks/bench_predict.py [--reference-flows 200000] [--repeat 3]``.

predict: the time of one call (the default precision, 0.6% on every statistic) beside the
brute-force answer it replaces, a segmented simulation of ``--reference-flows`` flows, with the
ratio of times and the deviation of every statistic from the reference in units of the combined
standard error.  Targets: under 2 s per call on 2 cores; within 2% (or 3 standard errors).

calibrate: the time of the segmented calibration of the paper's targets (p = 0.595, tau_F =
0.77 s, tau_P = 1.26 s, m_F = 69.4 m_L, D = 3.86 d_L) beside the fast first-passage calibration
of the same targets (threshold events: a different definition), with the segmented statistics
that each gives on an independent ensemble.  Target: under 2 minutes, all four within 2%.
"""
from __future__ import annotations

import argparse
import math
import time

from hopperflow import load_preset, simulate
from hopperflow.fit.calibrate import calibrate
from hopperflow.fit.outlet import delta_tilde_from_outlet
from hopperflow.fit.simulation import calibrate_segmented
from hopperflow.model.predict import STATISTICS, predict
from hopperflow.summary import summarize_events
from hopperflow.reproduce import params_at_outlet

TARGETS = {"p": 0.595, "tau_f": 0.77, "tau_p": 1.26, "m_f": 69.4}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--reference-flows", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-calibrate", action="store_true")
    args = ap.parse_args()
    preset = load_preset("paper-D3.86")
    predict(preset, min_flows=200, max_flows=200)  # compile and warm up
    sets = {"paper-D3.86": preset, "D = 3.0": params_at_outlet(preset, 3.0, a=0.89),
            "slow switching": preset.replace(r0=preset.r0 / 8, r1=preset.r1 / 8),
            "small eps": preset.replace(eps=preset.eps / 6)}
    print("predict (segmented, default precision) vs a brute-force segmented simulation")
    for name, par in sets.items():
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            pr = predict(par)
            times.append(time.perf_counter() - t)
        t = time.perf_counter()
        ref = summarize_events(simulate(par, args.reference_flows, seed=987654).events)
        t_ref = time.perf_counter() - t
        worst_rel = max(abs(pr.values[k] / ref[k] - 1) for k in STATISTICS)
        worst_z = max(abs(pr.values[k] - ref[k]) / math.hypot(pr.stderr[k], ref[f"{k}_se"]) for k in STATISTICS)
        print(f"  {name:15s} predict best {min(times):5.2f} s ({pr.n_flows} flows, backflow included)   "
              f"reference {t_ref:5.1f} s ({args.reference_flows} flows)   ratio {t_ref / min(times):5.1f}x   "
              f"worst deviation {worst_rel:.2%} = {worst_z:.1f} se")
    if args.skip_calibrate:
        return
    dt = delta_tilde_from_outlet(3.86, 0.89)
    print("calibrate the paper's targets (D = 3.86 d_L)")
    t = time.perf_counter()
    fp = calibrate(*TARGETS.values(), delta_tilde=dt)
    t_fp = time.perf_counter() - t
    chk = predict(fp.params, seed=424242, backflow=False)
    print(f"  first passage (threshold events) {t_fp:6.2f} s; its segmented statistics: "
          + ", ".join(f"{k} {chk.values[k]:.4g} ({chk.values[k] / v - 1:+.1%})" for k, v in TARGETS.items()))
    t = time.perf_counter()
    res = calibrate_segmented(*TARGETS.values(), delta_tilde=dt)
    t_seg = time.perf_counter() - t
    v = res.validation
    print(f"  segmented                        {t_seg:6.2f} s ({res.iterations} iterations); validation "
          f"({v.n_flows} flows): " + ", ".join(f"{k} {v.values[k]:.4g} ({v.values[k] / t - 1:+.2%})"
                                              for k, t in TARGETS.items()))
    print(f"  ratio segmented / first passage: {t_seg / t_fp:.0f}x the time; max deviation "
          f"{res.max_rel_error:.2%} vs {max(abs(chk.values[k] / t - 1) for k, t in TARGETS.items()):.1%}")


if __name__ == "__main__":
    main()
