"""The outlet and its supports: the frame the arch analysis works in.

Every arch computation runs in the *outlet frame*: ``u`` horizontal, zero at the outlet centre,
growing to the right; ``v`` vertical, zero on the outlet line, growing upwards (into the hopper).
:class:`Outlet` converts from the input coordinates (image coordinates with y growing downwards by
default, or y up) to this frame, and describes the two supports that an arch rests on: by default
a flat floor through the outlet line on both sides (``wall_angle=0``), or two straight walls rising
from the outlet corners at ``wall_angle`` degrees above the horizontal (a wedge hopper).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validate import real
from ..errors import ParameterError

__all__ = ["Outlet"]


@dataclass(frozen=True)
class Outlet:
    """Position and shape of the outlet.

    Parameters
    ----------
    center : (float, float)
        Outlet centre ``(x, y)`` in the input coordinates (length unit of the data, e.g. mm or px):
        the midpoint between the two outlet corners.
    width : float
        Outlet width D, same length unit, > 0: the distance between the two corners.
    y_up : bool
        False (default): image coordinates, y grows downwards (trackpy's convention), so the hopper
        is at smaller y than the outlet.  True: y grows upwards.
    wall_angle : float
        Degrees, in [0, 90): inclination of the two supports above the horizontal.  0 (default) is
        a flat floor through the outlet line; a wedge hopper of half-angle beta has
        ``wall_angle = 90 - beta``.
    corner_radius : float
        Length unit, >= 0: the outlet corners are rounded with this radius, as in a floor built of
        disks of radius ``corner_radius`` whose innermost disk's edge is at the outlet edge (the
        virtual hopper's floor).  The support surface is then the set of points at this distance
        from the half-line that starts at ``corner + corner_radius (e - n)`` (e along the support,
        away from the outlet; n its inward normal).  0 (default): sharp corners.

    Examples
    --------
    >>> o = Outlet(center=(100.0, 50.0), width=4.0)
    >>> o.to_outlet_frame(np.array([101.0]), np.array([47.0]))
    (array([1.]), array([3.]))
    """

    center: tuple[float, float]
    width: float
    y_up: bool = False
    wall_angle: float = 0.0
    corner_radius: float = 0.0

    def __post_init__(self) -> None:
        try:
            cx, cy = self.center
        except (TypeError, ValueError):
            raise ParameterError(f"parameter 'outlet center' must be a pair (x, y), got {self.center!r}") from None
        object.__setattr__(self, "center", (real("outlet center x", cx), real("outlet center y", cy)))
        object.__setattr__(self, "width", real("outlet width", self.width, positive=True))
        object.__setattr__(self, "y_up", bool(self.y_up))
        angle = real("wall_angle", self.wall_angle)
        if not 0.0 <= angle < 90.0:
            raise ParameterError(f"parameter 'wall_angle' must be in [0, 90) degrees, got {angle!r}")
        object.__setattr__(self, "wall_angle", angle)
        object.__setattr__(self, "corner_radius", real("corner_radius", self.corner_radius, nonnegative=True))

    @classmethod
    def from_meta(cls, meta: dict, **overrides) -> "Outlet":
        """The outlet of a virtual-hopper run (or any run with the same ``meta.json`` keys).

        Parameters
        ----------
        meta : dict
            ``outlet_center`` ([x, y]), ``outlet_width``, ``y_up`` and, if present,
            ``config.cell.wall_disk_diameter`` (units of the largest of ``diameters_mm``): the
            floor disks whose radius rounds the corners; ``config.cell.wedge_angle_deg`` for the
            supports' inclination.
        **overrides
            Any :class:`Outlet` field, replacing what ``meta`` says.

        Examples
        --------
        >>> meta = {"outlet_center": [129.0, 0.0], "outlet_width": 33.2, "y_up": True,
        ...         "diameters_mm": [6.0, 7.4, 8.6], "config": {"cell": {"wall_disk_diameter": 0.2}}}
        >>> o = Outlet.from_meta(meta)
        >>> o.y_up, round(o.corner_radius, 3)
        (True, 0.86)
        """
        from ..errors import SchemaError

        try:
            fields = {"center": tuple(meta["outlet_center"]), "width": meta["outlet_width"],
                      "y_up": bool(meta.get("y_up", False))}
        except (KeyError, TypeError):
            raise SchemaError("meta: needs outlet_center ([x, y]) and outlet_width") from None
        cell = (meta.get("config") or {}).get("cell") or {}
        try:
            if "wall_disk_diameter" in cell and meta.get("diameters_mm"):
                fields["corner_radius"] = 0.5 * float(cell["wall_disk_diameter"]) * float(max(meta["diameters_mm"]))
            wedge = float(cell.get("wedge_angle_deg", 0.0) or 0.0)
        except (TypeError, ValueError):
            raise SchemaError("meta: config.cell.wall_disk_diameter / wedge_angle_deg must be numbers") from None
        if wedge > 0:
            fields["wall_angle"] = wedge
        fields.update(overrides)
        return cls(**fields)

    @property
    def half_width(self) -> float:
        """D/2, length unit."""
        return 0.5 * self.width

    def to_outlet_frame(self, x, y):
        """Input coordinates -> outlet frame ``(u, v)`` (v up, origin at the outlet centre)."""
        cx, cy = self.center
        u = np.asarray(x, float) - cx
        v = (np.asarray(y, float) - cy) if self.y_up else (cy - np.asarray(y, float))
        return u, v

    def from_outlet_frame(self, u, v):
        """Outlet frame ``(u, v)`` -> input coordinates ``(x, y)``."""
        cx, cy = self.center
        x = np.asarray(u, float) + cx
        y = (np.asarray(v, float) + cy) if self.y_up else (cy - np.asarray(v, float))
        return x, y

    # -- supports ---------------------------------------------------------------------------
    def _wall(self, side: int):
        """Start point and unit direction (along the wall, away from the outlet) of one support's core
        half-line: the support surface lies at ``corner_radius`` from it."""
        a = math.radians(self.wall_angle)
        eu, ev = side * math.cos(a), math.sin(a)
        nu, nv = -side * math.sin(a), math.cos(a)  # inward normal
        rc = self.corner_radius
        corner = (side * self.half_width + rc * (eu - nu), rc * (ev - nv))
        return corner, (eu, ev)

    def support_distance(self, u, v, side: int):
        """Distance from points to one support, the foot point and the position along it.

        Parameters
        ----------
        u, v : array_like
            Points in the outlet frame (length unit).
        side : {-1, +1}
            -1 the left support, +1 the right one.

        Returns
        -------
        dist, foot_u, foot_v, t : numpy.ndarray
            Distance to the support (a half-line from the corner), the nearest point on it, and
            ``t`` the signed position of the point's projection along the support measured from
            the corner (t <= 0: the nearest support point is the corner itself).  A smaller ``t``
            is nearer the outlet: it orders grains resting on one side from the inside out.  With
            rounded corners, distance and foot point refer to the rounded surface and ``t`` to the
            core half-line.
        """
        (cu, cv), (eu, ev) = self._wall(side)
        du = np.asarray(u, float) - cu
        dv = np.asarray(v, float) - cv
        t = du * eu + dv * ev
        tp = np.maximum(t, 0.0)
        fu = cu + tp * eu
        fv = cv + tp * ev
        dist = np.hypot(np.asarray(u, float) - fu, np.asarray(v, float) - fv)
        rc = self.corner_radius
        if rc > 0:  # the surface point: from the core point towards the grain, rc out
            with np.errstate(invalid="ignore", divide="ignore"):
                k = np.where(dist > 0, rc / dist, 0.0)
            fu = fu + k * (np.asarray(u, float) - fu)
            fv = fv + k * (np.asarray(v, float) - fv)
            dist = dist - rc
        return dist, fu, fv, t

    def inside(self, u, v):
        """True where a point lies in the hopper: above the outlet line (above ``-corner_radius``
        with rounded corners) and inside the walls."""
        u = np.asarray(u, float)
        v = np.asarray(v, float)
        ok = v > -self.corner_radius
        if self.wall_angle > 0:
            a = math.radians(self.wall_angle)
            for side in (-1, 1):
                (cu, cv), _ = self._wall(side)
                # inward normal of the wall: (-side*sin a, cos a)
                s = (u - cu) * (-side * math.sin(a)) + (v - cv) * math.cos(a)
                beyond = side * (u - cu) > 0
                ok &= ~beyond | (s > 0)
        return ok
