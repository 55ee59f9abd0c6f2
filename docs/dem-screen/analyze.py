"""Screen row of virtual-hopper runs (issue 15): Fig. 4 against the paper and the calibration bands.

    python docs/dem-screen/analyze.py RUN_DIR[+RUN_DIR...] ... [--markdown]   # or 'sample'

'A+B' analyses runs of one setting together (flow ids offset).  The stops are the segmented stops
of the engine's M(t) (the laboratory's definition); their snapshots come from the tracks
(hopperflow.dem.labels.read_stop_snapshots: the field of view at each stop) where the folder keeps
them, else the engine's snapshots relabelled (label_stops; the shipped sample).  Arches by
find_arches with Outlet.from_meta, the comparison by hopperflow.arches.compare.paper_comparison, the
bands by calibration_summary with the segmented events ('pause_share_labelled': flows with a
labelled pause; 'pause_share_engine': the engine's exit-gap rule).  CPU from flows.parquet's cpu_s
(hopperflow.dem.run_cost over the labelled stops), else RUN_DIR.cpu.jsonl (driver.py).  In
--markdown the pauses column is 'labelled (segmented)'.  --by-duration: the measures' means for
clogs and for pauses by duration instead.  One JSON line (or table row) per argument.
"""
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from hopperflow.arches import ArchDensityMap, find_arches
from hopperflow.arches.compare import paper_comparison
from hopperflow.arches.geometry import Outlet
from hopperflow.dem import run_cost
from hopperflow.dem.calibrate import calibration_summary
from hopperflow.dem.labels import engine_events, label_stops, mass_from_truth, read_stop_snapshots
from hopperflow.segmentation import Segmentation


def load_one(run):
    """snapshots of the segmented stops (from the tracks where kept, else the engine's relabelled),
    mass, flows, meta, and whether the snapshots came from the tracks."""
    if run == "sample":
        from hopperflow.dem import load_dem_sample

        s = load_dem_sample()
        mass = s["mass"][["flow_id", "frame", "mass"]]
        return label_stops(s["snapshots"], mass), mass, s["flows"], s["meta"], False
    run = Path(run)
    meta = json.loads((run / "meta.json").read_text())
    flows = pd.read_parquet(run / "flows.parquet")
    mass = mass_from_truth(pd.read_parquet(run / "truth.parquet"), flows.set_index("flow_id")["n_frames"])
    if (run / "tracks.parquet").exists():
        return read_stop_snapshots(run), mass, flows, meta, True
    return label_stops(pd.read_parquet(run / "snapshots.parquet"), mass), mass, flows, meta, False


def load(spec):
    """'A+B+...': runs of one setting side by side, flow and event ids offset (as hopperflow dem merge)."""
    parts = [load_one(r) for r in spec.split("+")]
    if len(parts) == 1:
        return parts[0]
    labs, masses, flowss = [], [], []
    f_off = e_off = 0
    for lab, mass, flows, meta, _ in parts:
        labs.append(lab.assign(flow_id=lab["flow_id"] + f_off, event_id=lab["event_id"] + e_off))
        masses.append(mass.assign(flow_id=mass["flow_id"] + f_off))
        flowss.append(flows.assign(flow_id=flows["flow_id"] + f_off))
        f_off += int(flows["flow_id"].max()) + 1
        e_off += int(lab["event_id"].max()) + 1 if len(lab) else 0
    return (pd.concat(labs, ignore_index=True), pd.concat(masses, ignore_index=True),
            pd.concat(flowss, ignore_index=True), parts[0][3], all(p[4] for p in parts))


def row(run):
    lab, mass, flows, meta, from_tracks = load(run)
    seg = Segmentation(fps=float(meta["fps"]))
    arches = find_arches(lab.drop(columns=[c for c in ("engine_outcome",) if c in lab.columns]), Outlet.from_meta(meta))
    pc = paper_comparison(arches)
    started = flows[flows["status"] != "no_start"]
    ev = engine_events(mass[mass["flow_id"].isin(started["flow_id"])], seg)
    cal = calibration_summary(flows.to_dict("records"), float(meta["fps"]), events=ev)
    ev_first = lab.groupby("event_id").first()
    out = {
        "run": str(run), "flows": int(len(flows)),
        "stops": int(len(ev_first)), "pauses": int((ev_first["outcome"] == "pause").sum()),
        "clogs": int((ev_first["outcome"] == "clog").sum()),
        "snapshots_from": "tracks" if from_tracks else "engine",
        "arches": int(len(arches)),
        "mean_mass": cal["mean_mass"], "se_mass": cal["se_mass"], "rate": cal["rate"],
        "pause_share_segmented": cal["pause_share"], "pause_share_engine": cal["engine_pause_share"],
        "pause_share_labelled": float(started["flow_id"].isin(ev_first.loc[ev_first["outcome"] == "pause", "flow_id"]).mean()),
        "n_no_start": cal["n_no_start"], "n_truncated": cal["n_truncated"],
        "comparison": {r["measure"]: {"diff": r["difference"], "lo": r["ci_lo"], "hi": r["ci_hi"],
                                      "verdict": r["verdict"], "n_pause": r["n_pause"], "n_clog": r["n_clog"]}
                       for r in pc.to_dict("records")},
    }
    n_seg = int((ev["kind"] == "pause").sum())
    out["segmented_pauses"] = n_seg  # of M(t); 'pauses' is those with a snapshot (a stopped outlet)
    per_flow_stops = ev_first.groupby("flow_id").size()
    cost = run_cost(flows, stops=per_flow_stops)
    cpu = Path(str(run).split("+")[0] + ".cpu.jsonl")
    if cost.flows:
        out["cpu_s_per_flow"] = cost.cpu_s_per_flow
        out["cpu_flows_logged"] = cost.flows
        out["cpu_h_per_100_stops"] = cost.cpu_h_per_100_stops
    elif run != "sample" and cpu.exists():
        logged = list({r["n_done"]: r for r in (json.loads(l) for l in cpu.read_text().splitlines() if l.strip())}.values())
        per_flow = float(np.mean([r["cpu_s"] for r in logged]))
        out["cpu_s_per_flow"] = per_flow
        out["cpu_flows_logged"] = len(logged)
        out["cpu_h_per_100_stops"] = per_flow * len(flows) / max(out["stops"], 1) * 100 / 3600
    return out


def markdown(r, name=None) -> str:
    """One line of the screen table in docs/dem.md."""
    def m(k):
        c = r["comparison"].get(k)
        if c is None:
            return "-"
        return f"{c['diff']:+.2f} [{c['lo']:+.2f}, {c['hi']:+.2f}] {c['verdict']}"
    cpu = r.get("cpu_h_per_100_stops")
    return (f"| {name or r['run']} | {r['flows']} | {r['stops']} | {r['pauses']} ({r.get('segmented_pauses', '-')}) | {r['clogs']} | {m('width')} | "
            f"{m('height')} | {m('angle_min')} | {m('angle_std')} | {m('size')} | {r['mean_mass']:.0f} +- "
            f"{r['se_mass']:.0f} | {r['rate']:.0f} | {100 * r['pause_share_labelled']:.0f}% "
            f"({100 * r['pause_share_engine']:.0f}%, {100 * r['pause_share_segmented']:.0f}%) | "
            f"{'-' if cpu is None else f'{cpu:.2f}'} |")


def r_name(spec: str) -> str:
    return "+".join(Path(p).name for p in spec.split("+"))


def by_duration(run) -> pd.DataFrame:
    """Mean of each measure for clogs and for pauses by duration (< 0.2 s, 0.2-1 s, > 1 s)."""
    lab, mass, flows, meta, _ = load(run)
    arches = find_arches(lab.drop(columns=[c for c in ("engine_outcome",) if c in lab.columns]), Outlet.from_meta(meta))
    arches = arches[arches["status"] == "ok"].copy()
    arches["size"] = ArchDensityMap().arch_sizes(arches)
    dur = arches["event_id"].map(lab.groupby("event_id")["duration"].first())
    arches["stop"] = np.where(arches["outcome"] == "clog", "clog",
                              np.where(dur < 0.2, "pause < 0.2 s", np.where(dur < 1.0, "pause 0.2-1 s", "pause > 1 s")))
    cols = ["width", "height", "angle_min", "angle_std", "size", "n_grains"]
    g = arches.groupby("stop")
    return g[cols].mean().assign(n=g.size())


if __name__ == "__main__":
    md = "--markdown" in sys.argv
    if "--by-duration" in sys.argv:
        for r in [a for a in sys.argv[1:] if not a.startswith("--")]:
            t = by_duration(r)
            if md:  # a docs table without tabulate
                head = "| stop | " + " | ".join(t.columns) + " |\n|---|" + "---|" * len(t.columns)
                body = "\n".join(f"| {i} | " + " | ".join(f"{v:.2f}" if c != "n" else f"{int(v)}" for c, v in r.items()) + " |"
                                 for i, r in t.iterrows())
                print(f"{r_name(r)}:\n{head}\n{body}", flush=True)
            else:
                print(f"{r_name(r)}:\n{t.round(2).to_string()}", flush=True)
        sys.exit(0)
    for r in [a for a in sys.argv[1:] if a != "--markdown"]:
        res = row(r)
        print(markdown(res, Path(r).name) if md else json.dumps(res, default=float), flush=True)
