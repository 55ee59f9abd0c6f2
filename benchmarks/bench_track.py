"""hopperflow track (region of interest + worker processes) against trackpy's defaults over the whole frame.

Both run in the same process on the same rendered clip, and both are scored against the truth it
was rendered from.  The reference is what a first try does: ``trackpy.batch`` with one feature
diameter (the small grains', rounded up to odd pixels) and otherwise default settings over every
frame, then ``trackpy.link`` with a search range of 0.45 d_S (without a predictor a larger one gives
subnetworks too large to solve) and default memory.

    .venv/bin/python benchmarks/bench_track.py [--run RUN_DIR] [--frames 200] [--preset mild] [--processes 2]

RUN_DIR is a virtual-hopper run folder (``hopperflow dem run``); its tracked window is the camera
frame.  Without it the shipped clip is rendered into a 1291 x 925 pixel frame (a camera of the
laboratory's size at 0.2 mm per pixel) around its field, so the frame is mostly empty
outside the clip's field: a cheaper frame for trackpy than a full hopper, which makes the ratio
smaller, not larger.
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


class _Frames:
    """A lazy, indexable frame sequence for trackpy.batch (frames read one at a time)."""

    def __init__(self, src):
        self.src = src

    def __len__(self):
        return len(self.src)

    def __getitem__(self, i):
        return self.src.read(i)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default=None, help="virtual-hopper run folder (default: the shipped clip)")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--start", type=int, default=150, help="first frame of the recording")
    ap.add_argument("--preset", default="mild")
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--workdir", default=None, help="keep the rendered clip here and reuse it")
    args = ap.parse_args()

    import trackpy as tp

    from hopperflow.video import Camera, ImageModel, open_video, recording_frames, render_run, true_positions
    from hopperflow.video.accuracy import score_tracking
    from hopperflow.video.clip import clip_dir
    from hopperflow.video.track import track_video

    tp.quiet()
    tmp = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="bench_track_"))
    tmp.mkdir(parents=True, exist_ok=True)
    run = Path(args.run) if args.run else clip_dir()
    meta = json.loads((run / "meta.json").read_text())
    roi = None
    start = args.start
    if args.run is None:
        xc = meta["outlet_center"][0]
        roi = (xc - 129.0, 50.0 - 184.8, xc + 129.0, 50.0)       # 258 x 185 mm: 1291 x 925 px
        start = 0
    t = time.perf_counter()
    video = tmp / f"clip_{args.preset}_{start}_{args.frames}.tif"
    if video.exists() and (tmp / (video.name + ".json")).exists():
        info = json.loads((tmp / (video.name + ".json")).read_text())
        print(f"reusing {video}")
    else:
        res = render_run(run, video, frames=(start, start + args.frames), roi=roi,
                         model=ImageModel.preset(args.preset), seed=0)
        info = res.info
        print(f"rendered {res.n_frames} frames ({args.preset}) in {time.perf_counter() - t:.1f} s -> {video}")
    cam = Camera(**info["camera"])
    s = cam.pixel_scale
    n = info["n_frames"]
    print(f"frame {cam.width}x{cam.height} px at {s} mm/px")
    rec = recording_frames(pd.read_parquet(run / "tracks.parquet"))
    truth = true_positions(rec, cam, frames=tuple(info["frames"]), origin=rec["vframe"].min())
    truth["frame"] -= info["frames"][0]

    # hopperflow track: region of interest around the outlet, worker processes
    import os
    import resource

    def cpu():
        ch = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.process_time() + ch.ru_utime + ch.ru_stime

    load0 = os.getloadavg()[0]
    c = cpu()
    t = time.perf_counter()
    hres = track_video(video, tmp / "hf.parquet", pixel_scale=s, outlet_center=info["outlet_center_mm"],
                       outlet_width=info["outlet_width_mm"], processes=args.processes)
    t_hf = time.perf_counter() - t
    cpu_hf = cpu() - c
    hf = pd.read_parquet(tmp / "hf.parquet")
    r0, r1, c0, c1 = hres.roi
    region = (c0 * s, r0 * s, (c1 - 1) * s, (r1 - 1) * s)
    sc_hf = score_tracking(hf, truth, region=region)

    # trackpy defaults over the whole frame
    diameter = int(math.ceil(min(info["diameters_mm"]) / s)) | 1
    src = open_video(video)
    c = cpu()
    t = time.perf_counter()
    f = tp.batch(_Frames(src), diameter, processes=1)
    linked = tp.link(f, search_range=0.45 * min(info["diameters_mm"]) / s)
    t_tp = time.perf_counter() - t
    cpu_tp = cpu() - c
    load1 = os.getloadavg()[0]
    ref = pd.DataFrame({"frame": linked["frame"].to_numpy(), "particle": linked["particle"].to_numpy(),
                        "x": linked["x"].to_numpy() * s, "y": linked["y"].to_numpy() * s, "diameter": np.nan})
    # the reference has no diameter: score its positions in the same region (centres at least a d_L inside)
    big = max(info["diameters_mm"])
    reg2 = (region[0] + big / 2, region[1] + big / 2, region[2] - big / 2, region[3] - big / 2)
    sc_tp = score_tracking(ref.assign(diameter=0.0), truth, region=reg2)
    sc_hf2 = score_tracking(hf.assign(diameter=0.0), truth, region=reg2)

    ncpu = hres.timings["processes"]
    print(f"\nload average {load0:.1f} -> {load1:.1f} on this machine ({os.cpu_count()} CPUs) during the runs")
    print(f"{'':34s} {'frames/s':>9s} {'CPU ms':>7s} {'recall':>7s} {'precision':>9s} {'RMS (d_S)':>9s} "
          f"{'swaps/1000':>10s}")
    print(f"{'hopperflow track (ROI, %d proc.)' % ncpu:34s} {n / t_hf:9.1f} {1000 * cpu_hf / n:7.1f} "
          f"{sc_hf2['recall']:7.3f} {sc_hf2['precision']:9.3f} {sc_hf2['rms_dS']:9.4f} {sc_hf2['swaps_per_1000']:10.2f}")
    print(f"{'trackpy batch+link, whole frame':34s} {n / t_tp:9.1f} {1000 * cpu_tp / n:7.1f} {sc_tp['recall']:7.3f} "
          f"{sc_tp['precision']:9.3f} {sc_tp['rms_dS']:9.4f} {sc_tp['swaps_per_1000']:10.2f}")
    print("(CPU ms: CPU time per frame, all processes; on a shared machine the wall-clock rate depends on the load)")
    print(f"\nratio of wall-clock rates (hopperflow / trackpy): {t_tp / t_hf:.2f}x")
    # on dedicated cores: trackpy (one process) runs at 1 / its CPU time per frame, hopperflow at ncpu /
    # its CPU time per frame (the part that does not run in the workers, linking and writing, is small)
    print(f"ratio on {ncpu} dedicated cores (from CPU time): {ncpu * cpu_tp / cpu_hf:.2f}x; "
          f"on 1 core: {cpu_tp / cpu_hf:.2f}x")
    print(f"hopperflow: ROI {c1 - c0}x{r1 - r0} px of {cam.width}x{cam.height}; stages "
          f"{json.dumps({k: round(v, 2) for k, v in hres.timings.items()})}")
    print(f"hopperflow size classes right: {sc_hf['class_right']:.4f} (trackpy's size does not give classes)")
    per_frame = cpu_hf / n / ncpu
    print(f"cost of 15 million frames: hopperflow {15e6 * cpu_hf / n / 3600:.0f} CPU hours ({15e6 * per_frame / 3600:.0f} h "
          f"on {ncpu} cores); trackpy defaults {15e6 * cpu_tp / n / 3600:.0f} CPU hours")


if __name__ == "__main__":
    main()
