"""The shipped arch screen (data/dem/screen.json): its shipped row is the shipped sample's, every
verdict follows from its interval, the bands from their numbers (no LAMMPS needed)."""
import numpy as np
import pandas as pd
import pytest

from hopperflow.arches import find_arches, paper_comparison
from hopperflow.arches.geometry import Outlet
from hopperflow.dem import load_dem_sample
from hopperflow.dem.labels import engine_events, label_stops
from hopperflow.dem.screen import SCREEN_MEASURES, load_dem_screen, signs_reproduced

# the paper's sign of clog minus pause (Fig. 4): pause arches wider, taller, more irregular, larger
PAPER_SIGN = {"width": -1, "height": -1, "angle_min": +1, "angle_std": -1, "size": -1}


@pytest.fixture(scope="module")
def screen():
    return load_dem_screen()


def test_the_shipped_row_is_the_shipped_sample(screen):
    # analyze.py computed the row from the run folders' tracks; the sample ships those snapshots
    row = screen[screen["shipped"]].iloc[0]
    s = load_dem_sample()
    lab = label_stops(s["snapshots"], s["mass"]).drop(columns=["engine_outcome"])
    arches = find_arches(lab, Outlet.from_meta(s["meta"]))
    pc = paper_comparison(arches[arches["status"] == "ok"]).set_index("measure")
    for m in SCREEN_MEASURES:
        for col, key in (("difference", "difference"), ("ci_lo", "ci_lo"), ("ci_hi", "ci_hi")):
            assert row[f"{m}_{col}"] == pytest.approx(pc.loc[m, key], abs=1e-4), (m, col)
        assert row[f"{m}_verdict"] == pc.loc[m, "verdict"], m
    assert row["pauses"] == pc["n_pause"].iloc[0] and row["clogs"] == pc["n_clog"].iloc[0]
    assert row["stops"] == row["pauses"] + row["clogs"]
    flows = s["flows"]
    assert row["flows"] == len(flows)
    assert row["mean_mass"] == pytest.approx(flows["mass"].mean(), rel=1e-6)
    t = (flows["last_exit_frame"] - flows["first_exit_frame"]) / s["meta"]["fps"]
    assert row["rate"] == pytest.approx(flows["mass"].sum() / t.sum(), rel=1e-6)
    ev = engine_events(s["mass"][["flow_id", "frame", "mass"]])
    paused = ev.loc[ev["kind"] == "pause", "flow_id"].unique()
    assert row["pause_share"] == pytest.approx(len(paused) / len(flows), abs=1e-12)


def test_verdicts_follow_from_the_intervals(screen):
    for _, r in screen.iterrows():
        for m, sign in PAPER_SIGN.items():
            lo, hi, d = r[f"{m}_ci_lo"], r[f"{m}_ci_hi"], r[f"{m}_difference"]
            assert lo <= d <= hi
            want = ("agree" if sign * lo > 0 and sign * hi > 0 else
                    "disagree" if sign * lo < 0 and sign * hi < 0 else "unresolved")
            assert r[f"{m}_verdict"] == want, (r["setting"], m)


def test_bands(screen):
    # the laboratory at D = 3.86 d_L: 117 m_L per flow, 58 m_L/s, accepted within a factor 1.5; >= 20% paused
    ok = ((screen["mean_mass"] >= 78) & (screen["mean_mass"] <= 175.5) & (screen["rate"] >= 58 / 1.5)
          & (screen["rate"] <= 87) & (screen["pause_share"] >= 0.2))
    assert screen["bands_ok"].tolist() == ok.tolist()
    assert screen.loc[screen["shipped"], "bands_ok"].all()


def test_signs_reproduced_on_a_made_up_screen():
    rows = []
    for name, verdicts, ok in (("a", ("agree", "disagree", "agree", "unresolved", "agree"), True),
                               ("b", ("agree", "agree", "unresolved", "agree", "disagree"), False)):
        r = {"setting": name, "bands_ok": ok}
        r.update({f"{m}_verdict": v for m, v in zip(SCREEN_MEASURES, verdicts)})
        rows.append(r)
    s = pd.DataFrame(rows)
    assert signs_reproduced(s) == {"width": ["a"], "height": [], "angle_min": ["a"], "angle_std": [], "size": ["a"]}
    both = signs_reproduced(s, within_bands=False)
    assert both["width"] == ["a", "b"] and both["height"] == ["b"] and both["angle_std"] == ["b"]


def test_every_setting_has_enough_stops(screen):
    # the screen's standard: at least 150 of the laboratory's stops per setting
    assert (screen["stops"] >= 150).all(), screen.loc[screen["stops"] < 150, ["setting", "stops"]].to_dict("records")
    assert np.isfinite(screen["cpu_h_per_100_stops"]).all() and (screen["cpu_h_per_100_stops"] > 0).all()
