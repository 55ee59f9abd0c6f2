"""The shipped clip: 800 frames of true virtual-hopper tracks around the outlet, ready to render.

``hopperflow/data/video/clip/`` is a small run folder (``tracks.parquet`` + ``meta.json``) that
``hopperflow dem render`` and :func:`hopperflow.video.render_run` accept: frames 150-949 of flow 0
of a virtual-hopper run (a flow, a 3.3 s pause, a flow, a 0.4 s pause, a flow), the grains whose
disk reaches the field x in [84, 174] mm, y in [-12.9, 50] mm (the outlet at (129, 0), D = 33.2 mm).
Rendered at 0.2 mm per pixel it is 451 x 315 pixels.  Regenerate it with

    python -m hopperflow.video.clip RUN_DIR

from a run of ``hopperflow dem run --config CONFIG --flows 2 --seed 7 --out RUN_DIR`` where CONFIG
is the shipped default with ``output.track_half_width = 15`` and ``output.track_above = 20``.
"""
from __future__ import annotations

import json
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["clip_dir", "make_clip", "CLIP_FIELD", "CLIP_FRAMES"]

CLIP_FIELD = (84.0, -12.9, 174.0, 50.0)     # xmin, ymin, xmax, ymax, mm (the run's coordinates)
CLIP_FRAMES = (150, 950)                     # frames of the run's recording


def clip_dir() -> Path:
    """The folder of the shipped clip (a run folder for :func:`hopperflow.video.render_run`).

    Examples
    --------
    >>> d = clip_dir()
    >>> sorted(p.name for p in d.iterdir())
    ['meta.json', 'tracks.parquet']
    """
    return Path(str(resources.files("hopperflow") / "data" / "video" / "clip"))


def make_clip(run_dir, dest, *, frames=CLIP_FRAMES, field=CLIP_FIELD) -> None:
    """Cut a run folder down to the clip: ``frames`` [a, b) of its recording, grains reaching ``field``."""
    from ..io._atomic import atomic_path
    from .render import recording_frames

    run_dir, dest = Path(run_dir), Path(dest)
    meta = json.loads((run_dir / "meta.json").read_text())
    tr = recording_frames(pd.read_parquet(run_dir / "tracks.parquet"))
    a, b = frames
    x0, y0, x1, y1 = field
    pad = max(meta.get("diameters_mm", [8.6])) / 2 + 2.0
    sel = tr[(tr["vframe"] >= a) & (tr["vframe"] < b) & tr["x"].between(x0 - pad, x1 + pad) &
             tr["y"].between(y0 - pad, y1 + pad)]
    out = pd.DataFrame({"flow_id": np.zeros(len(sel), dtype=np.int32),
                        "frame": (sel["vframe"] - a).astype(np.int32).to_numpy(),
                        "particle": sel["particle"].astype(np.int32).to_numpy(),
                        "x": sel["x"].astype(np.float32).to_numpy(), "y": sel["y"].astype(np.float32).to_numpy(),
                        "diameter": sel["diameter"].astype(np.float32).to_numpy()})
    keep = {k: meta[k] for k in ("format", "source", "hopperflow_version", "lammps_version", "seed", "fps",
                                 "length_unit", "y_up", "outlet_center", "outlet_width", "outlet_width_dL",
                                 "diameters_mm", "masses_mL") if k in meta}
    keep["field_of_view_mm"] = {"x": [x0, x1], "y_up": [y0, y1]}
    keep["clip"] = {"run_frames": [a, b], "note": "frames a..b-1 of the run's recording (flows one after another), "
                    "renumbered from 0 as flow 0; grains whose disk reaches the field"}
    dest.mkdir(parents=True, exist_ok=True)
    with atomic_path(dest / "tracks.parquet") as tmp:
        out.to_parquet(tmp, index=False, compression="zstd")
    with atomic_path(dest / "meta.json") as tmp:
        tmp.write_text(json.dumps(keep, indent=2))


if __name__ == "__main__":  # pragma: no cover
    if len(sys.argv) != 2:
        sys.exit("usage: python -m hopperflow.video.clip RUN_DIR")
    make_clip(sys.argv[1], Path(__file__).resolve().parents[1] / "data" / "video" / "clip")
