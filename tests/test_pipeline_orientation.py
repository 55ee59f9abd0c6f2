"""A wrong y orientation is reported, not silently turned into nonsense."""
from __future__ import annotations

import dataclasses
import warnings

from hopperflow.pipeline import analyze_tracks, synthetic_recording
from hopperflow.pipeline.report import PipelineWarning


def test_wrong_orientation_warns_and_right_one_does_not():
    rec = synthetic_recording(2, seed=3)
    with warnings.catch_warnings(record=True) as ok:
        warnings.simplefilter("always", PipelineWarning)
        good = analyze_tracks(rec.tracks, rec.meta)
    assert not [w for w in ok if "orientation" in str(w.message)]
    assert good.report.counters["beyond_at_start"] < 0.5 * good.report.counters["grains_at_start"]
    flipped = dataclasses.replace(rec.meta, y_up=not rec.meta.y_up)
    with warnings.catch_warnings(record=True) as bad:
        warnings.simplefilter("always", PipelineWarning)
        analyze_tracks(rec.tracks, flipped)
    assert [w for w in bad if "y orientation is probably wrong" in str(w.message)]
