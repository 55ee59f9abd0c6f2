"""`hopperflow analyze` on an already-reduced mass series (flow_id, frame, t, mass)."""
from __future__ import annotations

import numpy as np
import pandas as pd

from hopperflow.cli import main
from hopperflow.io.events import read_events


def test_mass_series_goes_straight_to_the_segmentation(tmp_path, capsys):
    fps = 130.0
    # flow 1 s at 90 m_L/s, pause 1 s, flow 100 frames at 80 m_L/s, then the 5 s quiet of the clog
    w = np.r_[np.full(130, 90.0), np.zeros(130), np.full(100, 80.0), np.zeros(800)]
    m = np.r_[0.0, np.cumsum(w) / fps]
    for suffix in (".parquet", ".csv"):
        src = tmp_path / f"mass{suffix}"
        table = pd.DataFrame({"flow_id": 7, "frame": np.arange(m.size), "t": np.arange(m.size) / fps, "mass": m})
        table.to_parquet(src) if suffix == ".parquet" else table.to_csv(src, index=False)
        out = tmp_path / f"ev{suffix}.parquet"
        assert main(["analyze", str(src), "--out", str(out)]) == 0
        ev = read_events(out)
        assert ev["kind"].tolist() == ["flow", "pause", "flow"]
        assert ev["flow_id"].unique().tolist() == [7]
        # masses are exact; boundaries move by at most 3 frames (the five-frame window, docs/pipeline.md)
        np.testing.assert_allclose(ev["mass"], [90.0, 0.0, 80.0 * 100 / fps], atol=1e-9)
        np.testing.assert_allclose(ev["duration"], [1.0, 1.0, 100 / fps], atol=3.5 / fps)
    assert "mass series" in capsys.readouterr().out


def test_tracks_input_still_needs_the_outlet(tmp_path, capsys):
    src = tmp_path / "tracks.csv"
    pd.DataFrame({"frame": [0, 1], "particle": [1, 1], "x": [0.0, 0.1], "y": [0.0, 0.1], "diameter": [8.6, 8.6]}).to_csv(src, index=False)
    assert main(["analyze", str(src), "--out", str(tmp_path / "e.parquet")]) == 2
    assert "--outlet-center" in capsys.readouterr().err
