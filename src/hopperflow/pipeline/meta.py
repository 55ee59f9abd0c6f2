"""Metadata of a tracked recording: frame rate, length unit, outlet geometry, grain classes.

All lengths that describe the recording (positions, the outlet centre and width, a ``diameter``
column) are in *track units* (pixels, or whatever unit ``x, y`` are in); ``pixel_scale`` converts
them to millimetres, the unit of the grain-class diameters.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validate import real
from ..errors import ParameterError

__all__ = ["TrackMetadata", "DEFAULT_DIAMETERS_MM", "DEFAULT_CLASS_NAMES"]

#: Grain diameters of the paper's tri-disperse disks, mm (small, medium, large).
DEFAULT_DIAMETERS_MM: tuple[float, ...] = (6.0, 7.4, 8.6)
#: Names of the default size classes, as a ``size_class`` column may spell them.
DEFAULT_CLASS_NAMES: tuple[str, ...] = ("S", "M", "L")


@dataclass(frozen=True)
class TrackMetadata:
    """What the pipeline must know about a recording besides the tracks.

    Parameters
    ----------
    outlet_center : tuple of float
        (x, y) of the centre of the outlet, track units (same as the ``x, y`` columns).
    outlet_width : float
        Outlet width D, track units; the mass boundary is the semicircle of radius D/2 centred on
        the outlet, on the upstream (hopper) side.
    fps : float
        Frame rate, frames/s (default 130, as in the paper).
    pixel_scale : float
        Millimetres per track unit (default 1: positions already in mm).
    diameters : tuple of float
        Grain-class diameters, mm (default the paper's 6.0, 7.4, 8.6).
    masses : tuple of float, optional
        Grain-class masses in units of the largest class's mass m_L; default (d/d_max)^2
        (disks of equal height).
    class_names : tuple of str
        Names of the classes for a ``size_class`` column (default ``S, M, L``); integer codes
        0, 1, 2, ... are accepted as well.
    diameter_tolerance : float
        A ``diameter`` value matches a class when it is within this relative distance of the
        class diameter (default 0.12); otherwise the row is bad input.
    y_up : bool
        False (default): image coordinates, y grows downwards (trackpy), so the hopper lies at
        y < outlet y.  True: y grows upwards, the hopper lies at y > outlet y.

    Notes
    -----
    Mass unit: m_L, the mass of one grain of the largest class.

    Examples
    --------
    >>> meta = TrackMetadata(outlet_center=(320.0, 400.0), outlet_width=66.4, pixel_scale=0.5)
    >>> round(meta.boundary_radius, 3), meta.class_masses[-1]
    (33.2, 1.0)
    >>> [round(r, 2) for r in meta.grain_radii]   # track units
    [6.0, 7.4, 8.6]
    """

    outlet_center: tuple[float, float]
    outlet_width: float
    fps: float = 130.0
    pixel_scale: float = 1.0
    diameters: tuple[float, ...] = DEFAULT_DIAMETERS_MM
    masses: tuple[float, ...] | None = None
    class_names: tuple[str, ...] = DEFAULT_CLASS_NAMES
    diameter_tolerance: float = 0.12
    y_up: bool = False
    _masses: tuple[float, ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        try:
            cx, cy = self.outlet_center
        except (TypeError, ValueError):
            raise ParameterError(f"parameter 'outlet_center' must be a pair (x, y), got {self.outlet_center!r}") from None
        object.__setattr__(self, "outlet_center", (real("outlet_center[0]", cx), real("outlet_center[1]", cy)))
        object.__setattr__(self, "outlet_width", real("outlet_width", self.outlet_width, positive=True))
        object.__setattr__(self, "fps", real("fps", self.fps, positive=True))
        object.__setattr__(self, "pixel_scale", real("pixel_scale", self.pixel_scale, positive=True))
        diam = tuple(real(f"diameters[{i}]", d, positive=True) for i, d in enumerate(self.diameters))
        if not diam:
            raise ParameterError("parameter 'diameters' must name at least one grain class")
        if any(b <= a for a, b in zip(diam, diam[1:])):
            raise ParameterError(f"parameter 'diameters' must be strictly increasing, got {diam!r}")
        object.__setattr__(self, "diameters", diam)
        if self.masses is None:
            masses = tuple((d / diam[-1]) ** 2 for d in diam)
        else:
            masses = tuple(real(f"masses[{i}]", m, positive=True) for i, m in enumerate(self.masses))
            if len(masses) != len(diam):
                raise ParameterError(
                    f"parameter 'masses' has {len(masses)} entries but 'diameters' has {len(diam)}")
        object.__setattr__(self, "_masses", masses)
        names = tuple(str(n) for n in self.class_names)
        if len(names) != len(diam):
            raise ParameterError(
                f"parameter 'class_names' has {len(names)} entries but 'diameters' has {len(diam)}")
        object.__setattr__(self, "class_names", names)
        tol = real("diameter_tolerance", self.diameter_tolerance, positive=True)
        if tol >= 0.5:
            raise ParameterError(f"parameter 'diameter_tolerance' must be < 0.5, got {tol!r}")
        object.__setattr__(self, "diameter_tolerance", tol)
        object.__setattr__(self, "y_up", bool(self.y_up))

    @property
    def boundary_radius(self) -> float:
        """Radius D/2 of the semicircular mass boundary, track units."""
        return 0.5 * self.outlet_width

    @property
    def grain_radii(self) -> tuple[float, ...]:
        """Radii of the grain classes, track units."""
        return tuple(0.5 * d / self.pixel_scale for d in self.diameters)

    @property
    def class_masses(self) -> tuple[float, ...]:
        """Masses of the grain classes, m_L."""
        return self._masses

    @property
    def outlet_width_dl(self) -> float:
        """Outlet width D in units of the largest grain diameter (the paper quotes D = 3.86 d_L)."""
        return self.outlet_width * self.pixel_scale / self.diameters[-1]

    def classify_diameters(self, diameter) -> np.ndarray:
        """Class index of each diameter (track units), -1 where none is within tolerance.

        Examples
        --------
        >>> TrackMetadata((0, 0), 30.0).classify_diameters([6.1, 8.5, 20.0]).tolist()
        [0, 2, -1]
        """
        d_mm = np.asarray(diameter, dtype=float) * self.pixel_scale
        if d_mm.ndim != 1:
            raise ParameterError("argument 'diameter' must be one-dimensional")
        ref = np.asarray(self.diameters)
        # nearest class in relative terms: the boundaries are the geometric means of neighbours
        cuts = np.sqrt(ref[1:] * ref[:-1])
        best = np.searchsorted(cuts, d_mm)
        best = np.minimum(best, len(ref) - 1)
        with np.errstate(invalid="ignore"):
            ok = np.abs(d_mm / ref[best] - 1.0) <= self.diameter_tolerance
        return np.where(ok, best, -1).astype(np.int64)

    def with_changes(self, **changes) -> "TrackMetadata":
        """A copy with some fields replaced."""
        kw = {k: getattr(self, k) for k in ("outlet_center", "outlet_width", "fps", "pixel_scale", "diameters",
                                            "masses", "class_names", "diameter_tolerance", "y_up")}
        kw.update(changes)
        return TrackMetadata(**kw)

    def __repr__(self) -> str:  # keep it short and without the private field
        return (f"TrackMetadata(outlet_center={self.outlet_center}, outlet_width={self.outlet_width:g}, "
                f"fps={self.fps:g}, pixel_scale={self.pixel_scale:g}, diameters={self.diameters}, "
                f"y_up={self.y_up})")

