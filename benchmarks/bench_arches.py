"""Benchmark: arches found per second over many ~1,000-grain frames, ours beside a plain all-pairs one.

Frames are synthetic stops (``hopperflow.arches.synthetic_snapshots`` with a bulk lattice of about
1,000 grains above each arch, D = 3.86 d_L).  Timed, in one run:

- ``ArchFinder`` (search radius + cKDTree contacts + face walk) and the features, frame by frame
  from arrays;
- ``find_arches`` end to end on the snapshot table (validation, detection, features, output table);
- the reference: every pair of the frame's grains (O(N^2) distances), same walk and features, on a
  subset of the frames (it is slow), checking that both find the same arch.

Run: ``python benchmarks/bench_arches.py [--frames 400] [--grains 1000] [--reference-frames 40]``.
Single process; the target (>= 1,000 frames/s on 2 cores) is met on one.
"""
from __future__ import annotations

import argparse
import time


from hopperflow.arches import ArchFinder, Outlet, arch_features, find_arch_allpairs, find_arches, synthetic_snapshots


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--grains", type=int, default=1000, help="bulk grains per frame (plus the arch)")
    ap.add_argument("--reference-frames", type=int, default=40)
    ap.add_argument("--definition", default="both", choices=["contact", "mutual_stability", "both"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=2024)
    args = ap.parse_args(argv)

    D = 3.86 * 8.6
    t0 = time.perf_counter()
    snaps, truth = synthetic_snapshots(args.frames, n_bulk=args.grains, outlet_width=D, seed=args.seed,
                                       outlet_center=(500.0, 400.0))
    print(f"made {args.frames} frames of {len(snaps) / args.frames:.0f} grains in {time.perf_counter() - t0:.1f} s")
    outlet = Outlet(center=(500.0, 400.0), width=D)
    frames = [(g["x"].to_numpy(), g["y"].to_numpy(), g["diameter"].to_numpy(), g["particle"].to_numpy())
              for _, g in snaps.groupby("event_id", sort=True)]
    definitions = ["contact", "mutual_stability"] if args.definition == "both" else [args.definition]
    ok = True
    for definition in definitions:
        ok &= run_one(definition, frames, snaps, truth, outlet, D, args)
    return 0 if ok else 1


def run_one(definition, frames, snaps, truth, outlet, D, args) -> bool:
    finder = ArchFinder(outlet, definition=definition)

    def ours():
        for x, y, d, p in frames:
            a = finder.compute(x, y, d, p)
            arch_features(a.u, a.v, a.diameter, outlet_width=D)

    t_ours = best_of(ours, args.repeat)
    t_table = best_of(lambda: find_arches(snaps, outlet, definition=definition), args.repeat)
    sub = frames[: args.reference_frames]

    def reference():
        for x, y, d, p in sub:
            a = find_arch_allpairs(x, y, d, outlet, particle=p, definition=definition)
            arch_features(a.u, a.v, a.diameter, outlet_width=D)

    t_ref = best_of(reference, 1)
    agree = sum(
        finder.compute(x, y, d, p).particles.tolist()
        == find_arch_allpairs(x, y, d, outlet, particle=p, definition=definition).particles.tolist()
        for x, y, d, p in sub)
    found = [finder.compute(x, y, d, p) for x, y, d, p in frames]
    n_ok = sum(a.ok for a in found)
    n_true = sum(a.particles.tolist() == list(t) for a, t in zip(found, truth["arch_particles"]))

    fps_ours = len(frames) / t_ours
    fps_table = len(frames) / t_table
    fps_ref = len(sub) / t_ref
    print(f"\ndefinition: {definition}; arches found in {n_ok}/{len(frames)} frames, "
          f"{n_true} equal to the constructed arch")
    print(f"ours, ArchFinder + features (arrays):   {fps_ours:9.1f} frames/s")
    print(f"ours, find_arches on the table (e2e):   {fps_table:9.1f} frames/s")
    print(f"reference, all pairs + features:        {fps_ref:9.1f} frames/s  ({len(sub)} frames)")
    print(f"ratio ours / reference:                 {fps_ours / fps_ref:9.1f} x "
          f"(end to end: {fps_table / fps_ref:.1f} x); same arch in {agree}/{len(sub)} frames")
    print(f"target >= 1000 frames/s: {'met' if fps_ours >= 1000 else 'NOT met'} (one process)")
    return agree == len(sub)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
