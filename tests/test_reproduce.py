"""The main job end to end (reduced): results.json, figures, a report that renders in Chromium."""
from __future__ import annotations

import json
import math

import pytest

from hopperflow.reproduce import PAPER_VALUES, reproduce
from test_report import BROWSER, screenshot

KEYS = ("p", "mean_pauses", "tau_f", "tau_p", "m_f", "mean_mass", "tau_plus", "tau_minus", "c", "frac_paused",
        "frac_one_pause", "delta_tilde_law_a")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    return reproduce(out, flows=2000, outlet_flows=400, seed=3, quick=True, progress=False)


@pytest.mark.slow
def test_results_json(run):
    data = json.loads((run.out / "results.json").read_text())
    for key in KEYS:
        rec = data[key]
        assert set(rec) >= {"paper", "this_run", "ci"}, key
        assert rec["paper"] == PAPER_VALUES[key]
    for key in KEYS[:-1]:
        lo, hi = data[key]["ci"]
        assert lo <= data[key]["this_run"] <= hi, key
    # the preset reproduces the paper's measured statistics: within 4 standard errors or 3%
    for key in ("p", "tau_f", "tau_p", "m_f", "frac_paused", "frac_one_pause"):
        lo, hi = data[key]["ci"]
        se = (hi - lo) / (2 * 1.96)
        assert abs(data[key]["this_run"] - PAPER_VALUES[key]) < max(4 * se, 0.03 * PAPER_VALUES[key]), key
    # c is the weight of tau_+ (0.697 from the paper's own p, tau_F, tau_P), not the printed 0.301
    assert abs(data["c"]["this_run"] - 0.697) < 0.03
    a = data["delta_tilde_law_a"]["this_run"]
    lo, hi = data["delta_tilde_law_a"]["ci"]
    # the law the outlets were simulated with (a = 0.89) is recovered by the Fokker-Planck fits
    assert math.isfinite(a) and abs(a - 0.89) < max(4 * (hi - lo) / 3.92, 0.05)
    assert data["_meta"]["seed"] == 3


@pytest.mark.slow
def test_figures_and_report(run, tmp_path):
    figs = run.out / "figures"
    for name in ("fig1c", "fig2", "fig3a", "fig3b"):
        assert (figs / f"{name}.png").stat().st_size > 5000, name
        assert (figs / f"{name}.pdf").read_bytes()[:4] == b"%PDF"
    html = (run.out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 4
    assert "delta_tilde_law_a" in html and "Versions" in html and "Seed 3" in html
    if BROWSER is None:
        pytest.skip("no Chromium on this machine")
    import matplotlib.pyplot as plt

    png = tmp_path / "report.png"
    screenshot(run.out / "report.html", png, tmp_path, size=(1100, 3000))
    img = plt.imread(png)[..., :3]
    assert img.std() > 0.05  # the page has content: text, tables and figures


@pytest.mark.slow
def test_arches_compared_with_the_paper(run):
    # results.json and the report carry one row per Fig. 4 measure, each checked against the
    # shipped sample's arches by group means and variances (test_arches_cli.welch_rows)
    from test_arches_cli import check_paper_rows

    from hopperflow.arches import find_arches
    from hopperflow.arches.geometry import Outlet
    from hopperflow.dem import load_dem_sample
    from hopperflow.dem.labels import label_stops

    data = json.loads((run.out / "results.json").read_text())
    rows = data["arches_vs_paper"]
    s = load_dem_sample()
    lab = label_stops(s["snapshots"], s["mass"], None).drop(columns=["engine_outcome"])
    check_paper_rows(rows, find_arches(lab, Outlet.from_meta(s["meta"])))
    html = (run.out / "report.html").read_text()
    assert "Arches: pauses against clogs" in html
    for r in rows:
        assert f"<td class='key'>{r['measure']}</td>" in html
    if any(r["verdict"] != "agree" for r in rows):
        assert "do not reproduce the paper" in html
    # the screen: every shipped setting with its verdicts, and the signs no setting in the bands reproduces
    from hopperflow.dem.screen import load_dem_screen

    screen = load_dem_screen()
    rec = data["arches_screen"]
    assert [r["setting"] for r in rec["settings"]] == screen["setting"].tolist()
    for r, (_, want) in zip(rec["settings"], screen.iterrows()):
        assert r["width"]["verdict"] == want["width_verdict"] and r["stops"] == want["stops"]
    ok = screen[screen["bands_ok"]]
    none = [m for m in ("width", "height", "angle_min", "angle_std", "size") if not (ok[f"{m}_verdict"] == "agree").any()]
    assert [m for m, who in rec["signs_reproduced_by"].items() if not who] == none
    assert "Arch screen: which virtual-hopper setting" in html
    if none:
        assert f"reproduces the paper&#x27;s sign of {', '.join(none)}" in html
