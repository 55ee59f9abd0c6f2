"""The account a pipeline run gives of itself: what was analysed, what was skipped and why."""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field

__all__ = ["PipelineReport", "PipelineWarning"]

logger = logging.getLogger(__name__)


class PipelineWarning(UserWarning):
    """A flow was skipped, or a recoverable defect of the tracks was repaired (the report counts it)."""


@dataclass
class PipelineReport:
    """Counts and messages of one pipeline run; nothing is dropped without an entry here.

    Attributes
    ----------
    source : str
        The file (or ``'tracks'``) that was read.
    n_rows : int
        Track rows read.
    flows_analysed : list
        ``flow_id`` of every flow that produced a mass series.
    skipped : dict
        ``flow_id -> reason`` (one line naming file, column and row) for every flow left out.
    counters : dict
        Repairs and special cases, summed over flows: ``entered_beyond`` (grains first seen
        beyond the boundary, counted once when first seen), ``relinked`` (a track lost near the
        outlet and found again under a new id, joined), ``gaps_interpolated`` (same-id gaps
        bridged linearly), ``missing_frames`` (frames with no row at all, bridged),
        ``class_changes`` (rows whose diameter class differs from the track's first row; the
        first class is kept), ``flows_without_start`` (no motion found; the first frame is used).
    notes : list of str
        Other messages, in order.
    truncated : dict
        ``flow_id -> message`` for every analysed flow whose series goes on after its clog: the
        segmentation leaves that part out (a recording that holds several flows, not cut).
    """

    source: str = "tracks"
    n_rows: int = 0
    flows_analysed: list = field(default_factory=list)
    skipped: dict = field(default_factory=dict)
    counters: dict = field(default_factory=lambda: {
        "entered_beyond": 0, "relinked": 0, "gaps_interpolated": 0, "missing_frames": 0,
        "class_changes": 0, "flows_without_start": 0})
    notes: list = field(default_factory=list)
    truncated: dict = field(default_factory=dict)

    @property
    def n_flows(self) -> int:
        """Flows found in the input (analysed + skipped)."""
        return len(self.flows_analysed) + len(self.skipped)

    def skip(self, flow_id, reason: str, *, warn: bool = True) -> None:
        """Record that ``flow_id`` is left out, and warn."""
        self.skipped[flow_id] = reason
        if warn:
            warnings.warn(f"flow {flow_id} skipped: {reason}", PipelineWarning, stacklevel=3)
        logger.info("flow %s skipped: %s", flow_id, reason)

    def note(self, message: str, *, warn: bool = False) -> None:
        """Record a message (and optionally warn)."""
        self.notes.append(message)
        if warn:
            warnings.warn(message, PipelineWarning, stacklevel=3)

    def truncate(self, flow_id, message: str) -> None:
        """Record (and warn) that the series of ``flow_id`` goes on after its clog, unanalysed."""
        self.truncated[flow_id] = message
        self.note(message, warn=True)

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + int(n)

    def merge(self, other: "PipelineReport") -> None:
        """Add another report's counts (for chunked runs)."""
        self.n_rows += other.n_rows
        self.flows_analysed.extend(other.flows_analysed)
        self.skipped.update(other.skipped)
        self.truncated.update(other.truncated)
        for k, v in other.counters.items():
            self.count(k, v)
        self.notes.extend(other.notes)

    def as_dict(self) -> dict:
        """A JSON-ready summary."""
        return {
            "source": self.source,
            "n_rows": self.n_rows,
            "n_flows": self.n_flows,
            "n_flows_analysed": len(self.flows_analysed),
            "n_flows_skipped": len(self.skipped),
            "skipped": {str(k): v for k, v in self.skipped.items()},
            "n_flows_truncated": len(self.truncated),
            "truncated": {str(k): v for k, v in self.truncated.items()},
            "counters": dict(self.counters),
            "notes": list(self.notes),
        }
