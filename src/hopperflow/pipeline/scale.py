"""The data's own flow-rate scale, and thresholds that fit it.

The default thresholds of :class:`hopperflow.Segmentation` fit the laboratory's hopper (about
58 m_L/s at D = 3.86 d_L). A slow, continuous series, a trickle of single grains at a few grains
per second, falls below them: each grain's mass is less than ``min_flow_mass``, so no restart is
ever confirmed and the whole trickle is "zero flow". This module measures the scale of a mass
series and says when the thresholds do not fit it, and derives thresholds that do
(``--w-zero auto``, ``--min-flow-mass auto``):

* the **steady rate** is the mean mass rate over the windows of ``WINDOW`` s inside flowing
  stretches (a window in which mass passes, between two such windows; the clogs, the pauses and
  the partial windows at their edges are left out), m_L/s;
* the **grain mass** is the median size of the isolated passages, the runs of rising M bounded
  by still frames, when there are at least ``MIN_PASSAGES`` of them and they carry at least half
  the mass (a trickle, a slow simulation of whole grains); in a dense flow passages merge and the
  mass unit m_L (a large grain) is taken;
* ``w_zero`` auto is ``W_ZERO_FRACTION`` of the steady rate and ``min_flow_mass`` auto is
  ``GRAINS_TO_RESTART`` grains.

Why these: the zero-flow threshold must lie far below the steady W (so that flow is not taken for
zero flow) and the mass a restart must pass must lie below what one flowing stretch passes (so
that a flow of a few grains is a flow); half a grain lets any grain that passes restart the flow
while the fractions of a grain that a stalled arch shifts do not.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import ParameterError

__all__ = ["FlowScale", "flow_scale", "auto_thresholds", "threshold_warnings", "small_burst_share", "AUTO_FIELDS",
           "WINDOW", "W_ZERO_FRACTION", "GRAINS_TO_RESTART"]

#: Window over which the steady rate is measured, s.
WINDOW = 0.5
#: ``w_zero`` auto as a fraction of the steady rate.
W_ZERO_FRACTION = 0.1
#: ``min_flow_mass`` auto, grains.
GRAINS_TO_RESTART = 0.5
#: Isolated passages needed before the grain mass is measured rather than taken as m_L.
MIN_PASSAGES = 10
#: The segmentation fields that accept ``auto``.
AUTO_FIELDS = ("w_zero", "min_flow_mass")


@dataclass(frozen=True)
class FlowScale:
    """The flow-rate scale of a mass series (:func:`flow_scale`).

    Attributes
    ----------
    rate : float
        Steady rate, m_L/s (NaN when no mass passes).
    grain_mass : float
        Mass of a grain, m_L (measured, or 1.0: the mass unit).
    grain_mass_measured : bool
        Whether ``grain_mass`` was measured from isolated passages.
    per_flow : pandas.DataFrame
        ``flow_id, rate, windows`` (m_L/s; windows with mass).
    """

    rate: float
    grain_mass: float
    grain_mass_measured: bool
    per_flow: pd.DataFrame

    @property
    def grains_per_second(self) -> float:
        """Steady rate in grains per second."""
        return self.rate / self.grain_mass

    def describe(self) -> str:
        """One line: the steady rate in m_L/s and grains/s."""
        how = "measured" if self.grain_mass_measured else "taken as m_L"
        return (f"steady rate {self.rate:.3g} m_L/s = {self.grains_per_second:.3g} grains/s "
                f"(grain mass {self.grain_mass:.3g} m_L, {how})")


def _runs(b: np.ndarray):
    d = np.diff(np.r_[0, b.astype(np.int8), 0])
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def flow_scale(mass: pd.DataFrame, fps: float, *, quiet_mass: float = 0.0) -> FlowScale:
    """Measure the steady rate and the grain mass of mass series.

    Parameters
    ----------
    mass : pandas.DataFrame
        ``flow_id, mass`` (m_L), frames consecutive within each flow, in order.
    fps : float
        Frame rate, 1/s.
    quiet_mass : float
        A window passing no more than this has no flow, m_L.

    Returns
    -------
    FlowScale

    Examples
    --------
    A grain of 1 m_L every 20 frames at 130 fps, 6.5 grains/s:

    >>> m = np.repeat(np.arange(200.0), 20)
    >>> sc = flow_scale(pd.DataFrame({"flow_id": 0, "mass": m}), 130.0)
    >>> round(sc.rate, 1), round(sc.grain_mass, 3), round(sc.grains_per_second, 1)
    (6.5, 1.0, 6.5)
    """
    if fps <= 0:
        raise ParameterError(f"parameter 'fps' must be > 0, got {fps}")
    win = max(2, int(round(WINDOW * fps)))
    m = mass["mass"].to_numpy(float)
    starts, ends, ids = _flows(mass)
    # windows of win frames from each flow's start (whole windows only), all flows at once
    nw = np.maximum((ends - starts - 1) // win, 0)
    owner = np.repeat(np.arange(starts.size), nw)
    k = np.arange(owner.size) - np.repeat(np.cumsum(nw) - nw, nw)
    lo = starts[owner] + k * win
    w = m[lo + win] - m[lo] if owner.size else np.empty(0)
    flowing = w > quiet_mass
    # windows whose neighbours flow too: the edges of a flowing stretch pass only part of a window
    prev = np.r_[False, flowing[:-1]] & (k > 0)
    nxt = np.r_[flowing[1:], False] & (k < nw[owner] - 1)
    inside = flowing & prev & nxt
    has_inside = np.bincount(owner, inside, minlength=starts.size) > 0
    sel = np.where(has_inside[owner], inside, flowing)
    n_sel = np.bincount(owner, sel, minlength=starts.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        rates = np.bincount(owner, np.where(sel, w, 0.0), minlength=starts.size) / n_sel * fps / win
    rate = float(w[sel].mean()) * fps / win if sel.any() else float("nan")
    # isolated passages: short runs of rising M between two still frames on either side, in a flow
    inc = np.diff(m)
    valid = np.ones(inc.size, bool)
    valid[ends[:-1] - 1] = False  # the step from one flow to the next
    total = float(inc[valid & (inc > 0)].sum())
    a, b = _runs(valid & (inc > 1e-9))
    f = np.searchsorted(starts, a, side="right") - 1
    ok = (b - a <= 6) & (a - starts[f] >= 2) & (b + 2 <= ends[f] - 1)
    a, b = a[ok], b[ok]
    still = (inc == 0.0)
    ok = still[a - 1] & still[a - 2] & still[b] & still[b + 1]
    passages = m[b[ok]] - m[a[ok]]
    # in a dense flow passages merge: the few isolated ones are not single grains
    measured = passages.size >= MIN_PASSAGES and passages.sum() >= 0.5 * total
    grain = float(np.median(passages)) if measured else 1.0
    per_flow = pd.DataFrame({"flow_id": ids, "rate": rates, "windows": n_sel.astype(int)})
    return FlowScale(rate=rate, grain_mass=grain, grain_mass_measured=measured, per_flow=per_flow)


def _flows(mass: pd.DataFrame):
    """First and one-past-last row of each flow, and its id."""
    fid = mass["flow_id"].to_numpy()
    brk = np.flatnonzero(fid[1:] != fid[:-1]) + 1
    starts = np.r_[0, brk].astype(np.int64)
    return starts, np.r_[brk, len(fid)].astype(np.int64), fid[starts] if len(fid) else fid[:0]


def auto_thresholds(scale: FlowScale, fields=AUTO_FIELDS) -> dict:
    """The thresholds derived from the scale, for the named fields (m_L/s and m_L).

    Examples
    --------
    >>> sc = FlowScale(rate=6.5, grain_mass=1.0, grain_mass_measured=True, per_flow=pd.DataFrame())
    >>> auto_thresholds(sc)
    {'w_zero': 0.65, 'min_flow_mass': 0.5}
    """
    unknown = sorted(set(fields) - set(AUTO_FIELDS))
    if unknown:
        raise ParameterError(f"'auto' is not a value of {', '.join(unknown)} (only of {', '.join(AUTO_FIELDS)})")
    if not np.isfinite(scale.rate) or scale.rate <= 0:
        raise ParameterError("cannot derive thresholds ('auto'): no mass passes in the series")
    values = {"w_zero": round(W_ZERO_FRACTION * scale.rate, 4),
              "min_flow_mass": round(GRAINS_TO_RESTART * scale.grain_mass, 4)}
    return {k: values[k] for k in fields}


def small_burst_share(mass: pd.DataFrame, definition) -> float:
    """Share of the mass that passes in bursts smaller than ``min_flow_mass``.

    A burst is a run of frames with W >= ``w_zero``; one that passes less than ``min_flow_mass``
    never restarts a flow, so its mass counts as zero flow (or is left in a pause)."""
    from ..events import flow_rate

    m = mass["mass"].to_numpy(float)
    starts, ends, _ = _flows(mass)
    w = flow_rate(m, definition.fps, offsets=np.r_[starts, m.size])
    w[np.repeat(ends - starts < 6, ends - starts)] = np.nan  # too short for a burst and its frames
    a, b = _runs(np.nan_to_num(w, nan=0.0) >= definition.w_zero)
    # each burst's mass over its frames and the window's reach (two frames before, one after)
    burst = m[np.minimum(b + 1, m.size - 1)] - m[np.maximum(a - 2, 0)]
    burst = burst[burst > 0]
    total = float(burst.sum())
    small = float(burst[burst < definition.min_flow_mass * (1.0 - 1e-6)].sum())
    return small / total if total > 0 else 0.0


def threshold_warnings(scale: FlowScale, definition, mass: pd.DataFrame | None = None) -> list[str]:
    """Lines saying which thresholds of ``definition`` do not fit the data (empty if all fit).

    ``w_zero`` does not fit when it is half the steady rate or more: steady flow then has
    zero-flow frames.  ``min_flow_mass`` does not fit when more than half the mass of ``mass``
    passes in bursts smaller than it (:func:`small_burst_share`): a trickle of grains then never
    restarts a flow and reads as zero flow."""
    if not np.isfinite(scale.rate) or scale.rate <= 0:
        return []
    out = []
    rate = scale.describe()
    fix = "thresholds that fit these data: --w-zero auto --min-flow-mass auto"
    if definition.w_zero >= 0.5 * scale.rate:
        out.append(f"w_zero = {definition.w_zero:g} m_L/s is comparable to the data's {rate}: steady flow "
                   f"would read as zero flow; {fix} ({W_ZERO_FRACTION:g} of the steady rate, "
                   f"{GRAINS_TO_RESTART:g} grain), or a smaller --w-zero")
    share = small_burst_share(mass, definition) if mass is not None and len(mass) else 0.0
    if share > 0.5:
        out.append(f"{share:.0%} of the mass passes in bursts of less than min_flow_mass = "
                   f"{definition.min_flow_mass:g} m_L ({definition.min_flow_mass / scale.grain_mass:.3g} grains; "
                   f"the data's {rate}): such bursts never restart a flow and read as zero flow; {fix}, or a "
                   "smaller --min-flow-mass and --w-zero")
    return out
