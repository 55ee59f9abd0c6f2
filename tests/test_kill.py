"""SIGKILL in the middle of a run: the outputs hold only complete files (or none under a final
name), and a rerun gives results identical to an uninterrupted run.

The kill is deterministic: the child process runs the command with a hook that, at a chosen point
of the writing (the k-th rename of a finished file into the output folder, or a series file after
its n-th flush of data), creates a signal file and waits; the test kills it with SIGKILL as soon as
the signal file appears.  No wall-clock sleep decides where the run stops.

(``dem run`` is covered in ``tests/test_dem_run.py`` with the same hook.)
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest

CHILD = r"""
import os, sys, time
out = os.environ.get("HF_KILL_DIR", "")
signal_file = os.environ.get("HF_KILL_SIGNAL", "")

def stop_here():
    open(signal_file, "w").close()
    time.sleep(600)  # the test kills us here

at = int(os.environ.get("HF_KILL_AT_RENAME", "0"))
name = os.environ.get("HF_KILL_AT_NAME", "")
if at or name:
    real, seen = os.replace, [0]
    def replace(src, dst, *a, **k):
        if os.path.abspath(str(dst)).startswith(out):
            seen[0] += 1
            if seen[0] == at or (name and os.path.basename(str(dst)) == name):
                stop_here()
        return real(src, dst, *a, **k)
    os.replace = replace
flushes = int(os.environ.get("HF_KILL_AT_FLUSH", "0"))
if flushes:
    from hopperflow.io import series
    series._FLUSH = 20_000  # flush often: the file on disk holds part of the ensemble
    real_flush, n = series.SeriesWriter._flush, [0]
    def flush(self):
        real_flush(self)
        self._h5.flush()
        n[0] += 1
        if n[0] == flushes:
            stop_here()
    series.SeriesWriter._flush = flush
from hopperflow.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _run(argv, *, env_extra=None, kill=False, cwd=None, timeout=300):
    env = {**os.environ, "PYTHONWARNINGS": "ignore", **(env_extra or {})}
    cmd = [sys.executable, "-c", CHILD, *map(str, argv)]
    if not kill:
        res = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
        assert res.returncode == 0, res.stderr[-2000:]
        return res
    sig = Path(env["HF_KILL_SIGNAL"])
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not sig.exists():
        if proc.poll() is not None:
            raise AssertionError(f"the run ended before the kill point (exit {proc.returncode}): "
                                 f"{proc.stderr.read()[-2000:]}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError("the kill point was never reached")
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return proc


def _final_files(folder: Path) -> list[Path]:
    """Files under final names (not the hidden temporaries of an atomic write)."""
    return sorted(p for p in folder.rglob("*") if p.is_file() and not p.name.startswith("."))


def _temporaries(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob(".*.part") if p.is_file())


def _kill_env(tmp_path, out, **at):
    env = {"HF_KILL_DIR": str(out.resolve()), "HF_KILL_SIGNAL": str(tmp_path / f"signal-{len(list(tmp_path.iterdir()))}")}
    env.update({k: str(v) for k, v in at.items()})
    return env


def _series_equal(a: Path, b: Path):
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert sorted(fa.keys()) == sorted(fb.keys())
        for k in fa.keys():
            np.testing.assert_array_equal(fa[k][...], fb[k][...])
        for k in ("format", "version", "fps", "params"):
            assert fa.attrs[k] == fb.attrs[k], k
        # the settings name the output paths, which differ between the two folders
        assert fa.attrs["settings"].replace(str(a.parent), "") == fb.attrs["settings"].replace(str(b.parent), "")


@pytest.mark.parametrize("where", ["series mid-write", "events renamed, series not yet"])
def test_simulate_series_killed_then_rerun(where, tmp_path):
    argv = lambda out: ["simulate", "--preset", "paper-D3.86", "--flows", 300, "--seed", 3, "--no-progress",
                        "--out", out / "events.parquet", "--series", out / "series.h5"]
    ref = tmp_path / "ref"
    ref.mkdir()
    _run(argv(ref))
    out = tmp_path / "out"
    out.mkdir()
    at = {"HF_KILL_AT_FLUSH": 2} if where == "series mid-write" else {"HF_KILL_AT_RENAME": 1}
    _run(argv(out), env_extra=_kill_env(tmp_path, out, **at), kill=True)
    finals = _final_files(out)
    # killed mid-run: no file under a final name, or only complete ones
    for p in finals:
        if p.suffix == ".parquet":
            pd.read_parquet(p)
        else:
            from hopperflow.io.series import open_series

            open_series(p).close()
    assert (out / "series.h5") not in finals  # the series is renamed last
    assert _temporaries(out), "the killed run left no temporary: the kill came too late"
    _run(argv(out))
    pd.testing.assert_frame_equal(pd.read_parquet(out / "events.parquet"), pd.read_parquet(ref / "events.parquet"))
    _series_equal(out / "series.h5", ref / "series.h5")
    assert _temporaries(out) == []  # the rerun removed the killed writer's leftovers


def test_analyze_mass_out_killed_then_rerun(tmp_path):
    from hopperflow.pipeline import synthetic_recording

    rec = synthetic_recording(schedules=[[(0, 60), (120, 200)], [(0, 80)]], seed=4, n_static=2)
    rec.tracks.to_parquet(tmp_path / "tracks.parquet", index=False)
    cx, cy = rec.meta.outlet_center
    argv = lambda out: ["analyze", tmp_path / "tracks.parquet", "--outlet-center", cx, cy, "--outlet-width",
                        rec.meta.outlet_width, "--out", out / "events.parquet", "--mass-out", out / "mass.parquet"]
    ref = tmp_path / "ref"
    ref.mkdir()
    _run(argv(ref))
    out = tmp_path / "out"
    out.mkdir()
    _run(argv(out), env_extra=_kill_env(tmp_path, out, HF_KILL_AT_RENAME=2), kill=True)  # events done, mass not
    assert _final_files(out) == [out / "events.parquet"]
    pd.testing.assert_frame_equal(pd.read_parquet(out / "events.parquet"), pd.read_parquet(ref / "events.parquet"))
    assert [p.name.startswith(".mass.parquet.") for p in _temporaries(out)] == [True]
    _run(argv(out))
    for name in ("events.parquet", "mass.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(out / name), pd.read_parquet(ref / name))
    assert _temporaries(out) == []


def test_sweep_killed_then_resumed(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text('[base]\npreset = "paper-D3.86"\nflows = 100\nseed = 1\nt_max = 60.0\n\n'
                    '[grid]\noutlet_width = [3.3, 3.86]\n')
    argv = lambda out: ["sweep", "--grid", grid, "--out", out, "--serial", "--no-progress"]
    ref = tmp_path / "ref"
    _run(argv(ref))
    out = tmp_path / "out"
    out.mkdir()
    # rename 1: grid.json; rename 2: the first point; killed before the second point is renamed
    _run(argv(out), env_extra=_kill_env(tmp_path, out, HF_KILL_AT_RENAME=3), kill=True)
    finals = _final_files(out)
    points = [p for p in finals if p.parent.name == "points"]
    assert (out / "grid.json") in finals and len(points) == 1 and len(finals) == 2, finals
    assert not (out / "sweep.parquet").exists()
    for p in finals:
        json.loads(p.read_text())  # complete
    _run(argv(out))
    pd.testing.assert_frame_equal(pd.read_parquet(out / "sweep.parquet"), pd.read_parquet(ref / "sweep.parquet"))
    assert sorted(p.name for p in (out / "points").iterdir() if not p.name.startswith(".")) == \
        sorted(p.name for p in (ref / "points").iterdir())


@pytest.mark.slow
def test_reproduce_killed_then_rerun(tmp_path):
    # a small run: 200 flows at the main outlet, 60 at each other one (about 20 s on two cores)
    argv = lambda out: ["reproduce", "--quick", "--flows", 200, "--outlet-flows", 60, "--seed", 5, "--no-progress",
                        "--out", out]
    ref = tmp_path / "ref"
    _run(argv(ref))
    out = tmp_path / "out"
    # killed after the main outlet's series file is in place, before any result is written
    out.mkdir()
    _run(argv(out), env_extra=_kill_env(tmp_path, out, HF_KILL_AT_RENAME=1), kill=True)
    finals = _final_files(out)
    assert not (out / "results.json").exists() and not (out / "report.html").exists()
    for p in finals:
        if p.suffix == ".h5":
            from hopperflow.io.series import open_series

            open_series(p).close()  # complete
    _run(argv(out))
    a, b = (json.loads((d / "results.json").read_text()) for d in (ref, out))
    for d in (a, b):
        d["_meta"].pop("timings_s")
    assert a == b
    assert _temporaries(out) == []
