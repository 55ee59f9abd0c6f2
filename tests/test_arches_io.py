"""Snapshot tables: reading CSV / Parquet / HDF5, validation messages naming file, column and row."""
from __future__ import annotations

import h5py
import numpy as np
import pandas as pd
import pytest

from hopperflow.errors import DataFileError, SchemaError
from hopperflow.io.snapshots import read_snapshots, validate_snapshots, write_snapshots


def table():
    return pd.DataFrame({
        "event_id": [1, 1, 0, 0], "frame": [3, 3, 7, 7], "particle": [5, 4, 2, 9],
        "x": [0.0, 1.0, 2.0, 3.0], "y": [1.0, 1.0, 1.0, 1.0], "diameter": [1.0, 1.0, 0.8, 0.8],
        "outcome": ["pause", "pause", "Clog ", "clog"], "pause_duration": [0.5, 0.5, np.nan, np.nan],
        "flow_id": [3, 3, 2, 2],
    })


def test_canonical_form():
    df = validate_snapshots(table())
    assert list(df.columns[:8]) == ["event_id", "frame", "particle", "x", "y", "diameter", "outcome", "pause_duration"]
    assert df["event_id"].tolist() == [0, 0, 1, 1]
    assert df["particle"].tolist() == [2, 9, 4, 5]  # sorted within the frame
    assert df["outcome"].tolist() == ["clog", "clog", "pause", "pause"]
    assert df["flow_id"].tolist() == [2, 2, 3, 3]  # extra columns follow their rows
    assert df["x"].tolist() == [2.0, 3.0, 1.0, 0.0]


def test_optional_columns_absent():
    df = validate_snapshots(table().drop(columns=["outcome", "pause_duration"]))
    assert df["outcome"].isna().all() and df["pause_duration"].isna().all()


def test_frame_as_index_level_is_lifted():
    t = table().set_index("frame")
    assert validate_snapshots(t)["frame"].tolist() == [7, 7, 3, 3]


@pytest.mark.parametrize("change, match", [
    (lambda t: t.drop(columns=["diameter"]), r"snaps: missing column\(s\) diameter"),
    (lambda t: t.assign(frame=[3, 3, 7.5, 7]), r"snaps: row 2 \(event_id=0, frame=7.5, particle=2\): column 'frame' must be an integer"),
    (lambda t: t.assign(x=["a", 1, 2, 3]), r"row 0 .*column 'x' must be a number, got 'a'"),
    (lambda t: t.assign(diameter=[1.0, -1.0, 1.0, 1.0]), r"row 1 .*column 'diameter' must be > 0"),
    (lambda t: t.assign(particle=[5, 5, 2, 9]), r"row 1 \(event_id=1, frame=3, particle=5\): duplicate"),
    (lambda t: t.assign(outcome=["pause", "stop", "clog", "clog"]), r"row 1 .*column 'outcome' must be 'pause' or 'clog'"),
    (lambda t: t.assign(outcome=["pause", "clog", "clog", "clog"]), r"column 'outcome' must be the same for every row of an event"),
    (lambda t: t.assign(pause_duration=[0.5, -1, np.nan, np.nan]), r"row 1 .*'pause_duration' must be a finite number >= 0"),
])
def test_schema_errors_name_column_and_row(change, match):
    with pytest.raises(SchemaError, match=match):
        validate_snapshots(change(table()), source="snaps")


def test_nan_positions_are_kept_for_the_per_event_status():
    t = table()
    t.loc[0, "x"] = np.nan
    assert validate_snapshots(t)["x"].isna().sum() == 1


def test_round_trips(tmp_path):
    t = table()
    ref = validate_snapshots(t)
    for name in ("s.parquet", "s.csv"):
        write_snapshots(t, tmp_path / name)
        back = read_snapshots(tmp_path / name)
        pd.testing.assert_frame_equal(back[ref.columns[:6]], ref[ref.columns[:6]])
        assert back["outcome"].tolist() == ref["outcome"].tolist()
    # pandas HDF5 store, one node (format='table': the 'fixed' format pickles the text column
    # 'outcome', and a pickled column is refused, see tests/test_hostile_files.py)
    t.to_hdf(tmp_path / "one.h5", key="snapshots", format="table")
    assert read_snapshots(tmp_path / "one.h5")["particle"].tolist() == ref["particle"].tolist()
    # trackpy-style store: one node per frame
    with pd.HDFStore(tmp_path / "frames.h5", mode="w") as store:
        for fr, g in t.groupby("frame"):
            store.put(f"frame_{fr:06d}", g.drop(columns=["outcome"]), track_times=False)
    assert len(read_snapshots(tmp_path / "frames.h5")) == 4
    # plain HDF5, one dataset per column
    with h5py.File(tmp_path / "plain.h5", "w") as f:
        for c in ("event_id", "frame", "particle", "x", "y", "diameter"):
            f[c] = t[c].to_numpy()
    assert read_snapshots(tmp_path / "plain.h5")["x"].tolist() == ref["x"].tolist()


def test_file_errors(tmp_path):
    with pytest.raises(DataFileError, match="no such file"):
        read_snapshots(tmp_path / "missing.csv")
    (tmp_path / "s.json").write_text("{}")
    with pytest.raises(DataFileError, match="unknown snapshot format"):
        read_snapshots(tmp_path / "s.json")
    (tmp_path / "bad.parquet").write_bytes(b"not parquet")
    with pytest.raises(DataFileError, match="bad.parquet: not a readable snapshot table"):
        read_snapshots(tmp_path / "bad.parquet")
    table().drop(columns=["y"]).to_csv(tmp_path / "noy.csv", index=False)
    with pytest.raises(SchemaError, match=r"noy.csv: missing column\(s\) y"):
        read_snapshots(tmp_path / "noy.csv")
    table().to_hdf(tmp_path / "k.h5", key="a")
    with pytest.raises(DataFileError, match="no node 'b'"):
        read_snapshots(tmp_path / "k.h5", key="b")


def test_duration_is_an_alias_of_pause_duration():
    t = table().rename(columns={"pause_duration": "duration"})
    df = validate_snapshots(t)
    assert "duration" not in df.columns
    assert df["pause_duration"].tolist()[2:] == [0.5, 0.5]
    with pytest.raises(SchemaError, match="column 'duration' must be a finite number"):
        validate_snapshots(t.assign(duration=[0.5, 0.5, -2.0, -2.0]))
