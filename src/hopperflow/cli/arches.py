"""``hopperflow arches`` (the arch of every stop, Fig. 4) and ``hopperflow predict-clog``."""
from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import DataFileError, ParameterError
from ._common import echo_json, echo_table


def _outlet_from(meta_path, center, width, y_up, wall_angle, corner_radius=None):
    from ..arches.geometry import Outlet

    meta = {}
    if meta_path is not None:
        try:
            meta = json.loads(Path(meta_path).read_text())
        except FileNotFoundError:
            raise DataFileError(f"{meta_path}: no such file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DataFileError(f"{meta_path}: not a JSON file ({exc})".splitlines()[0]) from None
    overrides = {}
    if center is not None:
        overrides["center"] = tuple(center)
    if width is not None:
        overrides["width"] = width
    if y_up:
        overrides["y_up"] = True
    if wall_angle:
        overrides["wall_angle"] = wall_angle
    if corner_radius is not None:
        overrides["corner_radius"] = corner_radius
    if meta:
        return Outlet.from_meta(meta, **overrides)
    if "center" not in overrides or "width" not in overrides:
        raise ParameterError("give --outlet-center X Y and --outlet-width D (or --meta META.json with "
                             "outlet_center and outlet_width)")
    return Outlet(**overrides)


@click.command("arches")
@click.argument("snapshots", type=click.Path(dir_okay=False))
@click.option("--outlet-center", nargs=2, type=float, default=None, metavar="X Y",
              help="Outlet centre in the snapshots' coordinates (length unit of the data).")
@click.option("--outlet-width", type=float, default=None, metavar="D", help="Outlet width, length unit of the data.")
@click.option("--meta", "meta_path", type=click.Path(dir_okay=False), default=None,
              help="meta.json of a virtual-hopper run: outlet_center, outlet_width, y_up, floor-disk corner "
              "radius (options override it).")
@click.option("--y-up", is_flag=True, help="Coordinates have y up (default: image coordinates, y down).")
@click.option("--wall-angle", type=float, default=0.0, show_default=True,
              help="Degrees above horizontal of the supports (0: flat floor, or the wedge of --meta; a wedge of "
              "half-angle b from the vertical: 90-b).")
@click.option("--corner-radius", type=float, default=None,
              help="Radius of rounded outlet corners, length unit (default 0, or the floor disks' radius from --meta).")
@click.option("--definition", type=click.Choice(["contact", "mutual_stability"]), default="contact",
              show_default=True, help="Arch definition (docs/arches.md).")
@click.option("--contact-tol", type=float, default=0.05, show_default=True,
              help="Relative contact tolerance on the sum of radii.")
@click.option("--overlap-tol", type=float, default=0.1, show_default=True,
              help="Relative overlap beyond which a frame is rejected (status 'overlap').")
@click.option("--search-radius", type=float, default=None, help="Only grains this close to the outlet centre "
              "(length unit; default D/2 + 5 largest diameters).")
@click.option("--frame", "frame", type=click.Choice(["first", "last", "all"]), default="first", show_default=True,
              help="Which frame(s) of each event to analyse.")
@click.option("--events", "events_path", type=click.Path(dir_okay=False), default=None,
              help="Event table to take pause durations from (snapshots must carry flow_id and segment).")
@click.option("--mass", "mass_path", type=click.Path(dir_okay=False), default=None,
              help="Mass series of the pipeline (flow_id, frame, t, mass): SNAPSHOTS is then a track file, and the "
              "frame at the start of every pause and clog of --events is taken from it.")
@click.option("--lag", type=float, default=0.05, show_default=True,
              help="With --mass: s after the start of a stop at which its snapshot is taken.")
@click.option("--key", default=None, help="HDF5 node or group of the snapshot table.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True,
              help="Arch table to write (.parquet, or .csv with lists as JSON).")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False), default=None,
              help="Write Fig. 4(b)-(d) as fig4b.png (+ fig4b_densities.png), fig4c.png, fig4d.png into DIR.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object.")
def arches_cmd(snapshots, outlet_center, outlet_width, meta_path, y_up, wall_angle, corner_radius, definition, contact_tol,
               overlap_tol, search_radius, frame, events_path, mass_path, lag, key, out_path, plots_dir, as_json):
    """Find and measure the arch over the outlet at every stop in SNAPSHOTS (one row per event)."""
    import numpy as np

    from ..arches.compare import attach_pause_durations, contrast_features
    from ..arches.table import find_arches, write_arch_table
    from ..io.snapshots import read_snapshots

    outlet = _outlet_from(meta_path, outlet_center, outlet_width, y_up, wall_angle, corner_radius)
    n_missing = 0
    if mass_path is not None:
        from ..arches.from_tracks import snapshots_from_tracks
        from ..io.events import read_events
        from ..io.mass import read_mass
        from ..io.snapshots import validate_snapshots
        from ..io.tracks import read_tracks

        if events_path is None:
            raise ParameterError("--mass needs --events (the event table of the same tracks)")
        raw, missing = snapshots_from_tracks(read_tracks(snapshots, key=key), read_events(events_path),
                                             read_mass(mass_path), lag=lag)
        n_missing = len(missing)
        snaps = validate_snapshots(raw, source=str(snapshots))
    else:
        snaps = read_snapshots(snapshots, key=key)
    table = find_arches(snaps, outlet, frame=frame, definition=definition, contact_tol=contact_tol,
                        overlap_tol=overlap_tol, search_radius=search_radius, source=str(snapshots),
                        validate=False)
    if events_path is not None and mass_path is None:
        from ..io.events import read_events

        table = attach_pause_durations(table, read_events(events_path))
    write_arch_table(table, out_path)
    status = {k: int(v) for k, v in table["status"].value_counts().items()}
    summary = {"events": int(table["event_id"].nunique()), "rows": int(len(table)), "status": status,
               "out": str(out_path)}
    if mass_path is not None:
        summary["stops_without_tracked_grains"] = n_missing
    ok = table[table["status"] == "ok"]
    labelled = ok[ok["outcome"].isin(["pause", "clog"])]
    feats = ["n_grains", "width", "height", "angle_min", "angle_std"]
    groups = {str(k): g for k, g in ok.assign(_o=ok["outcome"].fillna("unknown")).groupby("_o")}
    summary["means"] = {k: {f: float(g[f].mean()) for f in feats} | {"n": int(len(g))} for k, g in groups.items()}
    if labelled["outcome"].nunique() == 2:
        con = contrast_features(table, features=feats)
        summary["clog_minus_pause"] = {r.feature: {"difference": r.difference, "se": r.se, "p_value": r.p_value}
                                       for r in con.itertuples()}
        from ..arches.compare import paper_comparison

        # one row per measure of Fig. 4: the paper's sign, this table's difference, its 95% interval
        summary["paper_comparison"] = paper_comparison(table).to_dict("records")
    pauses = labelled[labelled["outcome"] == "pause"]
    if int(np.isfinite(pauses["pause_duration"].to_numpy(float)).sum()) >= 3:
        from ..arches.compare import duration_correlation

        cor = duration_correlation(table, features=feats)
        summary["spearman_with_pause_duration"] = {r.feature: {"rho": r.rho, "p_value": r.p_value, "n": r.n}
                                                   for r in cor.itertuples()}
    if plots_dir is not None:
        from ..plots.fig4 import fig4

        if labelled["outcome"].nunique() < 2:
            raise ParameterError("--plots needs arches of both outcomes (an 'outcome' column with pauses and clogs)")
        d = Path(plots_dir)
        d.mkdir(parents=True, exist_ok=True)
        unit = ""
        if meta_path is not None:
            try:
                unit = str(json.loads(Path(meta_path).read_text()).get("length_unit", ""))
            except (OSError, ValueError):
                unit = ""
        for name, fig in fig4(table, unit=unit).items():
            fig.savefig(d / f"{name}.png", dpi=150)
        summary["plots"] = str(d)
    if as_json:
        echo_json(summary)
        return
    rows = [("events", summary["events"], ""), ("rows", summary["rows"], "")]
    if n_missing:
        rows.append(("stops without tracked grains (skipped)", n_missing, ""))
    rows += [(f"status {k}", v, "") for k, v in status.items()]
    for k, m in summary["means"].items():
        rows.append((f"{k} arches", m["n"], ""))
        for f in feats:
            rows.append((f"  mean {f}", m[f], ""))
    for r in summary.get("paper_comparison", []):
        rows.append((f"clog - pause {r['measure']}", f"{r['difference']:.3g} [{r['ci_lo']:.3g}, {r['ci_hi']:.3g}]",
                     f"paper: {'clog < pause' if r['paper_sign'] < 0 else 'clog > pause'}; {r['verdict']}"))
    for f, r in summary.get("clog_minus_pause", {}).items():
        rows.append((f"clog - pause {f}", f"{r['difference']:+.4g} +- {r['se']:.2g} (p = {r['p_value']:.2g})", ""))
    for f, r in summary.get("spearman_with_pause_duration", {}).items():
        rows.append((f"rho({f}, pause duration)", f"{r['rho']:+.3f} (p = {r['p_value']:.2g}, n = {r['n']})", ""))
    echo_table(rows)
    click.echo(f"arch table written to {out_path}")
    bad = {k: v for k, v in status.items() if k != "ok"}
    if bad:
        click.echo("events without an arch are kept with their status (see the 'detail' column)")


@click.command("predict-clog")
@click.argument("arches", type=click.Path(dir_okay=False))
@click.option("--train", "train_path", type=click.Path(dir_okay=False), default=None,
              help="Labelled arch table to fit on; without it, ARCHES is cross-validated.")
@click.option("--model", "model_path", type=click.Path(dir_okay=False), default=None,
              help="A model saved with --save-model to predict ARCHES with (instead of --train).")
@click.option("--save-model", "save_model", type=click.Path(dir_okay=False), default=None,
              help="Save the logistic model fitted on TRAIN (or, without --train, on all of ARCHES) as JSON.")
@click.option("--features", default=None, help="Comma-separated feature columns (default: "
              "n_grains,width,height,angle_min,angle_std,angle_max,n_defects,aspect_ratio).")
@click.option("--folds", type=int, default=5, show_default=True, help="Stratified cross-validation folds.")
@click.option("--bootstrap", type=int, default=1000, show_default=True, help="Bootstrap resamples of the AUC interval.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the folds and the bootstrap.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), default=None,
              help="Write per-event probabilities of a permanent clog (.parquet or .csv).")
@click.option("--outlet-center", nargs=2, type=float, default=None, metavar="X Y",
              help="With a snapshot table as ARCHES: outlet centre (its arches are found first, first frame).")
@click.option("--outlet-width", type=float, default=None, metavar="D", help="With a snapshot table: outlet width.")
@click.option("--meta", "meta_path", type=click.Path(dir_okay=False), default=None,
              help="With a snapshot table: meta.json of a virtual-hopper run for the outlet.")
@click.option("--y-up", is_flag=True, help="With a snapshot table: coordinates have y up.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def predict_clog(arches, train_path, model_path, save_model, features, folds, bootstrap, seed, out_path,
                 outlet_center, outlet_width, meta_path, y_up, as_json):
    """Probability that each stop in ARCHES (an arch table) is a permanent clog, from its arch.

    With --train (or a model saved by --save-model, --model), a logistic regression fitted on
    labelled stops predicts ARCHES (the early warning).
    Without, ARCHES (with known outcomes) is cross-validated: ROC AUC with a confidence interval
    and the weights, for a logistic regression and a linear SVM.  ARCHES may also be a snapshot
    table when the outlet is given (--outlet-center/--outlet-width or --meta): the arch in each
    stop's first frame is found first.
    """
    import numpy as np


    from ..arches.classify import DEFAULT_FEATURES, ClogPredictor, evaluate_classifiers
    from ..arches.table import read_arch_table
    from ..io._atomic import atomic_path

    feats = DEFAULT_FEATURES if features is None else tuple(f.strip() for f in features.split(",") if f.strip())
    if outlet_center is not None or outlet_width is not None or meta_path is not None:
        from ..arches.table import find_arches
        from ..io.snapshots import read_snapshots

        outlet = _outlet_from(meta_path, outlet_center, outlet_width, y_up, 0.0)
        table = find_arches(read_snapshots(arches), outlet, frame="first", source=str(arches), validate=False)
    else:
        table = read_arch_table(arches)
    summary: dict = {}
    if train_path is not None and model_path is not None:
        raise ParameterError("give --train or --model, not both")
    model = None
    if model_path is not None:
        try:
            model = ClogPredictor.from_dict(json.loads(Path(model_path).read_text()))
        except FileNotFoundError:
            raise DataFileError(f"{model_path}: no such file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DataFileError(f"{model_path}: not a JSON model ({exc})".splitlines()[0]) from None
        except ParameterError as exc:
            raise DataFileError(f"{model_path}: {exc}") from None
    elif train_path is not None:
        model = ClogPredictor(features=feats).fit(read_arch_table(train_path))
    if model is not None:
        p = model.predict_proba(table)
        out = table[["event_id", "frame", "status"]].copy() if "frame" in table.columns else \
            table[["event_id", "status"]].copy()
        out["p_clog"] = p
        summary = {"mode": "predict", "events": int(len(out)), "predicted": int(np.isfinite(p).sum()),
                   "mean_p_clog": float(np.nanmean(p)) if np.isfinite(p).any() else None,
                   "weights": model.weights.to_dict()}
    else:
        reports = evaluate_classifiers(table, features=feats, n_splits=folds, n_bootstrap=bootstrap, seed=seed)
        logi = reports["logistic"]
        out = logi.scores.copy()
        from scipy.special import expit

        out["p_clog"] = expit(out["score"].to_numpy())  # the logistic model's score is the log-odds
        out["svm_score"] = reports["svm"].scores["score"].to_numpy()
        summary = {"mode": "cross-validate", "n_pause": logi.n_pause, "n_clog": logi.n_clog,
                   "confidence": logi.confidence,
                   "models": {m: {"auc": r.auc, "auc_ci": list(r.auc_ci), "weights": r.weights.to_dict()}
                              for m, r in reports.items()}}
    if save_model is not None:
        fitted = model if model is not None else ClogPredictor(features=feats).fit(table)
        with atomic_path(Path(save_model)) as tmp:
            tmp.write_text(json.dumps(fitted.to_dict(), indent=2))
        summary["model_saved"] = str(save_model)
    if out_path is not None:
        path = Path(out_path)
        if path.suffix.lower() not in (".parquet", ".pq", ".csv"):
            raise DataFileError(f"{path}: unknown format {path.suffix!r} (use .parquet or .csv)")
        with atomic_path(path) as tmp:
            (out.to_csv(tmp, index=False) if path.suffix.lower() == ".csv" else out.to_parquet(tmp, index=False))
        summary["out"] = str(path)
    if as_json:
        echo_json(summary)
        return
    if summary["mode"] == "predict":
        echo_table([("events", summary["events"], ""), ("predicted", summary["predicted"], ""),
                    ("mean P(clog)", summary["mean_p_clog"] if summary["mean_p_clog"] is not None else "n/a", "")])
    else:
        rows = [("pauses", summary["n_pause"], ""), ("clogs", summary["n_clog"], "")]
        for m, r in summary["models"].items():
            rows.append((f"{m} ROC AUC", f"{r['auc']:.3f} [{r['auc_ci'][0]:.3f}, {r['auc_ci'][1]:.3f}] "
                         f"({100 * summary['confidence']:.0f}% CI)", ""))
            for f, w in r["weights"].items():
                rows.append((f"  {m} weight {f}", float(w), ""))
        echo_table(rows)
    if out_path is not None:
        click.echo(f"probabilities written to {out_path}")


COMMANDS = [arches_cmd, predict_clog]
