"""``hopperflow arches`` and ``hopperflow predict-clog`` end to end, and the Fig. 4 plots."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from hopperflow.arches import Outlet, find_arches, synthetic_snapshots
from hopperflow.cli import main
from hopperflow.plots.fig4 import fig4, plot_feature_panels
from hopperflow.arches.compare import compare_features

D = 3.86 * 8.6


@pytest.fixture(scope="module")
def snapfile(tmp_path_factory):
    d = tmp_path_factory.mktemp("arches")
    snaps, truth = synthetic_snapshots(120, seed=21, outlet_center=(640.0, 480.0))
    snaps.to_csv(d / "snaps.csv", index=False)
    return d, truth


def test_arches_command(snapfile, capsys):
    d, truth = snapfile
    out = d / "arches.parquet"
    rc = main(["arches", str(d / "snaps.csv"), "--outlet-center", "640", "480", "--outlet-width", str(D),
               "--out", str(out), "--plots", str(d / "plots"), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["events"] == 120 and summary["status"] == {"ok": 120}
    assert summary["clog_minus_pause"]["width"]["difference"] < 0
    assert summary["means"]["pause"]["n"] + summary["means"]["clog"]["n"] == 120
    assert abs(summary["spearman_with_pause_duration"]["width"]["rho"]) < 0.5
    t = pd.read_parquet(out)
    for c in ("event_id", "n_grains", "width", "height", "angle_min", "angle_std", "arch_particles", "status"):
        assert c in t.columns
    assert [list(p) for p in t["arch_particles"]] == [list(p) for p in truth["arch_particles"]]
    assert {p.name for p in (d / "plots").iterdir()} == {"fig4b.png", "fig4b_densities.png", "fig4c.png", "fig4d.png"}


def test_arches_command_y_up_and_meta(snapfile, tmp_path, capsys):
    d, _ = snapfile
    snaps = pd.read_csv(d / "snaps.csv")
    snaps["y"] = 960.0 - snaps["y"]  # y up about the same outlet at y = 480
    snaps.to_parquet(tmp_path / "up.parquet")
    (tmp_path / "meta.json").write_text(json.dumps({"outlet_center": [640.0, 480.0], "outlet_width": D,
                                                    "fps": 130, "y_up": True}))
    rc = main(["arches", str(tmp_path / "up.parquet"), "--meta", str(tmp_path / "meta.json"),
               "--out", str(tmp_path / "a.csv")])
    assert rc == 0
    assert "status ok" in capsys.readouterr().out
    ref = pd.read_parquet(d / "arches.parquet") if (d / "arches.parquet").exists() else None
    back = pd.read_csv(tmp_path / "a.csv")
    assert (back["status"] == "ok").all()
    if ref is not None:
        np.testing.assert_allclose(back["width"], ref["width"])


def test_arches_command_bad_input(snapfile, tmp_path, capsys):
    d, _ = snapfile
    rc = main(["arches", str(d / "snaps.csv"), "--outlet-center", "640", "480", "--outlet-width", "5000",
               "--out", str(tmp_path / "x.parquet")])
    assert rc == 2 and "outside the field" in capsys.readouterr().err
    rc = main(["arches", str(tmp_path / "none.csv"), "--outlet-center", "0", "0", "--outlet-width", "3",
               "--out", str(tmp_path / "x.parquet")])
    assert rc == 2 and "no such file" in capsys.readouterr().err
    rc = main(["arches", str(d / "snaps.csv"), "--out", str(tmp_path / "x.parquet")])
    assert rc == 2 and "--outlet-center" in capsys.readouterr().err
    assert not (tmp_path / "x.parquet").exists()


def test_predict_clog_command(snapfile, tmp_path, capsys):
    d, _ = snapfile
    arches = d / "arches.parquet"
    if not arches.exists():
        main(["arches", str(d / "snaps.csv"), "--outlet-center", "640", "480", "--outlet-width", str(D),
              "--out", str(arches)])
        capsys.readouterr()
    rc = main(["predict-clog", str(arches), "--bootstrap", "200", "--json", "--out", str(tmp_path / "cv.parquet")])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["mode"] == "cross-validate" and set(s["models"]) == {"logistic", "svm"}
    lo, hi = s["models"]["logistic"]["auc_ci"]
    assert lo < s["models"]["logistic"]["auc"] < hi and lo > 0.6
    cv = pd.read_parquet(tmp_path / "cv.parquet")
    assert cv["p_clog"].between(0, 1).all() and len(cv) == 120
    # early warning: fit on these stops, predict new ones
    new, _ = synthetic_snapshots(40, seed=22, outlet_center=(640.0, 480.0))
    new_arches = find_arches(new, Outlet(center=(640.0, 480.0), width=D))
    new_arches.to_parquet(tmp_path / "new.parquet")
    rc = main(["predict-clog", str(tmp_path / "new.parquet"), "--train", str(arches), "--out", str(tmp_path / "p.csv")])
    assert rc == 0
    p = pd.read_csv(tmp_path / "p.csv")
    assert len(p) == 40 and p["p_clog"].between(0, 1).all()
    # the same through a saved model
    rc = main(["predict-clog", str(arches), "--bootstrap", "100", "--save-model", str(tmp_path / "m.json")])
    assert rc == 0
    capsys.readouterr()
    rc = main(["predict-clog", str(tmp_path / "new.parquet"), "--model", str(tmp_path / "m.json"),
               "--out", str(tmp_path / "p3.csv")])
    assert rc == 0
    np.testing.assert_allclose(pd.read_csv(tmp_path / "p3.csv")["p_clog"], p["p_clog"], rtol=1e-10)
    rc = main(["predict-clog", str(tmp_path / "new.parquet"), "--model", str(tmp_path / "nope.json")])
    assert rc == 2 and "no such file" in capsys.readouterr().err
    rc = main(["predict-clog", str(d / "snaps.csv")])
    assert rc == 2 and "run `hopperflow arches`" in capsys.readouterr().err
    # a snapshot table with the outlet: its first frames' arches are found, then predicted
    new.to_csv(tmp_path / "new_snaps.csv", index=False)
    rc = main(["predict-clog", str(tmp_path / "new_snaps.csv"), "--train", str(arches), "--outlet-center", "640",
               "480", "--outlet-width", str(D), "--out", str(tmp_path / "p2.csv")])
    assert rc == 0
    np.testing.assert_allclose(pd.read_csv(tmp_path / "p2.csv")["p_clog"], p["p_clog"])


def test_fig4_returns_figures():
    snaps, _ = synthetic_snapshots(40, seed=8)
    table = find_arches(snaps, Outlet(center=(0.0, 0.0), width=D))
    figs = fig4(table, pause_bins=3, unit="mm")
    assert all(isinstance(f, Figure) for f in figs.values())
    assert len(figs["fig4c"].axes) == 2 and len(figs["fig4d"].axes) == 2
    ax = figs["fig4d"].axes[0]
    assert ax.get_ylabel() == "width $w$ (mm)"
    # the clog population line sits at the clog mean width
    comp = compare_features(table, features=["width"], pause_bins=3)
    clog_mean = comp[(comp["group"] == "clog")]["mean"].iloc[0]
    ys = [line.get_ydata()[0] for line in ax.get_lines() if line.get_label().startswith("clogs")]
    assert ys == [pytest.approx(clog_mean)]
    single = plot_feature_panels(comp, ["width"])
    assert len(single.axes) == 1


def test_arches_from_tracks_events_and_mass(tmp_path, capsys):
    """Laboratory path: tracks + the pipeline's events and mass series -> the arch of every stop."""
    from hopperflow.io.events import write_events

    fps = 10.0
    snaps, truth = synthetic_snapshots(2, seed=31, outlet_center=(300.0, 200.0), pause_fraction=0.5)
    arch_frames = {21: snaps[snaps["event_id"] == 0], 36: snaps[snaps["event_id"] == 1]}
    rows = []
    for frame in range(10, 41):
        if frame in arch_frames:
            g = arch_frames[frame]
            rows.append(pd.DataFrame({"frame": frame, "particle": g["particle"], "x": g["x"], "y": g["y"],
                                      "diameter": g["diameter"]}))
        else:  # flowing: two grains far from the outlet
            rows.append(pd.DataFrame({"frame": frame, "particle": [9001, 9002], "x": [250.0, 350.0],
                                      "y": [100.0, 100.0], "diameter": 8.6}))
    pd.concat(rows).to_csv(tmp_path / "tracks.csv", index=False)
    events = pd.DataFrame({"flow_id": 0, "segment": [0, 1, 2], "kind": ["flow", "pause", "flow"],
                           "start": [0.0, 1.0, 2.0], "duration": [1.0, 1.0, 0.5], "mass": [30.0, 0.0, 12.0]})
    write_events(events, tmp_path / "events.parquet")
    pd.DataFrame({"flow_id": 0, "frame": np.arange(10, 41), "t": np.arange(31) / fps,
                  "mass": np.linspace(0, 42, 31)}).to_parquet(tmp_path / "mass.parquet")
    rc = main(["arches", str(tmp_path / "tracks.csv"), "--events", str(tmp_path / "events.parquet"), "--mass",
               str(tmp_path / "mass.parquet"), "--lag", "0.1", "--outlet-center", "300", "200", "--outlet-width",
               str(D), "--out", str(tmp_path / "arches.parquet"), "--json"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["stops_without_tracked_grains"] == 0
    t = pd.read_parquet(tmp_path / "arches.parquet")
    assert t["frame"].tolist() == [21, 36] and t["outcome"].tolist() == ["pause", "clog"]
    assert t["segment"].tolist() == [1, 3] and t["pause_duration"].iloc[0] == 1.0
    assert [list(p) for p in t["arch_particles"]] == [list(p) for p in truth["arch_particles"]]
    rc = main(["arches", str(tmp_path / "tracks.csv"), "--mass", str(tmp_path / "mass.parquet"),
               "--outlet-center", "300", "200", "--outlet-width", str(D), "--out", str(tmp_path / "x.parquet")])
    assert rc == 2 and "--events" in capsys.readouterr().err


def welch_rows(arches: pd.DataFrame) -> dict:
    """Clog minus pause of each Fig. 4 measure with a 95% normal interval, from the arch table alone
    (group means and variances), the reference for ``paper_comparison`` wherever it is reported."""
    from hopperflow.arches import ArchDensityMap

    a = arches[(arches["status"] == "ok") & arches["outcome"].isin(["pause", "clog"])].copy()
    a["size"] = ArchDensityMap().arch_sizes(a)
    out = {}
    for m in ("width", "height", "angle_min", "angle_std", "size"):
        g = {k: v[m].to_numpy(float) for k, v in a.groupby("outcome")}
        g = {k: v[np.isfinite(v)] for k, v in g.items()}
        d = g["clog"].mean() - g["pause"].mean()
        se = np.sqrt(g["clog"].var(ddof=1) / g["clog"].size + g["pause"].var(ddof=1) / g["pause"].size)
        out[m] = (d, d - 1.959963985 * se, d + 1.959963985 * se, g["pause"].size, g["clog"].size)
    return out


def check_paper_rows(rows: list[dict], arches: pd.DataFrame) -> None:
    """The rows name the five measures with the paper's signs, agree with :func:`welch_rows`, and
    their verdicts follow from the interval and the sign."""
    ref = welch_rows(arches)
    assert [r["measure"] for r in rows] == ["width", "height", "angle_min", "angle_std", "size"]
    signs = {"width": -1, "height": -1, "angle_min": 1, "angle_std": -1, "size": -1}
    for r in rows:
        d, lo, hi, n_p, n_c = ref[r["measure"]]
        assert r["paper_sign"] == signs[r["measure"]] and r["paper"]
        assert (r["n_pause"], r["n_clog"]) == (n_p, n_c)
        np.testing.assert_allclose([r["difference"], r["ci_lo"], r["ci_hi"]], [d, lo, hi], rtol=1e-6, atol=1e-9)
        excludes = 1 if lo > 0 else -1 if hi < 0 else 0  # the side of 0 the interval lies on
        expected = "unresolved" if excludes == 0 else "agree" if excludes == r["paper_sign"] else "disagree"
        assert r["verdict"] == expected, r["measure"]


def test_arches_json_compares_with_the_paper(snapfile, tmp_path, capsys):
    d, _ = snapfile
    rc = main(["arches", str(d / "snaps.csv"), "--outlet-center", "640", "480", "--outlet-width", str(D),
               "--out", str(tmp_path / "a.parquet"), "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)["paper_comparison"]
    check_paper_rows(rows, pd.read_parquet(tmp_path / "a.parquet"))
    # the synthetic pause arches are made wider than the clog arches, as the paper's
    assert {r["measure"]: r["verdict"] for r in rows}["width"] == "agree"
