"""Arches in the virtual hopper's stop snapshots (real DEM physics; the shipped sample).

Skipped while the package ships no DEM sample.  What must hold on any physical snapshot: an arch is
found at (nearly) every stop, consecutive arch grains touch, the end grains rest on the supports
(so the width is at least D minus their radii), and the fast finder equals the all-pairs one.
"""
from __future__ import annotations

import numpy as np
import pytest

from hopperflow.arches import Outlet, find_arch_allpairs, find_arches


@pytest.fixture(scope="module")
def sample():
    # the sample is shipped: a missing or empty one fails here, it is not a reason to skip
    from hopperflow.dem.sample import load_dem_sample

    s = load_dem_sample()
    assert len(s["snapshots"]) > 0, "the shipped virtual-hopper sample has no stop snapshots"
    return s["snapshots"], Outlet.from_meta(s["meta"])


def test_arches_at_dem_stops(sample):
    snaps, outlet = sample
    table = find_arches(snaps, outlet)
    ok = table[table["status"] == "ok"]
    assert len(ok) >= 0.8 * len(table), table["status"].value_counts().to_dict()
    tol = 0.05
    for row in ok.itertuples():
        u, v, d = (np.asarray(a, float) for a in (row.arch_u, row.arch_v, row.arch_diameter))
        gaps = np.hypot(np.diff(u), np.diff(v)) / (0.5 * (d[1:] + d[:-1]))
        assert np.all(gaps <= 1 + tol)
        assert row.width >= outlet.width - 0.5 * (d[0] + d[-1]) * (1 + tol) - 2 * outlet.corner_radius
        assert u[0] < 0 < u[-1]


def test_fast_equals_all_pairs_on_dem_frames(sample):
    snaps, outlet = sample
    for _, g in list(snaps.groupby("event_id"))[:10]:
        args = (g["x"].to_numpy(), g["y"].to_numpy(), g["diameter"].to_numpy())
        fast = find_arches(g, outlet).iloc[0]
        slow = find_arch_allpairs(*args, outlet, particle=g["particle"].to_numpy())
        assert fast["status"] == slow.status
        assert list(fast["arch_particles"]) == slow.particles.tolist()
