"""Benchmark of the virtual hopper: CPU seconds per simulated second at 1,000 grains (1 core).

Runs the default configuration (fill, settle, then a flowing stretch after the starting pulse) and,
side by side, the first probe's stiffer contact (kn = 1e4 N/m) as the reference, and prints the
ratio.  Also prints the overlaps at rest (after settling, outlet closed), relative to the smaller
diameter of each pair, the target being no overlap above 1% of d.

    python benchmarks/bench_dem.py [--grains 1000] [--seconds 2] [--no-reference]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from hopperflow.dem import DEMConfig, VirtualHopper, default_dem_config


def rest_overlaps(h: VirtualHopper) -> tuple[float, float, float]:
    """(max, mean over contacts, 99th percentile) overlap / smaller diameter, grains and floor disks."""
    x = np.array(h.lmp.numpy.extract_atom("x")[:, :2])
    rad = np.array(h.lmp.numpy.extract_atom("radius"))
    n = h.n
    tree = cKDTree(x)
    pairs = tree.query_pairs(2 * rad.max(), output_type="ndarray")
    pairs = pairs[(pairs[:, 0] < n) | (pairs[:, 1] < n)]
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(x[i] - x[j], axis=1)
    ov = rad[i] + rad[j] - d
    rel = ov / (2 * np.where(i < n, rad[i], np.inf).clip(max=np.where(j < n, rad[j], np.inf)))
    rel = rel[ov > 0]
    return float(rel.max()), float(rel.mean()), float(np.percentile(rel, 99))


def measure(cfg: DEMConfig, seconds: float, seed: int = 1) -> dict:
    h = VirtualHopper(cfg, np.random.default_rng(seed))
    t = time.process_time()
    h.fill()
    t_fill = time.process_time() - t
    omax, omean, o99 = rest_overlaps(h)
    nfr = int(round(seconds * cfg.protocol.fps))
    npulse = int(round(cfg.vibration.pulse_duration * cfg.protocol.fps))
    h.cmd("reset_timestep 0")
    h._pulse_on(0.0)
    left = 0

    def frame():
        nonlocal left
        h.run_frames(1)
        pos = h.positions()
        gone = np.flatnonzero(pos[:, 1] < -cfg.output.track_below * h.d_L)
        if gone.size:  # recirculation, as in a flow
            left += gone.size
            h._reinsert(gone)

    for _ in range(npulse):
        frame()
    h._pulse_off()
    frame()
    t = time.process_time()
    for _ in range(nfr):
        frame()
    cpu = time.process_time() - t
    h.close()
    return {"cpu_per_sim_s": cpu / seconds, "fill_cpu_s": t_fill, "grains_out": left,
            "overlap_max": omax, "overlap_mean": omean, "overlap_p99": o99,
            "dt": cfg.timestep(), "steps_per_frame": cfg.steps_per_frame(), "kn": cfg.contact.kn}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grains", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--no-reference", action="store_true")
    a = ap.parse_args()
    cfg = default_dem_config().replace(grains={"n_grains": a.grains})
    ours = measure(cfg, a.seconds)
    rows = [("default", ours)]
    if not a.no_reference:
        ref = measure(cfg.replace(contact={"kn": 1.0e4}), a.seconds)
        rows.append(("reference kn=1e4", ref))
    print(f"virtual hopper, {a.grains} grains, {a.seconds:g} simulated s of flow, 1 core")
    for name, r in rows:
        print(f"{name:>18}: {r['cpu_per_sim_s']:6.2f} CPU s per simulated s  (kn={r['kn']:g} N/m, "
              f"dt={r['dt']:.3g} s, {r['steps_per_frame']} steps/frame, {r['grains_out']} grains out; "
              f"rest overlap max {100 * r['overlap_max']:.2f}% mean {100 * r['overlap_mean']:.2f}% "
              f"p99 {100 * r['overlap_p99']:.2f}% of d)")
    if len(rows) == 2:
        print(f"ratio reference/default: {rows[1][1]['cpu_per_sim_s'] / ours['cpu_per_sim_s']:.2f}x; "
              f"target <= 5 CPU s per simulated s: {'met' if ours['cpu_per_sim_s'] <= 5 else 'NOT met'}")


if __name__ == "__main__":
    main()
