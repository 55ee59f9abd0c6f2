"""Locating disks in one frame: threshold, distance transform, watershed (scikit-image, scipy.ndimage).

Lit disks on a dark background: the smoothed frame is thresholded (Otsu), the distance transform
of the foreground peaks at each disk's centre at about its radius even where disks touch, its
local maxima seed a watershed that splits touching disks along their necks, and each region gives
a centre (its centroid), size measures (the diameter of its part above half the disk's own level,
the distance transform's maximum, the area) and a brightness.  Regions that touch the border of
the region of interest are flagged (their disk may be cut off).  :func:`flat_field` estimates the
lighting of a static scene, to divide frames by.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .._validate import real
from ..errors import ParameterError

__all__ = ["LocateSettings", "locate_frame", "flat_field", "FEATURE_COLUMNS"]

FEATURE_COLUMNS = ["frame", "x", "y", "size", "dt_radius", "area", "brightness", "edge"]


@dataclass(frozen=True)
class LocateSettings:
    """How disks are found.

    Parameters
    ----------
    min_radius_px : float
        Radius of the smallest grain class, pixels (from its diameter and the pixel scale).
    max_radius_px : float
        Radius of the largest grain class, pixels.
    smoothing : float
        Gaussian smoothing before thresholding, pixels.
    threshold : float, optional
        Foreground threshold in grey levels of the frame; default Otsu's per frame.
    min_separation : float
        Least distance between two disk centres, as a fraction of the smallest radius (local
        maxima of the distance transform closer than this are one disk).
    min_peak : float
        Least distance-transform maximum of a disk, as a fraction of the smallest radius
        (smaller foreground specks are noise or a cut-off edge).
    min_contrast : float
        A frame whose thresholded foreground is not brighter than the background by this many
        standard deviations of the pixel noise holds no disk (the threshold split noise).

    Examples
    --------
    >>> s = LocateSettings(min_radius_px=15.0, max_radius_px=21.5)
    >>> s.min_distance_px
    9
    """

    min_radius_px: float
    max_radius_px: float
    smoothing: float = 1.0
    threshold: float | None = None
    min_separation: float = 0.6
    min_peak: float = 0.4
    min_contrast: float = 4.0

    def __post_init__(self) -> None:
        real("min_radius_px", self.min_radius_px, positive=True)
        real("max_radius_px", self.max_radius_px, positive=True)
        if self.max_radius_px < self.min_radius_px:
            raise ParameterError("parameter 'max_radius_px' must be >= 'min_radius_px'")
        if self.min_radius_px < 2.0:
            raise ParameterError(f"grains of radius {self.min_radius_px:.2f} pixels are too small to locate (at least 2 "
                                 "pixels: a smaller pixel scale, or check the diameters)")
        real("smoothing", self.smoothing)
        real("min_separation", self.min_separation, positive=True)
        real("min_peak", self.min_peak, positive=True)

    @property
    def min_distance_px(self) -> int:
        return max(1, int(self.min_separation * self.min_radius_px))


def locate_frame(img: np.ndarray, settings: LocateSettings, *, frame: int = 0, offset=(0, 0),
                 gain: np.ndarray | None = None) -> pd.DataFrame:
    """Find the disks in one frame (or a region of interest of it).

    Parameters
    ----------
    img : 2-D array
        Grey levels, brighter disks on a darker background.
    settings : LocateSettings
    frame : int
        Frame number written into the ``frame`` column.
    offset : (int, int)
        (row, column) of ``img[0, 0]`` in the whole frame: added to the positions.
    gain : 2-D array, optional
        The lighting (:func:`flat_field`), the shape of ``img``: the frame is divided by it first.

    Returns
    -------
    pandas.DataFrame
        ``frame, x, y, size, dt_radius, area, brightness, edge``: ``x, y`` the centre in pixels of
        the whole frame (column, row; pixel centres at integers), ``size`` the apparent diameter in
        pixels (of the region's part above half the disk's own level), ``dt_radius`` the distance
        transform's maximum,
        ``area`` the region's area (pixels), ``brightness`` its mean grey level, ``edge`` whether it
        touches the image border.

    Examples
    --------
    >>> yy, xx = np.mgrid[0:60, 0:100]
    >>> img = 20.0 + 200.0 * (((xx - 30) ** 2 + (yy - 30) ** 2 < 15 ** 2) | ((xx - 60) ** 2 + (yy - 30) ** 2 < 15 ** 2))
    >>> f = locate_frame(img, LocateSettings(min_radius_px=12.0, max_radius_px=18.0))
    >>> len(f), f["x"].round().tolist(), f["y"].round().tolist()
    (2, [30.0, 60.0], [30.0, 30.0])
    """
    from scipy import ndimage as ndi
    from skimage.feature import peak_local_max
    from skimage.filters import threshold_otsu

    img = np.asarray(img, dtype=np.float32)
    if gain is not None:
        img = img / gain
    g = ndi.gaussian_filter(img, settings.smoothing) if settings.smoothing > 0 else img
    if settings.threshold is not None:
        thr = float(settings.threshold)
    else:
        if float(g.max()) - float(g.min()) < 1e-6:
            return _empty(frame)
        thr = float(threshold_otsu(g))
    mask = g > thr
    if not mask.any() or mask.all():
        return _empty(frame)
    # a threshold that only splits noise (no disk in view): foreground hardly brighter than background
    # (noise level: the median absolute deviation of the frame from its smoothed self, every other pixel of every other row)
    resid = (img - g)[::2, ::2] if settings.smoothing > 0 else np.zeros(1)
    noise = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
    if float(g[mask].mean()) - float(g[~mask].mean()) < settings.min_contrast * max(noise, 1e-6):
        return _empty(frame)
    dt = ndi.distance_transform_edt(mask).astype(np.float32)
    min_peak = settings.min_peak * settings.min_radius_px
    peaks = peak_local_max(dt, min_distance=settings.min_distance_px, threshold_abs=min_peak, exclude_border=False)
    if len(peaks) == 0:
        return _empty(frame)
    labels = _split(mask, dt, peaks)
    n = len(peaks)
    lab = labels.ravel()
    keep = lab > 0
    lab_k = lab[keep]
    rr, cc = np.divmod(np.flatnonzero(keep), mask.shape[1])
    area = np.bincount(lab_k, minlength=n + 1)[1:].astype(np.float64)
    w = np.maximum(g.ravel()[keep] - thr, 0.0) + 1e-3      # weight by brightness above threshold
    wsum = np.bincount(lab_k, weights=w, minlength=n + 1)[1:]
    ys = np.bincount(lab_k, weights=w * rr, minlength=n + 1)[1:] / wsum
    xs = np.bincount(lab_k, weights=w * cc, minlength=n + 1)[1:] / wsum
    bright = np.bincount(lab_k, weights=img.ravel()[keep], minlength=n + 1)[1:] / np.maximum(area, 1)
    dtmax = dt[peaks[:, 0], peaks[:, 1]].astype(np.float64)       # a peak is its region's maximum
    # apparent diameter at half of each disk's own level: uneven lighting scales a disk and its rim
    # alike, so the half-level contour stays put where a global threshold would cut deeper into dim
    # disks (background: the mean below the threshold)
    bg = float(g[~mask].mean())
    half = 0.5 * (bg + g[peaks[:, 0], peaks[:, 1]].astype(np.float64))
    above = g.ravel()[keep] > np.r_[np.inf, half][lab_k]
    a_half = np.bincount(lab_k[above], minlength=n + 1)[1:].astype(np.float64)
    border = np.zeros(n + 1, dtype=bool)
    for edge in (labels[0, :], labels[-1, :], labels[:, 0], labels[:, -1]):
        border[np.unique(edge)] = True
    ok = (area > 0) & (dtmax >= min_peak)
    out = pd.DataFrame({
        "frame": np.full(n, frame, dtype=np.int64),
        "x": xs + offset[1],
        "y": ys + offset[0],
        "size": 2.0 * np.sqrt(a_half / np.pi),
        "dt_radius": dtmax,
        "area": area,
        "brightness": bright,
        "edge": border[1:],
    })[ok]
    return out.reset_index(drop=True)


def flat_field(frames, settings: LocateSettings) -> np.ndarray:
    """The lighting of a static scene from a few frames: a smooth gain, median 1, to divide frames by.

    In blocks of about two large diameters, the 95th percentile of the smoothed grey levels (the lit
    bodies of the disks in that block), the largest over the frames (grains pass everywhere over
    time); blocks that never hold a lit disk (below the floor, say) take the median of the others;
    interpolated linearly between block centres.

    Examples
    --------
    >>> yy, xx = np.mgrid[0:120, 0:200]
    >>> light = 1.0 - 0.5 * xx / 200                   # half as bright on the right
    >>> img = light * (20.0 + 200.0 * (((xx % 40) - 20) ** 2 + ((yy % 40) - 20) ** 2 < 15 ** 2))
    >>> g = flat_field([img], LocateSettings(min_radius_px=12.0, max_radius_px=16.0))
    >>> round(float(g[60, 10] / g[60, 190]), 1)     # the light's ratio there is 1.86; blocks of 64 px
    1.7
    """
    from scipy import ndimage as ndi

    frames = [np.asarray(f, dtype=np.float32) for f in frames]
    h, w = frames[0].shape
    bs = max(8, int(round(4 * settings.max_radius_px)))
    nr, nc = max(1, -(-h // bs)), max(1, -(-w // bs))
    level = np.zeros((nr, nc))
    for f in frames:
        g = ndi.gaussian_filter(f, settings.smoothing) if settings.smoothing > 0 else f
        for i in range(nr):
            for j in range(nc):
                blk = g[i * bs:(i + 1) * bs, j * bs:(j + 1) * bs]
                level[i, j] = max(level[i, j], float(np.percentile(blk, 95)))
    lo = float(np.percentile(np.concatenate([f.ravel() for f in frames]), 5))
    top = float(level.max())
    lit = level - lo > 0.35 * (top - lo)
    if not lit.any():
        return np.ones((h, w), dtype=np.float32)
    level = np.where(lit, level, np.median(level[lit]))
    # block values at block centres -> every pixel (linear, held constant beyond the outer centres)
    rr = (np.arange(h) + 0.5) / bs - 0.5
    cc = (np.arange(w) + 0.5) / bs - 0.5
    R, C = np.meshgrid(np.clip(rr, 0, nr - 1), np.clip(cc, 0, nc - 1), indexing="ij")
    field = ndi.map_coordinates(level, [R, C], order=1, mode="nearest")
    return (field / np.median(field)).astype(np.float32)


def _split(mask, dt, peaks):
    """Label the disks: a watershed of the distance transform from its peaks, within the foreground
    (label k + 1 is ``peaks[k]``'s region).  A power-diagram split of touching pieces was tried and
    was slower (45 against 28 ms per 451x315 frame) and no more accurate."""
    from skimage.segmentation import watershed

    markers = np.zeros(mask.shape, dtype=np.int32)
    markers[peaks[:, 0], peaks[:, 1]] = np.arange(1, len(peaks) + 1)
    return watershed(-dt, markers, mask=mask)


def _empty(frame: int) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=("int64" if c == "frame" else "bool" if c == "edge" else "float64"))
                         for c in FEATURE_COLUMNS})
