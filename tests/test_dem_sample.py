"""The shipped virtual-hopper sample: present, small, consistent (no LAMMPS needed)."""
from importlib import resources
from pathlib import Path

import numpy as np

from hopperflow.dem import load_dem_sample
from hopperflow.dem.labels import engine_events


def test_sample_is_small_and_complete():
    d = Path(str(resources.files("hopperflow") / "data" / "dem"))
    total = sum(p.stat().st_size for p in d.iterdir() if p.is_file())
    assert total < 15 * 2**20
    s = load_dem_sample()
    assert list(s["mass"].columns) == ["flow_id", "frame", "t", "mass"]
    assert {"event_id", "flow_id", "frame", "particle", "x", "y", "diameter", "outcome", "duration",
            "segment"} <= set(s["snapshots"].columns)
    for key in ("outlet_center", "outlet_width", "fps", "y_up", "seed", "lammps_version", "config"):
        assert key in s["meta"]


def test_sample_is_consistent():
    # the snapshots are the stops of the laboratory's segmentation of the sample's own M(t): one per
    # segmented pause (with its duration) and one per clog, each in the camera's field of view
    s = load_dem_sample()
    mass, flows, snaps, meta = s["mass"], s["flows"], s["snapshots"], s["meta"]
    assert (mass.groupby("flow_id")["mass"].diff().dropna() >= 0).all()
    last = mass.groupby("flow_id")["mass"].last().to_numpy()
    assert np.allclose(last, flows.set_index("flow_id")["mass"].to_numpy(), rtol=1e-5)
    ev = snaps.groupby("event_id").agg(outcome=("outcome", "first"), duration=("duration", "first"),
                                      segment=("segment", "first"), size=("particle", "size"),
                                      flow=("flow_id", "first"))
    n = meta["config"]["grains"]["n_grains"]
    assert (ev["size"] > 20).all() and (ev["size"] < n).all()
    fov = meta["field_of_view_mm"]
    assert snaps["x"].between(*fov["x"]).all() and snaps["y"].between(*fov["y_up"]).all()
    seg = engine_events(mass[["flow_id", "frame", "mass"]])
    pauses = seg[seg["kind"] == "pause"].set_index(["flow_id", "segment"])["duration"].sort_index()
    got = ev[ev["outcome"] == "pause"].set_index(["flow", "segment"])["duration"].sort_index()
    np.testing.assert_array_equal(got.index.to_numpy(), pauses.index.to_numpy())
    np.testing.assert_allclose(got.to_numpy(float), pauses.to_numpy(float), rtol=1e-6)
    assert ev.loc[ev["outcome"] == "clog", "duration"].isna().all()
    assert (ev["outcome"] == "clog").sum() == (flows["status"] == "clog").sum()
    assert len(ev) >= 600
    # flows come from two seeds of one setting, merged (distinct flow ids)
    assert len(meta["merged_from"]) == 2 and flows["flow_id"].is_unique
    assert set(flows["source_run"]) == {0, 1}
