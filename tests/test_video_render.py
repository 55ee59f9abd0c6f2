"""The virtual camera: image model, coordinates, frame selection, outputs written atomically, CLI."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("tifffile")
pytest.importorskip("imageio")

from hopperflow.cli import main  # noqa: E402
from hopperflow.video import Camera, ImageModel, open_video, render_frames, render_run, true_positions  # noqa: E402
from hopperflow.video.clip import clip_dir  # noqa: E402


def one_disk(x=(20.0, 20.0), y=20.0, d=8.6, particle=1):
    return pd.DataFrame({"frame": np.arange(len(x)), "particle": particle, "x": list(x), "y": y, "diameter": d})


CAM = Camera.from_field(0.0, 0.0, 40.0, 40.0, pixel_scale=0.2)


def test_lit_disk_with_darker_rim_on_dark_background():
    img = dict(render_frames(one_disk(), CAM, model=ImageModel.preset("clean")))[0].astype(float)
    c, r = CAM.to_pixels(20.0, 20.0)
    c, r = int(round(c)), int(round(r))
    rad = 8.6 / 2 / 0.2
    centre = img[r, c]
    rim = img[r, c + int(rad - 2)]
    bg = img[5, 5]
    assert centre > rim > bg
    assert centre == pytest.approx(0.8 * 255, abs=12)
    assert bg == pytest.approx(0.08 * 255, abs=2)
    # the disk's area (above half-way between background and body) is its true area within 5%
    area = (img > (centre + bg) / 2).sum() * 0.2 ** 2
    assert 0.8 * np.pi * 4.3 ** 2 < area < 1.02 * np.pi * 4.3 ** 2


def test_coordinates_y_up_to_image():
    cam = Camera.from_field(10.0, -5.0, 50.0, 35.0, pixel_scale=0.5, y_up=True)
    assert cam.to_pixels(10.0, 35.0) == (0.0, 0.0)
    assert cam.to_pixels(50.0, -5.0) == (80.0, 80.0)
    assert cam.to_image_mm(30.0, 15.0) == (20.0, 20.0)
    img = dict(render_frames(one_disk(x=(20.0,), y=25.0), cam, model=ImageModel.preset("clean")))[0]
    rr, cc = np.nonzero(img > 120)
    assert cc.mean() == pytest.approx(20.0, abs=0.2) and rr.mean() == pytest.approx(20.0, abs=0.2)


def test_motion_blur_spreads_along_motion_only():
    track = one_disk(x=(14.0, 20.0, 26.0))          # 30 px per frame along x
    sharp = dict(render_frames(track, CAM, model=ImageModel.preset("clean")))[1].astype(float)
    blurred = dict(render_frames(track, CAM, model=ImageModel.preset("clean").replace(exposure=1.0)))[1].astype(float)
    c, r = (int(round(v)) for v in CAM.to_pixels(20.0, 20.0))

    def width(profile):                             # the footprint: 10% above the background
        return (profile > profile.min() + 0.1 * (profile.max() - profile.min())).sum()

    assert width(blurred[r, :]) > width(sharp[r, :]) + 20      # smeared over ~30 px along x
    assert abs(width(blurred[:, c]) - width(sharp[:, c])) <= 2  # not across
    assert blurred[r, c - 28] > sharp[r, c - 28] + 20           # light where the grain was before the frame
    # the exposure is centred on the frame time: the smear's centre is the true position
    cols = np.nonzero(blurred[r, :] > (blurred[r].max() + blurred[r].min()) / 2)[0]
    assert cols.mean() == pytest.approx(c, abs=1.0)


def test_noise_is_seeded_per_frame_and_lighting_is_uneven():
    track = one_disk(x=(20.0,) * 6)
    model = ImageModel()
    all_frames = dict(render_frames(track, CAM, model=model, seed=3))
    part = dict(render_frames(track, CAM, model=model, seed=3, frames=(2, 4)))
    assert sorted(part) == [2, 3]
    assert all((part[k] == all_frames[k]).all() for k in part)           # any range gives the same pixels
    assert not (all_frames[0] == all_frames[1]).all()                     # noise differs between frames
    other = dict(render_frames(track, CAM, model=model, seed=4, frames=(0, 1)))
    assert not (other[0] == all_frames[0]).all()
    flat = dict(render_frames(pd.DataFrame({"frame": [0], "particle": [1], "x": [-50.0], "y": [-50.0],
                                            "diameter": [6.0]}), CAM,
                              model=ImageModel.preset("clean").replace(vignette=0.3)))[0].astype(float)
    assert flat[100, 100] > flat[2, 2] + 2                                # vignette: darker corners


def test_fps_and_true_positions():
    track = one_disk(x=(10.0, 20.0, 30.0))
    frames = dict(render_frames(track, CAM, model=ImageModel.preset("clean"), fps=260.0))
    assert sorted(frames) == [0, 1, 2, 3, 4]                             # twice the frames
    tp = true_positions(track, CAM, fps=260.0)
    assert tp["x"].tolist() == pytest.approx([10.0, 15.0, 20.0, 25.0, 30.0])
    assert tp["y"].tolist() == pytest.approx([20.0] * 5)                # image y of y_up 20 in a 0..40 field


def test_render_run_tiff_and_png(tmp_path):
    out = tmp_path / "clip.tif"
    res = render_run(clip_dir(), out, frames=(10, 14), model=ImageModel.preset("mild"), seed=1)
    assert res.n_frames == 4 and out.exists() and res.sidecar.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []     # no temporary left
    info = json.loads(res.sidecar.read_text())
    assert info["frames"] == [10, 14] and info["pixel_scale"] == 0.2
    assert info["outlet_center_mm"] == pytest.approx([45.0, 50.0])     # (129, 0) in a field x>=84, y<=50
    src = open_video(out)
    assert len(src) == 4 and src.shape == (res.camera.height, res.camera.width) == (315, 451)
    png = tmp_path / "frames"
    render_run(clip_dir(), png, frames=(10, 12), seed=1)
    assert sorted(p.name for p in png.iterdir()) == ["frame_0000000.png", "frame_0000001.png"]
    # the same frames, whatever the container
    assert (open_video(png).read(1) == src.read(1)).all()


def test_cli_render(tmp_path, capsys):
    out = tmp_path / "v.tif"
    rc = main(["dem", "render", str(clip_dir()), "--out", str(out), "--frames", "0:3", "--preset", "hard",
               "--noise", "0.03", "--no-progress"])
    assert rc == 0 and out.exists()
    assert "outlet centre (image)" in capsys.readouterr().out
    info = json.loads((tmp_path / "v.tif.json").read_text())
    assert info["image_model"]["read_noise"] == 0.03 and info["image_model"]["exposure"] == 1.0


@pytest.mark.parametrize("args, words", [
    (["--frames", "5000:6000"], "selects no frame"),
    (["--pixel-scale", "-1"], "pixel_scale"),
    (["--roi", "0", "0", "10", "10"], "outlet"),
])
def test_cli_render_bad_input(tmp_path, capsys, args, words):
    out = tmp_path / "v.tif"
    rc = main(["dem", "render", str(clip_dir()), "--out", str(out), "--no-progress", *args])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1 and words in err
    assert list(tmp_path.iterdir()) == []


def test_cli_render_not_a_run(tmp_path, capsys):
    rc = main(["dem", "render", str(tmp_path), "--out", str(tmp_path / "v.tif"), "--no-progress"])
    assert rc == 2 and "not a virtual-hopper run folder" in capsys.readouterr().err
