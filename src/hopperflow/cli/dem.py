"""``hopperflow dem run | merge | render``: the virtual hopper on LAMMPS (thin wrappers over :mod:`hopperflow.dem`)."""
from __future__ import annotations

import click

from ._common import echo_table, progress_option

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
@progress_option()
def run_cmd(config_path, outlet_width, n_grains, n_flows, seed, out, progress) -> None:
    """Run flows into OUT: tracks.parquet, snapshots.parquet, truth.parquet, flows.parquet, meta.json."""
    from ..dem import default_dem_config, load_dem_config, run_dem

    cfg = load_dem_config(config_path) if config_path else default_dem_config()
    if outlet_width is not None:
        cfg = cfg.replace(cell={"outlet_width": outlet_width})
    if n_grains is not None:
        cfg = cfg.replace(grains={"n_grains": n_grains})
    res = run_dem(cfg, n_flows=n_flows, seed=seed, out=out, progress=progress)
    f = res.flows
    rows = [("folder", str(res.out), ""), ("flows", res.n_flows, ""), ("resumed from", res.resumed_from, "flows")]
    if len(f):
        rows += [("mean mass per flow", float(f["mass"].mean()), "m_L"),
                 ("flows with a pause", float((f["n_pauses"] > 0).mean()), ""),
                 ("clogged", int((f["status"] == "clog").sum()), "flows")]
        rows += _cost_rows(f)
    echo_table(rows)


def _cost_rows(flows) -> list:
    from ..dem import run_cost

    c = run_cost(flows)
    if not c.flows:
        return []
    return [("CPU time", c.cpu_h, f"h ({c.flows} timed flows)"),
            ("CPU per flow", c.cpu_s_per_flow, "s"),
            ("CPU per 100 stops", c.cpu_h_per_100_stops, f"h ({c.stops} engine stops)")]


@dem.command("merge")
@click.argument("runs", nargs=-1, required=True, type=click.Path(file_okay=False))
@click.option("--out", "out", type=click.Path(file_okay=False), required=True, help="Folder of the merged run.")
def merge_cmd(runs, out) -> None:
    """Merge RUNS (one configuration, different seeds) into OUT with distinct flow, stop and particle ids."""
    from ..dem import merge_dem_runs
    from ..dem.cost import engine_stops

    res = merge_dem_runs(runs, out)
    f = res.flows
    rows = [("folder", str(res.out), ""), ("flows", res.n_flows, f"from {len(runs)} runs"),
            ("stops", int(engine_stops(f).sum()), "(engine)")]
    echo_table(rows + _cost_rows(f))



@dem.command("render")
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--out", "out", type=click.Path(), required=True,
              help="VIDEO: a .tif/.tiff stack, or a new folder of PNG frames (with a sidecar VIDEO.json).")
@click.option("--pixel-scale", type=float, default=0.2, show_default=True, help="mm per pixel.")
@click.option("--fps", type=float, default=None, help="Output frame rate (default the run's).")
@click.option("--preset", type=click.Choice(["clean", "mild", "hard"]), default="mild", show_default=True,
              help="Image model preset; the options below override it.")
@click.option("--noise", type=float, default=None, help="Read noise, standard deviation (fraction of full scale).")
@click.option("--full-well", type=float, default=None, help="Photo-electrons at full scale (shot noise; 0: none).")
@click.option("--exposure", type=float, default=None, help="Exposure, fraction of the frame interval (motion blur; 0: none).")
@click.option("--blur", type=float, default=None, help="Optical blur, Gaussian sigma (pixels).")
@click.option("--frames", "frames", default=None, metavar="A:B", help="Output frames A..B-1 (flows one after another).")
@click.option("--roi", type=float, nargs=4, default=None, metavar="XMIN YMIN XMAX YMAX",
              help="Field of view in the run's coordinates (mm); default the run's tracked window.")
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed.")
@progress_option(help_text="Progress bar.")
def render_cmd(run_dir, out, pixel_scale, fps, preset, noise, full_well, exposure, blur, frames, roi, seed, progress) -> None:
    """Draw RUN_DIR's grains as the laboratory's camera sees them (the virtual camera; needs hopperflow[video])."""
    from .track import _frames, _need_video

    _need_video()
    from ..video.render import ImageModel, render_run

    model = ImageModel.preset(preset).replace(read_noise=noise, full_well=full_well, exposure=exposure, psf_sigma=blur)
    res = render_run(run_dir, out, pixel_scale=pixel_scale, fps=fps, model=model, frames=_frames(frames), roi=roi,
                     seed=seed, progress=progress)
    oc = res.info.get("outlet_center_mm")
    rows = [("video", str(res.path), ""), ("camera", str(res.sidecar), ""), ("frames", res.n_frames, ""),
            ("image", f"{res.camera.width}x{res.camera.height}", "px"), ("pixel scale", res.camera.pixel_scale, "mm/px"),
            ("fps", res.info["fps"], "1/s")]
    if oc:
        rows.append(("outlet centre (image)", f"{oc[0]:.3f} {oc[1]:.3f}", "mm"))
        rows.append(("outlet width", res.info.get("outlet_width_mm"), "mm"))
    echo_table(rows)


COMMANDS = [dem]
