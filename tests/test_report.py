"""The HTML report: self-contained, and it renders in a real browser (headless Chromium)."""
from __future__ import annotations

import json
import re
import shutil
import subprocess

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from hopperflow.report import ReportFigure, write_figures, write_report, write_results_json  # noqa: E402

BROWSER = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def screenshot(html_path, png_path, tmp_path, size=(1100, 2400)) -> None:
    """Render a page with headless Chromium into a PNG (flags for a closed, sandboxed machine)."""
    cmd = [BROWSER, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'chrome-profile'}", f"--window-size={size[0]},{size[1]}",
           f"--screenshot={png_path}", f"file://{html_path}"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)


def _report(tmp_path):
    fig, ax = plt.subplots()
    t = np.linspace(0, 5, 100)
    ax.plot(t, np.exp(-t), color="tab:red", lw=6)
    ax.set_xlabel("t (s)")
    figs = [ReportFigure("fig_test", "A test figure", fig, "exp(-t)")]
    write_figures(figs, tmp_path / "figures")
    from hopperflow.verdict import compare_with_paper

    results = {"p": {"paper": 0.595, "this_run": 0.59, "ci": [0.58, 0.60], "unit": ""},
               "tau_f": {"paper": 0.77, "this_run": 0.9, "ci": [0.85, 0.95], "unit": "s"}}
    write_results_json(results, tmp_path / "results.json")
    for rec in results.values():
        v = compare_with_paper(rec["this_run"], rec["ci"], rec["paper"], n_run=1000, n_paper=35_000)
        rec.update(z=v.z, verdict=v.verdict)
    return write_report(tmp_path / "report.html", title="Test report", results=results, figures=figs,
                        params={"x0": 90.0}, seed=3, settings={"flows": 10}, notes=["a note"])


def test_report_is_self_contained(tmp_path):
    path = _report(tmp_path)
    text = path.read_text()
    assert "data:image/png;base64," in text
    assert not re.search(r"""(src|href)=['"]https?:""", text)
    assert (tmp_path / "figures" / "fig_test.png").stat().st_size > 1000
    assert (tmp_path / "figures" / "fig_test.pdf").read_bytes()[:4] == b"%PDF"
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["p"] == {"paper": 0.595, "this_run": 0.59, "ci": [0.58, 0.60], "unit": ""}
    # each row's verdict from the combined uncertainty is marked, with its z-score
    assert "class='agree'>0.59" in text and "class='disagree'>0.9" in text
    assert "<td>-0.96</td>" in text and "class='disagree'>disagree</td>" in text


@pytest.mark.skipif(BROWSER is None, reason="no Chromium on this machine (dev.py test installs it where it can)")
def test_report_renders_in_headless_chromium(tmp_path):
    path = _report(tmp_path)
    png = tmp_path / "shot.png"
    screenshot(path, png, tmp_path)
    img = plt.imread(png)
    assert img.shape[0] > 500 and img.shape[1] > 500
    rgb = img[..., :3]
    # the page rendered: text and the embedded figure's thick red line are on it
    assert rgb.std() > 0.05
    red = (rgb[..., 0] > 0.7) & (rgb[..., 1] < 0.35) & (rgb[..., 2] < 0.35)
    assert red.sum() > 200
