"""M(t) from the engine's exits: one construction behind mass_from_truth and mass_series_from_truth
(no LAMMPS needed)."""
import numpy as np
import pandas as pd

from hopperflow.dem import mass_series_from_truth
from hopperflow.dem.labels import mass_from_truth


def _reference(truth, fid, n):
    # M at frame f: the mass of every exit of the flow at a frame <= f, the late ones in the last frame
    sub = truth[truth["flow_id"] == fid]
    frames = np.minimum(sub["frame"].to_numpy(), n - 1)
    return np.array([sub["mass"].to_numpy()[frames <= f].sum() for f in range(n)])


def test_both_constructions_are_the_reference():
    rng = np.random.default_rng(7)
    n_frames = pd.Series({3: 40, 0: 25, 9: 1, 4: 60})
    rows = []
    for fid, n in n_frames.items():
        k = int(rng.integers(0, 30))
        # a few exits land on or after the flow's last frame (the engine's last step)
        rows.append(pd.DataFrame({"flow_id": fid, "particle": rng.integers(0, 1000, k),
                                  "frame": rng.integers(0, n + 3, k), "mass": rng.choice([0.49, 0.74, 1.0], k)}))
    rows.append(pd.DataFrame({"flow_id": [77], "particle": [1], "frame": [2], "mass": [1.0]}))  # no such flow
    truth = pd.concat(rows, ignore_index=True).sample(frac=1.0, random_state=3)
    a = mass_from_truth(truth, n_frames)
    b = mass_series_from_truth(truth, pd.DataFrame({"flow_id": n_frames.index, "n_frames": n_frames.to_numpy()}),
                               fps=100.0)
    assert a["flow_id"].tolist() == b["flow_id"].tolist() == np.repeat(n_frames.index, n_frames).tolist()
    assert np.array_equal(a["mass"].to_numpy(), b["mass"].to_numpy())
    assert np.allclose(b["t"].to_numpy(), b["frame"].to_numpy() / 100.0)
    for fid, n in n_frames.items():
        got = a.loc[a["flow_id"] == fid]
        assert got["frame"].tolist() == list(range(n))
        assert np.allclose(got["mass"].to_numpy(), _reference(truth, fid, n), rtol=0, atol=1e-12)


def test_no_flows():
    empty = pd.DataFrame({"flow_id": [], "particle": [], "frame": [], "mass": []})
    assert len(mass_from_truth(empty, pd.Series(dtype=np.int64))) == 0
    b = mass_series_from_truth(empty, pd.DataFrame({"flow_id": [], "n_frames": []}))
    assert list(b.columns) == ["flow_id", "frame", "t", "mass"] and len(b) == 0
