"""Shape statistics of one arch (Fig. 4a of the paper and the clogging literature).

All lengths are in the unit of the input; angles in degrees.  For an arch of grains
``0, 1, ..., n-1`` from left to right with centres ``(u_k, v_k)`` in the outlet frame (v up from the
outlet line):

``n_grains``
    n, the end grains (those resting on the supports) included.
``width``
    w = u_{n-1} - u_0, the horizontal distance between the centres of the two end grains
    (Garcimartin et al. 2010 call it the span).
``height``
    h = max_k [v_k - b(u_k)], the largest vertical distance of a grain centre above the straight
    line b joining the centres of the two end grains.
``apex_height``
    max_k v_k, the height of the highest centre above the outlet line.
``aspect_ratio``
    h / w.
``asymmetry``
    (u_apex - (u_0 + u_{n-1}) / 2) / w, in [-1/2, 1/2]: where the highest grain (largest
    v_k - b(u_k)) sits, from -1/2 (over the left end) to +1/2 (over the right end).
``span_over_d``
    w / D.
``angles``
    theta_k for the interior grains k = 1 .. n-2: the angle at centre k between the lines to the
    centres k-1 and k+1, measured on the side facing the outlet (below the arch).  A straight
    chain has 180 degrees, a smooth arch has every theta < 180, a *defect* (Lozano et al. 2012)
    has theta > 180.
``angle_min``, ``angle_max``, ``angle_mean``, ``angle_std``
    Their minimum, maximum, mean and population standard deviation (ddof = 0); NaN for an arch
    with fewer than 3 grains (no interior grain).
``n_defects``
    The number of theta above 180 degrees.
``max_angle_position``
    The position k (1 .. n-2) of the grain with the largest angle; -1 if none.  Alborzi & Hashmi
    (2024) find that in temporary arches this grain tends to fall first.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["arch_features", "arch_angles", "FEATURE_NAMES"]

#: The scalar features :func:`arch_features` returns, in order.
FEATURE_NAMES: tuple[str, ...] = (
    "n_grains", "width", "height", "apex_height", "aspect_ratio", "asymmetry", "span_over_d",
    "angle_min", "angle_max", "angle_mean", "angle_std", "n_defects", "max_angle_position",
)


def arch_angles(u, v) -> np.ndarray:
    """Inter-grain angles theta (degrees) at the interior grains of a chain, outlet side.

    Parameters
    ----------
    u, v : array_like of float
        Centres of the chain's grains from left to right, outlet frame (v up), length unit.

    Returns
    -------
    numpy.ndarray
        ``n - 2`` angles in [0, 360) degrees (empty for fewer than 3 grains).

    Examples
    --------
    A symmetric chain with bond angles 60, 30, -30, -60 degrees:

    >>> import numpy as np
    >>> phi = np.radians([60, 30, -30, -60])
    >>> u = np.concatenate([[0], np.cumsum(np.cos(phi))]); v = np.concatenate([[0], np.cumsum(np.sin(phi))])
    >>> np.round(arch_angles(u, v), 6).tolist()
    [150.0, 120.0, 150.0]
    """
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    if u.size < 3:
        return np.zeros(0)
    to_prev = np.arctan2(v[:-2] - v[1:-1], u[:-2] - u[1:-1])
    to_next = np.arctan2(v[2:] - v[1:-1], u[2:] - u[1:-1])
    # clockwise from the line to the next grain to the line to the previous one sweeps the
    # region below the arch (the outlet side)
    theta = np.degrees(np.mod(to_next - to_prev, 2 * np.pi))
    return theta


def arch_features(u, v, diameter, *, outlet_width: float) -> dict:
    """The shape statistics of one arch (see the module docstring for each definition).

    Parameters
    ----------
    u, v : array_like of float
        Arch grain centres from left to right in the outlet frame (length unit, v up).
    diameter : array_like of float
        Their diameters (length unit); kept for future statistics, unused by the current ones.
    outlet_width : float
        D (length unit), for ``span_over_d``.

    Returns
    -------
    dict
        ``FEATURE_NAMES`` -> value, plus ``angles`` (numpy array, degrees).

    Examples
    --------
    >>> f = arch_features([-1.0, 0.0, 1.0], [0.5, 1.5, 0.5], [1.2, 1.2, 1.2], outlet_width=1.5)
    >>> f["width"], f["height"], f["angle_min"], f["n_defects"]
    (2.0, 1.0, 90.0, 0)
    """
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    n = int(u.size)
    nan = float("nan")
    out = dict.fromkeys(FEATURE_NAMES, nan)
    out["n_grains"] = n
    out["n_defects"] = 0
    out["max_angle_position"] = -1
    out["angles"] = np.zeros(0)
    if n == 0:
        return out
    w = float(u[-1] - u[0])
    base = v[0] + (v[-1] - v[0]) * ((u - u[0]) / w) if w > 0 else np.full(n, 0.5 * (v[0] + v[-1]))
    rise = v - base
    k = int(np.argmax(rise))
    h = float(rise[k])
    out["width"] = w
    out["height"] = h
    out["apex_height"] = float(v.max())
    out["aspect_ratio"] = h / w if w > 0 else nan
    out["asymmetry"] = float((u[k] - 0.5 * (u[0] + u[-1])) / w) if w > 0 else nan
    out["span_over_d"] = w / float(outlet_width) if math.isfinite(outlet_width) and outlet_width > 0 else nan
    theta = arch_angles(u, v)
    out["angles"] = theta
    if theta.size:
        out["angle_min"] = float(theta.min())
        out["angle_max"] = float(theta.max())
        out["angle_mean"] = float(theta.mean())
        out["angle_std"] = float(theta.std())
        out["n_defects"] = int(np.count_nonzero(theta > 180.0))
        out["max_angle_position"] = int(np.argmax(theta)) + 1
    return out
