"""The virtual hopper on LAMMPS, CI-sized: a few hundred grains, a small outlet, short waits.

Checks: the run completes and writes the documented files; the engine's exits agree with the
grains' own tracks; recirculation conserves the number of grains and puts grains back without
overlap; stop snapshots hold every grain with a known outcome; a killed run resumes and gives the
same flows as an unbroken one; bad input gives exit 2 with completed flows kept; the pipeline's
M(t) from the tracks agrees with the engine's exits.
"""
import json

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("lammps")

from hopperflow.cli import main  # noqa: E402
from hopperflow.dem import DEMConfig, LammpsError, run_dem  # noqa: E402
from hopperflow.dem.run import mass_series_from_truth  # noqa: E402

N_GRAINS = 200


def small_config() -> DEMConfig:
    return DEMConfig().replace(
        grains={"n_grains": N_GRAINS},
        cell={"width": 12.0, "height": 30.0, "outlet_width": 2.2},
        protocol={"settle_time": 0.4, "complete_after": 1.0, "snapshot_lag": 0.05,
                  "start_timeout": 0.5, "max_pulses": 3, "max_flow_time": 8.0},
        output={"track_half_width": 5.0, "track_above": 6.0},
    )


@pytest.fixture(scope="module")
def run2(tmp_path_factory):
    out = tmp_path_factory.mktemp("dem") / "run"
    res = run_dem(small_config(), n_flows=2, seed=11, out=out)
    return res


def test_run_writes_documented_files(run2):
    out = run2.out
    assert run2.n_flows == 2 and run2.resumed_from == 0
    tracks = pd.read_parquet(out / "tracks.parquet")
    truth = pd.read_parquet(out / "truth.parquet")
    snaps = pd.read_parquet(out / "snapshots.parquet")
    meta = json.loads((out / "meta.json").read_text())
    assert list(tracks.columns) == ["flow_id", "frame", "particle", "x", "y", "diameter"]
    assert list(truth.columns) == ["flow_id", "particle", "frame", "mass"]
    assert list(snaps.columns)[:7] == ["event_id", "flow_id", "frame", "particle", "x", "y", "diameter"]
    assert {"outcome", "duration"} <= set(snaps.columns)
    for key in ("outlet_center", "outlet_width", "fps", "y_up", "seed", "lammps_version", "config"):
        assert key in meta
    assert meta["fps"] == 130.0 and meta["y_up"] is True
    assert meta["outlet_width"] == pytest.approx(2.2 * 8.6)
    assert meta["outlet_center"] == pytest.approx([12.0 * 8.6 / 2, 0.0])
    assert meta["lammps_version"]
    assert not tracks.duplicated(["flow_id", "frame", "particle"]).any()
    assert set(np.round(tracks["diameter"].unique(), 6)) <= {6.0, 7.4, 8.6}
    assert sorted(truth["flow_id"].unique()) == [0, 1]
    # masses by area, in m_L
    assert set(np.round(truth["mass"].unique(), 9)) <= {round((d / 8.6) ** 2, 9) for d in (6.0, 7.4, 8.6)}


def test_truth_agrees_with_tracks(run2):
    """A grain's exit frame is the first frame its tracked centre is below the outlet line."""
    tracks = pd.read_parquet(run2.out / "tracks.parquet")
    truth = pd.read_parquet(run2.out / "truth.parquet")
    below = tracks[tracks["y"] < 0].groupby(["flow_id", "particle"])["frame"].min()
    t = truth.set_index(["flow_id", "particle"])["frame"]
    assert t.index.is_unique
    assert set(below.index) == set(t.index)
    assert (below.loc[t.index].to_numpy() == t.to_numpy()).all()


def test_recirculation_conserves_grains(run2):
    tracks = pd.read_parquet(run2.out / "tracks.parquet")
    truth = pd.read_parquet(run2.out / "truth.parquet")
    snaps = pd.read_parquet(run2.out / "snapshots.parquet")
    state = json.loads((run2.out / ".state" / "state.json").read_text())["hopper"]
    # every exit gave the grain a new id when it was put back: ids issued = grains + exits
    assert state["next_track_id"] == N_GRAINS + len(truth)
    assert len(state["track_id"]) == N_GRAINS
    assert len(set(state["track_id"])) == N_GRAINS
    # every snapshot holds every grain once
    per_event = snaps.groupby("event_id")["particle"].agg(["size", "nunique"])
    assert len(per_event) >= 2
    assert (per_event["size"] == N_GRAINS).all() and (per_event["nunique"] == N_GRAINS).all()
    # a grain leaves the tracked window only below the outlet (exits) or at its top/sides
    assert tracks["particle"].nunique() <= N_GRAINS + len(truth)


def test_snapshots_outcomes_and_no_overlap_at_rest(run2):
    snaps = pd.read_parquet(run2.out / "snapshots.parquet")
    flows = pd.read_parquet(run2.out / "flows.parquet")
    ev = snaps.groupby("event_id").agg(outcome=("outcome", "first"), duration=("duration", "first"),
                                      flow=("flow_id", "first"))
    assert set(ev["outcome"]) <= {"pause", "clog"}
    assert (ev["duration"][ev["outcome"] == "pause"] > 0).all()
    assert ev["duration"][ev["outcome"] == "clog"].isna().all()
    # one clog per flow that ended clogged, and the pause counts agree
    clogged = flows[flows["status"] == "clog"]
    assert (ev[ev["outcome"] == "clog"].groupby("flow").size().reindex(clogged["flow_id"], fill_value=0) == 1).all()
    npause = ev[ev["outcome"] == "pause"].groupby("flow").size().reindex(flows["flow_id"], fill_value=0)
    assert (npause.to_numpy() == flows["n_pauses"].to_numpy()).all()
    # grains above the outlet line at a clog barely overlap (< 2% of the smaller diameter)
    from scipy.spatial import cKDTree

    for eid, g in snaps[snaps["outcome"] == "clog"].groupby("event_id"):
        g = g[g["y"] > 0]
        xy = g[["x", "y"]].to_numpy()
        r = g["diameter"].to_numpy() / 2
        pairs = cKDTree(xy).query_pairs(8.6, output_type="ndarray")
        dist = np.linalg.norm(xy[pairs[:, 0]] - xy[pairs[:, 1]], axis=1)
        overlap = (r[pairs[:, 0]] + r[pairs[:, 1]] - dist) / (2 * np.minimum(r[pairs[:, 0]], r[pairs[:, 1]]))
        assert overlap.max() < 0.02


def test_mass_series_matches_truth(run2):
    truth = pd.read_parquet(run2.out / "truth.parquet")
    flows = pd.read_parquet(run2.out / "flows.parquet")
    m = mass_series_from_truth(truth, flows)
    last = m.groupby("flow_id")["mass"].last()
    assert np.allclose(last.to_numpy(), flows["mass"].to_numpy())
    assert (m.groupby("flow_id")["mass"].diff().dropna() >= 0).all()


def test_resume_gives_the_same_flows(run2, tmp_path):
    out = tmp_path / "run"
    first = run_dem(small_config(), n_flows=1, seed=11, out=out)
    assert first.n_flows == 1
    second = run_dem(small_config(), n_flows=2, seed=11, out=out)
    assert second.resumed_from == 1 and second.n_flows == 2
    a = pd.read_parquet(out / "truth.parquet")
    b = pd.read_parquet(run2.out / "truth.parquet")
    pd.testing.assert_frame_equal(a, b)
    # asking again for what is there does nothing
    third = run_dem(small_config(), n_flows=2, seed=11, out=out)
    assert third.resumed_from == 2 and third.n_flows == 2
    # another seed in the same folder is refused
    from hopperflow.errors import ParameterError

    with pytest.raises(ParameterError, match="another configuration or seed"):
        run_dem(small_config(), n_flows=3, seed=12, out=out)


@pytest.mark.slow
def test_killed_run_resumes(tmp_path):
    # killed (SIGKILL) at the moment the first flow's top-level files are renamed into place: a
    # signal the run itself gives, not a clock (tests/test_kill.py)
    from test_kill import _final_files, _kill_env, _run

    cfgp = tmp_path / "small.toml"
    _write_small_toml(cfgp)
    out = tmp_path / "killed"
    out.mkdir()
    argv = ["dem", "run", "--config", cfgp, "--flows", 3, "--seed", 5, "--no-progress", "--out", out]
    _run(argv, env_extra=_kill_env(tmp_path, out, HF_KILL_AT_NAME="flows.parquet"), kill=True)
    assert (out / "flows.parquet") not in _final_files(out)  # killed before that rename
    res = run_dem(small_config(), n_flows=2, seed=5, out=out)
    assert res.resumed_from >= 1 and res.n_flows == 2  # the first flow was kept
    flows = pd.read_parquet(out / "flows.parquet")
    assert flows["flow_id"].tolist() == [0, 1]
    ref = run_dem(small_config(), n_flows=2, seed=5, out=tmp_path / "ref")
    pd.testing.assert_frame_equal(pd.read_parquet(ref.out / "truth.parquet"), pd.read_parquet(out / "truth.parquet"))


def _write_small_toml(path, **extra):
    cfg = small_config()
    if extra:
        cfg = cfg.replace(**extra)
    path.write_text(cfg.to_toml())


def test_cli_bad_input_exit_2(tmp_path, capsys):
    cfgp = tmp_path / "small.toml"
    _write_small_toml(cfgp)
    bad = tmp_path / "bad.toml"
    bad.write_text("[contact]\nfrictoin = 0.3\n")
    base = ["dem", "run", "--flows", "1", "--seed", "1", "--no-progress"]
    assert main(base + ["--config", str(bad), "--out", str(tmp_path / "a")]) == 2
    assert "contact.frictoin" in capsys.readouterr().err
    assert main(base + ["--config", str(cfgp), "--outlet-width", "40", "--out", str(tmp_path / "b")]) == 2
    assert "wider than the cell" in capsys.readouterr().err
    assert main(base + ["--config", str(cfgp), "--grains", "100000", "--out", str(tmp_path / "c")]) == 2
    assert "do not fit" in capsys.readouterr().err


def test_lammps_error_keeps_completed_flows(run2, tmp_path, monkeypatch, capsys):
    import shutil

    from hopperflow.dem import hopper as hopper_mod

    out = tmp_path / "copy"
    shutil.copytree(run2.out, out)
    cfgp = tmp_path / "small.toml"
    _write_small_toml(cfgp)
    original = hopper_mod.VirtualHopper.run_flow

    def broken(self, flow_id, **kw):
        self.cmd("fix broken all no/such/style")
        return original(self, flow_id, **kw)

    monkeypatch.setattr(hopper_mod.VirtualHopper, "run_flow", broken)
    rc = main(["dem", "run", "--config", str(cfgp), "--flows", "3", "--seed", "11", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "LAMMPS" in err and "no/such/style" in err
    assert len(pd.read_parquet(out / "flows.parquet")) == 2
    with pytest.raises(LammpsError):
        run_dem(small_config(), n_flows=3, seed=11, out=out)


def _beyond_fraction(x, y, d, xc, yc, R, n=20000, seed=0):
    """Monte Carlo fraction of each disk beyond the semicircular boundary (inside radius R or below y=yc)."""
    rng = np.random.default_rng(seed)
    u = rng.random((n, 2))
    rr, ph = np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    px = x[:, None] + (d[:, None] / 2) * (rr * np.cos(ph))[None, :] - xc
    py = y[:, None] + (d[:, None] / 2) * (rr * np.sin(ph))[None, :] - yc
    return ((px ** 2 + py ** 2 < R ** 2) | (py < 0)).mean(axis=1)


def test_pipeline_mass_agrees_with_truth(run2, tmp_path):
    """hopperflow analyze on the tracks: per flow, M_end = truth + (beyond at the end - beyond at frame 0).

    The pipeline counts mass across a semicircle of radius D/2 upstream of the outlet, by area
    fraction; the engine counts a whole grain when its centre passes the outlet line.  The two differ
    only by the grains straddling the semicircle at a flow's first and last frame (the arch), which
    is computed here independently.
    """
    meta = json.loads((run2.out / "meta.json").read_text())
    (xc, yc), D = meta["outlet_center"], meta["outlet_width"]
    mass_out = tmp_path / "mass.parquet"
    rc = main(["analyze", str(run2.out / "tracks.parquet"), "--fps", "130", "--outlet-center", str(xc), str(yc),
               "--outlet-width", str(D), "--y-up", "--out", str(tmp_path / "events.parquet"),
               "--mass-out", str(mass_out)])
    assert rc == 0
    pm = pd.read_parquet(mass_out).groupby("flow_id")["mass"].last()
    tracks = pd.read_parquet(run2.out / "tracks.parquet")
    truth = pd.read_parquet(run2.out / "truth.parquet").groupby("flow_id")["mass"].sum()
    for fid, g in tracks.groupby("flow_id"):
        ends = []
        for fr in (0, g["frame"].max()):
            s = g[g["frame"] == fr]
            frac = _beyond_fraction(s["x"].to_numpy(), s["y"].to_numpy(), s["diameter"].to_numpy(), xc, yc, D / 2)
            ends.append(float((frac * (s["diameter"].to_numpy() / 8.6) ** 2).sum()))
        expected = truth.get(fid, 0.0) + ends[1] - ends[0]
        assert pm.loc[fid] == pytest.approx(expected, abs=0.1)


@pytest.fixture(scope="module")
def paused(tmp_path_factory):
    # a wider outlet than run2's: these two flows pause (seed chosen so that they do)
    cfg = small_config().replace(cell={"outlet_width": 2.6})
    return run_dem(cfg, n_flows=2, seed=11, out=tmp_path_factory.mktemp("dem") / "paused")


def test_every_segmented_pause_has_a_snapshot(paused):
    # the engine snapshots every exit gap of protocol.min_stop (0.08 s); a pause of the segmented
    # M(t) that holds a gap that long (every pause with a stopped outlet) has its arch, labelled
    # 'pause' (one definition of a stop); a pause of sparse exits (no such gap) has no stopped arch
    from hopperflow.dem.labels import engine_events, label_stops, mass_from_truth

    out = paused.out
    fps = 130.0
    flows = pd.read_parquet(out / "flows.parquet")
    truth = pd.read_parquet(out / "truth.parquet")
    mass = mass_from_truth(truth, flows.set_index("flow_id")["n_frames"])
    ev = engine_events(mass)
    lab = label_stops(pd.read_parquet(out / "snapshots.parquet"), mass).groupby("event_id").first()
    gap_f = int(round(0.08 * fps))
    n_stopped = 0
    for p in ev[ev["kind"] == "pause"].itertuples():
        lo = p.start_frame + p.start * fps - 6
        hi = p.start_frame + (p.start + p.duration) * fps
        fr = np.unique(truth.loc[truth["flow_id"] == p.flow_id, "frame"].to_numpy())
        stopped = any(a >= lo and a <= hi and b - a >= gap_f for a, b in zip(fr[:-1], fr[1:]))
        if stopped:
            n_stopped += 1
            here = lab[(lab["flow_id"] == p.flow_id) & (lab["outcome"] == "pause")]
            assert ((here["frame"] >= lo) & (here["frame"] <= hi)).sum() == 1, (p.flow_id, p.start)
    assert n_stopped >= 1  # these flows pause: the check is not empty
    assert (lab["outcome"] == "pause").sum() == n_stopped
    assert (lab["outcome"] == "clog").sum() == (flows["status"] == "clog").sum()


def test_sample_keeps_the_field_of_view_and_the_arches(paused, tmp_path):
    # without tracks the sample keeps the engine's snapshots, cropped to the camera's field of view,
    # and the arches found on them are those found on every grain; with tracks it ships the
    # snapshots of the segmented stops
    import shutil

    from hopperflow.arches import find_arches
    from hopperflow.arches.geometry import Outlet
    from hopperflow.dem.labels import label_stops, mass_from_truth, read_stop_snapshots
    from hopperflow.dem.sample import make_sample

    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("meta.json", "flows.parquet", "truth.parquet", "snapshots.parquet"):
        shutil.copy(paused.out / name, bare / name)
    make_sample(bare, tmp_path / "s1")
    small = pd.read_parquet(tmp_path / "s1" / "sample_snapshots.parquet")
    full = pd.read_parquet(paused.out / "snapshots.parquet")
    meta = json.loads((tmp_path / "s1" / "sample_meta.json").read_text())
    fov = meta["field_of_view_mm"]
    assert small["x"].between(*fov["x"]).all() and small["y"].between(*fov["y_up"]).all()
    assert 0 < len(small) < len(full) and small["event_id"].nunique() == full["event_id"].nunique()
    flows = pd.read_parquet(tmp_path / "s1" / "sample_flows.parquet")
    mass = pd.read_parquet(tmp_path / "s1" / "sample_mass.parquet")
    assert "cpu_s" in flows.columns
    ref_mass = mass_from_truth(pd.read_parquet(paused.out / "truth.parquet"), flows.set_index("flow_id")["n_frames"])
    np.testing.assert_allclose(mass["mass"], ref_mass["mass"], rtol=1e-6)
    outlet = Outlet.from_meta(meta)
    a = find_arches(label_stops(full, ref_mass).drop(columns="engine_outcome"), outlet)
    b = find_arches(label_stops(small, mass).drop(columns="engine_outcome"), outlet)
    assert len(a) == len(b) >= 1
    cols = ["width", "height", "angle_min", "angle_std"]
    assert (a["status"] == b["status"]).all()
    np.testing.assert_allclose(b[cols].to_numpy(float), a[cols].to_numpy(float), rtol=1e-5, atol=1e-3)
    make_sample(paused.out, tmp_path / "s2")
    seg = pd.read_parquet(tmp_path / "s2" / "sample_snapshots.parquet")
    ref = read_stop_snapshots(paused.out)
    pd.testing.assert_frame_equal(seg[["event_id", "flow_id", "frame", "particle", "outcome"]],
                                  ref[["event_id", "flow_id", "frame", "particle", "outcome"]], check_dtype=False)
    # loading relabels them by the same definition: every stop kept, the same outcome
    again = label_stops(seg, pd.read_parquet(tmp_path / "s2" / "sample_mass.parquet")).groupby("event_id").first()
    assert len(again) == ref["event_id"].nunique()
    assert (again["outcome"] == again["engine_outcome"]).all()


def test_stop_snapshots_from_tracks(paused):
    # every segmented stop gets a snapshot from the tracks; where the engine took one at a stop with
    # a stopped outlet, it is the same frame and the same grains in the field of view
    from hopperflow.dem.labels import engine_events, label_stops, mass_from_truth, read_stop_snapshots

    out = paused.out
    flows = pd.read_parquet(out / "flows.parquet")
    mass = mass_from_truth(pd.read_parquet(out / "truth.parquet"), flows.set_index("flow_id")["n_frames"])
    ev = engine_events(mass)
    snaps = read_stop_snapshots(out)
    first = snaps.groupby("event_id").first()
    assert (first["outcome"] == "pause").sum() == (ev["kind"] == "pause").sum()
    assert (first["outcome"] == "clog").sum() == (flows["status"] == "clog").sum()
    pauses = ev[ev["kind"] == "pause"].set_index(["flow_id", "segment"])["duration"]
    got = first[first["outcome"] == "pause"].set_index(["flow_id", "segment"])["duration"]
    pd.testing.assert_series_equal(got.sort_index(), pauses.sort_index(), check_names=False, check_index_type=False)
    engine = pd.read_parquet(out / "snapshots.parquet")
    lab = label_stops(engine, mass).groupby("event_id").first()
    fov = json.loads((out / "meta.json").read_text())["field_of_view_mm"]
    same = 0
    for eid, r in lab.iterrows():
        # a stop that begins with a trickle of single grains starts before the engine's exit gap;
        # where both snapshots are at one frame they hold the same grains
        mine = first[(first["flow_id"] == r["flow_id"]) & (first["frame"] == r["frame"])]
        if mine.empty:
            continue
        assert mine["outcome"].iloc[0] == r["outcome"]
        a = engine[engine["event_id"] == eid]
        a = a[a["x"].between(*fov["x"]) & a["y"].between(*fov["y_up"])].sort_values("particle")
        b = snaps[snaps["event_id"] == mine.index[0]].sort_values("particle")
        np.testing.assert_array_equal(a["particle"].to_numpy(), b["particle"].to_numpy())
        np.testing.assert_allclose(a[["x", "y"]].to_numpy(), b[["x", "y"]].to_numpy())
        same += 1
    assert same >= 1
