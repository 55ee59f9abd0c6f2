"""Running the virtual hopper flow after flow into an output folder, resumably.

Layout of the output folder ``DIR``::

    tracks.parquet     flow_id, frame, particle, x, y, diameter      (mm; grains in the window)
    snapshots.parquet  event_id, flow_id, frame, particle, x, y, diameter, outcome, duration
    truth.parquet      flow_id, particle, frame, mass                (one row per grain exit; m_L)
    flows.parquet      one row per flow: status, frames, exits, mass, pauses, pulses
    meta.json          every parameter, the seed, versions, outlet_center, outlet_width, fps, y_up
    .state/            checkpoint: LAMMPS restart file + state.json (next flow, RNG state, ids)
    .parts/            per-flow Parquet files, the source of the files above

After every completed flow its parts are written, then the checkpoint, then the top-level files are
rebuilt (every write atomic).  A killed run therefore keeps every completed flow and a new call
with the same arguments resumes at the next one.  With ``protocol.restart = "checkpoint"`` (the
default) every flow starts from a freshly loaded checkpoint, so a resumed run gives the same flows as
an unbroken one; with ``"previous_arch"`` one LAMMPS instance runs flow after flow (contact history
kept) and only the first flow after a resume starts from the checkpoint, so the flows after a resume
point differ from an unbroken run's (the same statistics).
"""
from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import ParameterError
from ..segmentation import Segmentation
from ..io._atomic import atomic_path
from ._lammps import lammps_version
from .config import DEMConfig, default_dem_config
from .hopper import VirtualHopper, _empty_snapshots
from .labels import _cumulative_mass

__all__ = ["run_dem", "DEMRun", "mass_series_from_truth"]

log = logging.getLogger(__name__)

FORMAT = "hopperflow-dem/1"


@dataclass(frozen=True)
class DEMRun:
    """Result of :func:`run_dem`.

    Attributes
    ----------
    out : pathlib.Path
        The output folder.
    n_flows : int
        Flows completed in the folder (all calls together).
    resumed_from : int
        Flows already present when this call started.
    flows : pandas.DataFrame
        One row per flow (``flows.parquet``).
    """

    out: Path
    n_flows: int
    resumed_from: int
    flows: pd.DataFrame


def _run_key(cfg: DEMConfig, seed: int) -> dict:
    return {"config": cfg.to_dict(), "seed": int(seed)}


def _write_parquet(df: pd.DataFrame, path: Path) -> None:
    with atomic_path(path) as tmp:
        df.to_parquet(tmp, index=False)


def _write_json(obj, path: Path) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, allow_nan=False))


def _part(out: Path, k: int, what: str) -> Path:
    return out / ".parts" / f"flow_{k:06d}_{what}.parquet"


def _concat_parts(out: Path, n: int, what: str, empty: pd.DataFrame | None = None) -> pd.DataFrame:
    frames = [pd.read_parquet(_part(out, k, what)) for k in range(n)]
    frames = [f for f in frames if len(f)] or ([empty] if empty is not None else frames[:1])
    if not frames:
        return pd.DataFrame()
    return pd.concat(frames, ignore_index=True)


def _meta(cfg: DEMConfig, seed: int, n_requested: int, n_done: int, lmp_version: str) -> dict:
    g = cfg.grains
    d_L = g.d_L
    H = cfg.cell.height * d_L
    xc_mm = cfg.cell.width * d_L / 2 * 1e3
    yc_mm = 0.0 if cfg.output.y_up else H * 1e3
    masses = cfg.masses()
    O = cfg.output
    return {
        "format": FORMAT,
        "source": "hopperflow virtual hopper (LAMMPS)",
        "hopperflow_version": __version__,
        "lammps_version": lmp_version,
        "seed": int(seed),
        "n_flows_requested": int(n_requested),
        "n_flows_completed": int(n_done),
        "fps": float(cfg.protocol.fps),
        "length_unit": "mm",
        "y_up": bool(O.y_up),
        "outlet_center": [xc_mm, yc_mm],
        "outlet_width": cfg.cell.outlet_width * d_L * 1e3,
        "outlet_width_dL": cfg.cell.outlet_width,
        "diameters_mm": list(g.diameters_mm),
        "masses_kg": list(masses),
        "masses_mL": [m / masses[-1] for m in masses],
        "mass_unit": "m_L (mass of a large grain)",
        "cell_width_mm": cfg.cell.width * d_L * 1e3,
        "cell_height_mm": H * 1e3,
        "floor": "flat" if cfg.cell.wedge_angle_deg == 0 else f"wedge {cfg.cell.wedge_angle_deg} deg",
        "field_of_view_mm": {
            "x": [xc_mm - O.track_half_width * d_L * 1e3, xc_mm + O.track_half_width * d_L * 1e3],
            "y_up": [-O.track_below * d_L * 1e3, O.track_above * d_L * 1e3],
        },
        "timestep_s": cfg.timestep(),
        "steps_per_frame": cfg.steps_per_frame(),
        "contact_time_s": cfg.contact_time(),
        "damping_gamma_n": cfg.damping_gamma(),
        "frame_origin": "frame 0 of each flow is the onset of its starting pulse",
        "exit_rule": "truth: a grain exits at the first frame its centre is below the outlet line",
        "stop_rule": ("a stop is a gap between exits >= protocol.min_stop; its snapshot is taken "
                      "protocol.snapshot_lag after the last exit; outcome 'pause' if a grain leaves "
                      "again before protocol.complete_after, else 'clog'; duration = gap (s), NaN for clogs"),
        "particle_ids": "a grain gets a new particle id each time it is put back at the top",
        # the laboratory's definition of the events of this run's M(t); the snapshots' 'outcome' is
        # the engine's exit-gap label, hopperflow.dem.labels.label_stops relabels them by this one
        "event_definition": Segmentation(fps=float(cfg.protocol.fps)).as_dict(),
        "config": cfg.to_dict(),
    }


def run_dem(config: DEMConfig | None = None, *, n_flows: int, seed: int, out, progress: bool = False) -> DEMRun:
    """Run the virtual hopper for ``n_flows`` flows into folder ``out`` (resuming what is there).

    Parameters
    ----------
    config : DEMConfig, optional
        Default: :func:`default_dem_config`.
    n_flows : int
        Total number of flows wanted in ``out`` (flows already there count).
    seed : int
        Seed of the fill and of the recirculation positions.
    out : str or os.PathLike
        Output folder (created if absent).
    progress : bool
        Show a progress bar per flow (on stderr).

    Returns
    -------
    DEMRun

    Raises
    ------
    ParameterError
        Bad configuration, or ``out`` holds a run with another configuration or seed.
    hopperflow.dem.LammpsError
        LAMMPS failed; completed flows stay in ``out``.
    """
    cfg = default_dem_config() if config is None else config
    if int(n_flows) != n_flows or n_flows < 0:
        raise ParameterError(f"n_flows: must be an integer >= 0, got {n_flows}")
    if int(seed) != seed or seed < 0:
        raise ParameterError(f"seed: must be an integer >= 0, got {seed}")
    from ._lammps import import_lammps

    import_lammps()  # before anything is written: a base install has no LAMMPS (one line naming the extra)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / ".parts").mkdir(exist_ok=True)
    (out / ".state").mkdir(exist_ok=True)
    # check the geometry and the fill before anything is started
    VirtualHopper(cfg, np.random.default_rng(0))._fill_positions()
    state_path = out / ".state" / "state.json"
    restart = out / ".state" / "restart.lmp"
    key = _run_key(cfg, seed)
    lv = lammps_version()
    if state_path.exists():
        state = json.loads(state_path.read_text())
        if _normalised_key(state.get("key")) != key:
            raise ParameterError(
                f"{out}: holds a run with another configuration or seed; choose another --out or the same parameters")
    else:
        state = None
    resumed_from = int(state["next_flow"]) if state else 0
    if state is None:
        rng = np.random.default_rng(np.random.SeedSequence(int(seed)))
        hopper = VirtualHopper(cfg, rng)
        try:
            hopper.fill()
            state = _checkpoint(hopper, restart, state_path, key, 0)
        finally:
            hopper.close()
    k = int(state["next_flow"])
    # protocol.restart = "previous_arch": one LAMMPS instance goes on from flow to flow (the arch of
    # the previous stop, contacts included); it is loaded from the checkpoint only at the first flow
    # of this call.  "checkpoint": every flow from the freshly loaded checkpoint.
    keep = cfg.protocol.restart == "previous_arch"
    hopper = None
    while k < n_flows:
        if hopper is None:
            hopper = VirtualHopper.from_restart(cfg, restart, state["hopper"])
        bar = None
        ok = False
        try:
            cb = None
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(desc=f"flow {k + 1}/{n_flows}", unit="frame", leave=True, dynamic_ncols=True)

                def cb(frame, mass, _bar=bar):
                    _bar.update(1)
                    if frame % 26 == 0:
                        _bar.set_postfix_str(f"M={mass:.1f} m_L t={frame / cfg.protocol.fps:.1f}s", refresh=False)
            cpu0 = time.process_time()
            res = hopper.run_flow(k, progress=cb)
            # the cost of this flow alone (the fill and the checkpoint load are not in it): LAMMPS
            # runs in this process, so process time is the engine's CPU time
            res.summary["cpu_s"] = float(time.process_time() - cpu0)
            _write_parquet(res.tracks, _part(out, k, "tracks"))
            _write_parquet(res.truth, _part(out, k, "truth"))
            _write_parquet(res.snapshots, _part(out, k, "snapshots"))
            _write_parquet(pd.DataFrame([res.summary]), _part(out, k, "flow"))
            state = _checkpoint(hopper, restart, state_path, key, k + 1)
            ok = True
        finally:
            if bar is not None:
                bar.close()
            if not (ok and keep and k + 1 < n_flows):
                hopper.close()
                hopper = None
        k += 1
        _consolidate(out, cfg, seed, n_flows, k, lv)
    if not (out / "meta.json").exists() or resumed_from >= n_flows or n_flows == 0:
        _consolidate(out, cfg, seed, n_flows, k, lv)
    flows = pd.read_parquet(out / "flows.parquet")
    return DEMRun(out=out, n_flows=k, resumed_from=resumed_from, flows=flows)


def _normalised_key(key):
    """A stored run key with the configuration's keys added since it was written at their defaults."""
    if not isinstance(key, dict) or "config" not in key:
        return key
    try:
        return {**key, "config": DEMConfig.from_dict(key["config"]).to_dict()}
    except Exception:
        return key


def _checkpoint(hopper: VirtualHopper, restart: Path, state_path: Path, key: dict, next_flow: int) -> dict:
    tmp = restart.with_name(restart.name + ".part")
    hstate = hopper.save(tmp)
    os.replace(tmp, restart)
    state = {"key": key, "next_flow": int(next_flow), "hopper": hstate}
    _write_json(state, state_path)
    return state


_TRACK_EMPTY = pd.DataFrame({"flow_id": pd.Series(dtype=np.int32), "frame": pd.Series(dtype=np.int32),
                             "particle": pd.Series(dtype=np.int64), "x": pd.Series(dtype=float),
                             "y": pd.Series(dtype=float), "diameter": pd.Series(dtype=float)})
_TRUTH_EMPTY = pd.DataFrame({"flow_id": pd.Series(dtype=np.int32), "particle": pd.Series(dtype=np.int64),
                             "frame": pd.Series(dtype=np.int32), "mass": pd.Series(dtype=float)})


def _consolidate(out: Path, cfg: DEMConfig, seed: int, n_req: int, n_done: int, lv: str) -> None:
    _write_parquet(_concat_parts(out, n_done, "tracks", _TRACK_EMPTY), out / "tracks.parquet")
    _write_parquet(_concat_parts(out, n_done, "truth", _TRUTH_EMPTY), out / "truth.parquet")
    _write_parquet(_concat_parts(out, n_done, "snapshots", _empty_snapshots()), out / "snapshots.parquet")
    flows = _concat_parts(out, n_done, "flow")
    _write_parquet(flows, out / "flows.parquet")
    _write_json(_meta(cfg, seed, n_req, n_done, lv), out / "meta.json")


def mass_series_from_truth(truth: pd.DataFrame, flows: pd.DataFrame, *, fps: float = 130.0) -> pd.DataFrame:
    """Ejected mass M(t) per flow and frame from the engine's exits (the ground truth).

    Parameters
    ----------
    truth : pandas.DataFrame
        ``flow_id, particle, frame, mass`` (mass in m_L).
    flows : pandas.DataFrame
        ``flow_id, n_frames`` (the length of each flow).
    fps : float
        Frame rate (1/s).

    Returns
    -------
    pandas.DataFrame
        ``flow_id, frame, t, mass``: cumulative mass (m_L) at every frame, ``t = frame / fps`` (s).

    Examples
    --------
    >>> truth = pd.DataFrame({"flow_id": [0, 0], "particle": [5, 6], "frame": [1, 3], "mass": [1.0, 0.5]})
    >>> flows = pd.DataFrame({"flow_id": [0], "n_frames": [4]})
    >>> mass_series_from_truth(truth, flows)["mass"].tolist()
    [0.0, 1.0, 1.0, 1.5]
    """
    fid, frame, m = _cumulative_mass(truth, flows["flow_id"].to_numpy(), flows["n_frames"].to_numpy())
    return pd.DataFrame({"flow_id": fid.astype(np.int32), "frame": frame.astype(np.int32), "t": frame / fps,
                         "mass": m})
