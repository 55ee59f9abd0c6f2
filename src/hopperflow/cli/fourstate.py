"""``hopperflow fourstate``: the four-state predictions for given (p, tau_F, tau_P, m_F)."""
from __future__ import annotations

import click

from ._common import echo_json, echo_table

# The paper's D = 3.86 d_L values (text after Eq. 2 and Fig. 2b).
PAPER_D386 = {"p": 0.595, "tau_f": 0.77, "tau_p": 1.26, "m_f": 69.4}

_KEYS = ("mean_pauses", "mean_mass", "tau_plus", "tau_minus", "c", "mean_clog_time")
_UNITS = {"mean_pauses": "", "mean_mass": "m_L", "tau_plus": "s", "tau_minus": "s", "c": "", "mean_clog_time": "s"}


@click.command("fourstate")
@click.option("--p", "p", type=float, default=PAPER_D386["p"], show_default=True,
              help="Clog probability of a stop, in (0, 1].")
@click.option("--tau-f", type=float, default=PAPER_D386["tau_f"], show_default=True, help="Mean flow duration, s.")
@click.option("--tau-p", type=float, default=PAPER_D386["tau_p"], show_default=True, help="Mean pause duration, s.")
@click.option("--m-f", type=float, default=PAPER_D386["m_f"], show_default=True, help="Mean mass per flow, m_L.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Write the Fig. 2(b)-(e) figure (predictions over a sampled ensemble) to FILE (.png, .pdf, .svg).")
@click.option("--flows", type=click.IntRange(min=1), default=42_000, show_default=True, help="Flows in the sampled ensemble of --plot.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the sampled ensemble of --plot.")
def fourstate(p, tau_f, tau_p, m_f, as_json, plot_path, flows, seed):
    """Predictions of the four-state model (paper Eqs. 3-4): pauses, mass, clogging-time law."""
    from ..model.fourstate import FourStateModel

    model = FourStateModel(p=p, tau_f=tau_f, tau_p=tau_p, m_f=m_f)
    values = {k: getattr(model, k) for k in _KEYS}
    if plot_path is not None:
        from ..plots.fourstate import save_fourstate_figure

        save_fourstate_figure(model, plot_path, n_flows=flows, seed=seed)
    if as_json:
        echo_json(values)
    else:
        echo_table([(k, v, _UNITS[k]) for k, v in values.items()])
        if plot_path is not None:
            click.echo(f"figure written to {plot_path}")


COMMANDS = [fourstate]
