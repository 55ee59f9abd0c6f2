"""Mass series tables: round trip and bad input."""
import numpy as np
import pandas as pd
import pytest

from hopperflow.errors import DataFileError, SchemaError
from hopperflow.io.mass import MASS_COLUMNS, read_mass, validate_mass, write_mass


def _series():
    return pd.DataFrame({"flow_id": [1, 1, 1, 0, 0], "frame": [10, 11, 12, 3, 4],
                         "t": [0.0, 1 / 130, 2 / 130, 0.0, 1 / 130], "mass": [0.0, 0.4, 0.3, 0.0, -0.1]})


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_round_trip_sorted(tmp_path, suffix):
    path = write_mass(_series(), tmp_path / f"m{suffix}")
    got = read_mass(path)
    assert list(got.columns) == list(MASS_COLUMNS)
    assert got["flow_id"].tolist() == [0, 0, 1, 1, 1]
    np.testing.assert_allclose(got["mass"], [0.0, -0.1, 0.0, 0.4, 0.3])  # a decrease is allowed


def test_bad_tables(tmp_path):
    with pytest.raises(SchemaError, match=r"missing column\(s\) t"):
        validate_mass(_series().drop(columns="t"))
    with pytest.raises(SchemaError, match="row 1: column 'frame' must be an integer"):
        validate_mass(_series().assign(frame=[10, 11.5, 12, 3, 4]))
    with pytest.raises(DataFileError, match="unknown mass-series format"):
        write_mass(_series(), tmp_path / "m.txt")
    (tmp_path / "junk.parquet").write_bytes(b"not parquet")
    with pytest.raises(DataFileError, match="junk.parquet: not a readable mass series"):
        read_mass(tmp_path / "junk.parquet")
    with pytest.raises(DataFileError, match="no such file"):
        read_mass(tmp_path / "none.csv")


def test_atomic_write_removes_the_leftovers_of_dead_writers_only(tmp_path):
    import os
    import subprocess
    import sys

    from hopperflow.io._atomic import atomic_path

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    pid_dead = int(dead.stdout)
    stale = tmp_path / f".a.txt.{pid_dead}.x1.txt.part"
    live = tmp_path / f".a.txt.{os.getppid()}.x2.txt.part"  # our parent is alive
    other = tmp_path / f".b.txt.{pid_dead}.x3.txt.part"  # another name: not this write's business
    for p in (stale, live, other):
        p.write_text("half")
    with atomic_path(tmp_path / "a.txt") as tmp:
        tmp.write_text("whole")
    assert (tmp_path / "a.txt").read_text() == "whole"
    assert not stale.exists() and live.exists() and other.exists()
