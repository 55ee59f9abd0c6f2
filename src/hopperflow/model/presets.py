"""Named parameter presets shipped with the package (``src/hopperflow/data/presets/*.toml``)."""
from __future__ import annotations

from importlib import resources

from ..errors import ParameterError
from .params import LangevinParams

__all__ = ["preset_names", "load_preset", "load_params"]


def _preset_dir():
    return resources.files("hopperflow") / "data" / "presets"


def preset_names() -> list[str]:
    """Names of the shipped presets, e.g. ``'paper-D3.86'``."""
    d = _preset_dir()
    if not d.is_dir():
        return []
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml"))


def load_preset(name: str) -> LangevinParams:
    """The Langevin parameters of a named preset.

    Raises
    ------
    ParameterError
        For an unknown name (the message lists the known ones).
    """
    names = preset_names()
    if name not in names:
        raise ParameterError(f"unknown preset {name!r} (known presets: {', '.join(names) or 'none'})")
    import tomllib

    data = tomllib.loads((_preset_dir() / f"{name}.toml").read_text())
    data.pop("meta", None)  # provenance of the preset (calibration targets, date); not a parameter
    return LangevinParams.from_dict(data, source=f"preset {name}")


def load_params(params=None, preset: str | None = None) -> LangevinParams:
    """Parameters from a TOML file *or* a preset name (exactly one of them)."""
    if (params is None) == (preset is None):
        raise ParameterError("give exactly one of --params PARAMS.toml and --preset NAME")
    if preset is not None:
        return load_preset(preset)
    return LangevinParams.from_toml(params)
