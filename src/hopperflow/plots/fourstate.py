"""The four-state figure of ``hopperflow fourstate --plot``: Fig. 2(b)-(e) over a sampled ensemble."""
from __future__ import annotations

from pathlib import Path

from ..errors import DataFileError
from ..io._atomic import atomic_path
from ..model.fourstate import FourStateModel

__all__ = ["fourstate_figure", "save_fourstate_figure"]

_FORMATS = {".png", ".pdf", ".svg"}


def fourstate_figure(model: FourStateModel, *, n_flows: int = 42_000, seed=0):
    """Fig. 2(b)-(e): the model's predictions overlaid on ``n_flows`` flows sampled from it.

    Parameters
    ----------
    model : FourStateModel
        The parameters (p, tau_f in s, tau_p in s, m_f in m_L).
    n_flows : int
        Size of the sampled ensemble (the paper's D = 3.86 d_L dataset has about 42,000 flows).
    seed : int or numpy.random.SeedSequence
        Seed of the sample.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .fig2 import fig2

    return fig2(model.sample(n_flows, seed=seed), model)


def save_fourstate_figure(model: FourStateModel, path, *, n_flows: int = 42_000, seed=0) -> Path:
    """Write :func:`fourstate_figure` to ``path`` (.png, .pdf or .svg) atomically."""
    import matplotlib.pyplot as plt

    path = Path(path)
    if path.suffix.lower() not in _FORMATS:
        raise DataFileError(f"{path}: unknown figure format {path.suffix!r} (use .png, .pdf or .svg)")
    fig = fourstate_figure(model, n_flows=n_flows, seed=seed)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=path.suffix.lower()[1:], dpi=150, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path
