"""The fourstate command: JSON keys and values, table output, figure, bad input -> exit 2."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hopperflow.cli import main
from hopperflow.model.fourstate import FourStateModel

ARGS = ["fourstate", "--p", "0.595", "--tau-f", "0.77", "--tau-p", "1.26", "--m-f", "69.4"]


def test_json_output(capsys):
    assert main(ARGS + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"mean_pauses", "mean_mass", "tau_plus", "tau_minus", "c", "mean_clog_time"}
    m = FourStateModel(0.595, 0.77, 1.26, 69.4)
    for k, v in out.items():
        assert v == pytest.approx(getattr(m, k), rel=1e-12)


def test_table_output(capsys):
    assert main(ARGS) == 0
    out = capsys.readouterr().out
    assert "tau_plus" in out and "2.837" in out


@pytest.mark.parametrize(
    "extra, word",
    [(["--p", "1.5"], "'p'"), (["--tau-f", "-1"], "'tau_f'"), (["--m-f", "nan"], "'m_f'"), (["--p", "abc"], "--p")],
)
def test_bad_input_exits_2_with_one_line(extra, word):
    proc = subprocess.run([sys.executable, "-m", "hopperflow", *ARGS, *extra, "--json"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert word in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""


def test_plot_writes_the_fig2_layout(tmp_path, capsys):
    out = tmp_path / "fig2.png"
    assert main(ARGS + ["--plot", str(out), "--flows", "3000", "--seed", "2"]) == 0
    import matplotlib.pyplot as plt

    img = plt.imread(out)
    assert img.shape[1] > 2.5 * img.shape[0]  # four panels side by side, (b)-(e)
    assert main(ARGS + ["--plot", str(tmp_path / "fig2.bmp")]) == 2
    assert "unknown figure format" in capsys.readouterr().err
