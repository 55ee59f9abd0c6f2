"""Run screen settings one after another, one LAMMPS per driver, each until it has enough stops or
its wall-clock deadline passes (both checked after every completed flow, so no flow is lost).

    driver.py NAME:SEED:MINUTES[:STOPS[:EXTRA]] ...

STOPS counts the laboratory's stops (the segmented stops of M(t)) of the run together with those of
the folders EXTRA (runs of the same setting with other seeds, '+'-separated, analysed with it).  Start two
drivers with different settings (or different seeds of one setting into separate folders, merged
afterwards with ``hopperflow dem merge``) to use both cores.  CPU seconds per flow go to NAME.cpu.jsonl.
"""
import json
import sys
import time
from pathlib import Path

import pandas as pd

from hopperflow.dem import run as R
from hopperflow.dem.config import load_dem_config

HERE = Path("/work/dem-screen")


class Stop(Exception):
    pass


orig = R._consolidate
state = {"deadline": 0.0, "t": 0.0, "log": None, "stops": None, "extra": []}


def seg_stops(out: Path) -> int:
    """The segmented stops of a run: pauses of M(t) plus one clog per complete flow (the stops
    that analyze.py takes from the tracks)."""
    from hopperflow.dem.labels import engine_events, mass_from_truth

    f = pd.read_parquet(out / "flows.parquet")
    if not len(f):
        return 0
    ev = engine_events(mass_from_truth(pd.read_parquet(out / "truth.parquet"), f.set_index("flow_id")["n_frames"]))
    last = ev.groupby("flow_id").last()
    return int((ev["kind"] == "pause").sum() + (~last["censored"].astype(bool)).sum())


def enough(out: Path) -> bool:
    have = sum(seg_stops(d) for d in [out, *state["extra"]] if (d / "flows.parquet").exists())
    return bool(state["stops"]) and have >= state["stops"]


def cons(out, cfg, seed, n_req, n_done, lv):
    orig(out, cfg, seed, n_req, n_done, lv)
    now = time.process_time()
    with open(state["log"], "a") as f:
        f.write(json.dumps({"n_done": n_done, "cpu_s": now - state["t"], "wall": time.time()}) + "\n")
    state["t"] = now
    if time.time() > state["deadline"] or enough(Path(out)):
        raise Stop


R._consolidate = cons
for spec in sys.argv[1:]:
    name, seed, minutes, *rest = spec.split(":")
    state["deadline"] = time.time() + 60 * float(minutes)
    state["stops"] = int(rest[0]) if rest else None
    state["extra"] = [Path(p) for p in rest[1].split("+")] if len(rest) > 1 else []
    state["t"] = time.process_time()
    state["log"] = HERE / f"{name}.cpu.jsonl"
    out = HERE / name
    if (out / "flows.parquet").exists() and enough(out):
        print("done", name, time.ctime(), flush=True)
        continue
    cfg = load_dem_config(HERE / f"{name}.toml")
    print("start", name, time.ctime(), flush=True)
    try:
        R.run_dem(cfg, n_flows=10000, seed=int(seed), out=out)
    except Stop:
        pass
    print("stop", name, time.ctime(), flush=True)
