"""What a virtual-hopper run cost: CPU hours, per flow and per hundred stops."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = ["RunCost", "run_cost", "engine_stops"]


@dataclass(frozen=True)
class RunCost:
    """CPU cost of the flows of a run that carry a CPU time.

    Attributes
    ----------
    flows : int
        Flows with a CPU time (``flows.parquet``'s ``cpu_s``; runs before it was recorded have none).
    stops : int
        Their stops.
    cpu_h : float
        Their CPU time (h); the fill and the loading of checkpoints are not in it.
    cpu_s_per_flow : float
        Mean CPU time per flow (s).
    cpu_h_per_100_stops : float
        CPU hours per hundred stops (h); NaN without stops.
    """

    flows: int
    stops: int
    cpu_h: float
    cpu_s_per_flow: float
    cpu_h_per_100_stops: float


def engine_stops(flows: pd.DataFrame) -> np.ndarray:
    """The engine's stops of each flow: its pauses, plus one for a flow that ended in a clog.

    Examples
    --------
    >>> engine_stops(pd.DataFrame({"status": ["clog", "truncated"], "n_pauses": [2, 1]})).tolist()
    [3, 1]
    """
    return flows["n_pauses"].to_numpy() + (flows["status"] == "clog").to_numpy()


def run_cost(flows: pd.DataFrame, stops: pd.Series | None = None) -> RunCost:
    """CPU cost of a run from its ``flows.parquet``.

    Parameters
    ----------
    flows : pandas.DataFrame
        ``flow_id, status, n_pauses, cpu_s`` (CPU seconds of each flow; NaN or absent: not timed).
    stops : pandas.Series, optional
        Stops per flow, indexed by ``flow_id`` (e.g. the laboratory's labels,
        :func:`hopperflow.dem.labels.label_stops`); default the engine's: its pauses, plus one for
        a flow that ended in a clog.

    Returns
    -------
    RunCost

    Examples
    --------
    >>> f = pd.DataFrame({"flow_id": [0, 1, 2], "status": ["clog"] * 3, "n_pauses": [1, 0, 3],
    ...                   "cpu_s": [36.0, 18.0, float("nan")]})
    >>> c = run_cost(f)
    >>> c.flows, c.stops, round(c.cpu_h_per_100_stops, 3)
    (2, 3, 0.5)
    """
    cpu = flows["cpu_s"] if "cpu_s" in flows else pd.Series(np.nan, index=flows.index)
    timed = flows[cpu.notna().to_numpy()]
    if stops is None:
        per = engine_stops(timed)
    else:
        per = stops.reindex(timed["flow_id"]).fillna(0).to_numpy()
    n_stops = int(per.sum())
    cpu_s = float(cpu[cpu.notna()].sum())
    n = int(len(timed))
    return RunCost(flows=n, stops=n_stops, cpu_h=cpu_s / 3600,
                   cpu_s_per_flow=cpu_s / n if n else float("nan"),
                   cpu_h_per_100_stops=cpu_s / 3600 * 100 / n_stops if n_stops else float("nan"))
