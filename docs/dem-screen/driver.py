"""Run screen settings one after another, one LAMMPS at a time, each until its wall-clock deadline
(checked after every completed flow, so no flow is lost).  Usage: driver.py NAME:SEED:MINUTES ..."""
import json, sys, time
from hopperflow.dem import run as R
from hopperflow.dem.config import load_dem_config

class Stop(Exception):
    pass

orig = R._consolidate
state = {"deadline": 0.0, "t": 0.0, "log": None}

def cons(out, cfg, seed, n_req, n_done, lv):
    orig(out, cfg, seed, n_req, n_done, lv)
    now = time.process_time()
    with open(state["log"], "a") as f:
        f.write(json.dumps({"n_done": n_done, "cpu_s": now - state["t"], "wall": time.time()}) + "\n")
    state["t"] = now
    if time.time() > state["deadline"]:
        raise Stop

R._consolidate = cons
for spec in sys.argv[1:]:
    name, seed, minutes = spec.split(":")
    state["deadline"] = time.time() + 60 * float(minutes)
    state["t"] = time.process_time()
    state["log"] = f"/work/dem-screen/{name}.cpu.jsonl"
    cfg = load_dem_config(f"/work/dem-screen/{name}.toml")
    print("start", name, time.ctime(), flush=True)
    try:
        R.run_dem(cfg, n_flows=10000, seed=int(seed), out=f"/work/dem-screen/{name}")
    except Stop:
        pass
    print("stop", name, time.ctime(), flush=True)
