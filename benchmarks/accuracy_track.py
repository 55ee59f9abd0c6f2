"""Accuracy of hopperflow track against the truth: the shipped clip through the virtual camera.

    .venv/bin/python benchmarks/accuracy_track.py --preset mild
    .venv/bin/python benchmarks/accuracy_track.py --preset hard --speedup 4

Renders the shipped clip (800 frames of true virtual-hopper tracks, hopperflow.video.clip) with an
image preset, tracks it (region of interest around the outlet, default margin), and prints detection
recall and precision, position RMS error (d_S), size classes right, identity swaps and breaks per
1000 grain-frames, M(t) from the tracked video against M(t) from the true tracks (every frame), and
whether the events agree.  ``--speedup K`` renders every K-th frame of the clip with the exposure
spread over K source frames: grains move K times farther per frame and blur K times longer, as
if they were K times faster (the events' times then scale by K too, for both).
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import pandas as pd


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="mild")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--exposure", type=float, default=None)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--frames", type=int, default=800, help="source frames of the clip")
    ap.add_argument("--search-range", type=float, default=None, help="linking search range, mm")
    ap.add_argument("--workdir", default=None, help="keep the rendered clip here and reuse it")
    args = ap.parse_args()

    from hopperflow.pipeline import TrackMetadata
    from hopperflow.video import Camera, ImageModel, recording_frames, render_run, true_positions
    from hopperflow.video.accuracy import compare_events, compare_mass, score_tracking
    from hopperflow.video.clip import clip_dir
    from hopperflow.video.track import track_video

    tmp = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="acc_track_"))
    tmp.mkdir(parents=True, exist_ok=True)
    fps = 130.0 / args.speedup
    model = ImageModel.preset(args.preset).replace(exposure=args.exposure)
    n_out = int(args.frames / args.speedup)
    video = tmp / f"clip_{args.preset}_x{args.speedup:g}_e{model.exposure:g}_{n_out}.tif"
    if video.exists() and Path(str(video) + ".json").exists():
        info = json.loads(Path(str(video) + ".json").read_text())
    else:
        info = render_run(clip_dir(), video, fps=fps, frames=(0, n_out), model=model, seed=0).info
    cam = Camera(**info["camera"])
    s = cam.pixel_scale
    rec = recording_frames(pd.read_parquet(clip_dir() / "tracks.parquet"))
    truth = true_positions(rec, cam, fps=fps, source_fps=130.0, frames=(0, n_out), origin=0)
    t = time.perf_counter()
    tr = track_video(video, tmp / "t.parquet", pixel_scale=s, fps=fps, search_range=args.search_range,
                     outlet_center=info["outlet_center_mm"], outlet_width=info["outlet_width_mm"],
                     processes=args.processes)
    wall = time.perf_counter() - t
    tk = pd.read_parquet(tmp / "t.parquet")
    r0, r1, c0, c1 = tr.roi
    sc = score_tracking(tk, truth, region=(c0 * s, r0 * s, (c1 - 1) * s, (r1 - 1) * s))
    meta = TrackMetadata(outlet_center=tuple(info["outlet_center_mm"]), outlet_width=info["outlet_width_mm"], fps=fps)
    cm = compare_mass(tk, truth, meta)
    ev = compare_events(tk, truth, meta)
    print(f"preset {args.preset}, speed-up {args.speedup:g} (exposure {model.exposure:g} frame), {n_out} frames of "
          f"{cam.width}x{cam.height} px, ROI {c1 - c0}x{r1 - r0} px, tracked in {wall:.1f} s "
          f"({n_out / wall:.1f} frames/s, {tr.timings['processes']} processes)")
    print(f"recall {sc['recall']:.4f}  precision {sc['precision']:.4f}  RMS {sc['rms_mm']:.3f} mm = {sc['rms_dS']:.4f} d_S "
          f"(99%: {sc['p99_mm']:.3f} mm)  classes right {sc['class_right']:.4f}")
    print(f"identity swaps {sc['swaps']} ({sc['swaps_per_1000']:.2f} per 1000 grain-frames), track breaks "
          f"{sc['breaks']} ({sc['breaks_per_1000']:.2f} per 1000), rows linked across gaps "
          f"{tr.counters['rows_linked_across_gaps']}, tracks with class confidence < 0.9 "
          f"{tr.counters['tracks_low_confidence']} of {tr.n_tracks}")
    for c in tr.classes["classes"]:
        print(f"  class {c['diameter']:g} mm: apparent {c['apparent_mean']:.3f} +- {c['apparent_sd']:.3f} mm, "
              f"ambiguous {100 * c['ambiguous']:.2f}%, misclassified (mixture) {100 * c['misclassified']:.2f}%")
    m = cm["mass"]
    print(f"M(t): max |tracked - true| {cm['max_abs']:.3f} m_L, RMS {cm['rms']:.4f} m_L, final {cm['final_tracked']:.2f} "
          f"vs {cm['final_true']:.2f} m_L over {len(m)} frames; pipeline counters {cm['counters']}")
    print(f"events: same segments and kinds: {ev['same']}  ({' '.join(ev['truth']['kind'])})")
    if ev["same"]:
        print(f"  largest start difference {ev['max_start_diff_s'] * 1000:.1f} ms, mass difference "
              f"{ev['max_mass_diff']:.3f} m_L")
    else:
        print(ev["truth"].to_string())
        print(ev["tracked"].to_string())
    print(json.dumps({"recall": sc["recall"], "precision": sc["precision"], "rms_dS": sc["rms_dS"],
                      "class_right": sc["class_right"], "swaps_per_1000": sc["swaps_per_1000"],
                      "mass_max_abs": cm["max_abs"], "events_same": ev["same"]}))


if __name__ == "__main__":
    main()
