"""``hopperflow dem run``: the virtual hopper on LAMMPS (thin wrapper over :func:`hopperflow.dem.run_dem`)."""
from __future__ import annotations

import click

from ._common import echo_table

__all__ = ["COMMANDS"]


@click.group("dem")
def dem() -> None:
    """The virtual hopper: a quasi-2D recirculating hopper on LAMMPS (needs hopperflow[dem])."""


@dem.command("run")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="DEM configuration TOML (default: the shipped default.toml).")
@click.option("--outlet-width", type=float, default=None, help="Outlet width D in units of d_L (overrides the config).")
@click.option("--grains", "n_grains", type=int, default=None, help="Number of grains (overrides the config).")
@click.option("--flows", "n_flows", type=int, required=True, help="Total number of flows wanted in OUT.")
@click.option("--seed", type=int, required=True, help="Random seed (fill and recirculation).")
@click.option("--out", "out", type=click.Path(file_okay=False), required=True, help="Output folder (resumed if it holds a run).")
@click.option("--quiet", is_flag=True, help="No progress bars.")
def run_cmd(config_path, outlet_width, n_grains, n_flows, seed, out, quiet) -> None:
    """Run flows into OUT: tracks.parquet, snapshots.parquet, truth.parquet, flows.parquet, meta.json."""
    from ..dem import default_dem_config, load_dem_config, run_dem

    cfg = load_dem_config(config_path) if config_path else default_dem_config()
    if outlet_width is not None:
        cfg = cfg.replace(cell={"outlet_width": outlet_width})
    if n_grains is not None:
        cfg = cfg.replace(grains={"n_grains": n_grains})
    res = run_dem(cfg, n_flows=n_flows, seed=seed, out=out, progress=not quiet)
    f = res.flows
    rows = [("folder", str(res.out), ""), ("flows", res.n_flows, ""), ("resumed from", res.resumed_from, "flows")]
    if len(f):
        rows += [("mean mass per flow", float(f["mass"].mean()), "m_L"),
                 ("flows with a pause", float((f["n_pauses"] > 0).mean()), ""),
                 ("clogged", int((f["status"] == "clog").sum()), "flows")]
    echo_table(rows)


COMMANDS = [dem]
