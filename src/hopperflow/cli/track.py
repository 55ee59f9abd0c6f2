"""``hopperflow track``: a video of disks -> a tracks table (thin wrapper over :func:`hopperflow.video.track.track_video`)."""
from __future__ import annotations

import click

from ._common import echo_json, echo_table, progress_option, workers_option

__all__ = ["COMMANDS"]


def _need_video():
    from ..errors import ParameterError

    try:
        import skimage  # noqa: F401
        import sklearn  # noqa: F401
        import tifffile  # noqa: F401
        import trackpy  # noqa: F401
    except ImportError as exc:
        raise ParameterError(f"hopperflow track needs the optional extra hopperflow[video] ({exc.name} is missing): "
                             "pip install 'hopperflow[video]'") from None


def _frames(text):
    if text is None:
        return None
    from ..errors import ParameterError

    try:
        a, b = text.split(":")
        return (int(a) if a else 0, int(b) if b else 2 ** 62)
    except ValueError:
        raise ParameterError(f"--frames must be A:B (frame numbers, B excluded), got {text!r}") from None


@click.command("track")
@click.argument("video", type=click.Path())
@click.option("--pixel-scale", type=float, required=True, help="mm per pixel.")
@click.option("--diameters", type=float, nargs=3, default=(6.0, 7.4, 8.6), show_default=True,
              help="The three grain-class diameters (mm).")
@click.option("--fps", type=float, default=130.0, show_default=True, help="Frame rate (frames/s).")
@click.option("--out", "out", type=click.Path(dir_okay=False), required=True, help="Tracks file (.parquet or .csv).")
@click.option("--roi", type=float, nargs=4, default=None, metavar="X0 Y0 X1 Y1",
              help="Region of interest, image mm (x right, y down from the top-left pixel).")
@click.option("--outlet-center", type=float, nargs=2, default=None, metavar="X Y",
              help="Outlet centre, image mm: the region of interest is the semicircle above it plus --margin.")
@click.option("--outlet-width", type=float, default=None, help="Outlet width D (mm).")
@click.option("--margin", type=float, default=None, help="Around the semicircle (mm; default 3 of the largest diameter).")
@click.option("--below", type=float, default=None, help="Below the outlet line (mm; default --margin).")
@click.option("--frames", "frames", default=None, metavar="A:B", help="Only frames A..B-1.")
@click.option("--search-range", type=float, default=None, help="Linking search range from the predicted position (mm; default 0.8 d_min).")
@click.option("--memory", type=int, default=3, show_default=True, help="Frames a grain may be missed and keep its id.")
@workers_option("--processes", help_text="Worker processes (default: the CPUs, at most 8).")
@click.option("--chunk-frames", type=int, default=None,
              help="Frames per resumable chunk (default a sixteenth of the frames, 10 to 200).")
@click.option("--keep-parts", is_flag=True, help="Keep the folder of located features.")
@click.option("--json", "as_json", is_flag=True, help="Print the run report as JSON.")
@progress_option()
def track_cmd(video, pixel_scale, diameters, fps, out, roi, outlet_center, outlet_width, margin, below, frames,
              search_range, memory, workers, chunk_frames, keep_parts, as_json, progress) -> None:
    """Track VIDEO (TIFF stack, folder of PNG/TIFF frames, or a video file) into a tracks table.

    Rows: frame, particle, x, y (mm, image coordinates, y down), diameter (mm, one of --diameters,
    one class per track), confidence, size, brightness, gap, edge.  Feed it to
    `hopperflow analyze OUT --fps FPS --outlet-center X Y --outlet-width D`.  A killed run resumes.
    """
    _need_video()
    from ..video.track import track_video

    res = track_video(video, out, pixel_scale=pixel_scale, diameters=diameters, fps=fps, roi=roi,
                      outlet_center=outlet_center, outlet_width=outlet_width, margin=margin, below=below,
                      frames=_frames(frames), search_range=search_range, memory=memory, processes=workers,
                      chunk_frames=chunk_frames, progress=progress and not as_json, keep_parts=keep_parts)
    if as_json:
        echo_json(res.to_dict())
        return
    rows = [("tracks file", str(res.path), ""), ("frames", res.n_frames, ""), ("rows", res.n_rows, ""),
            ("tracks", res.n_tracks, ""), ("region (rows, columns)", f"{res.roi[0]}:{res.roi[1]}, {res.roi[2]}:{res.roi[3]}", "px"),
            ("rows linked across gaps", res.counters.get("rows_linked_across_gaps", 0), ""),
            ("tracks with class confidence < 0.9", res.counters.get("tracks_low_confidence", 0), ""),
            ("speed", res.timings["fps"], "frames/s")]
    for c in res.classes["classes"]:
        rows.append((f"class {c['diameter']:g} mm", f"apparent {c['apparent_mean']:.3f} +- {c['apparent_sd']:.3f} mm, "
                     f"{c['n']} features, ambiguous {100 * c['ambiguous']:.2f}%", ""))
    echo_table(rows)


COMMANDS = [track_cmd]
