"""A bad-input battery (hypothesis) for the readers and the commands that read files.

The rule: a file that cannot be used gives one line that names the file (and the column and row
where there is one), exit status 2, no traceback, plain numbers (never ``np.float64(...)``), and
nothing written or half-written at the --out paths.  A defect that makes one flow unusable skips
that flow with a warning naming the row; ``--strict`` makes it an error.
"""
from __future__ import annotations

import contextlib
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hopperflow.cli import main
from hopperflow.errors import HopperflowError
from hopperflow.io.events import read_events
from hopperflow.io.mass import read_mass
from hopperflow.io.series import SeriesWriter, open_series
from hopperflow.io.snapshots import read_snapshots
from hopperflow.io.tracks import iter_tracks, read_tracks
from hopperflow.model.presets import load_params
from hopperflow.pipeline import synthetic_recording
from hopperflow.sweep import read_grid

FAST = settings(max_examples=15, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
FEW = settings(FAST, max_examples=8)
NUMPY_REPR = re.compile(r"np\.(float|int|uint|bool|str)\w*\(")
PRESET = (Path(__file__).resolve().parents[1] / "src/hopperflow/data/presets/paper-D3.86.toml").read_text()


# ----------------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def rec():
    """Two short flows (5,000 rows), analysed in milliseconds."""
    return synthetic_recording(schedules=[[(0, 40)], [(0, 40)]], seed=6, n_static=1, lead_in=0.1, tail=0.3)


@contextlib.contextmanager
def _folder():
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "out").mkdir()
        yield d


def _write(df: pd.DataFrame, path: Path) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if path.suffix == ".csv":
            df.to_csv(path, index=False)
        elif path.suffix == ".parquet":
            df.to_parquet(path, index=False)
        else:
            df.to_hdf(path, key="df", format="table")
    return path


def _run(argv, capfd):
    capfd.readouterr()
    rc = main([str(a) for a in argv])
    cap = capfd.readouterr()
    return rc, cap.err


def _refused(argv, capfd, out: Path, *must) -> str:
    """Run a command that must refuse its input; returns its one line."""
    rc, err = _run(argv, capfd)
    lines = err.strip().splitlines()
    assert rc == 2, (argv, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), (argv, err)
    assert "Traceback" not in err and not NUMPY_REPR.search(err), err
    for text in must:
        assert text in lines[0], (text, lines[0])
    assert not any(out.iterdir()), f"written despite the error: {sorted(p.name for p in out.iterdir())}"
    return lines[0]


def _lib_ok_or_refused(read):
    """A reader either returns or raises a one-line HopperflowError; nothing else."""
    try:
        read()
    except HopperflowError as exc:
        msg = str(exc)
        assert "\n" not in msg and not NUMPY_REPR.search(msg), msg
        return msg
    return None


def _analyze(rec, path, out, *extra):
    cx, cy = rec.meta.outlet_center
    return ["analyze", path, "--outlet-center", cx, cy, "--outlet-width", rec.meta.outlet_width,
            "--out", out / "events.parquet", "--mass-out", out / "mass.csv", *extra]


# ----------------------------------------------------------------------------- random bytes
def _readers(path: Path):
    s = path.suffix
    out = []
    if s in (".csv", ".parquet", ".h5"):
        out += [lambda: read_tracks(path), lambda: list(iter_tracks(path, chunk_rows=100)),
                lambda: read_snapshots(path), lambda: read_mass(path)]
    if s in (".csv", ".parquet"):
        out.append(lambda: read_events(path))
    if s == ".h5":
        out.append(lambda: open_series(path))
    if s == ".toml":
        out += [lambda: load_params(path), lambda: read_grid(path)]
    return out


@FAST
@given(data=st.binary(max_size=3000), suffix=st.sampled_from([".csv", ".parquet", ".h5", ".toml"]),
       magic=st.booleans())
def test_random_bytes_every_reader(data, suffix, magic):
    head = {".parquet": b"PAR1", ".h5": b"\x89HDF\r\n\x1a\n", ".csv": b"frame,particle,x,y,diameter\n",
            ".toml": b"x0 = "}[suffix] if magic else b""
    with _folder() as d:
        path = d / f"f{suffix}"
        path.write_bytes(head + data)
        for read in _readers(path):
            _lib_ok_or_refused(read)


@FEW
@given(data=st.binary(min_size=1, max_size=2000), suffix=st.sampled_from([".csv", ".parquet", ".h5"]))
def test_random_bytes_every_command(data, suffix, rec, capfd):
    with _folder() as d:
        out = d / "out"
        path = d / f"f{suffix}"
        path.write_bytes((b"PAR1" if suffix == ".parquet" else b"") + data)
        for argv in (_analyze(rec, path, out),
                     ["arches", path, "--outlet-center", 0, 0, "--outlet-width", 3, "--out", out / "a.parquet"],
                     ["stats", path, "--plots", out / "figs"]):
            rc, err = _run(argv, capfd)
            if rc != 0:  # random bytes as CSV can parse (one odd column): then a missing column is named
                lines = err.strip().splitlines()
                assert rc == 2 and len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0], err
                assert not any(out.iterdir())


# ----------------------------------------------------------------------------- truncated files
@FAST
@given(fmt=st.sampled_from(["csv", "parquet", "h5"]), frac=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_track_files(fmt, frac, rec, capfd):
    with _folder() as d:
        out = d / "out"
        full = _write(rec.tracks, d / f"full.{fmt}")
        data = full.read_bytes()
        cut = d / f"cut.{fmt}"
        cut.write_bytes(data[: int(len(data) * frac)])
        msg = _lib_ok_or_refused(lambda: read_tracks(cut))
        kept = data[: int(len(data) * frac)]
        # a CSV cut at a line end, or inside the last field of a line, is a shorter valid table
        undetectable = fmt == "csv" and b"\n" in kept and (kept.endswith(b"\n") or kept.rsplit(b"\n", 1)[-1].count(b",")
                                                          == kept.split(b"\n", 1)[0].count(b","))
        if not undetectable:
            assert msg is not None and f"cut.{fmt}" in msg, msg
        rc, err = _run(_analyze(rec, cut, out, "--strict"), capfd)
        if msg is not None:
            assert rc == 2, err
            lines = err.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("error: ") and f"cut.{fmt}" in lines[0], err
            assert not any(out.iterdir())


def test_truncated_csv_names_the_row(rec, tmp_path, capfd):
    text = rec.tracks.head(50).to_csv(index=False)
    (tmp_path / "cut.csv").write_text(text[: text.rstrip("\n").rfind(",") - 3])  # mid-line, a field short
    (tmp_path / "out").mkdir()
    _refused(_analyze(rec, tmp_path / "cut.csv", tmp_path / "out"), capfd, tmp_path / "out",
             "cut.csv: row 49: the file is cut short")
    ms = pd.DataFrame({"flow_id": 0, "frame": np.arange(20), "t": np.arange(20) / 130, "mass": np.arange(20) * 0.9})
    text = ms.to_csv(index=False)
    (tmp_path / "m.csv").write_text(text[: text.rstrip("\n").rfind(",") - 1])
    _refused(["analyze", tmp_path / "m.csv", "--out", tmp_path / "out" / "e.parquet"], capfd, tmp_path / "out",
             "m.csv: row 19: the file is cut short")


@FAST
@given(frac=st.floats(0.0, 1.0))
def test_truncated_toml(frac):
    text = PRESET[: int(len(PRESET) * frac)]
    grid = '[base]\npreset = "paper-D3.86"\nflows = 10\n\n[grid]\noutlet_width = [3.3, 3.86]\n'
    with _folder() as d:
        (d / "p.toml").write_text(text)
        (d / "g.toml").write_text(grid[: int(len(grid) * frac)])
        _lib_ok_or_refused(lambda: load_params(d / "p.toml"))
        _lib_ok_or_refused(lambda: read_grid(d / "g.toml"))


def test_truncated_toml_commands(tmp_path, capfd):
    out = tmp_path / "out"
    out.mkdir()
    (tmp_path / "p.toml").write_text(PRESET[:60])  # inside the comment: no keys at all
    (tmp_path / "q.toml").write_text(PRESET.split("tau0")[0] + "tau0 = 0.01")  # a key cut short
    (tmp_path / "g.toml").write_text('[base]\npreset = "paper-D3.86"\nflows = 1')
    _refused(["simulate", "--params", tmp_path / "p.toml", "--flows", 5, "--out", out / "e.parquet"], capfd, out,
             "p.toml", "missing key")
    _refused(["qsd", "--params", tmp_path / "q.toml"], capfd, out, "q.toml")
    _refused(["sweep", "--grid", tmp_path / "g.toml", "--out", out / "sweep", "--serial", "--no-progress"], capfd,
             out, "g.toml")


# ----------------------------------------------------------------------------- empty and header-only files
@pytest.mark.parametrize("fmt", ["csv", "parquet", "h5"])
@pytest.mark.parametrize("what", ["empty", "header"])
def test_empty_and_header_only_files(fmt, what, rec, tmp_path, capfd):
    out = tmp_path / "out"
    out.mkdir()
    tables = {"tracks": rec.tracks,
              "snapshots": pd.DataFrame({"event_id": [0], "frame": [1], "particle": [2], "x": [0.0], "y": [0.5],
                                         "diameter": [1.0]}),
              "mass": pd.DataFrame({"flow_id": [0], "frame": [0], "t": [0.0], "mass": [0.0]})}
    paths = {}
    for name, df in tables.items():
        p = tmp_path / f"{name}.{fmt}"
        if what == "empty":
            p.write_bytes(b"")
        elif fmt == "h5":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                df.iloc[:0].to_hdf(p, key="df", format="fixed")  # pandas writes no empty 'table' node
        else:
            _write(df.iloc[:0], p)
        paths[name] = p
    _refused(_analyze(rec, paths["tracks"], out), capfd, out, paths["tracks"].name)
    _refused(["arches", paths["snapshots"], "--outlet-center", 0, 0, "--outlet-width", 3, "--out", out / "a.parquet"],
             capfd, out, paths["snapshots"].name)
    # (an empty file has no header to tell a mass series from tracks: it goes to the tracks reader)
    _refused(["analyze", paths["mass"], "--out", out / "e.parquet"] if fmt != "h5" and what == "header" else
             _analyze(rec, paths["mass"], out), capfd, out, paths["mass"].name)
    if fmt != "h5":
        _refused(["stats", paths["mass"]], capfd, out, paths["mass"].name)
    for read in (lambda: read_tracks(paths["tracks"]), lambda: read_snapshots(paths["snapshots"]),
                 lambda: read_mass(paths["mass"])):
        assert _lib_ok_or_refused(read) is not None
    for p in paths.values():
        for read in _readers(p):
            _lib_ok_or_refused(read)


def test_empty_series_and_toml(tmp_path, capfd):
    out = tmp_path / "out"
    out.mkdir()
    (tmp_path / "s.h5").write_bytes(b"")
    _refused(["plot-trajectory", "--series", tmp_path / "s.h5", "--flow", 0, "--out", out / "t.svg"], capfd, out, "s.h5")
    with SeriesWriter(tmp_path / "none.h5", fps=130.0):
        pass  # a series file with no flow
    _refused(["plot-trajectory", "--series", tmp_path / "none.h5", "--flow", 0, "--out", out / "t.svg"], capfd, out,
             "none.h5")
    (tmp_path / "p.toml").write_text("")
    _refused(["simulate", "--params", tmp_path / "p.toml", "--out", out / "e.parquet"], capfd, out, "p.toml")
    (tmp_path / "g.toml").write_text("")
    _refused(["sweep", "--grid", tmp_path / "g.toml", "--out", out / "sweep", "--serial"], capfd, out, "g.toml")


# ----------------------------------------------------------------------------- defects in a track table
def _defect(df: pd.DataFrame, kind: str, r: int):
    """(table with one defect at row r, the row the message must name, the column, text)."""
    df = df.reset_index(drop=True).copy()
    if kind == "nan_x":
        df.loc[r, "x"] = np.nan
        return df, r, "x", "NaN"
    if kind == "inf_y":
        df.loc[r, "y"] = np.inf
        return df, r, "y", "inf"
    if kind == "text_x":
        df["x"] = df["x"].map(repr).astype(object)
        df.loc[r, "x"] = "12.5.0"
        return df, r, "x", "12.5.0"
    if kind == "fractional_frame":
        df["frame"] = df["frame"].astype(float)
        df.loc[r, "frame"] = df.loc[r, "frame"] + 0.5
        return df, r, "frame", ".5"
    if kind == "negative_frame":
        df.loc[r, "frame"] = -3
        return df, r, "frame", "-3"
    if kind == "negative_diameter":
        df.loc[r, "diameter"] = -abs(df.loc[r, "diameter"])
        return df, r, "diameter", "matches no grain class"
    if kind == "zero_diameter":
        df.loc[r, "diameter"] = 0.0
        return df, r, "diameter", "matches no grain class"
    if kind == "nan_particle":
        df["particle"] = df["particle"].astype(float)
        df.loc[r, "particle"] = np.nan
        return df, r, "particle", "NaN"
    if kind == "duplicate":
        df = pd.concat([df.iloc[: r + 1], df.iloc[[r]], df.iloc[r + 1:]], ignore_index=True)
        return df, r + 1, "particle", "duplicate (frame, particle) row"
    raise AssertionError(kind)


TRACK_DEFECTS = ["nan_x", "inf_y", "text_x", "fractional_frame", "negative_frame", "negative_diameter",
                 "zero_diameter", "nan_particle", "duplicate"]


def test_strict_stops_at_a_duplicate_row(rec, tmp_path, capfd):
    bad, row, col, text = _defect(rec.tracks, "duplicate", 100)
    (tmp_path / "out").mkdir()
    path = _write(bad, tmp_path / "dup.csv")
    _refused(_analyze(rec, path, tmp_path / "out", "--strict"), capfd, tmp_path / "out", f"row {row}:", text)


@FAST
@given(kind=st.sampled_from(TRACK_DEFECTS), fmt=st.sampled_from(["csv", "parquet", "h5"]), where=st.floats(0, 1))
def test_track_defect_named_by_file_column_and_row(kind, fmt, where, rec, capfd):
    tracks = rec.tracks.reset_index(drop=True)
    r = int(where * (len(tracks) - 1))
    bad, row, col, text = _defect(tracks, kind, r)
    with _folder() as d:
        out = d / "out"
        path = _write(bad, d / f"tracks.{fmt}")
        # --strict: an error naming the file, the row and the column; nothing written
        _refused(_analyze(rec, path, out, "--strict"), capfd, out, f"tracks.{fmt}", f"row {row}:",
                 f"column {col!r}", text)
        # without: the flow of that row is skipped with a warning, the other flow goes on, and the
        # exit status says that a flow was skipped
        rc, err = _run(_analyze(rec, path, out), capfd)
        assert rc == 3, err
        assert "1 flow(s) skipped" in err
        warn = [x for x in err.splitlines() if x.startswith("warning: ")]
        assert len(warn) == 1 and f"row {row}:" in warn[0] and f"column {col!r}" in warn[0] and "skipped" in warn[0]
        assert not NUMPY_REPR.search(err), err
        ev = pd.read_parquet(out / "events.parquet")
        assert ev["flow_id"].nunique() == 1 and int(ev["flow_id"].iloc[0]) == 1 - int(bad.loc[row, "flow_id"])
        assert text in warn[0], warn[0]


@FEW
@given(factor=st.sampled_from([1000.0, 0.001]), fmt=st.sampled_from(["csv", "parquet"]))
def test_units_off_by_1000(factor, fmt, rec, capfd):
    t = rec.tracks.assign(x=rec.tracks.x * factor, y=rec.tracks.y * factor, diameter=rec.tracks.diameter * factor)
    with _folder() as d:
        out = d / "out"
        path = _write(t, d / f"mm.{fmt}")
        _refused(_analyze(rec, path, out, "--strict"), capfd, out, f"mm.{fmt}", "row 0:", "column 'diameter'",
                 "check --pixel-scale")
        # the diameters fixed by --pixel-scale, the outlet (given in the old unit) is now out of view
        _refused(_analyze(rec, path, out, "--pixel-scale", 1 / factor), capfd, out, "outlet_center",
                 "outside the field of view", "check the units")


def test_x_and_y_swapped(rec, tmp_path, capfd):
    out = tmp_path / "out"
    out.mkdir()
    path = _write(rec.tracks.rename(columns={"x": "y", "y": "x"}), tmp_path / "swapped.parquet")
    _refused(_analyze(rec, path, out), capfd, out, "swapped.parquet", "outside the field of view", "x/y order")


@FEW
@given(seed=st.integers(0, 2 ** 16))
def test_frames_out_of_order_give_the_same_events(seed, rec, capfd):
    with _folder() as d:
        out = d / "out"
        _write(rec.tracks, d / "sorted.csv")
        _write(rec.tracks.sample(frac=1.0, random_state=seed), d / "shuffled.csv")
        rc, err = _run(_analyze(rec, d / "sorted.csv", out), capfd)
        assert rc == 0, err
        ref = pd.read_parquet(out / "events.parquet")
        rc, err = _run(_analyze(rec, d / "shuffled.csv", out), capfd)
        assert rc == 0, err
        assert "goes back" in err and "sorted" in err and not NUMPY_REPR.search(err)
        pd.testing.assert_frame_equal(pd.read_parquet(out / "events.parquet"), ref)


@FEW
@given(col=st.sampled_from(["frame", "particle", "x", "y", "diameter"]))
def test_wrong_dtypes_in_whole_columns(col, rec, capfd):
    """A column of booleans, dates or text where numbers are expected."""
    t = rec.tracks.copy()
    t[col] = pd.Timestamp("2024-01-01") if col in ("x", "diameter") else "g" + t[col].astype(str)
    with _folder() as d:
        out = d / "out"
        path = _write(t, d / "t.parquet")
        rc, err = _run(_analyze(rec, path, out, "--strict"), capfd)
        if col == "particle":  # any hashable id is a track id
            assert rc == 0, err
            return
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and "t.parquet" in lines[0] and f"column {col!r}" in lines[0], err
        assert not NUMPY_REPR.search(err) and not any(out.iterdir())


# ----------------------------------------------------------------------------- snapshot tables
def _snapshots():
    return pd.DataFrame({"event_id": np.repeat([0, 1, 2], 4), "frame": np.repeat([5, 9, 14], 4),
                         "particle": np.tile([1, 2, 3, 4], 3), "x": np.tile([-1.5, -0.5, 0.5, 1.5], 3), "y": 0.5,
                         "diameter": 1.0, "outcome": np.repeat(["pause", "clog", "pause"], 4)})


SNAPSHOT_DEFECTS = {
    "nan_event": ("event_id", np.nan, "must be an integer"),
    "fractional_frame": ("frame", 5.5, "must be an integer"),
    "zero_diameter": ("diameter", 0.0, "must be > 0"),
    "negative_diameter": ("diameter", -1.0, "must be > 0"),
    "text_x": ("x", "left", "must be a number"),
    "bad_outcome": ("outcome", "stuck", "must be 'pause' or 'clog'"),
    "duplicate": ("particle", None, "duplicate (event_id, frame, particle)"),
}


@FAST
@given(kind=st.sampled_from(sorted(SNAPSHOT_DEFECTS)), r=st.integers(1, 11), fmt=st.sampled_from(["csv", "parquet", "h5"]))
def test_snapshot_defect_named_by_file_column_and_row(kind, r, fmt, capfd):
    df = _snapshots()
    col, value, text = SNAPSHOT_DEFECTS[kind]
    if kind == "duplicate":
        df.loc[r, "particle"] = df.loc[r - 1, "particle"] if r % 4 else df.loc[r + 1, "particle"]
    else:
        if isinstance(value, str) and df[col].dtype.kind in "iuf":
            df[col] = df[col].map(repr)  # a text column (one type per column, as files hold them)
        elif isinstance(value, float) and df[col].dtype.kind in "iu":
            df[col] = df[col].astype(float)
        df.loc[r, col] = value
    with _folder() as d:
        out = d / "out"
        path = _write(df, d / f"snaps.{fmt}")
        line = _refused(["arches", path, "--outlet-center", 0, 0, "--outlet-width", 3, "--out", out / "a.parquet"],
                        capfd, out, f"snaps.{fmt}", text)
        assert re.search(r"row \d+ \(event_id=", line) and (kind == "duplicate" or f"column {col!r}" in line), line
        rows = {int(x) for x in re.findall(r"row (\d+) ", line)}
        assert rows & {r, r - 1, r + 1}, line


# ----------------------------------------------------------------------------- mass series
MASS_DEFECTS = {"nan_mass": ("mass", np.nan, "must be a finite number"), "inf_t": ("t", np.inf, "must be a finite number"),
                "fractional_frame": ("frame", 3.5, "must be an integer"), "text_mass": ("mass", "heavy", "must be")}


@FAST
@given(kind=st.sampled_from(sorted(MASS_DEFECTS) + ["duplicate", "gap"]), r=st.integers(1, 38),
       fmt=st.sampled_from(["csv", "parquet", "h5"]))
def test_mass_series_defects(kind, r, fmt, capfd):
    ms = pd.DataFrame({"flow_id": np.repeat([0, 1], 20), "frame": np.r_[np.arange(20), np.arange(20)],
                       "t": np.r_[np.arange(20), np.arange(20)] / 130, "mass": np.r_[np.arange(20), np.arange(20)] * 0.9})
    if kind == "duplicate":
        ms = pd.concat([ms.iloc[: r + 1], ms.iloc[[r]], ms.iloc[r + 1:]], ignore_index=True)
        row, text = r + 1, "duplicate"
    elif kind == "gap":
        r = r if r % 20 not in (0, 19) else 5
        ms = ms.drop(index=r).reset_index(drop=True)
        row, text = r, "must be consecutive"
    else:
        col, value, text = MASS_DEFECTS[kind]
        if isinstance(value, str):
            ms[col] = ms[col].map(repr)
        elif ms[col].dtype.kind in "iu":
            ms[col] = ms[col].astype(float)
        ms.loc[r, col] = value
        row = r
    with _folder() as d:
        out = d / "out"
        path = _write(ms, d / f"mass.{fmt}")
        with pytest.raises(HopperflowError) as info:
            read_mass(path)
        msg = str(info.value)
        assert f"mass.{fmt}: row {row}" in msg and text in msg and not NUMPY_REPR.search(msg), msg
        if fmt != "h5":  # analyze recognises a mass series by its columns in CSV and Parquet
            _refused(["analyze", path, "--out", out / "e.parquet"], capfd, out, f"row {row}", text)


# ----------------------------------------------------------------------------- series files
@FEW
@given(name=st.sampled_from(["offsets", "flow_id", "mass", "x"]), how=st.sampled_from(["text", "short", "2d"]))
def test_damaged_series_file(name, how, capfd):
    import h5py

    with _folder() as d:
        out = d / "out"
        path = d / "s.h5"
        with SeriesWriter(path, fps=130.0) as w:
            for i in range(3):
                w.append(i, np.arange(10.0), np.ones(10), np.zeros(10))
        with h5py.File(path, "a") as h:
            old = h[name][...]
            del h[name]
            h[name] = {"text": old.astype("S8"), "short": old[:-1], "2d": np.stack([old, old])}[how]
        with pytest.raises(HopperflowError, match="s.h5"):
            open_series(path)
        _refused(["plot-trajectory", "--series", path, "--flow", 0, "--out", out / "t.svg"], capfd, out, "s.h5")
