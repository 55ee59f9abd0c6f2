"""A base install (``pip install hopperflow`` without extras): the optional parts are skipped with a
one-line note naming the extra, or refused in one line naming it; nothing ends in a traceback.

The absence of scikit-learn (``ml``), Dask (``dask``) and LAMMPS (``dem``) is simulated in a fresh
interpreter by ``sys.modules[name] = None``.  ``.ci/base-install`` checks the real thing in a
throwaway virtual environment.
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import contextlib, io, json, sys
    for m in ("sklearn", "dask", "distributed", "lammps"):
        sys.modules[m] = None
    from hopperflow.cli import main

    def run(*argv):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(list(argv))
            except SystemExit as exc:
                rc = exc.code
            except BaseException as exc:  # a traceback's worth: the test fails on it
                rc, err = "raised", io.StringIO(f"{type(exc).__name__}: {exc}")
        return {"rc": rc, "out": out.getvalue(), "err": err.getvalue()}

    tmp = sys.argv[1]
    res = {
        "version": run("--version"),
        "fourstate": run("fourstate", "--json"),
        "sweep": run("sweep", "--grid", tmp + "/grid.toml", "--out", tmp + "/sweep", "--no-progress"),
        "dem": run("dem", "run", "--flows", "1", "--seed", "1", "--out", tmp + "/dem", "--no-progress"),
        "predict-clog": run("predict-clog", tmp + "/arches.csv"),
    }
    from hopperflow.reproduce import _arches_stage
    notes = []
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        figs, summary = _arches_stage(notes, False)[:2]  # (figures, summary, ...)
    res["reproduce-arches"] = {"notes": notes, "err": err.getvalue(), "figures": len(figs), "summary": summary}
    print(json.dumps(res))
""")


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("base")
    (tmp / "grid.toml").write_text('[base]\npreset = "paper-D3.86"\nflows = 20\n\n[grid]\noutlet_width = [3.3, 3.86]\n')
    rows = ["event_id,status,outcome,n_grains,width,height,angle_min,angle_std,angle_max,n_defects,aspect_ratio"]
    rows += [f"{i},ok,{'clog' if i % 2 else 'pause'},{3 + i % 3},{10 + i},{3 + i % 4},{20 + i},{5 + i % 3},{80 + i},"
             f"{i % 2},{1 + i / 10}" for i in range(20)]
    (tmp / "arches.csv").write_text("\n".join(rows) + "\n")
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), tmp


def _one_line_error(r, *must):
    lines = r["err"].strip().splitlines()
    assert r["rc"] == 2, r
    assert len(lines) == 1 and lines[0].startswith("error: "), r
    for text in must:
        assert text in lines[0], (text, lines[0])


def test_core_commands_work_without_extras(results):
    res, _ = results
    assert res["version"]["rc"] == 0 and "hopperflow, version" in res["version"]["out"]
    assert res["fourstate"]["rc"] == 0 and "mean_pauses" in json.loads(res["fourstate"]["out"])


def test_commands_needing_an_extra_name_it(results):
    res, tmp = results
    _one_line_error(res["sweep"], "hopperflow[dask]", "--serial")
    _one_line_error(res["dem"], "hopperflow[dem]")
    _one_line_error(res["predict-clog"], "hopperflow[ml]")
    assert not (tmp / "dem").exists() and not (tmp / "sweep").exists()  # refused before anything is written


def test_reproduce_skips_the_classifier_with_a_note(results):
    r = results[0]["reproduce-arches"]
    assert r["err"].strip() == "note: arch classifier skipped; install hopperflow[ml] (scikit-learn) for it"
    assert any("classifier skipped" in n and "hopperflow[ml]" in n for n in r["notes"])
    assert r["figures"] >= 1 and r["summary"]["arches found"] > 0  # the rest of the arch stage goes on
