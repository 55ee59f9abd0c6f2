"""One vocabulary on the command line: every command spells the shared options alike."""
from __future__ import annotations

import click
import pytest

from hopperflow.cli import cli, main


def _commands(group=cli, prefix=()):
    for name, cmd in sorted(group.commands.items()):
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


def _visible(cmd):
    return {o for p in cmd.params if not getattr(p, "hidden", False) for o in getattr(p, "opts", []) + getattr(p, "secondary_opts", [])}


def test_shared_options_have_one_spelling():
    seen = list(_commands())
    assert len(seen) > 15
    for path, cmd in seen:
        opts = _visible(cmd)
        # progress bars: --progress/--no-progress, never --quiet or a lone --no-progress
        if opts & {"--progress", "--no-progress", "--quiet"}:
            assert {"--progress", "--no-progress"} <= opts and "--quiet" not in opts, path
        # parallelism: --workers, never --threads or --processes
        assert not opts & {"--threads", "--processes", "--n-workers", "--jobs"}, path
        # --events is an event-table file; the event-definition kind is --definition (where both
        # kinds are offered; qsd computes threshold events only)
        if "--x-stop" in opts and "--w-zero" in opts:
            assert "--definition" in opts, path
    for name in ("simulate", "analyze", "stats", "predict", "calibrate", "arches", "fourstate", "qsd", "track"):
        assert "--json" in _visible(cli.commands[name]), name


def test_help_summaries_are_whole_sentences(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "Fig. 1(c)" in out and "(paper Eqs. 3-4)" in out
    for _, cmd in _commands():
        assert cmd.get_short_help_str(200).rstrip(".") == cmd.short_help.rstrip("."), cmd.name


@pytest.mark.parametrize("old, new", [("--events", "--definition")])
def test_old_spellings_still_work_with_a_warning(capsys, tmp_path, old, new):
    rc = main(["predict", "--preset", "paper-D3.86", "--n", "400", old, "thresholds", "--json"])
    err = capsys.readouterr().err
    assert rc == 0 and "deprecated" in err and new in err


def test_old_parallelism_and_progress_spellings_warn(capsys, tmp_path):
    out = tmp_path / "ev.parquet"
    rc = main(["simulate", "--preset", "paper-D3.86", "--flows", "20", "--seed", "1", "--threads", "1",
               "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0 and "--threads is deprecated" in err and "--workers" in err
    rc = main(["simulate", "--preset", "paper-D3.86", "--flows", "20", "--seed", "1", "--workers", "1",
               "--no-progress", "--out", str(out)])
    assert rc == 0 and "deprecated" not in capsys.readouterr().err
