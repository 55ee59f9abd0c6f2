"""The virtual hopper's screen options (issue 15) on LAMMPS, CI-sized.

The background vibration's direction and spectrum as LAMMPS evaluates them (no run needed), a
broadband background and the ``previous_arch`` restart protocol through short runs, and resuming
such a run.
"""
import json
import math

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("lammps")

from hopperflow.dem import run_dem  # noqa: E402
from hopperflow.dem.config import G  # noqa: E402
from hopperflow.dem.hopper import VirtualHopper  # noqa: E402

from test_dem_run import small_config  # noqa: E402


def _bare(cfg, seed=1):
    """A hopper with its box, fixes and variables but no grains (cheap)."""
    h = VirtualHopper(cfg, np.random.default_rng(seed))
    if cfg.vibration.background_spectrum == "broadband":
        h.noise = h._draw_noise()
    h.t0 = 1.2345
    h._create_box()
    h.nwall = 0
    h._setup_common()
    return h


@pytest.mark.parametrize("direction, angle, expect", [
    ("angle", 30.0, lambda s, c: (math.cos(math.radians(30)) * s, -G + math.sin(math.radians(30)) * s)),
    ("horizontal", 30.0, lambda s, c: (s, -G)),
    ("vertical", 0.0, lambda s, c: (0.0, -G + s)),
    ("both", 0.0, lambda s, c: (s, -G - c)),
])
def test_sine_background_directions(direction, angle, expect):
    cfg = small_config().replace(vibration={"background_direction": direction, "background_angle_deg": angle,
                                            "background_gamma": 0.2, "background_frequency": 30.0})
    h = _bare(cfg)
    try:
        w = 2 * math.pi * 30.0
        ab = 0.2 * G
        gx, gy = expect(ab * math.sin(w * h.t0), ab * math.cos(w * h.t0))
        assert h.lmp.extract_variable("gx") == pytest.approx(gx, abs=1e-9)
        assert h.lmp.extract_variable("gy") == pytest.approx(gy, abs=1e-9)
    finally:
        h.close()


@pytest.mark.parametrize("direction, axes", [("angle", {"a"}), ("horizontal", {"x"}), ("vertical", {"y"}),
                                             ("both", {"x", "y"})])
def test_broadband_background_is_the_drawn_multisine(direction, axes):
    cfg = small_config().replace(vibration={"background_direction": direction, "background_spectrum": "broadband",
                                            "background_gamma": 0.05, "background_components": 12})
    h = _bare(cfg)
    try:
        assert set(h.noise) == axes
        want = h.background_signal(h.t0)
        amp = 0.05 * G
        for name in axes:  # the per-frame polynomial at the frame's first step
            assert h.lmp.extract_variable(f"bn{name}") == pytest.approx(float(want[name]), abs=2e-3 * amp)
    finally:
        h.close()


@pytest.mark.slow
def test_broadband_and_previous_arch_run_and_resume(tmp_path):
    cfg = small_config().replace(vibration={"background_spectrum": "broadband", "background_direction": "both",
                                            "background_gamma": 0.03},
                                 protocol={"restart": "previous_arch"})
    out = tmp_path / "bb"
    res = run_dem(cfg, n_flows=1, seed=11, out=out)
    assert res.n_flows == 1
    state = json.loads((out / ".state" / "state.json").read_text())
    noise = state["hopper"]["noise"]
    assert set(noise) == {"x", "y"} and len(noise["x"]["freq"]) == cfg.vibration.background_components
    res = run_dem(cfg, n_flows=2, seed=11, out=out)  # resumed: flow 1 from the checkpoint
    assert res.resumed_from == 1 and res.n_flows == 2
    assert json.loads((out / ".state" / "state.json").read_text())["hopper"]["noise"] == noise
    flows = pd.read_parquet(out / "flows.parquet")
    assert flows["flow_id"].tolist() == [0, 1]
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["protocol"]["restart"] == "previous_arch"
    assert meta["config"]["vibration"]["background_spectrum"] == "broadband"


@pytest.mark.slow
def test_broadband_polynomial_follows_the_multisine_through_a_frame():
    """Redefined before every frame, the polynomial is what the fix applies at every step."""
    cfg = small_config().replace(vibration={"background_spectrum": "broadband", "background_band": [5.0, 130.0],
                                            "background_gamma": 0.05, "background_components": 16})
    h = _bare(cfg)
    try:
        amp = 0.05 * G
        for frame in range(3):
            for k in (0, 60, 125, 248):
                if k:
                    h.cmd(f"run {k - (int(h.lmp.extract_global('ntimestep')) - frame * h.spf)} pre yes post no")
                step = int(h.lmp.extract_global("ntimestep"))
                want = float(h.background_signal(h.t0 + step * h.dt)["a"])
                assert h.lmp.extract_variable("bna") == pytest.approx(want, abs=2e-3 * amp)
            h.cmd("run 1 pre yes post no")
            h._noise_frame()
    finally:
        h.close()


def test_previous_arch_first_flow_is_the_checkpoint_runs(tmp_path):
    """Flow 0 starts from the fill's checkpoint either way; later flows keep the contact history."""
    base = small_config()
    a = run_dem(base, n_flows=1, seed=11, out=tmp_path / "ck")
    b = run_dem(base.replace(protocol={"restart": "previous_arch"}), n_flows=2, seed=11, out=tmp_path / "pa")
    assert a.n_flows == 1 and b.n_flows == 2
    ta = pd.read_parquet(tmp_path / "ck" / "truth.parquet")
    tb = pd.read_parquet(tmp_path / "pa" / "truth.parquet")
    pd.testing.assert_frame_equal(ta, tb[tb["flow_id"] == 0].reset_index(drop=True))
