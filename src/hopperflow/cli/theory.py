"""Fokker-Planck theory commands: ``qsd``, ``predict``, ``calibrate`` (thin wrappers)."""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from ..errors import DataFileError, ParameterError
from ._common import echo_json, echo_table
from ._params import params_options

__all__ = ["COMMANDS"]

_GRID = click.option("--n", "n", type=int, default=2000, show_default=True,
                     help="Grid nodes per hidden-mode state.")
_THRESHOLDS = [
    click.option("--x-stop", type=float, default=None, help="A flow ends when x falls to this, m_L/s (default 0)."),
    click.option("--x-restart", type=float, default=None,
                 help="A pause ends when x climbs to this, m_L/s (default 0.1 x0)."),
    click.option("--min-pause", type=float, default=None,
                 help="Zero-flow intervals shorter than this are part of the flow, s (default 0)."),
    click.option("--end-quiet", type=float, default=None,
                 help="A zero-flow interval this long is the clog, s (default: only x = y = 0)."),
]


def _thresholds(func):
    for opt in reversed(_THRESHOLDS):
        func = opt(func)
    return func


@click.command("qsd")
@params_options
@_GRID
@_thresholds
@click.option("--density", "density_path", type=click.Path(dir_okay=False), default=None,
              help="Also write the quasi-stationary densities to this CSV (x, p0, p1, p).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def qsd(params, n, x_stop, x_restart, min_pause, end_quiet, density_path, as_json):
    """The quasi-stationary flow-rate distribution: slowest mode of the Fokker-Planck operator."""
    from ..model.first_passage import first_passage
    from ..model.fokker_planck import quasi_stationary

    q = quasi_stationary(params, n=n)
    fp = first_passage(params, n=n, x_stop=x_stop, x_restart=x_restart, min_pause=min_pause, end_quiet=end_quiet)
    out = {"eigenvalue": q.eigenvalue, "decay_time": q.decay_time, "mean_clog_time": fp.mean_clog_time,
           "mean_flow_rate": q.mean(), "fraction_y1": q.fraction_y1}
    if density_path is not None:
        import pandas as pd

        from ..io._atomic import atomic_path

        df = pd.DataFrame({"x": q.x, "p0": q.p0, "p1": q.p1, "p": q.density})
        with atomic_path(Path(density_path)) as tmp:
            df.to_csv(tmp, index=False)
    if as_json:
        echo_json(out)
    else:
        echo_table([("eigenvalue", out["eigenvalue"], "1/s"), ("decay_time", out["decay_time"], "s"),
                    ("mean_clog_time", out["mean_clog_time"], "s"), ("mean_flow_rate", out["mean_flow_rate"], "m_L/s"),
                    ("fraction_y1", out["fraction_y1"], "")])
    return 0


@click.command("predict")
@params_options
@_GRID
@_thresholds
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def predict(params, n, x_stop, x_restart, min_pause, end_quiet, as_json):
    """Event statistics p, tau_F, tau_P, m_F and <T> from the first-passage equations."""
    from ..model.first_passage import first_passage

    fp = first_passage(params, n=n, x_stop=x_stop, x_restart=x_restart, min_pause=min_pause, end_quiet=end_quiet)
    out = {"p": fp.p, "tau_f": fp.tau_f, "tau_p": fp.tau_p, "m_f": fp.m_f, "mean_clog_time": fp.mean_clog_time,
           "mean_pauses": fp.mean_pauses, "mean_mass": fp.mean_mass, "mean_absorption_time": fp.mean_absorption_time,
           "x_stop": fp.x_stop, "x_restart": fp.x_restart}
    if as_json:
        # the statistics belong to threshold events on x, not to the segmentation of sampled series
        echo_json({**out, "event_definition": "threshold (a flow ends when x reaches x_stop, a pause when x "
                                              "climbs back to x_restart); see docs/calibration.md"})
    else:
        units = {"tau_f": "s", "tau_p": "s", "m_f": "m_L", "mean_clog_time": "s", "mean_mass": "m_L",
                 "mean_absorption_time": "s", "x_stop": "m_L/s", "x_restart": "m_L/s"}
        echo_table([(k, v, units.get(k, "")) for k, v in out.items()])
    return 0


def _read_histogram(path):
    import pandas as pd

    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise DataFileError(f"{path}: no such file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataFileError(f"{path}: not a CSV histogram ({exc})") from None
    need = {"lo", "hi", "count"}
    if not need <= set(df.columns):
        raise DataFileError(f"{path}: a histogram needs the columns lo, hi, count (m_L/s, m_L/s, number)")
    lo, hi = df["lo"].to_numpy(float), df["hi"].to_numpy(float)
    if lo.size == 0:
        raise DataFileError(f"{path}: the histogram has no rows")
    if not np.allclose(lo[1:], hi[:-1]):
        raise DataFileError(f"{path}: histogram bins must be contiguous (hi of a row = lo of the next)")
    return np.concatenate([lo, hi[-1:]]), df["count"].to_numpy(float)


@click.command("calibrate")
@click.option("--p", "p", type=float, required=True, help="Clog probability of a zero-flow interval.")
@click.option("--tau-f", type=float, required=True, help="Mean flow duration, s.")
@click.option("--tau-p", type=float, required=True, help="Mean pause duration, s.")
@click.option("--m-f", type=float, required=True, help="Mean mass per flow, m_L.")
@click.option("--delta-tilde", type=float, default=None, help="Dimensionless noise delta tau0/x0^2.")
@click.option("--outlet", type=float, default=None,
              help="Outlet size D/d_L instead of --delta-tilde: delta_tilde = 1/(a D^2).")
@click.option("--law-a", type=float, default=0.89, show_default=True, help="Coefficient a of the outlet law.")
@click.option("--delta-tilde-error", type=float, default=0.0, show_default=True,
              help="Standard error of delta_tilde (propagated).")
@click.option("--n-trajectories", type=int, default=None,
              help="Number of measured flows-until-clog: standard errors from counting statistics.")
@click.option("--errors", "errors_text", default=None,
              help="Standard errors as p,tau_f,tau_p,m_f (overrides --n-trajectories); default 1%% each.")
@click.option("--switching", type=float, default=10.0, show_default=True,
              help="(r0 + r1) tau_F, the hidden mode's switching speed; 0 to fit it from --histogram.")
@click.option("--histogram", "histogram_path", type=click.Path(dir_okay=False), default=None,
              help="Measured flow-rate histogram, CSV with columns lo, hi, count (m_L/s).")
@_thresholds
@click.option("--n", "n", type=int, default=1000, show_default=True, help="Grid nodes during the fit.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True, help="PARAMS.toml to write.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def calibrate_cmd(p, tau_f, tau_p, m_f, delta_tilde, outlet, law_a, delta_tilde_error, n_trajectories, errors_text,
                  switching, histogram_path, x_stop, x_restart, min_pause, end_quiet, n, out_path, as_json):
    """Find Langevin parameters reproducing measured (p, tau_F, tau_P, m_F); writes PARAMS.toml."""
    from ..fit.calibrate import calibrate, count_errors
    from ..fit.outlet import delta_tilde_from_outlet

    if outlet is not None:
        if delta_tilde is not None:
            raise ParameterError("give either --delta-tilde or --outlet, not both")
        delta_tilde = delta_tilde_from_outlet(outlet, law_a)
    errors = None
    if errors_text is not None:
        try:
            vals = [float(v) for v in errors_text.split(",")]
        except ValueError:
            raise ParameterError("option --errors must be four numbers p,tau_f,tau_p,m_f") from None
        if len(vals) != 4:
            raise ParameterError("option --errors must be four numbers p,tau_f,tau_p,m_f")
        errors = dict(zip(("p", "tau_f", "tau_p", "m_f"), vals))
    elif n_trajectories is not None:
        errors = count_errors(p, tau_f, tau_p, m_f, n_trajectories)
    hist = _read_histogram(histogram_path) if histogram_path is not None else None
    res = calibrate(p, tau_f, tau_p, m_f, delta_tilde=delta_tilde, errors=errors,
                    delta_tilde_error=delta_tilde_error, switching=(None if switching == 0 else switching),
                    histogram=hist, x_stop=x_stop, x_restart=x_restart, min_pause=min_pause,
                    end_quiet=end_quiet, n=n)
    res.to_toml(out_path)
    par = res.params
    out = {"params": {k: getattr(par, k) for k in ("x0", "tau0", "delta", "eps", "r0", "r1", "r10")},
           "std": res.std, "delta_tilde": res.delta_tilde, "predicted": res.predicted, "targets": res.targets,
           "x_stop": res.x_stop, "x_restart": res.x_restart, "switching": res.switching, "out": str(out_path)}
    if as_json:
        echo_json(out)
    else:
        units = {"x0": "m_L/s", "tau0": "s", "delta": "(m_L/s)^2/s", "eps": "(m_L/s)^2/s", "r0": "1/s",
                 "r1": "1/s", "r10": "1/s"}
        rows = [(k, v, f"+- {res.std.get(k, 0.0):.3g} {units[k]}") for k, v in out["params"].items()]
        rows += [(f"predicted {k}", v, f"(target {res.targets[k]:.6g})") for k, v in res.predicted.items()]
        rows.append(("written", str(out_path), ""))
        echo_table(rows)
    return 0


COMMANDS = [qsd, predict, calibrate_cmd]
