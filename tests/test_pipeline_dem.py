"""The pipeline on tracks from the virtual hopper (LAMMPS), whose engine logs every grain exit."""
import json

import pandas as pd
import pytest

pytest.importorskip("lammps")

from hopperflow.dem import DEMConfig, run_dem  # noqa: E402
from hopperflow.pipeline import TrackMetadata, analyze_tracks, boundary_fraction  # noqa: E402


@pytest.fixture(scope="module")
def dem(tmp_path_factory):
    cfg = DEMConfig().replace(
        grains={"n_grains": 200},
        cell={"width": 12.0, "height": 30.0, "outlet_width": 2.2},
        protocol={"settle_time": 0.4, "complete_after": 1.0, "min_stop": 0.2, "snapshot_lag": 0.05,
                  "start_timeout": 0.5, "max_pulses": 3, "max_flow_time": 8.0},
        output={"track_half_width": 5.0, "track_above": 6.0},
    )
    out = tmp_path_factory.mktemp("dem") / "run"
    run_dem(cfg, n_flows=3, seed=5, out=out)
    return out


@pytest.mark.slow
def test_mass_from_dem_tracks_agrees_with_engine_exits(dem):
    meta_json = json.loads((dem / "meta.json").read_text())
    meta = TrackMetadata(outlet_center=tuple(meta_json["outlet_center"]), outlet_width=meta_json["outlet_width"],
                         fps=meta_json["fps"], y_up=meta_json["y_up"])
    res = analyze_tracks(dem / "tracks.parquet", meta)
    assert res.report.skipped == {}
    tracks = pd.read_parquet(dem / "tracks.parquet")
    truth = pd.read_parquet(dem / "truth.parquet").groupby("flow_id")["mass"].sum()
    final = res.mass.groupby("flow_id")["mass"].last()
    radii = tracks["diameter"].to_numpy() / 2
    tracks["m"] = (tracks["diameter"] / 8.6) ** 2 * boundary_fraction(tracks.x, tracks.y, radii, meta)
    for f in final.index:
        tf = tracks[tracks.flow_id == f]
        at_start = tf[tf.frame == tf.frame.min()]["m"].sum()  # already beyond at the first frame
        at_end = tf[tf.frame == tf.frame.max()]
        straddle = at_end[(at_end.m > 0) & (at_end.y > meta.outlet_center[1])]["m"].sum()
        # the engine counts a grain when its centre passes the outlet line; we count the part beyond
        # the semicircle: they differ by what was beyond at the start and what straddles at the end
        assert abs(final[f] - truth[f]) <= at_start + straddle + 1e-6
        assert final[f] > 0
    assert set(res.events.flow_id) == set(final.index)
