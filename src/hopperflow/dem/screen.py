"""The arch screen of the virtual hopper: which setting reproduces which of the paper's signs.

Fig. 4 of the paper: pause arches are wider and taller than clog arches, more irregular (a lower
minimum angle, a larger angle spread) and larger in the clog-minus-pause density map.  The screen
(docs/dem.md, "The arch screen") ran the virtual hopper at one setting per mechanism (restart
protocol, the background vibration's spectrum, direction and amplitude, friction, plate drag) and
compared each setting's segmented stops with the paper by
:func:`hopperflow.arches.paper_comparison`.  Its rows are shipped as ``data/dem/screen.json``
(written by ``docs/dem-screen/make_screen_json.py`` from the rows of ``docs/dem-screen/analyze.py``)
so that the report and ``results.json`` can state, with the evidence, which signs no screened
setting reproduces.
"""
from __future__ import annotations

import json
from importlib import resources

import pandas as pd

from ..arches.compare import PAPER_SIGNS
from .calibrate import TARGETS

__all__ = ["load_dem_screen", "signs_reproduced", "screen_record", "SCREEN_MEASURES"]

#: The measures of the comparison: those of :func:`hopperflow.arches.paper_comparison`, in its order.
SCREEN_MEASURES = tuple(PAPER_SIGNS)


def load_dem_screen() -> pd.DataFrame:
    """The shipped screen: one row per setting.

    Returns
    -------
    pandas.DataFrame
        ``setting`` (short name), ``description``, ``seeds``, ``flows``, ``stops``, ``pauses``,
        ``clogs`` (the laboratory's segmented stops with an arch), ``mean_mass`` and ``se_mass``
        (mass per flow, m_L), ``rate`` (m_L/s), ``pause_share`` (share of flows with a segmented
        pause), ``bands_ok`` (all three within the calibration bands of
        :data:`hopperflow.dem.calibrate.TARGETS`), ``cpu_h_per_100_stops`` (CPU hours), ``shipped``
        (the setting of the shipped sample), and for each measure of :data:`SCREEN_MEASURES`
        ``{m}_difference``, ``{m}_ci_lo``, ``{m}_ci_hi`` (clog minus pause and its 95% interval: mm
        for width and height, degrees for the angles, D^2 for size) and ``{m}_verdict``
        ('agree', 'disagree' or 'unresolved').

    Examples
    --------
    >>> s = load_dem_screen()
    >>> int(s["shipped"].sum())
    1
    >>> bool((s["stops"] > 0).all())
    True
    """
    with resources.as_file(resources.files("hopperflow") / "data" / "dem" / "screen.json") as p:
        doc = json.loads(p.read_text())
    rows = []
    for r in doc["settings"]:
        row = {k: r[k] for k in ("setting", "description", "seeds", "flows", "stops", "pauses", "clogs",
                                 "mean_mass", "se_mass", "rate", "pause_share", "cpu_h_per_100_stops")}
        row["shipped"] = bool(r.get("shipped", False))
        for m in SCREEN_MEASURES:
            c = r["comparison"][m]
            row.update({f"{m}_difference": c["diff"], f"{m}_ci_lo": c["lo"], f"{m}_ci_hi": c["hi"],
                        f"{m}_verdict": c["verdict"]})
        rows.append(row)
    out = pd.DataFrame(rows)
    f = TARGETS["factor"]
    out.insert(out.columns.get_loc("cpu_h_per_100_stops"), "bands_ok",
               out["mean_mass"].between(TARGETS["mass_mL"] / f, TARGETS["mass_mL"] * f)
               & out["rate"].between(TARGETS["rate_mL_per_s"] / f, TARGETS["rate_mL_per_s"] * f)
               & (out["pause_share"] >= TARGETS["min_pause_share"]))
    return out


def signs_reproduced(screen: pd.DataFrame | None = None, *, within_bands: bool = True) -> dict[str, list[str]]:
    """For each measure, the settings whose difference has the paper's sign and is resolved.

    Parameters
    ----------
    screen : pandas.DataFrame, optional
        Rows as from :func:`load_dem_screen` (default: the shipped screen).
    within_bands : bool
        Count only settings within the calibration bands (``bands_ok``).

    Returns
    -------
    dict
        ``{measure: [setting, ...]}``; an empty list: no screened setting reproduces that sign.

    Examples
    --------
    >>> sorted(signs_reproduced())
    ['angle_min', 'angle_std', 'height', 'size', 'width']
    """
    s = load_dem_screen() if screen is None else screen
    if within_bands:
        s = s[s["bands_ok"]]
    return {m: s.loc[s[f"{m}_verdict"] == "agree", "setting"].tolist() for m in SCREEN_MEASURES}


def screen_record(screen: pd.DataFrame | None = None) -> dict:
    """The screen as ``results.json`` holds it (``arches_screen``).

    Parameters
    ----------
    screen : pandas.DataFrame, optional
        Rows as from :func:`load_dem_screen` (default: the shipped screen).

    Returns
    -------
    dict
        ``settings``: one dict per setting (its counts, bands and, for each measure,
        ``{"difference", "ci": [lo, hi], "verdict"}``); ``signs_reproduced_by``: as
        :func:`signs_reproduced`; ``source``: where the evidence is documented.

    Examples
    --------
    >>> rec = screen_record()
    >>> sorted(rec["settings"][0]["width"])
    ['ci', 'difference', 'verdict']
    """
    s = load_dem_screen() if screen is None else screen
    keep = ["setting", "description", "seeds", "flows", "stops", "pauses", "clogs", "mean_mass", "rate",
            "pause_share", "bands_ok", "cpu_h_per_100_stops", "shipped"]
    settings = [{**{k: r[k] for k in keep},
                 **{m: {"difference": r[f"{m}_difference"], "ci": [r[f"{m}_ci_lo"], r[f"{m}_ci_hi"]],
                        "verdict": r[f"{m}_verdict"]} for m in SCREEN_MEASURES}}
                for r in s.to_dict("records")]
    return {"settings": settings, "signs_reproduced_by": signs_reproduced(s), "source": "docs/dem.md, docs/dem-screen/"}
