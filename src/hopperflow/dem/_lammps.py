"""Loading LAMMPS from the PyPI wheel (private).

``liblammps.so`` from the ``lammps[mpi]`` wheel needs ``libmpi.so.12`` from the ``mpich`` wheel,
which is installed under ``<prefix>/lib`` and is not on the loader path.  We preload it with
``RTLD_GLOBAL`` before importing :mod:`lammps`, so users never set ``LD_LIBRARY_PATH``.
"""
from __future__ import annotations

import ctypes
import glob
import os
import sys

from ..errors import HopperflowError

__all__ = ["LammpsError", "import_lammps", "new_lammps", "lammps_version"]

_PRELOADED = []


class LammpsError(HopperflowError):
    """LAMMPS failed (bad setup or a runtime error); the message includes LAMMPS's own message."""


def _preload_mpi() -> None:
    if _PRELOADED:
        return
    candidates = []
    for prefix in dict.fromkeys([sys.prefix, sys.base_prefix, os.path.dirname(os.path.dirname(sys.executable))]):
        candidates += sorted(glob.glob(os.path.join(prefix, "lib", "libmpi.so.12*")))
    try:  # the mpich wheel may also live elsewhere on sys.path (user site, --target)
        import importlib.metadata as md

        dist = md.distribution("mpich")
        for f in dist.files or ():
            if os.path.basename(str(f)).startswith("libmpi.so.12"):
                candidates.append(str(dist.locate_file(f)))
    except Exception:  # pragma: no cover - mpich absent; LAMMPS may still find a system MPI
        pass
    for path in candidates:
        try:
            _PRELOADED.append(ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL))
            return
        except OSError:
            continue


def import_lammps():
    """Import and return the :mod:`lammps` module (after preloading MPI); clear error if absent."""
    _preload_mpi()
    try:
        import lammps  # noqa: PLC0415
    except ImportError as exc:
        raise LammpsError(
            f"LAMMPS is not installed ({exc}); install the optional extra: pip install 'hopperflow[dem]'"
        ) from None
    return lammps


def new_lammps(*, log: str | None = None):
    """A new serial LAMMPS instance with screen output off (and no log unless ``log`` is a path)."""
    lammps = import_lammps()
    args = ["-screen", "none", "-log", log or "none", "-nocite"]
    try:
        lmp = lammps.lammps(cmdargs=args)
    except Exception as exc:  # pragma: no cover
        raise LammpsError(f"LAMMPS could not start: {exc}") from None
    if not lmp.has_package("GRANULAR"):  # pragma: no cover
        lmp.close()
        raise LammpsError("this LAMMPS build lacks the GRANULAR package")
    return lmp


def lammps_version() -> str:
    """LAMMPS version string, e.g. ``'22 Jul 2025 (20250722)'``; ``''`` if LAMMPS is missing."""
    try:
        lmp = new_lammps()
    except LammpsError:
        return ""
    try:
        return str(lmp.version())
    finally:
        lmp.close()
