"""The shipped virtual-hopper sample: present, small, consistent (no LAMMPS needed)."""
from importlib import resources

import numpy as np

from hopperflow.dem import load_dem_sample


def test_sample_is_small_and_complete():
    d = resources.files("hopperflow") / "data" / "dem"
    total = sum(p.stat().st_size for p in map(lambda q: __import__("pathlib").Path(str(q)), d.iterdir()) if p.is_file())
    assert total < 10 * 2**20
    s = load_dem_sample()
    assert list(s["mass"].columns) == ["flow_id", "frame", "t", "mass"]
    assert {"event_id", "flow_id", "frame", "particle", "x", "y", "diameter", "outcome", "duration"} <= set(s["snapshots"].columns)
    for key in ("outlet_center", "outlet_width", "fps", "y_up", "seed", "lammps_version", "config"):
        assert key in s["meta"]


def test_sample_is_consistent():
    s = load_dem_sample()
    mass, flows, snaps = s["mass"], s["flows"], s["snapshots"]
    n = s["meta"]["config"]["grains"]["n_grains"]
    # M(t) never decreases (the engine counts exits) and ends at the flow's mass
    assert (mass.groupby("flow_id")["mass"].diff().dropna() >= 0).all()
    last = mass.groupby("flow_id")["mass"].last().to_numpy()
    assert np.allclose(last, flows.set_index("flow_id")["mass"].to_numpy(), rtol=1e-5)
    ev = snaps.groupby("event_id").agg(outcome=("outcome", "first"), duration=("duration", "first"),
                                      size=("particle", "size"), flow=("flow_id", "first"))
    assert (ev["size"] == n).all()
    assert set(ev["outcome"]) <= {"pause", "clog"}
    pauses = ev[ev["outcome"] == "pause"]
    complete = s["meta"]["config"]["protocol"]["complete_after"]
    assert ((pauses["duration"] > 0) & (pauses["duration"] < complete)).all()
    assert ev.loc[ev["outcome"] == "clog", "duration"].isna().all()
    # the pause counts in the flow table are the pause snapshots
    npause = pauses.groupby("flow").size().reindex(flows["flow_id"], fill_value=0).to_numpy()
    assert (npause == flows["n_pauses"].to_numpy()).all()
