"""Write the shipped screen, src/hopperflow/data/dem/screen.json, from the rows of analyze.py.

    python docs/dem-screen/make_screen_json.py

Each setting's row is docs/dem-screen/rows/NAME.row.json (``analyze.py RUN[+RUN] > rows/NAME.row.json``);
hopperflow.dem.screen.load_dem_screen reads the file, the report and results.json show it.
"""
import json
from pathlib import Path

from hopperflow.io._atomic import atomic_path

HERE = Path(__file__).resolve().parent
DEST = HERE.parents[1] / "src" / "hopperflow" / "data" / "dem" / "screen.json"

# (name, seeds, description, shipped): one setting per mechanism, every other key the shipped default
SETTINGS = [
    ("previous_arch", [1501, 1601], "protocol.restart = 'previous_arch': each flow starts from the previous "
     "stop's arch as it stood (the laboratory's protocol)", True),
    ("broadband", [1502, 1602], "background: broadband 5-60 Hz, 0.15 g (RMS 0.106 g) in x and y at once, "
     "as from the recirculation hose, instead of the 0.2 g horizontal sine at 30 Hz", False),
    ("amplitude", [1605], "background: the horizontal 30 Hz sine at 0.1 g instead of 0.2 g", False),
    ("vertical", [1606, 1607], "background: the 0.2 g 30 Hz sine vertical instead of horizontal", False),
    ("friction", [1503, 1603], "grain-grain, grain-floor and grain-wall friction 0.5 -> 0.8", False),
    ("plate_drag", [1604], "plate drag (the front and back plates' friction) 80 -> 50 1/s", False),
]


def main():
    out = []
    for name, seeds, desc, shipped in SETTINGS:
        p = HERE / "rows" / f"{name}.row.json"
        if not p.exists():
            print(f"skipped {name}: no {p.name}")
            continue
        r = json.loads(p.read_text())
        out.append({"setting": name, "description": desc, "seeds": seeds, "shipped": shipped,
                    "flows": r["flows"], "stops": r["stops"], "pauses": r["pauses"], "clogs": r["clogs"],
                    "mean_mass": r["mean_mass"], "se_mass": r["se_mass"], "rate": r["rate"],
                    "pause_share": r["pause_share_labelled"], "cpu_h_per_100_stops": r["cpu_h_per_100_stops"],
                    "comparison": r["comparison"]})
    doc = {"what": "the virtual hopper's arch screen (docs/dem.md): clog minus pause for the paper's Fig. 4 "
                   "measures at each setting, the laboratory's segmented stops, 95% Welch intervals",
           "method": "docs/dem-screen/analyze.py", "settings": out}
    with atomic_path(DEST) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {DEST} ({len(out)} settings)")


if __name__ == "__main__":
    main()
