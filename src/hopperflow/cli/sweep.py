"""``hopperflow sweep``: simulate and analyse a parameter grid on Dask."""
from __future__ import annotations

from pathlib import Path

import click

from ._common import progress_option


@click.command("sweep")
@click.option("--grid", "grid_path", required=True, type=click.Path(dir_okay=False), help="The grid, a TOML file.")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder (resumable).")
@click.option("--scheduler", default=None, help="Address of a running dask scheduler; default a LocalCluster on localhost.")
@click.option("--workers", default=2, show_default=True, type=int, help="Workers of the LocalCluster.")
@click.option("--serial", is_flag=True, help="Run in this process without Dask (same results).")
@progress_option(help_text="Progress bar.")
def sweep(grid_path, out, scheduler, workers, serial, progress):
    """Simulate and analyse every point of GRID.toml; results in OUT/sweep.parquet and OUT/figures/."""
    from ..io._atomic import atomic_path
    from ..sweep import read_grid, run_sweep, sweep_figure

    grid = read_grid(grid_path)
    table = run_sweep(grid, out, scheduler=scheduler, n_workers=workers, serial=serial, progress=progress)
    figdir = Path(out) / "figures"
    figdir.mkdir(exist_ok=True)
    import matplotlib.pyplot as plt

    for axis in grid.axes:
        fig = sweep_figure(table, axis)
        with atomic_path(figdir / f"sweep_{axis}.png") as tmp:
            fig.savefig(tmp, format="png", dpi=130)
        plt.close(fig)
    click.echo(f"{len(table)} grid points -> {Path(out) / 'sweep.parquet'}")


COMMANDS = [sweep]
