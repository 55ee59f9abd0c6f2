"""Merge virtual-hopper runs of one configuration into one folder, with distinct flow ids.

Two independent runs (different seeds, one LAMMPS each) use two cores where one serial LAMMPS
uses one; :func:`merge_dem_runs` puts them together as if they were one run: flow ids, stop
(event) ids and particle ids are offset so that none repeats, and each flow keeps where it came
from (``source_run``, ``source_flow_id`` in ``flows.parquet``; ``merged_from`` in ``meta.json``).
The merged folder is a product, not a run: it is not resumed; extend the source runs and merge again.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..errors import DataFileError, ParameterError
from ..io._atomic import atomic_path
from .config import DEMConfig
from .run import FORMAT, DEMRun

__all__ = ["merge_dem_runs"]

_TABLES = ("flows", "truth", "snapshots", "tracks")
#: Keys that decide only when the engine takes its own snapshots, not the grains' motion: runs that
#: differ in them alone are runs of one setting (their stops are taken from the tracks,
#: :func:`hopperflow.dem.labels.read_stop_snapshots`); each source's values are recorded.
SNAPSHOT_KEYS = ("protocol.min_stop", "protocol.snapshot_lag")
# the id columns that are offset in each table
_IDS = {"flows": ("flow_id",), "truth": ("flow_id", "particle"), "snapshots": ("event_id", "flow_id", "particle"),
        "tracks": ("flow_id", "particle")}


def _read_meta(run: Path) -> dict:
    p = run / "meta.json"
    if not p.is_file():
        raise DataFileError(f"{run}: not a virtual-hopper run folder (no meta.json)")
    try:
        meta = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise DataFileError(f"{p}: not readable as JSON ({e})") from None
    if meta.get("format") != FORMAT:
        raise DataFileError(f"{p}: format {meta.get('format')!r}, expected {FORMAT!r}")
    for t in _TABLES:
        if not (run / f"{t}.parquet").is_file():
            raise DataFileError(f"{run}: {t}.parquet is missing")
    return meta


def _config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    keys = sorted(set(a) | set(b))
    out = []
    for k in keys:
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}")
    return out


def _get(cfg: dict, dotted: str):
    for k in dotted.split("."):
        cfg = cfg[k]
    return cfg


def _max_id(path: Path, col: str) -> int:
    if col not in pq.read_schema(path).names:  # a run with no flows yet has an empty table
        return -1
    col_data = pq.read_table(path, columns=[col]).column(col)
    if len(col_data) == 0:
        return -1
    return int(pc.max(col_data).as_py())


def _offset(table: pa.Table, offsets: dict[str, int]) -> pa.Table:
    for col, off in offsets.items():
        i = table.schema.get_field_index(col)
        if i < 0 or off == 0:
            continue
        c = table.column(i)
        table = table.set_column(i, col, pc.add(c, pa.scalar(off, c.type)))
    return table


def merge_dem_runs(runs, out) -> DEMRun:
    """Merge run folders of one configuration (different seeds) into ``out``.

    Parameters
    ----------
    runs : sequence of str or os.PathLike
        Folders written by :func:`hopperflow.dem.run_dem` (``hopperflow dem run``), at least two,
        all with the same configuration and different seeds.  Their flows follow one another in
        the given order.
    out : str or os.PathLike
        Output folder (created; files in it are replaced, each written to a temporary name first).
        It must not be one of ``runs`` nor hold a resumable run.

    Returns
    -------
    DEMRun
        ``resumed_from`` is 0; ``flows`` has the columns of the sources plus ``source_run`` (index
        into ``meta.json``'s ``merged_from``) and ``source_flow_id``.

    Raises
    ------
    ParameterError
        Fewer than two runs, a folder given twice, configurations that differ (the keys are named;
        :data:`SNAPSHOT_KEYS`, which decide only the engine's own snapshots, may differ),
        a seed used twice (the flows would be copies), or ``out`` among the sources.
    DataFileError
        A folder that is not a complete run.

    Examples
    --------
    >>> merge_dem_runs(["only-one"], "merged")
    Traceback (most recent call last):
    ...
    hopperflow.errors.ParameterError: runs: give at least two run folders to merge, got 1
    """
    runs = [Path(r) for r in runs]
    out = Path(out)
    if len(runs) < 2:
        raise ParameterError(f"runs: give at least two run folders to merge, got {len(runs)}")
    resolved = [r.resolve() for r in runs]
    if len(set(resolved)) < len(resolved):
        raise ParameterError("runs: a folder is given twice")
    if out.resolve() in resolved:
        raise ParameterError(f"out: {out} is one of the runs to merge; choose another folder")
    if (out / ".state").exists():
        raise ParameterError(f"out: {out} holds a resumable run; choose another folder")
    metas = [_read_meta(r) for r in runs]
    cfgs = [DEMConfig.from_dict(m["config"]).to_dict() for m in metas]
    for r, c in zip(runs[1:], cfgs[1:]):
        diff = [k for k in _config_diff(cfgs[0], c) if k not in SNAPSHOT_KEYS]
        if diff:
            raise ParameterError(f"{r}: another configuration than {runs[0]} (differs in {', '.join(diff)})")
    for r, m in zip(runs, metas):
        if "merged_from" in m:
            raise ParameterError(f"{r}: is itself a merge; merge its source runs instead")
    seeds = [int(m["seed"]) for m in metas]
    if len(set(seeds)) < len(seeds):
        dup = next(s for s in seeds if seeds.count(s) > 1)
        raise ParameterError(f"runs: seed {dup} is used twice (the flows would be copies); merge runs of different seeds")

    out.mkdir(parents=True, exist_ok=True)
    # offsets: every id of run i lies above every id of runs 0..i-1
    flow_off, event_off, part_off = [], [], []
    f0 = e0 = p0 = 0
    for r in runs:
        flow_off.append(f0)
        event_off.append(e0)
        part_off.append(p0)
        f0 += _max_id(r / "flows.parquet", "flow_id") + 1
        e0 += _max_id(r / "snapshots.parquet", "event_id") + 1
        p0 += max(_max_id(r / f"{t}.parquet", "particle") for t in ("truth", "snapshots", "tracks")) + 1
    for t in _TABLES:
        schema = _union_schema([r / f"{t}.parquet" for r in runs])
        if t == "flows":
            schema = schema.append(pa.field("source_run", pa.int32())).append(
                pa.field("source_flow_id", schema.field("flow_id").type))
        with atomic_path(out / f"{t}.parquet") as tmp:
            with pq.ParquetWriter(tmp, schema) as writer:
                for i, r in enumerate(runs):
                    offs = {"flow_id": flow_off[i], "event_id": event_off[i], "particle": part_off[i]}
                    offs = {k: v for k, v in offs.items() if k in _IDS[t]}
                    f = pq.ParquetFile(r / f"{t}.parquet")
                    for g in range(f.num_row_groups):  # a row group at a time: tracks can be large
                        tab = f.read_row_group(g)
                        if t == "flows":
                            tab = tab.append_column("source_run", pa.array(np.full(tab.num_rows, i, np.int32)))
                            tab = tab.append_column("source_flow_id", tab.column("flow_id"))
                        writer.write_table(_conform(_offset(tab, offs), schema, r / f"{t}.parquet"))
    meta = dict(metas[0])
    n_done = sum(int(m["n_flows_completed"]) for m in metas)
    meta.update({
        "seed": seeds,
        "n_flows_requested": sum(int(m["n_flows_requested"]) for m in metas),
        "n_flows_completed": n_done,
        "merged_from": [{"path": os.fspath(r), "seed": s, "n_flows": int(m["n_flows_completed"]),
                         "flow_id_offset": fo, "event_id_offset": eo, "particle_offset": po,
                         "hopperflow_version": m.get("hopperflow_version"), "lammps_version": m.get("lammps_version"),
                         "snapshot_rule": {k: _get(c, k) for k in SNAPSHOT_KEYS}}
                        for r, s, m, fo, eo, po, c in zip(runs, seeds, metas, flow_off, event_off, part_off, cfgs)],
    })
    with atomic_path(out / "meta.json") as tmp:
        tmp.write_text(json.dumps(meta, indent=2, allow_nan=False))
    flows = pq.read_table(out / "flows.parquet").to_pandas()
    return DEMRun(out=out, n_flows=int(len(flows)), resumed_from=0, flows=flows)


def _union_schema(paths) -> pa.Schema:
    """The columns of all sources, in the first one's order (columns added since, like ``cpu_s``, last)."""
    try:
        return pa.unify_schemas([pq.read_schema(p).remove_metadata() for p in paths])
    except (pa.ArrowInvalid, pa.ArrowTypeError) as e:
        raise DataFileError(f"{', '.join(map(str, paths))}: the tables' columns do not agree ({e})") from None


def _conform(tab: pa.Table, schema: pa.Schema, path: Path) -> pa.Table:
    """A source's table in the merged schema: a column the source lacks is null."""
    cols = []
    for field in schema:
        if field.name in tab.column_names:
            try:
                cols.append(tab.column(field.name).cast(field.type))
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                raise DataFileError(f"{path}: column {field.name!r} has type {tab.schema.field(field.name).type}, "
                                    f"another run's has {field.type}") from None
        else:
            cols.append(pa.nulls(tab.num_rows, field.type))
    return pa.Table.from_arrays(cols, schema=schema)
