"""Reading TOML files with one-line errors (private)."""
from __future__ import annotations

import tomllib
from pathlib import Path

from ..errors import DataFileError


def load_toml(path) -> dict:
    """The table of a TOML file; a missing or malformed file is a :class:`DataFileError` naming it."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except (FileNotFoundError, IsADirectoryError):
        raise DataFileError(f"{path}: no such file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataFileError(f"{path}: not valid TOML ({exc})") from None
