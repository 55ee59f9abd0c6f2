"""Validation of the shipped preset ``paper-D3.86``: its segmented statistics against the paper's.

Run: ``.venv/bin/python benchmarks/validate_preset.py [--flows 1000000] [--seed 1002030]``.

Simulates ``--flows`` flows (at least 200,000) of the preset under the laboratory's default
segmentation, with a seed that the calibration did not use, and prints p, tau_F, tau_P and m_F
(with standard errors) against the targets p = 0.595, tau_F = 0.77 s, tau_P = 1.26 s,
m_F = 69.4 m_L, the relative deviation of each and the flows per second.  Goal: every deviation
within 0.25%; exit status 1 if one is not.  Also prints the statistics the preset's TOML records
(shares of flows with pauses, mean clogging time, back-flow) and its first-passage statistics.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from hopperflow import Segmentation, first_passage, load_preset
from hopperflow.model.predict import predict

TARGETS = {"p": 0.595, "tau_f": 0.77, "tau_p": 1.26, "m_f": 69.4}
GOAL = 0.0025


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flows", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1_002_030)
    args = ap.parse_args(argv)
    if args.flows < 200_000:
        ap.error("--flows must be at least 200000 (the goal is 0.25% on each statistic)")
    par = load_preset("paper-D3.86")
    t0 = time.perf_counter()
    pr = predict(par, Segmentation(), seed=args.seed, min_flows=args.flows, max_flows=args.flows,
                 backflow_flows=2000)
    dt = time.perf_counter() - t0
    worst = 0.0
    print(f"{args.flows:,} flows, seed {args.seed}: {dt:.0f} s ({args.flows / dt:,.0f} flows/s)")
    for k, target in TARGETS.items():
        rel = pr.values[k] / target - 1.0
        worst = max(worst, abs(rel))
        print(f"  {k:6s} {pr.values[k]:.5g} +- {pr.stderr[k]:.2g}  target {target:g}  deviation {rel:+.3%} "
              f"({rel * target / pr.stderr[k]:+.1f} se)")
    rec = {k: round(pr.values[k], 5) for k in TARGETS} | {f"{k}_se": round(pr.stderr[k], 5) for k in TARGETS}
    rec |= {k: round(pr.values[k], 4) for k in ("frac_paused", "frac_one_pause", "mean_clog_time")}
    rec["max_rel_error"] = round(worst, 5)
    print("simulated =", json.dumps(rec))
    print("backflow =", json.dumps({k: round(v, 4) for k, v in pr.backflow.items() if isinstance(v, float)}))
    fp = first_passage(par, n=4000)
    print("first_passage =", json.dumps({k: round(getattr(fp, k), 6) for k in ("p", "tau_f", "tau_p", "m_f",
                                                                              "mean_clog_time")}))
    ok = worst <= GOAL
    print(f"largest deviation {worst:.3%}: {'within' if ok else 'OUTSIDE'} the goal of {GOAL:.2%}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
