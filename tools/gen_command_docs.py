#!/usr/bin/env python3
"""Write docs/commands/<command>.md from each command's --help and an example.

Run after changing a command: ``.venv/bin/python tools/gen_command_docs.py``; the test suite
checks that the pages are current (tests/test_docs.py).
"""
from __future__ import annotations

import sys
from pathlib import Path

import click

EXAMPLES = {
    "reproduce": ["hopperflow reproduce --quick --out results-quick", "hopperflow reproduce --out results --seed 1"],
    "fourstate": ["hopperflow fourstate --p 0.595 --tau-f 0.77 --tau-p 1.26 --m-f 69.4 --json",
                  "hopperflow fourstate --plot fig2.png"],
    "simulate": ["hopperflow simulate --preset paper-D3.86 --flows 42000 --seed 1 --out events.parquet",
                 "hopperflow simulate --params PARAMS.toml --flows 2000 --seed 1 --out events.parquet --series series.h5 --fps 130"],
    "plot-trajectory": ["hopperflow plot-trajectory series.h5 --out fig1c.png"],
    "qsd": ["hopperflow qsd --preset paper-D3.86 --json"],
    "predict": ["hopperflow predict --preset paper-D3.86 --json"],
    "calibrate": ["hopperflow calibrate --p 0.595 --tau-f 0.77 --tau-p 1.26 --m-f 69.4 --delta-tilde 0.0754 --out PARAMS.toml"],
    "analyze": ["hopperflow analyze tracks.parquet --fps 130 --outlet-center 412 603 --outlet-width 33.2 --out events.parquet --mass-out mass.parquet"],
    "stats": ["hopperflow stats events.parquet --json", "hopperflow stats events.parquet --plots figures/"],
    "arches": ["hopperflow arches snapshots.parquet --outlet-center 412 603 --outlet-width 33.2 --out arches.parquet --plots figures/"],
    "predict-clog": ["hopperflow predict-clog arches.parquet --help"],
    "dem": ["hopperflow dem run --outlet-width 3.86 --flows 20 --seed 1 --out dem-run/"],
    "sweep": ["hopperflow sweep --grid GRID.toml --out sweep/", "hopperflow sweep --grid GRID.toml --out sweep/ --scheduler tcp://127.0.0.1:8786"],
}


def help_text(cli, name: str) -> str:
    cmd = cli.commands[name]
    # the group's context settings (-h): click caches each command's help option on first use,
    # so a context without them would make the page depend on what ran before
    names = cli.context_settings.get("help_option_names", ["--help"])
    with click.Context(cmd, info_name=name, terminal_width=80, max_content_width=80, help_option_names=names,
                       parent=click.Context(cli, info_name="hopperflow", terminal_width=80,
                                            help_option_names=names)) as ctx:
        text = cmd.get_help(ctx)
    if isinstance(cmd, click.Group):
        for sub in sorted(cmd.commands):
            sc = cmd.commands[sub]
            with click.Context(sc, info_name=sub, parent=ctx, terminal_width=80, max_content_width=80,
                               help_option_names=names) as sctx:
                text += f"\n\n$ hopperflow {name} {sub} --help\n" + sc.get_help(sctx)
    return text


def page(cli, name: str) -> str:
    lines = [f"# `hopperflow {name}`", "", (cli.commands[name].get_short_help_str(200) or "").strip(), "",
             "## Usage", "", "```", help_text(cli, name), "```", ""]
    if name in EXAMPLES:
        lines += ["## Examples", "", "```"] + EXAMPLES[name] + ["```", ""]
    lines += ["Input errors print one line `error: ...` on stderr and exit with status 2.", ""]
    return "\n".join(lines)


def main() -> int:
    from hopperflow.cli import cli

    out = Path(__file__).resolve().parent.parent / "docs" / "commands"
    out.mkdir(parents=True, exist_ok=True)
    for name in sorted(cli.commands):
        (out / f"{name}.md").write_text(page(cli, name))
    index = ["# Commands", ""] + [f"- [`hopperflow {n}`]({n}.md): {cli.commands[n].get_short_help_str(90)}"
                                  for n in sorted(cli.commands)]
    (out / "README.md").write_text("\n".join(index) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
