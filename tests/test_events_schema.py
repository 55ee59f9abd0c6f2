"""Validation of the common event table, and its files."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hopperflow import SchemaError, validate_events
from hopperflow.errors import DataFileError
from hopperflow.io.events import read_events, write_events
from hopperflow.model.fourstate import FourStateModel


def _table():
    return pd.DataFrame({
        "flow_id": [0, 0, 0, 1],
        "segment": [0, 1, 2, 0],
        "kind": ["flow", "pause", "flow", "flow"],
        "start": [0.0, 0.5, 1.5, 0.0],
        "duration": [0.5, 1.0, 0.2, 0.9],
        "mass": [40.0, 0.0, 15.0, 60.0],
    })


def test_valid_table_round_trips(tmp_path):
    ev = FourStateModel(0.6, 0.8, 1.3, 70.0).sample(50, seed=0)
    for name in ("e.parquet", "e.csv"):
        write_events(ev, tmp_path / name)
        back = read_events(tmp_path / name)
        pd.testing.assert_frame_equal(back.drop(columns="censored"), validate_events(ev).drop(columns="censored"))
        assert not back.censored.any()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.drop(columns="kind"), "missing column.*kind"),
        (lambda d: d.assign(kind=["flow", "pause", "clog", "flow"]), r"row 2 \(flow_id=0, segment=2\).*unknown kind 'clog'"),
        (lambda d: d.assign(duration=[0.5, -1.0, 0.2, 0.9]), r"row 1 .*'duration' is negative"),
        (lambda d: d.assign(mass=[40.0, np.nan, 15.0, 60.0]), r"row 1 .*'mass' is NaN"),
        (lambda d: d.assign(segment=[0, 2, 3, 0]), r"row 1 .*numbered 0, 1, 2"),
        (lambda d: d.assign(kind=["flow", "flow", "flow", "flow"]), r"row 1 .*alternate"),
        (lambda d: d.iloc[:2], r"row 1 .*must end with a 'flow'"),
        (lambda d: d.assign(censored=[True, False, False, False]), r"row 0 .*only the last segment"),
        (lambda d: d.assign(flow_id=[0, 0, 0.5, 1]), r"row 2 .*'flow_id' must be an integer"),
    ],
)
def test_bad_tables_name_column_and_row(mutate, message):
    with pytest.raises(SchemaError, match=message):
        validate_events(mutate(_table()))


def test_censored_flow_may_end_on_a_pause():
    d = _table().iloc[:2].assign(censored=[False, True])
    assert validate_events(d).censored.tolist() == [False, True]


def test_reader_rejects_files_that_are_not_tables(tmp_path):
    bad = tmp_path / "e.parquet"
    bad.write_bytes(b"not parquet at all")
    with pytest.raises(DataFileError, match="e.parquet"):
        read_events(bad)
    with pytest.raises(DataFileError, match="no such file"):
        read_events(tmp_path / "missing.parquet")
    with pytest.raises(DataFileError, match="format"):
        write_events(_table(), tmp_path / "e.xlsx")


def test_written_files_have_ordinary_permissions(tmp_path):
    import os
    import stat

    ev = FourStateModel(0.6, 0.8, 1.3, 70.0).sample(5, seed=0)
    path = write_events(ev, tmp_path / "e.parquet")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
