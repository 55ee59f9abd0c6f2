"""hopperflow track (region of interest + worker processes) against trackpy's defaults over the whole frame.

Both run in the same process on the same rendered clip, and both are scored against the truth it
was rendered from.  The reference is what a first try does: ``trackpy.batch`` with one feature
diameter (the small grains', rounded up to odd pixels) and otherwise default settings over every
frame, then ``trackpy.link`` with the same search range as hopperflow and default memory.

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default=None, help="virtual-hopper run folder (default: the shipped clip)")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--start", type=int, default=150, help="first frame of the recording")
    ap.add_argument("--preset", default="mild")
    ap.add_argument("--processes", type=int, default=2)
    args = ap.parse_args()

    import trackpy as tp

    from hopperflow.video import Camera, ImageModel, open_video, recording_frames, render_run, true_positions
    from hopperflow.video.accuracy import score_tracking
    from hopperflow.video.clip import clip_dir
    from hopperflow.video.track import track_video

    tp.quiet()
    tmp = Path(tempfile.mkdtemp(prefix="bench_track_"))
    run = Path(args.run) if args.run else clip_dir()
    meta = json.loads((run / "meta.json").read_text())
    roi = None
    start = args.start
    if args.run is None:
        xc = meta["outlet_center"][0]
        roi = (xc - 129.0, 50.0 - 184.8, xc + 129.0, 50.0)       # 258 x 185 mm: 1291 x 925 px
        start = 0
    t = time.perf_counter()
    res = render_run(run, tmp / "clip.tif", frames=(start, start + args.frames), roi=roi,
                     model=ImageModel.preset(args.preset), seed=0)
    info = res.info
    cam = Camera(**info["camera"])
    s = cam.pixel_scale
    print(f"rendered {res.n_frames} frames of {cam.width}x{cam.height} px ({args.preset}) in "
          f"{time.perf_counter() - t:.1f} s -> {tmp / 'clip.tif'}")
    rec = recording_frames(pd.read_parquet(run / "tracks.parquet"))
    truth = true_positions(rec, cam, frames=tuple(info["frames"]), origin=rec["vframe"].min())
    truth["frame"] -= info["frames"][0]

    # hopperflow track: region of interest around the outlet, worker processes
    t = time.perf_counter()
    hres = track_video(tmp / "clip.tif", tmp / "hf.parquet", pixel_scale=s, outlet_center=info["outlet_center_mm"],
                       outlet_width=info["outlet_width_mm"], processes=args.processes)
    t_hf = time.perf_counter() - t
    hf = pd.read_parquet(tmp / "hf.parquet")
    r0, r1, c0, c1 = hres.roi
    region = (c0 * s, r0 * s, (c1 - 1) * s, (r1 - 1) * s)
    sc_hf = score_tracking(hf, truth, region=region)

    # trackpy defaults over the whole frame
    diameter = int(math.ceil(min(info["diameters_mm"]) / s)) | 1
    src = open_video(tmp / "clip.tif")
    t = time.perf_counter()
    f = tp.batch((src.read(i) for i in range(len(src))), diameter, processes=1)
    linked = tp.link(f, search_range=0.45 * min(info["diameters_mm"]) / s)
    t_tp = time.perf_counter() - t
    ref = pd.DataFrame({"frame": linked["frame"].to_numpy(), "particle": linked["particle"].to_numpy(),
                        "x": linked["x"].to_numpy() * s, "y": linked["y"].to_numpy() * s, "diameter": np.nan})
    # the reference has no diameter: score its positions in the same region (centres at least a d_L inside)
    big = max(info["diameters_mm"])
    reg2 = (region[0] + big / 2, region[1] + big / 2, region[2] - big / 2, region[3] - big / 2)
    sc_tp = score_tracking(ref.assign(diameter=0.0), truth, region=reg2)
    sc_hf2 = score_tracking(hf.assign(diameter=0.0), truth, region=reg2)

    n = res.n_frames
    print(f"\n{'':34s} {'frames/s':>9s} {'recall':>7s} {'precision':>9s} {'RMS (d_S)':>9s} {'swaps/1000':>10s}")
    print(f"{'hopperflow track (ROI, %d proc.)' % hres.timings['processes']:34s} {n / t_hf:9.1f} {sc_hf2['recall']:7.3f} "
          f"{sc_hf2['precision']:9.3f} {sc_hf2['rms_dS']:9.4f} {sc_hf2['swaps_per_1000']:10.2f}")
    print(f"{'trackpy batch+link, whole frame':34s} {n / t_tp:9.1f} {sc_tp['recall']:7.3f} {sc_tp['precision']:9.3f} "
          f"{sc_tp['rms_dS']:9.4f} {sc_tp['swaps_per_1000']:10.2f}")
    print(f"\nratio (hopperflow / trackpy frames per second): {t_tp / t_hf:.2f}x")
    print(f"hopperflow: ROI {c1 - c0}x{r1 - r0} px of {cam.width}x{cam.height}; stages {json.dumps({k: round(v, 2) for k, v in hres.timings.items()})}")
    print(f"hopperflow size classes right: {sc_hf['class_right']:.4f} (trackpy's size does not give classes)")
    for frames in (15e6,):
        print(f"cost of {frames:.3g} frames: hopperflow {frames / (n / t_hf) / 3600:.0f} h on {hres.timings['processes']} "
              f"cores; trackpy defaults {frames / (n / t_tp) / 3600:.0f} h")


if __name__ == "__main__":
    main()
