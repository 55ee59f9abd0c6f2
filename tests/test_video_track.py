"""hopperflow track against the truth it was rendered from, resumption, processes, bad input.

The clip is the shipped one (true virtual-hopper tracks, :mod:`hopperflow.video.clip`) drawn by the
virtual camera.  Tolerances: recall and precision >= 99%, position RMS below 0.05 d_S, size
classes >= 99% right, at most 1 identity swap per 1000 grain-frames, M(t) within 1 m_L of the
true tracks' M(t) at every frame, the same events.  Measured values (docs/video.md) are far
inside these; the margins cover other platforms' libraries.
"""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("trackpy")
pytest.importorskip("skimage")
pytest.importorskip("sklearn")
pytest.importorskip("tifffile")

from hopperflow.cli import main  # noqa: E402
from hopperflow.pipeline import TrackMetadata  # noqa: E402
from hopperflow.video import Camera, ImageModel, open_video, recording_frames, render_run, true_positions  # noqa: E402
from hopperflow.video.accuracy import compare_events, compare_mass, score_tracking  # noqa: E402
from hopperflow.video.classify import SizeClassifier  # noqa: E402
from hopperflow.video.clip import clip_dir  # noqa: E402
from hopperflow.video.track import parts_dir, track_video  # noqa: E402
from hopperflow.errors import DataFileError, ParameterError  # noqa: E402

# a field a little larger than the region of interest the tests track (margin 2 d_L)
FIELD = (129.0 - 40.0, -12.9, 129.0 + 40.0, 40.0)


def render(tmp, name, frames, preset, field=FIELD):
    res = render_run(clip_dir(), tmp / name, frames=frames, roi=field, model=ImageModel.preset(preset), seed=5)
    return res.path, json.loads(res.sidecar.read_text())


def truth_of(info):
    cam = Camera(**info["camera"])
    tr = recording_frames(pd.read_parquet(clip_dir() / "tracks.parquet"))
    a, b = info["frames"]
    t = true_positions(tr, cam, frames=(a, b), origin=0)
    t["frame"] -= a
    return t


def track(path, info, out, **kw):
    kw.setdefault("margin", 2 * 8.6)
    return track_video(path, out, pixel_scale=info["pixel_scale"], outlet_center=info["outlet_center_mm"],
                       outlet_width=info["outlet_width_mm"], **kw)


def region_of(res, s):
    r0, r1, c0, c1 = res.roi
    return (c0 * s, r0 * s, (c1 - 1) * s, (r1 - 1) * s)


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """150 frames of flow (mild noise and blur), tracked on two processes."""
    tmp = tmp_path_factory.mktemp("short")
    path, info = render(tmp, "short.tif", (0, 150), "mild")
    res = track(path, info, tmp / "tracks.parquet", processes=2, chunk_frames=50)
    return tmp, path, info, res, pd.read_parquet(tmp / "tracks.parquet"), truth_of(info)


def test_tracks_table_is_what_the_pipeline_reads(short):
    tmp, path, info, res, tk, _ = short
    assert list(tk.columns[:5]) == ["frame", "particle", "x", "y", "diameter"]
    assert set(np.round(tk["diameter"].unique(), 6)) <= {6.0, 7.4, 8.6}
    assert tk.groupby("particle")["diameter"].nunique().max() == 1            # one class per track
    assert not tk.duplicated(["frame", "particle"]).any()
    assert tk["frame"].min() == 0 and tk["frame"].max() == 149
    assert not parts_dir(tmp / "tracks.parquet").exists()                     # parts removed after success
    assert res.timings["processes"] == 2 and res.n_frames == 150
    assert len(res.classes["classes"]) == 3
    for c in res.classes["classes"]:                                          # the ambiguity report
        assert {"diameter", "apparent_mean", "apparent_sd", "n", "ambiguous", "misclassified"} <= set(c)
        assert c["ambiguous"] < 0.05


def test_accuracy_against_truth(short):
    _, _, info, res, tk, truth = short
    sc = score_tracking(tk, truth, region=region_of(res, info["pixel_scale"]))
    assert sc["recall"] >= 0.99 and sc["precision"] >= 0.99
    assert sc["rms_dS"] < 0.05
    assert sc["class_right"] >= 0.99
    assert sc["swaps_per_1000"] <= 1.0


def test_mass_within_one_grain_every_frame(short):
    _, _, info, _, tk, truth = short
    meta = TrackMetadata(outlet_center=tuple(info["outlet_center_mm"]), outlet_width=info["outlet_width_mm"])
    cm = compare_mass(tk, truth, meta)
    assert cm["final_true"] > 10                                              # grains did flow
    assert cm["max_abs"] < 1.0


def test_resume_gives_the_same_tracks(short, tmp_path, monkeypatch):
    _, path, info, _, _, _ = short
    out = tmp_path / "t.parquet"
    import hopperflow.video.track as T

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(T, "_classify_and_write", boom)
    with pytest.raises(KeyboardInterrupt):
        track(path, info, out, processes=1, chunk_frames=20, frames=(0, 40))
    assert not out.exists() and len(list(parts_dir(out).glob("features_*.parquet"))) == 2
    monkeypatch.undo()
    res = track(path, info, out, processes=1, chunk_frames=20, frames=(0, 40))
    assert res.resumed_chunks == 2
    fresh = track(path, info, tmp_path / "u.parquet", processes=2, chunk_frames=20, frames=(0, 40))
    assert fresh.resumed_chunks == 0
    pd.testing.assert_frame_equal(pd.read_parquet(out), pd.read_parquet(tmp_path / "u.parquet"))
    # a parts folder of other settings is refused
    monkeypatch.setattr(T, "_classify_and_write", boom)
    with pytest.raises(KeyboardInterrupt):
        track(path, info, out, processes=1, chunk_frames=20, frames=(0, 20))
    monkeypatch.undo()
    with pytest.raises(ParameterError, match="other settings"):
        track(path, info, out, processes=1, chunk_frames=10, frames=(0, 20))


def test_cli_track_then_analyze(short, tmp_path, capsys):
    _, path, info, _, _, _ = short
    out = tmp_path / "cli.parquet"
    oc = info["outlet_center_mm"]
    rc = main(["track", str(path), "--pixel-scale", "0.2", "--diameters", "6.0", "7.4", "8.6", "--fps", "130",
               "--outlet-center", str(oc[0]), str(oc[1]), "--outlet-width", str(info["outlet_width_mm"]),
               "--frames", "0:60", "--workers", "1", "--out", str(out), "--json"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["n_frames"] == 60 and rep["n_tracks"] > 50
    rc = main(["analyze", str(out), "--fps", "130", "--outlet-center", str(oc[0]), str(oc[1]),
               "--outlet-width", str(info["outlet_width_mm"]), "--out", str(tmp_path / "ev.parquet")])
    assert rc == 0 and (tmp_path / "ev.parquet").exists()


@pytest.mark.slow
def test_same_events_as_the_true_tracks(tmp_path):
    """The whole clip (a flow, a 3.3 s pause, a flow, a 0.4 s pause, a flow) at the harder noise/blur
    level (the milder one is the short clip above; both levels on the whole clip: docs/video.md)."""
    # the field is the region tracked (margin 2 d_L around the semicircle), so nothing else is drawn
    path, info = render(tmp_path, "clip.tif", (0, 800), "hard", field=(129.0 - 33.8, -12.9, 129.0 + 33.8, 33.8))
    res = track(path, info, tmp_path / "t.parquet", processes=2)
    tk = pd.read_parquet(tmp_path / "t.parquet")
    truth = truth_of(info)
    meta = TrackMetadata(outlet_center=tuple(info["outlet_center_mm"]), outlet_width=info["outlet_width_mm"])
    cm = compare_mass(tk, truth, meta)
    assert cm["max_abs"] < 1.0
    ev = compare_events(tk, truth, meta)
    assert ev["same"], (ev["truth"], ev["tracked"])
    assert ev["truth"]["kind"].tolist() == ["flow", "pause", "flow", "pause", "flow"]
    assert ev["max_start_diff_s"] <= 2 / 130
    sc = score_tracking(tk, truth, region=region_of(res, info["pixel_scale"]))
    assert sc["recall"] >= 0.99 and sc["class_right"] >= 0.99 and sc["swaps_per_1000"] <= 1.0


# ----------------------------------------------------------------------------------------- bad input

def _no_output(tmp_path, out):
    assert not out.exists() and not parts_dir(out).exists()
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def _cli_fails(tmp_path, capsys, video, *extra, words):
    out = tmp_path / "t.parquet"
    rc = main(["track", str(video), "--pixel-scale", extra[0] if extra else "0.2", "--out", str(out), "--no-progress",
               *extra[1:]])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert words in err, err
    _no_output(tmp_path, out)


def test_undecodable_video(tmp_path, capsys):
    bad = tmp_path / "bad.tif"
    bad.write_bytes(b"II*\x00" + bytes(range(256)) * 4)
    _cli_fails(tmp_path, capsys, bad, words="cannot be decoded")
    mp4 = tmp_path / "bad.mp4"
    mp4.write_bytes(b"\x00\x01garbage" * 100)
    _cli_fails(tmp_path, capsys, mp4, words="cannot be decoded")


def test_frames_of_differing_sizes(tmp_path, capsys):
    import imageio.v3 as iio

    d = tmp_path / "frames"
    d.mkdir()
    for k, shape in enumerate([(60, 80), (60, 80), (61, 80)]):
        iio.imwrite(d / f"f{k:03d}.png", np.zeros(shape, dtype=np.uint8))
    _cli_fails(tmp_path, capsys, d, words="differing sizes")
    import tifffile

    with tifffile.TiffWriter(tmp_path / "mixed.tif") as tw:
        tw.write(np.zeros((60, 80), np.uint8))
        tw.write(np.zeros((50, 80), np.uint8))
    _cli_fails(tmp_path, capsys, tmp_path / "mixed.tif", words="differing sizes")


def test_pixel_scale_that_matches_no_diameter(short, tmp_path, capsys):
    _, path, _, _, _, _ = short
    # 0.1 mm/px: every grain looks half its size; no 6.0-8.6 mm class fits
    _cli_fails(tmp_path, capsys, path, "0.1", "--frames", "0:20", words="no grain matches any of the diameters")


def test_empty_region_of_interest(short, tmp_path, capsys):
    _, path, info, _, _, _ = short
    _cli_fails(tmp_path, capsys, path, "0.2", "--roi", "500", "500", "600", "600", words="region of interest")
    # a region inside the frame where there is no grain (below the floor, left of the outlet)
    _cli_fails(tmp_path, capsys, path, "0.2", "--roi", "0", "46", "10", "52", "--frames", "0:20",
               words="no grain found")


def test_classifier_reports_and_refuses():
    rng = np.random.default_rng(1)
    sizes = np.concatenate([rng.normal(d - 0.3, 0.25, 2000) for d in (6.0, 7.4, 8.6)])
    c = SizeClassifier.fit(sizes)
    amb = [r["ambiguous"] for r in c.report]
    assert 0.0 < amb[1] < 0.2 and amb[1] >= amb[0]        # the middle class has two neighbours
    with pytest.raises(ParameterError, match="no grain matches"):
        SizeClassifier.fit(sizes / 2)


def test_video_file_through_imageio(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v3 as iio

    frames = np.stack([np.full((64, 80), 20 * k, np.uint8) for k in range(8)])
    iio.imwrite(tmp_path / "a.mp4", frames, fps=10, codec="libx264", macro_block_size=16)
    src = open_video(tmp_path / "a.mp4")
    assert len(src) == 8 and src.shape == (64, 80)
    for i in (5, 2, 7):                                       # out of order: the decoder restarts
        assert src.read(i).mean() == pytest.approx(20 * i, abs=3)
    assert src.read(3, (10, 20, 0, 5)).shape == (10, 5)


def test_reader_reads_only_the_region(tmp_path):
    import tifffile

    a = np.arange(5 * 40 * 50, dtype=np.uint16).reshape(5, 40, 50)
    tifffile.imwrite(tmp_path / "s.tif", a)
    src = open_video(tmp_path / "s.tif")
    assert len(src) == 5 and src.shape == (40, 50)
    np.testing.assert_array_equal(src.read(3, (10, 20, 5, 25)), a[3, 10:20, 5:25])
    with pytest.raises(DataFileError, match="no such file"):
        open_video(tmp_path / "missing.tif")


def test_free_fall_keeps_identities(tmp_path):
    """Columns of grains released one by one and falling freely (g at 130 fps): they reach 13 mm
    (2 d_S) per frame at the bottom; the velocity predictor keeps every grain on one track."""
    from hopperflow.video import VideoWriter, render_frames

    g = 9.81e3 / 130.0 ** 2                       # mm per frame^2
    rows, pid = [], 0
    for ci, x in enumerate((20.0, 30.0, 40.0, 50.0, 60.0)):
        for k in range(10):
            t0, y0 = 3 * k + ci, 60.0 + 10.0 * k
            for f in range(50):
                y = y0 - 0.5 * g * max(f - t0, 0) ** 2
                if y < -10:
                    break
                rows.append((f, pid, x, y, (6.0, 7.4, 8.6)[(k + ci) % 3]))
            pid += 1
    tr = pd.DataFrame(rows, columns=["frame", "particle", "x", "y", "diameter"])
    cam = Camera.from_field(10.0, 0.0, 70.0, 100.0, pixel_scale=0.2)
    with VideoWriter(tmp_path / "ff.tif") as w:
        for _, img in render_frames(tr, cam, model=ImageModel.preset("mild").replace(exposure=0.1), seed=2):
            w.write(img)
    res = track_video(tmp_path / "ff.tif", tmp_path / "ff.parquet", pixel_scale=0.2, processes=1)
    tk = pd.read_parquet(tmp_path / "ff.parquet")
    sc = score_tracking(tk, true_positions(tr, cam), region=(1.0, 1.0, 59.0, 99.0))
    assert res.n_tracks == pid == 50
    assert sc["recall"] == 1.0 and sc["precision"] == 1.0 and sc["swaps"] == 0 and sc["breaks"] == 0
    assert sc["class_right"] == 1.0


def test_frame_that_cannot_be_decoded_midway(tmp_path, capsys):
    """A PNG whose header is fine but whose data is cut: found by a worker after chunks were written;
    exit 2 and nothing kept."""
    frames = tmp_path / "frames"
    res = render_run(clip_dir(), frames, frames=(0, 40), roi=FIELD, seed=1)
    bad = sorted(frames.iterdir())[37]                  # not one of the 12 frames probed up front
    bad.write_bytes(bad.read_bytes()[:200])
    oc = res.info["outlet_center_mm"]
    out = tmp_path / "t.parquet"
    rc = main(["track", str(frames), "--pixel-scale", "0.2", "--outlet-center", str(oc[0]), str(oc[1]),
               "--outlet-width", str(res.info["outlet_width_mm"]), "--chunk-frames", "10", "--workers", "1",
               "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1 and "cannot be decoded" in err, err
    assert "frame_0000037" in err
    _no_output(tmp_path, out)


def test_without_the_video_extra_one_line(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "trackpy", None)          # as if hopperflow[video] were not installed
    rc = main(["track", str(tmp_path / "v.tif"), "--pixel-scale", "0.2", "--out", str(tmp_path / "t.parquet")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "hopperflow[video]" in err and "trackpy" in err
    rc = main(["dem", "render", str(clip_dir()), "--out", str(tmp_path / "v.tif"), "--no-progress"])
    assert rc == 2 and "hopperflow[video]" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
