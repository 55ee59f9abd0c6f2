"""Data files are data: HDF5 files carrying pickle payloads never run them.

Every payload here is an object whose unpickling creates a marker file (``io.open(marker, 'w')``).
A control test shows that pandas.read_hdf does run each of them; the readers of hopperflow and
every command that reads files must refuse the file (one line naming file, node and column or
attribute, exit status 2), leave the marker absent and write nothing at their --out paths.
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest

from hopperflow.cli import main
from hopperflow.errors import HopperflowError
from hopperflow.io._pickle import PickledValue, literal_pickle
from hopperflow.io.mass import read_mass
from hopperflow.io.series import SeriesWriter, open_series
from hopperflow.io.snapshots import read_snapshots
from hopperflow.io.tracks import iter_tracks, read_tracks


class Payload:
    """Unpickling it creates the file ``marker``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _payload(marker, protocol=0) -> bytes:
    return pickle.dumps(Payload(marker), protocol=protocol)


# ----------------------------------------------------------------------------- the tables
def _table(role: str) -> pd.DataFrame:
    n = 12
    frame = np.repeat(np.arange(4), 3)
    if role == "tracks":
        return pd.DataFrame({"frame": frame, "particle": np.tile([1, 2, 3], 4), "x": np.linspace(0, 20, n),
                             "y": np.linspace(0, 30, n), "diameter": 8.6})
    if role == "snapshots":
        return pd.DataFrame({"event_id": np.repeat([0, 1], 6), "frame": frame, "particle": np.tile([1, 2, 3], 4),
                             "x": np.linspace(-1, 1, n), "y": 0.5, "diameter": 1.0})
    if role == "mass":
        return pd.DataFrame({"flow_id": 0, "frame": np.arange(n), "t": np.arange(n) / 130, "mass": np.arange(n) * 0.5})
    raise AssertionError(role)


#: the column each role needs (the payload goes there)
NEEDED = {"tracks": "x", "snapshots": "x", "mass": "mass"}
#: a column each role may hold as a categorical
CATEGORICAL = {"tracks": "size_class", "snapshots": "outcome", "mass": "flow_id"}


def _object_column(df, col, marker):
    out = df.copy()
    values = np.empty(len(df), dtype=object)
    values[:] = [Payload(marker)] + list(df[col].iloc[1:])
    out[col] = values
    return out


def _poison(path, node, attr, marker, *, protocol=0, opaque=False):
    with h5py.File(path, "a") as h:
        raw = _payload(marker, protocol)
        h[node].attrs[attr] = np.void(raw) if opaque else np.bytes_(raw)


def _categorical(df, role):
    col = CATEGORICAL[role]
    if role == "tracks":
        return df.drop(columns="diameter").assign(size_class=pd.Categorical(np.where(df.index % 2, "S", "L")))
    if role == "snapshots":
        return df.assign(outcome=pd.Categorical(np.where(df["event_id"] == 0, "pause", "clog")))
    return df.assign(**{col: pd.Categorical(df[col])})


def _write(layout: str, role: str, path: Path, marker: Path) -> Path:
    """A hostile file of the given layout holding a table of the given role."""
    df = _table(role)
    col = NEEDED[role]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pandas' PerformanceWarning about pickling object columns
        if layout == "fixed-object-column":
            _object_column(df, col, marker).to_hdf(path, key="df", format="fixed")
        elif layout == "fixed-pickled-column-names":
            d = df.copy()
            d[Payload(marker)] = 1.0
            d.to_hdf(path, key="df", format="fixed")
        elif layout == "table-kind-attr":
            df.to_hdf(path, key="df", format="table")
            _poison(path, "df/table", "values_block_0_kind", marker)
        elif layout == "table-kind-attr-protocol4":
            df.to_hdf(path, key="df", format="table")
            _poison(path, "df/table", "values_block_1_kind", marker, protocol=4)
        elif layout == "table-kind-attr-opaque":
            df.to_hdf(path, key="df", format="table")
            _poison(path, "df/table", "values_block_0_kind", marker, protocol=2, opaque=True)
        elif layout == "table-non-index-axes":
            df.to_hdf(path, key="df", format="table")
            _poison(path, "df", "non_index_axes", marker)
        elif layout == "table-data-column-dtype":
            df.to_hdf(path, key="df", format="table", data_columns=True)
            _poison(path, "df/table", f"{col}_dtype", marker)
        elif layout == "table-categories":
            _categorical(df, role).to_hdf(path, key="df", format="table")
            with h5py.File(path, "a") as h:
                meta = [k for k in h["df/meta"]][0]
            _poison(path, f"df/meta/{meta}/meta/table", "values_dtype", marker)
        elif layout == "trackpy-frame-node":
            # trackpy.PandasHDFStore: one table per frame; one frame node is a hostile fixed frame
            with pd.HDFStore(path, "w") as st:
                for i, (f, g) in enumerate(df.groupby("frame")):
                    if i == 2:
                        st.put(f"Frame_{f}", _object_column(g, col, marker), format="fixed")
                    else:
                        st.put(f"Frame_{f}", g, format="table")
        elif layout == "trackpy-frame-attr":
            with pd.HDFStore(path, "w") as st:
                for f, g in df.groupby("frame"):
                    st.put(f"Frame_{f}", g, format="table")
            _poison(path, "Frame_3/table", "values_block_0_kind", marker)
        else:
            raise AssertionError(layout)
    return path


LAYOUTS = ["fixed-object-column", "fixed-pickled-column-names", "table-kind-attr", "table-kind-attr-protocol4",
           "table-kind-attr-opaque", "table-non-index-axes", "table-data-column-dtype", "table-categories",
           "trackpy-frame-node", "trackpy-frame-attr"]
ROLES = ["tracks", "snapshots", "mass"]
#: PyTables cannot read an opaque attribute at all, so that payload is not live under pandas; it is
#: kept as a case (another writer's pickle in an opaque attribute)
NOT_LIVE_UNDER_PANDAS = {"table-kind-attr-opaque"}


def _pandas_key(layout):
    return "Frame_2" if layout == "trackpy-frame-node" else "Frame_3" if layout == "trackpy-frame-attr" else "df"


@pytest.mark.parametrize("layout", [x for x in LAYOUTS if x not in NOT_LIVE_UNDER_PANDAS])
def test_control_pandas_runs_each_payload(layout, tmp_path):
    """The payloads are live: pandas.read_hdf (PyTables) unpickles them (this checks the test files)."""
    marker = tmp_path / "marker"
    path = _write(layout, "tracks", tmp_path / "t.h5", marker)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            pd.read_hdf(path, _pandas_key(layout))
        except Exception:
            pass  # the payload returns a file object where pandas expects something else
    assert marker.exists(), f"{layout}: the payload did not run under pandas; the test file is not hostile"


# ----------------------------------------------------------------------------- library readers
@pytest.fixture
def no_unpickling(monkeypatch):
    """Call it (after writing the files): from then on pickle, pandas' HDF5 readers and PyTables'
    open_file fail loudly if anything reaches them."""
    import tables

    def boom(*a, **k):
        raise AssertionError("a reader reached pickle / pandas HDF5 / PyTables")

    def arm():
        for mod, name in ((pickle, "loads"), (pickle, "load"), (pd, "read_hdf"), (pd, "HDFStore"),
                          (tables, "open_file")):
            monkeypatch.setattr(mod, name, boom)

    return arm


def _lib_readers(role, path):
    if role == "tracks":
        return [lambda: read_tracks(path), lambda: list(iter_tracks(path, chunk_rows=2)),
                lambda: list(iter_tracks(path, by="flow", chunk_rows=5)), lambda: read_tracks(path, frames=(2, 4))]
    if role == "snapshots":
        return [lambda: read_snapshots(path)]
    return [lambda: read_mass(path)]


@pytest.mark.parametrize("role", ROLES)
@pytest.mark.parametrize("layout", LAYOUTS)
def test_readers_refuse_without_running_the_payload(layout, role, tmp_path, no_unpickling):
    marker = tmp_path / "marker"
    path = _write(layout, role, tmp_path / f"{role}.h5", marker)
    no_unpickling()
    for read in _lib_readers(role, path):
        with pytest.raises(HopperflowError) as info:
            read()
        msg = str(info.value)
        assert "\n" not in msg and str(path) in msg
        assert "node '/" in msg, msg
        assert ("pickled" in msg and "refused" in msg) or "column names" in msg, msg
        assert "np.float64" not in msg and "np.int64" not in msg
    assert not marker.exists()


def test_messages_name_node_and_column(tmp_path):
    m = tmp_path / "marker"
    p = _write("fixed-object-column", "tracks", tmp_path / "a.h5", m)
    with pytest.raises(HopperflowError, match=r"a.h5: node '/df', column 'x': stored as pickled Python objects"):
        read_tracks(p)
    p = _write("table-kind-attr", "tracks", tmp_path / "b.h5", m)
    with pytest.raises(HopperflowError, match=r"b.h5: node '/df/table': attribute 'values_block_0_kind' holds a "
                                              r"pickled Python object \(it would import io.open\)"):
        read_tracks(p)
    p = _write("trackpy-frame-node", "tracks", tmp_path / "c.h5", m)
    with pytest.raises(HopperflowError, match=r"c.h5: node '/Frame_2', column 'x'"):
        read_tracks(p)
    assert not m.exists()


def test_unneeded_pickled_parts_are_never_read(tmp_path, no_unpickling):
    """A pickled column the track reader does not use, or a pickled attribute it does not need
    (``info``, ``index_cols``, ...), is left alone: the file reads, nothing runs."""
    marker = tmp_path / "marker"
    df = _table("tracks")
    snaps = _table("snapshots")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df.assign(notes=pd.Series([Payload(marker)] * len(df), dtype=object)).to_hdf(tmp_path / "n.h5", key="df")
        snaps.assign(notes=pd.Series([Payload(marker)] * len(snaps), dtype=object)).to_hdf(tmp_path / "s.h5", key="df")
    df.to_hdf(tmp_path / "i.h5", key="df", format="table")
    for attr in ("info", "index_cols", "data_columns", "values_cols"):
        _poison(tmp_path / "i.h5", "df", attr, marker)
    no_unpickling()
    assert read_tracks(tmp_path / "n.h5")["x"].tolist() == df["x"].tolist()
    # the snapshot table keeps every column: there the same column is refused
    with pytest.raises(HopperflowError, match="column 'notes': stored as pickled"):
        read_snapshots(tmp_path / "s.h5")
    assert read_tracks(tmp_path / "i.h5")["y"].tolist() == df["y"].tolist()
    assert not marker.exists()


def test_series_file_with_pickled_attributes(tmp_path, no_unpickling):
    marker = tmp_path / "marker"
    for attr in ("format", "settings", "params", "fps"):
        path = tmp_path / f"s_{attr}.h5"
        with SeriesWriter(path, fps=130.0) as w:
            w.append(0, np.arange(5.0), np.ones(5), np.zeros(5))
        _poison(path, "/", attr, marker)
    no_unpickling()
    for attr in ("format", "settings", "params", "fps"):
        path = tmp_path / f"s_{attr}.h5"
        with pytest.raises(HopperflowError, match=rf"s_{attr}.h5: node '/': attribute '{attr}' holds a pickled"):
            open_series(path)
    assert not marker.exists()


# ----------------------------------------------------------------------------- commands
def _helpers(tmp_path):
    """Valid companion files (events, mass series, tracks) for the commands that take several."""
    from hopperflow import FourStateModel
    from hopperflow.io.events import write_events

    ev = tmp_path / "events.csv"
    if not ev.exists():
        write_events(FourStateModel(p=0.6, tau_f=0.8, tau_p=1.2, m_f=70.0).sample(20, seed=1), ev)
        _table("mass").to_csv(tmp_path / "mass.csv", index=False)
        _table("tracks").to_csv(tmp_path / "tracks.csv", index=False)
    return ev, tmp_path / "mass.csv", tmp_path / "tracks.csv"


def _commands(role, path, out: Path, tmp_path):
    ev, mass, tracks = _helpers(tmp_path)
    outlet = ["--outlet-center", "10", "15", "--outlet-width", "30"]
    if role == "tracks":
        return [
            ["analyze", str(path), *outlet, "--out", str(out / "ev.parquet"), "--mass-out", str(out / "m.parquet")],
            ["analyze", str(path), *outlet, "--out", str(out / "ev.csv"), "--chunk-rows", "4", "--no-progress"],
            ["analyze", str(path), *outlet, "--out", str(out / "ev.csv"), "--chunk-rows", "4", "--by", "frame",
             "--no-progress", "--strict"],
            ["arches", str(path), "--mass", str(mass), "--events", str(ev), *outlet, "--out", str(out / "a.parquet")],
        ]
    if role == "snapshots":
        small = ["--outlet-center", "0", "0", "--outlet-width", "3"]
        return [
            ["arches", str(path), *small, "--out", str(out / "a.parquet"), "--plots", str(out / "figs")],
            ["predict-clog", str(path), *small, "--out", str(out / "p.csv")],
        ]
    return [
        ["stats", str(ev), "--mass", str(path), "--plots", str(out / "figs")],
        ["arches", str(tracks), "--mass", str(path), "--events", str(ev), "--outlet-center", "10", "15",
         "--outlet-width", "30", "--out", str(out / "a.parquet")],
        # analyze does not recognise an HDF5 mass series (it reads it as tracks; the header lacks
        # 'particle'): refused all the same, before any data is read
        ["analyze", str(path), "--outlet-center", "10", "15", "--outlet-width", "30", "--out", str(out / "ev.parquet")],
    ]


def _check_refused(argv, capfd, marker, out):
    rc = main(argv)
    cap = capfd.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == 2, (argv, cap.err)
    assert len(lines) == 1 and lines[0].startswith("error: "), (argv, cap.err)
    assert "Traceback" not in cap.err and "np.float64(" not in cap.err
    assert not marker.exists(), argv
    assert not any(out.iterdir()), (argv, list(out.iterdir()))  # nothing written, not even a temporary
    return lines[0]


@pytest.mark.parametrize("role", ROLES)
def test_every_command_refuses_every_hostile_file(role, tmp_path, capfd):
    marker = tmp_path / "marker"
    out = tmp_path / "out"
    out.mkdir()
    for layout in LAYOUTS:
        path = _write(layout, role, tmp_path / f"{layout}.h5", marker)
        for argv in _commands(role, path, out, tmp_path):
            line = _check_refused(argv, capfd, marker, out)
            assert f"{layout}.h5" in line, line


def test_series_commands_refuse_pickled_attributes(tmp_path, capfd):
    marker = tmp_path / "marker"
    out = tmp_path / "out"
    out.mkdir()
    path = tmp_path / "s.h5"
    with SeriesWriter(path, fps=130.0) as w:
        w.append(0, np.arange(5.0), np.ones(5), np.zeros(5))
    _poison(path, "/", "settings", marker, protocol=2)
    line = _check_refused(["plot-trajectory", "--series", str(path), "--flow", "0", "--out", str(out / "t.svg")],
                          capfd, marker, out)
    assert "attribute 'settings' holds a pickled Python object" in line


def test_console_script_in_a_fresh_process(tmp_path):
    """The installed entry point: exit status 2, one line on stderr (no HDF5 library diagnostics),
    and PyTables is never imported by the reading."""
    marker = tmp_path / "marker"
    out = tmp_path / "out"
    out.mkdir()
    path = _write("trackpy-frame-node", "tracks", tmp_path / "tp.h5", marker)
    code = ("import sys\nfrom hopperflow.cli import main\n"
            "rc = main(sys.argv[1:])\n"
            "assert 'tables' not in sys.modules, 'PyTables was imported'\n"
            "sys.exit(rc)\n")
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    res = subprocess.run([sys.executable, "-c", code, "analyze", str(path), "--outlet-center", "10", "15",
                          "--outlet-width", "30", "--out", str(out / "ev.parquet")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().count("\n") == 0 and res.stderr.startswith("error: "), res.stderr
    assert "node '/Frame_2', column 'x'" in res.stderr
    assert not marker.exists() and not any(out.iterdir())


# ----------------------------------------------------------------------------- benign stores still read
def test_benign_stores_read_as_pandas_reads_them(tmp_path, no_unpickling):
    """Multi-block fixed frames, table stores (values blocks, data columns, text, categoricals,
    datetimes) and trackpy's stores come back as pandas would read them (pandas is the reference,
    called before the readers are poisoned)."""
    rng = np.random.default_rng(3)
    n = 40
    df = pd.DataFrame({"frame": np.repeat(np.arange(8), 5), "particle": np.tile(np.arange(5), 8),
                       "x": rng.normal(size=n), "y": rng.normal(size=n).astype(np.float32),
                       "diameter": 8.6, "flag": rng.random(n) > 0.5, "small": rng.integers(0, 9, n).astype(np.int8)})
    rich = df.assign(size_class=pd.Categorical(rng.choice(["S", "M", "L"], n)), label=rng.choice(["a", "bb", "ccc"], n),
                     when=pd.Timestamp("2024-01-01") + pd.to_timedelta(np.arange(n), "s"))
    files = {"fixed.h5": (df, {"format": "fixed"}), "table.h5": (rich, {"format": "table"}),
             "dc.h5": (rich, {"format": "table", "data_columns": True}),
             "dc2.h5": (rich, {"format": "table", "data_columns": ["frame"]})}
    from hopperflow.io._hdf5 import read_hdf_table

    for name, (frame, kw) in files.items():
        frame.to_hdf(tmp_path / name, key="df", **kw)
    no_unpickling()
    for name, (frame, kw) in files.items():
        got = read_hdf_table(tmp_path / name)
        want = frame  # what was written is what pandas reads back
        pd.testing.assert_frame_equal(got.reset_index(drop=True), want.reset_index(drop=True), check_dtype=False,
                                      check_categorical=False, check_column_type=False)
        tr = read_tracks(tmp_path / name)
        assert tr["x"].tolist() == frame["x"].tolist() and tr["row"].tolist() == list(range(n))


def test_trackpy_stores(tmp_path):
    """Files written by trackpy itself (when installed): PandasHDFStore, -Big and -SingleNode."""
    tp = pytest.importorskip("trackpy")
    df = _table("tracks").assign(mass=1.0)
    for cls in (tp.PandasHDFStore, tp.PandasHDFStoreBig, tp.PandasHDFStoreSingleNode):
        path = tmp_path / f"{cls.__name__}.h5"
        with cls(str(path), mode="w") as s, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pandas' notice about track_times, from trackpy's put
            for _, g in df.groupby("frame"):
                s.put(g)
        got = read_tracks(path).sort_values(["frame", "particle"]).reset_index(drop=True)
        assert got["x"].tolist() == df["x"].tolist(), cls.__name__
        assert sorted(read_tracks(path, frames=(1, 3))["frame"].unique()) == [1, 2]


# ----------------------------------------------------------------------------- the pickle parser
def test_literal_pickle_refuses_code_at_every_protocol():
    for proto in range(pickle.HIGHEST_PROTOCOL + 1):
        with pytest.raises(PickledValue, match="io.open"):
            literal_pickle(_payload("m", proto))
        with pytest.raises(PickledValue):
            literal_pickle(pickle.dumps(np.arange(3), protocol=proto))
        with pytest.raises(PickledValue):
            literal_pickle(pickle.dumps([1, {"a": Payload("m")}], protocol=proto))
        value = [("x", 1), {"a": [None, True, 2.5, "z"]}, -(2 ** 70)]
        assert literal_pickle(pickle.dumps(value, protocol=proto)) == value
        if proto >= 3:  # bytes and sets: literals from protocol 3 and 4 on; before, they are calls
            value = [b"z", {1, 2}, frozenset({1})] if proto >= 4 else [b"z"]
            assert literal_pickle(pickle.dumps(value, protocol=proto)) == value


# ----------------------------------------------------------------------------- declared sizes, data elsewhere
#: rows every dataset of a crafted file declares: 16 GB of float64 per column, in a file of a few kB
BOMB_ROWS = 2_000_000_000
BOMB_LAYOUTS = ["root-columns", "group-columns", "pandas-table", "pandas-fixed", "compound"]


def _column_datasets(group, rows, names=("event_id", "frame", "particle", "x", "y", "diameter")):
    """gzip-compressed chunked datasets declaring ``rows`` rows; only their first chunk is written,
    so the file stays small and HDF5 hands back fill values for the rest."""
    small = _table("snapshots")
    for name in names:
        d = group.create_dataset(name, shape=(rows,), maxshape=(None,), dtype="f8", chunks=(1 << 16,),
                                 compression="gzip")
        d[: len(small)] = small[name].to_numpy(float)


def _inflate(h, name, rows):
    """Dataset ``name`` rewritten chunked and gzip-compressed with ``rows`` rows along its row axis,
    its values and attributes kept (the rest never written)."""
    old = h[name]
    data, attrs = old[()], dict(old.attrs)
    axis = 0 if old.ndim == 1 or attrs.get("transposed", 0) else 1
    shape = tuple(rows if i == axis else s for i, s in enumerate(old.shape))
    del h[name]
    d = h.create_dataset(name, shape=shape, maxshape=tuple(None if i == axis else s for i, s in enumerate(shape)),
                         dtype=data.dtype, chunks=tuple(1 << 16 if i == axis else s for i, s in enumerate(shape)),
                         compression="gzip")
    d[tuple(slice(0, s) for s in data.shape)] = data
    for k, v in attrs.items():
        d.attrs[k] = v


def _bomb(layout: str, path: Path, rows: int = BOMB_ROWS) -> Path:
    """A small file whose snapshot/track table declares ``rows`` rows in each column, in the layouts
    the readers read: the root's column datasets (issue 22's file), a group of them, a pandas
    "table" store, a pandas "fixed" store and a compound dataset."""
    snaps = _table("snapshots")
    if layout in ("root-columns", "group-columns"):
        with h5py.File(path, "w") as h:
            _column_datasets(h if layout == "root-columns" else h.create_group("df"), rows)
    elif layout == "pandas-table":
        snaps.to_hdf(path, key="df", format="table", complevel=9, complib="zlib")
        with h5py.File(path, "a") as h:
            h["df/table"].resize((rows,))
    elif layout == "pandas-fixed":
        snaps.to_hdf(path, key="df", format="fixed")
        with h5py.File(path, "a") as h:
            for k in [k for k in h["df"] if k.endswith("_values") or k == "axis1"]:
                _inflate(h, f"df/{k}", rows)
    elif layout == "compound":
        rec = snaps.to_records(index=False)
        with h5py.File(path, "w") as h:
            d = h.create_dataset("df", shape=(rows,), maxshape=(None,), dtype=rec.dtype, chunks=(1 << 14,),
                                 compression="gzip")
            d[: len(rec)] = rec
    else:
        raise AssertionError(layout)
    return path


def _run_measured(argv, tmp_path, *, address_space=4 << 30):
    """``python -m hopperflow ARGV`` in a fresh process: (exit status, stderr, peak resident bytes).

    The address-space limit only keeps a regression from taking the machine's memory (it would
    end in a MemoryError); what is measured is the child's own peak RSS, from wait4.
    """
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))
        resource.setrlimit(resource.RLIMIT_CPU, (300, 300))

    err = tmp_path / "stderr.txt"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "hopperflow", *argv], stdout=subprocess.DEVNULL, stderr=fh,
                                env=env, preexec_fn=limit)
        _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here; Popen must not wait for it
    peak = usage.ru_maxrss * (1 if sys.platform == "darwin" else 1024)
    return proc.returncode, err.read_text(), peak


def _bomb_commands(layout, path, out):
    key = [] if layout == "root-columns" else ["--key", "df"]
    small = ["--outlet-center", "0", "0", "--outlet-width", "3"]
    argvs = [["arches", str(path), *small, *key, "--out", str(out / "a.parquet")]]
    if layout != "root-columns":  # tracks are looked for under a key, not among the root's datasets
        argvs.append(["analyze", str(path), *small, *key, "--out", str(out / "ev.parquet")])
    return argvs


@pytest.mark.skipif(not hasattr(os, "wait4"), reason="needs wait4 and resource limits (POSIX)")
@pytest.mark.parametrize("layout", BOMB_LAYOUTS)
def test_declared_rows_beyond_the_file_are_refused_before_reading(layout, tmp_path):
    """Issue 22: six gzip datasets declaring 2e9 rows each (96 GB) in a file of kilobytes.  arches
    read them until the OOM killer stopped it at 24 GB; every command now refuses the file from
    shapes and item sizes alone, holding what it holds at start-up."""
    path = _bomb(layout, tmp_path / f"{layout}.h5")
    assert path.stat().st_size < 300_000
    out = tmp_path / "out"
    out.mkdir()
    for argv in _bomb_commands(layout, path, out):
        rc, err, peak = _run_measured(argv, tmp_path)
        lines = err.strip().splitlines()
        assert rc == 2, (argv, err)
        assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
        line = lines[0]
        assert f"{layout}.h5: node '/" in line and "column" in line, line
        assert f"{BOMB_ROWS} rows" in line and "over 1000 times its size" in line and "refused" in line, line
        assert peak < 1 << 30, (argv, peak)
        assert not any(out.iterdir())


def test_datasets_each_under_the_cap_are_refused_together(tmp_path):
    """Six datasets each declaring a fifth of what a small file may declare: any one of them
    reads, the six together (what the snapshot reader reads) are refused before any is read."""
    from hopperflow.io._budget import _FLOOR
    from hopperflow.io._hdf5 import open_h5, table_node

    rows = _FLOOR // 8 // 5
    path = tmp_path / "six.h5"
    with h5py.File(path, "w") as h:
        _column_datasets(h, rows)
    with open_h5(path) as f:
        assert len(table_node(f, "/", str(path)).read(["x"])) == rows
    with pytest.raises(HopperflowError) as info:
        read_snapshots(path)
    msg = str(info.value)
    # h5py lists a group's datasets in name order
    assert "\n" not in msg and f"six.h5: node '/', columns 'diameter', 'event_id', 'frame', 'particle', 'x', 'y', " \
        f"{rows} rows" in msg, msg
    assert "refused, nothing of it is read" in msg


def test_nodes_each_under_the_cap_are_refused_together(tmp_path):
    """A trackpy-style store of two frame nodes, each declaring a little over half of what the
    file may: the first is read, the second is refused before it is, naming its node."""
    from hopperflow.io._budget import _FLOOR

    rows = int(0.55 * _FLOOR) // 8 // 5
    path = tmp_path / "frames.h5"
    with h5py.File(path, "w") as h:
        for n in (0, 1):
            _column_datasets(h.create_group(f"Frame_{n}"), rows, names=("frame", "particle", "x", "y", "diameter"))
    with pytest.raises(HopperflowError, match=r"frames.h5: node '/Frame_1', columns 'frame', .*with what was read "
                                              r"from it before.*refused, nothing of it is read"):
        read_tracks(path)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the address space used from /proc")
def test_a_read_beyond_the_memory_is_refused(tmp_path):
    """Columns the file may declare (230 MB, under its cap) but the memory cannot take: with 200 MB
    of address space left, the reader refuses them from their declared size instead of running
    into a MemoryError or the OOM killer."""
    from hopperflow.io._budget import _FLOOR

    rows = _FLOOR // 8 // 7
    path = tmp_path / "wide.h5"
    with h5py.File(path, "w") as h:
        _column_datasets(h, rows)
    code = ("import os, resource, sys\n"
            "from hopperflow.errors import HopperflowError\n"
            "from hopperflow.io.snapshots import read_snapshots\n"
            "used = int(open('/proc/self/statm').read().split()[0]) * os.sysconf('SC_PAGE_SIZE')\n"
            "resource.setrlimit(resource.RLIMIT_AS, (used + (200 << 20), resource.getrlimit(resource.RLIMIT_AS)[1]))\n"
            "try:\n    read_snapshots(sys.argv[1])\nexcept HopperflowError as exc:\n    print(exc)\n")
    res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120)
    msg = res.stdout.strip()
    assert res.returncode == 0 and "\n" not in msg, (res.stdout, res.stderr)
    assert f"wide.h5: node '/', columns 'diameter', 'event_id', 'frame', 'particle', 'x', 'y', {rows} rows: " in msg, msg
    assert "too large to read into memory (" in msg and "available" in msg and msg.endswith("nothing of it is read"), msg


def test_series_file_declaring_more_than_it_holds(tmp_path):
    """A series file whose one flow declares 2e9 frames (its datasets grown, never written) is
    refused when opened, before a frame is read."""
    path = tmp_path / "s.h5"
    with SeriesWriter(path, fps=130.0) as w:
        w.append(0, np.arange(5.0), np.ones(5), np.zeros(5))
    with h5py.File(path, "a") as h:
        for name in ("mass", "x", "y"):
            h[name].resize((BOMB_ROWS,))
        del h["offsets"]
        h["offsets"] = np.array([0, BOMB_ROWS], np.int64)
    with pytest.raises(HopperflowError, match=rf"s.h5: node '/', datasets 'flow_id', .*{BOMB_ROWS} frames: 26 GB "
                                              r"declared in a file of .*refused, nothing of it is read"):
        open_series(path)


def _move_out(path: Path, name: str) -> Path:
    """Dataset ``name`` of ``path`` rewritten with HDF5 external raw storage: same values, type and
    attributes, its bytes in a second file beside it (returned)."""
    raw = path.with_suffix(".raw")
    with h5py.File(path, "a") as h:
        old = h[name]
        data, attrs = old[()], dict(old.attrs)
        del h[name]
        d = h.create_dataset(name, shape=data.shape, dtype=data.dtype,
                             external=[(str(raw), 0, h5py.h5f.UNLIMITED)])
        d[()] = data
        for k, v in attrs.items():
            d.attrs[k] = v
    with h5py.File(path, "r") as h:  # the file is valid: h5py reads the values from the other file
        assert h[name].id.get_create_plist().get_external_count() == 1
        np.testing.assert_array_equal(h[name][()], data)
    return raw


@pytest.mark.parametrize("role", ROLES)
def test_external_raw_storage_is_refused(role, tmp_path, capfd):
    """A dataset whose bytes live in another file (``external=`` storage) is refused like an
    external link, by the library readers and every command, naming file and dataset."""
    path = tmp_path / f"{role}.h5"
    _table(role).to_hdf(path, key="df", format="table")
    raw = _move_out(path, "df/table")
    want = f"{role}.h5: node '/df/table' keeps its data in another file (HDF5 external storage: '"
    for read in _lib_readers(role, path):
        with pytest.raises(HopperflowError) as info:
            read()
        msg = str(info.value)
        assert msg.startswith(f"{path}: node '/df/table' keeps its data in another file"), msg
        assert "\n" not in msg and raw.name in msg and msg.endswith("'); refused"), msg
    out = tmp_path / "out"
    out.mkdir()
    for argv in _commands(role, path, out, tmp_path):
        line = _check_refused(argv, capfd, tmp_path / "marker", out)
        assert want in line, line


def test_external_raw_storage_in_other_layouts(tmp_path, capfd):
    """A column dataset of a group, or a block of a pandas "fixed" store, kept elsewhere."""
    df = _table("tracks")
    cols = tmp_path / "cols.h5"
    with h5py.File(cols, "w") as h:
        for c in df.columns:
            h[f"tracks/{c}"] = df[c].to_numpy()
    _move_out(cols, "tracks/x")
    fixed = tmp_path / "fixed.h5"
    df.to_hdf(fixed, key="df", format="fixed")
    _move_out(fixed, "df/block0_values")
    out = tmp_path / "out"
    out.mkdir()
    for path, node in ((cols, "/tracks/x"), (fixed, "/df/block0_values")):
        with pytest.raises(HopperflowError, match=rf"node '{node}' keeps its data in another file"):
            read_tracks(path)
        line = _check_refused(["analyze", str(path), "--outlet-center", "10", "15", "--outlet-width", "30",
                               "--out", str(out / "ev.parquet")], capfd, tmp_path / "marker", out)
        assert f"{path.name}: node '{node}' keeps its data in another file" in line, line
