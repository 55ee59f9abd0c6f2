#!/usr/bin/env python3
"""Build examples/tutorial.ipynb (run this after editing the cells below; the test suite executes
the notebook, so it cannot rot)."""
from pathlib import Path

import nbformat as nbf

cells = [
("md", """# hopperflow tutorial: the paper, step by step

This notebook walks through Hathcock *et al.*, *Stochastic dynamics of granular hopper flows*, with
hopperflow: the four-state predictions, a simulated Langevin ensemble, the experiment pipeline on
tracked grains, a Fokker-Planck fit and the arches. Every cell runs in seconds; the test suite
executes the whole notebook."""),
("code", """import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import hopperflow as hf"""),
("md", """## 1. The four-state model (Fig. 2, Eqs. 3-4)

Four measured numbers determine everything: clog probability p, mean flow and pause durations
tau_F, tau_P, mean mass per flow m_F (units of the large-grain mass m_L)."""),
("code", """model = hf.FourStateModel(p=0.595, tau_f=0.77, tau_p=1.26, m_f=69.4)
print(f"<N> = {model.mean_pauses:.3f}, <M> = {model.mean_mass:.1f} m_L, <T> = {model.mean_clog_time:.3f} s")
print(f"tau_+ = {model.tau_plus:.3f} s, tau_- = {model.tau_minus:.3f} s, c = {model.c:.3f} (weight of tau_+)")
events = model.sample(42_000, seed=1)      # the common event table
fit = hf.FourStateModel.fit(events)
fit.summary().round(4)"""),
("code", """from hopperflow.plots.fig2 import fig2
fig = fig2(events, model)"""),
("md", """## 2. The Langevin model (Eqs. 1-2)

The calibrated preset for the paper's D = 3.86 d_L dataset; its simulated flows, segmented exactly as
laboratory data are, reproduce p, tau_F, tau_P and m_F."""),
("code", """from hopperflow.model.langevin import simulate
params = hf.load_preset("paper-D3.86")
print(params, "delta_tilde =", round(params.delta_tilde, 4))
sim = simulate(params, 3000, seed=2)
hf.FourStateModel.fit(sim.events).summary().loc[["p", "tau_f", "tau_p", "m_f", "mean_clog_time"]].round(3)"""),
("md", """Every statistic means the events of one definition: the laboratory's segmentation of the mass
series (`hf.Segmentation`). `hf.predict` answers "what will I measure?" for a definition, with
standard errors and the back-flow of pauses; the event table records the definition it was made with."""),
("code", """seg = hf.Segmentation(min_pause=0.1)
pred = hf.predict(params, seg, rel_precision=0.02)
print({k: round(v, 3) for k, v in pred.values.items()})
print("back-flow:", {k: round(v, 3) for k, v in pred.backflow.items()})
print(hf.event_definition(sim.events).name)"""),
("code", """import tempfile, pathlib
from hopperflow.io.series import open_series
from hopperflow.plots.trajectory import plot_series_trajectory
tmp = pathlib.Path(tempfile.mkdtemp())
simulate(params, 200, seed=3, series=tmp / "series.h5")
with open_series(tmp / "series.h5") as sf:
    fig = plot_series_trajectory(sf, index=int(np.argmax([len(sf.flow(i).t) for i in range(20)])))"""),
("md", """## 3. The experiment pipeline: tracks -> ejected mass -> events -> statistics

A synthetic recording stands in for a laboratory's trackpy table: grains cross the semicircular
mass boundary on known schedules, with tracker jitter."""),
("code", """from hopperflow.pipeline.synthetic import synthetic_recording
from hopperflow.pipeline.analyze import analyze_tracks
from hopperflow.pipeline.stats import flow_statistics
rec = synthetic_recording(6, seed=4, jitter=0.2)
print(rec.tracks.head())
analysis = analyze_tracks(rec.tracks, rec.meta)
analysis.events.head()"""),
("code", """st = flow_statistics(analysis.events, by=None)[0]
print("p =", round(st.fit.p, 3), " flows with >= 1 pause:", round(st.share_paused["value"], 3))"""),
("md", """## 4. Fokker-Planck theory (Eq. 5, Fig. 3)

The slowest mode of the coupled operator, the effective potential, and first-passage statistics."""),
("code", """from hopperflow.model.fokker_planck import quasi_stationary
from hopperflow.model.potential import effective_potential
from hopperflow.model.first_passage import first_passage
q = quasi_stationary(params)
print(f"lambda_1 = {q.eigenvalue:.4f} 1/s")
fp = first_passage(params)
print({k: round(v, 3) for k, v in fp.as_dict().items() if k in ("p", "tau_f", "tau_p", "mean_clog_time")})
x = np.linspace(1.0, 1.8 * params.x0, 400)
fig, ax = plt.subplots(figsize=(4, 3))
ax.plot(x, effective_potential(params, x)); ax.set_xlabel("flow rate x (1/s)"); ax.set_ylabel("Phi(x)")"""),
("code", """from hopperflow.fit.histograms import fit_flow_rate_histograms, synthetic_histograms
from hopperflow.fit.outlet import fit_outlet_law
outlets = [3.4, 3.86, 4.3]
hists, truth = synthetic_histograms(params, outlets, n_samples=20000, seed=5)
hfit = fit_flow_rate_histograms(hists, outlets=outlets, r1_over_r0=params.r1 / params.r0, n=500)
law = fit_outlet_law(hfit.outlets, hfit.delta_tilde, hfit.delta_tilde_std)
print("fitted delta_tilde:", np.round(hfit.delta_tilde, 4), " law a =", round(law.a, 3), "+-", round(law.a_std, 3))"""),
("md", """## 5. Arches (Fig. 4)

Pause arches are wider, taller and more irregular than clog arches. Synthetic labelled stops show the
analysis; `hopperflow dem run` makes real ones on LAMMPS."""),
("code", """from hopperflow.arches import Outlet, find_arches, compare_features, evaluate_classifiers, synthetic_snapshots
snaps, truth = synthetic_snapshots(300, seed=6)
outlet = Outlet(center=(0.0, 0.0), width=3.86 * 8.6)
arches = find_arches(snaps, outlet)
print(arches["status"].value_counts().to_dict())
compare_features(arches).round(2).head(8)"""),
("code", """rep = evaluate_classifiers(arches, n_bootstrap=200)
{name: (round(r.auc, 3), tuple(round(v, 3) for v in r.auc_ci)) for name, r in rep.items()}"""),
("md", """## 6. From video to events

The virtual camera draws a shipped clip of virtual-hopper grains as the laboratory's camera sees them
(noise, uneven light, motion blur); `hopperflow track` finds, classifies and links the disks; the
pipeline turns the tracks into events (`docs/video.md`)."""),
("code", """from hopperflow.cli import main
from hopperflow.video.clip import clip_dir
video, tracks = tmp / "clip.tif", tmp / "tracks.parquet"
main(["dem", "render", str(clip_dir()), "--out", str(video), "--preset", "mild", "--frames", "0:300", "--quiet"])
main(["track", str(video), "--pixel-scale", "0.2", "--diameters", "6.0", "7.4", "8.6", "--fps", "130",
      "--outlet-center", "45", "50", "--outlet-width", "33.196", "--processes", "1", "--out", str(tracks), "--quiet"])
import pandas as pd
pd.read_parquet(tracks).head()"""),
("md", """## 7. Everything at once

`hopperflow reproduce` (or `python3 dev.py reproduce`) runs the whole chain and writes a report
with every number and figure of the paper beside this run's."""),
]

nb = nbf.v4.new_notebook()
nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in cells]
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, Path(__file__).with_name("tutorial.ipynb"))
