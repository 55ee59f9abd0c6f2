"""Arch detection on constructed configurations whose answer is known exactly.

Every configuration is built from bond angles: grain k+1 touches grain k at distance
(d_k + d_{k+1})/2 in the direction phi_k above the horizontal, in the outlet frame (u right,
v up, origin at the outlet centre), so the contacts, the supports and the angles theta_k =
180 - (phi_{k-1} - phi_k) are known by construction.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from hopperflow.arches import Outlet, ArchFinder, find_arch, find_arch_allpairs, find_arches
from hopperflow.arches.synthetic import synthetic_snapshots
from hopperflow.errors import ParameterError

S3 = math.sqrt(3.0)


def chain(start, bonds_deg, d=1.0):
    """Centres of a chain of equal disks of diameter d from ``start`` along the bond angles."""
    p = [np.asarray(start, float)]
    for b in bonds_deg:
        a = math.radians(b)
        p.append(p[-1] + d * np.array([math.cos(a), math.sin(a)]))
    return np.array(p)


def arch_of(points, width, *, d=1.0, definition="contact", wall_angle=0.0, **kw):
    points = np.asarray(points, float)
    o = Outlet(center=(0.0, 0.0), width=width, y_up=True, wall_angle=wall_angle)
    return find_arch(points[:, 0], points[:, 1], np.full(len(points), d), o, definition=definition, **kw)


# the symmetric 5-grain arch: bonds 60, 30, -30, -60 degrees, unit disks, on the floor at u = -+1.366
SYM = chain((-(0.5 + S3 / 2), 0.5), [60, 30, -30, -60])
SYM_D = 2.5


@pytest.mark.parametrize("definition", ["contact", "mutual_stability"])
def test_symmetric_arch_exact_features(definition):
    arch = arch_of(SYM, SYM_D, definition=definition)
    assert arch.status == "ok"
    assert arch.particles.tolist() == [0, 1, 2, 3, 4]
    assert arch.supports == ("floor", "floor")
    f = arch.features()
    assert f["n_grains"] == 5
    assert f["width"] == pytest.approx(1 + S3, abs=1e-12)
    assert f["height"] == pytest.approx(0.5 + S3 / 2, abs=1e-12)  # apex centre 1.866 above end centres 0.5
    assert f["apex_height"] == pytest.approx(1.0 + S3 / 2, abs=1e-12)
    np.testing.assert_allclose(f["angles"], [150.0, 120.0, 150.0], atol=1e-9)
    assert f["angle_min"] == pytest.approx(120.0)
    assert f["angle_max"] == pytest.approx(150.0)
    assert f["angle_std"] == pytest.approx(math.sqrt(200.0))  # population std of 150, 120, 150
    assert f["n_defects"] == 0
    assert f["asymmetry"] == pytest.approx(0.0, abs=1e-12)
    assert f["aspect_ratio"] == pytest.approx((0.5 + S3 / 2) / (1 + S3))
    assert f["span_over_d"] == pytest.approx((1 + S3) / SYM_D)
    assert f["max_angle_position"] == 1


def test_image_coordinates_and_ids():
    """The same arch in image coordinates (y down) about an offset outlet, with arbitrary ids."""
    cx, cy = 250.0, 400.0
    x = SYM[:, 0] + cx
    y = cy - SYM[:, 1]
    ids = np.array([71, 12, 99, 5, 40])
    perm = np.array([3, 0, 4, 1, 2])
    o = Outlet(center=(cx, cy), width=SYM_D)  # y_up False by default
    arch = ArchFinder(o).compute(x[perm], y[perm], np.ones(5), ids[perm])
    assert arch.particles.tolist() == ids.tolist()
    np.testing.assert_allclose(arch.u, SYM[:, 0], atol=1e-12)
    np.testing.assert_allclose(arch.v, SYM[:, 1], atol=1e-12)
    # the same frame read with the wrong orientation holds no arch: everything is below the floor
    flipped = ArchFinder(Outlet(center=(cx, cy), width=SYM_D, y_up=True)).compute(x, y, np.ones(5))
    assert flipped.status == "no_grains"


def test_bulk_above_does_not_change_the_arch():
    """A second layer resting on the arch forms other spanning chains; the lowest one is kept."""
    # grains nested in the arch's upper grooves and one more row: each touches two arch grains
    top = []
    for a, b in [(0, 1), (1, 2), (2, 3), (3, 4)]:
        p, q = SYM[a], SYM[b]
        mid = 0.5 * (p + q)
        n = np.array([-(q - p)[1], (q - p)[0]])
        n /= np.linalg.norm(n)
        top.append(mid + n * S3 / 2)  # the third corner of the equilateral triangle, above the bond
    pts = np.vstack([SYM, top])
    arch = arch_of(pts, SYM_D)
    assert arch.particles.tolist() == [0, 1, 2, 3, 4]
    ms = arch_of(pts, SYM_D, definition="mutual_stability")
    assert ms.particles.tolist() == [0, 1, 2, 3, 4]


def test_grain_resting_on_the_outlet_corner():
    """The left end grain sits on the corner itself (centre over the outlet); a floor grain beside it."""
    h = 1.4
    p0 = np.array([-h + 0.25, 0.25 * S3])  # touches the corner (-h, 0) at 60 degrees, radius 0.5
    # bonds 40, 0 degrees, then the last one chosen so that the end grain rests on the floor (v = 0.5)
    dv = 0.5 - p0[1] - math.sin(math.radians(40))
    last = math.degrees(math.asin(dv))
    pts = chain(p0, [40, 0, last])
    assert pts[-1, 0] > h and pts[-1, 1] == pytest.approx(0.5)
    # a floor grain just left of the corner, touching the corner grain
    du = math.sqrt(1.0 - (0.5 - p0[1]) ** 2)
    floor_grain = np.array([p0[0] - du, 0.5])
    allpts = np.vstack([pts, floor_grain])
    for definition in ("contact", "mutual_stability"):
        arch = arch_of(allpts, 2 * h, definition=definition)
        assert arch.status == "ok", definition
        assert arch.particles.tolist() == [0, 1, 2, 3], definition
        assert arch.supports == ("corner", "floor"), definition
        np.testing.assert_allclose(arch.features()["angles"], [180 - 40, 180 - (0 - last)], atol=1e-9)


def _defect_config():
    # A B C D E with C dipping: bonds 60, -36.87, +36.87, -60 (sin = 0.6 exactly for 36.87)
    b = math.degrees(math.atan2(0.6, 0.8))
    pts = chain((-1.3, 0.5), [60, -b, b, -60])
    x_above = pts[1] + np.array([0.8, 0.6])  # X touches B and D above C: the alternative route B-X-D
    return pts, x_above, b


def test_chain_with_a_defect_angle_above_180():
    pts, _, b = _defect_config()
    arch = arch_of(pts, 2.4)
    assert arch.status == "ok"
    assert arch.particles.tolist() == [0, 1, 2, 3, 4]
    f = arch.features()
    theta_b = 180 - (60 + b)
    theta_c = 180 + 2 * b
    np.testing.assert_allclose(f["angles"], [theta_b, theta_c, theta_b], atol=1e-9)
    assert f["n_defects"] == 1
    assert f["angle_max"] == pytest.approx(theta_c)
    assert f["max_angle_position"] == 2
    assert f["height"] == pytest.approx(S3 / 2)  # B and D, 0.866 above the end centres


def test_two_candidate_chains_sharing_grains_lowest_wins():
    """A-B-C-D-E and A-B-X-D-E both span; the contact chain takes the lower (C), whatever its angle.

    Mutual stability removes C (both its contacts lie above its centre: normal forces cannot hold
    it), after which A-B-X-D-E is the arch.
    """
    pts, x_above, b = _defect_config()
    allpts = np.vstack([pts, x_above])
    assert arch_of(allpts, 2.4).particles.tolist() == [0, 1, 2, 3, 4]
    ms = arch_of(allpts, 2.4, definition="mutual_stability")
    assert ms.particles.tolist() == [0, 1, 5, 3, 4]
    np.testing.assert_allclose(ms.features()["angles"], [180 - (60 - b), 180 - 2 * b, 180 - (60 - b)], atol=1e-9)
    # without X there is no mutually stable arch at all: reported, not guessed
    none = arch_of(pts, 2.4, definition="mutual_stability")
    assert none.status == "no_arch" and none.n_grains == 0


def test_two_disjoint_nested_chains_lowest_wins():
    """A 3-grain arch and, not touching it, a wider 8-grain arch over it: the inner one is the arch."""
    inner = chain((-0.8, 0.5), [36.8698976, -36.8698976])  # ends at (0.8, 0.5); apex (0, 1.1)
    bonds = [80, 55, 30, 0, -30, -55, -80]
    outer = chain((-0.5 * sum(math.cos(math.radians(b)) for b in bonds), 0.5), bonds)
    gaps = np.hypot(*(inner[:, None, :] - outer[None, :, :]).transpose(2, 0, 1))
    assert gaps.min() > 1.3  # the two chains do not touch
    pts = np.vstack([outer, inner])
    for definition in ("contact", "mutual_stability"):
        arch = arch_of(pts, 1.5, definition=definition)
        assert arch.particles.tolist() == [8, 9, 10], definition
    # remove the inner arch: the outer one spans the outlet
    assert arch_of(outer, 1.5).particles.tolist() == list(range(8))


def test_grain_in_the_pocket_under_the_apex_is_part_of_the_lowest_chain():
    """A grain under the apex touching both flanks (an equilateral pocket) makes 1-5-3 the lowest chain."""
    pocket = SYM[2] + np.array([0.0, -1.0])
    pts = np.vstack([SYM, pocket])
    assert arch_of(pts, SYM_D).particles.tolist() == [0, 1, 5, 3, 4]


def test_dangling_grain_below_the_arch_is_not_part_of_it():
    """A grain hanging from one arch grain, touching nothing else, is walked around and cut out."""
    bonds = [80, 55, 30, 0, -30, -55, -80]
    arch8 = chain((-0.5 * sum(math.cos(math.radians(b)) for b in bonds), 0.5), bonds)
    hang = arch8[2] + np.array([math.cos(math.radians(-60)), math.sin(math.radians(-60))])
    dist = np.hypot(*(arch8 - hang).T)
    assert np.sort(dist)[1] > 1.07  # touches grain 2 only
    pts = np.vstack([arch8, hang])
    assert arch_of(pts, 2.0).particles.tolist() == list(range(8))
    ms = arch_of(pts, 2.0, definition="mutual_stability")  # hanging grain: unstable, removed
    assert ms.particles.tolist() == list(range(8))


def test_no_spanning_chain_is_reported():
    """Two half arches leaning towards each other with a gap: no arch, status says so."""
    left = chain((-1.366, 0.5), [60])
    right = chain((1.366, 0.5), [120])
    pts = np.vstack([left, right])
    arch = arch_of(pts, SYM_D)
    assert arch.status == "no_arch" and arch.n_grains == 0 and "connects" in arch.detail
    assert np.isnan(arch.features()["width"])


def test_one_side_without_support():
    pts = SYM[:-1]  # the right end grain is missing
    arch = arch_of(pts, SYM_D)
    assert arch.status == "no_arch" and "right support" in arch.detail


def test_contact_tolerance():
    """A chain with one gap of 3% closes at contact_tol 0.05 and is broken at contact_tol 0.01."""
    pts = SYM.copy()
    pts[3:] += np.array([0.03 * math.cos(math.radians(-30)), 0.03 * math.sin(math.radians(-30))])
    assert arch_of(pts, SYM_D + 0.02).status == "ok"
    assert arch_of(pts, SYM_D + 0.02, contact_tol=0.01).status == "no_arch"


def test_overlap_beyond_tolerance_is_reported():
    pts = SYM.copy()
    pts[2] = pts[1] + np.array([0.8, 0.0])  # 20 % overlap with grain 1
    arch = arch_of(pts, SYM_D)
    assert arch.status == "overlap" and "overlap" in arch.detail
    assert arch_of(pts, SYM_D, overlap_tol=0.3).status != "overlap"
    sunk = SYM.copy()
    sunk[0, 1] = 0.3  # the left end grain sunk 40 % into the floor
    assert arch_of(sunk, SYM_D).status == "overlap"


def test_nan_position_is_reported():
    pts = SYM.copy()
    pts[1, 0] = np.nan
    arch = arch_of(pts, SYM_D)
    assert arch.status == "nan_position" and "particle 1" in arch.detail


def test_outlet_wider_than_the_field():
    arch = arch_of(SYM, 10.0)
    assert arch.status == "outlet_outside_field"
    snaps = pd.DataFrame({"event_id": 0, "frame": 0, "particle": np.arange(5), "x": SYM[:, 0],
                          "y": -SYM[:, 1], "diameter": 1.0})
    with pytest.raises(ParameterError, match="outside the field"):
        find_arches(snaps, Outlet(center=(0.0, 0.0), width=10.0))


def test_no_grains_near_the_outlet():
    far = SYM + np.array([0.0, 40.0])
    arch = arch_of(far, SYM_D)
    assert arch.status == "no_grains"
    # a large enough search radius sees them, but they rest on nothing
    assert arch_of(far, SYM_D, search_radius=100.0).status == "no_arch"


def test_single_grain_spanning_a_narrow_outlet():
    pts = np.array([[0.0, 0.4]])  # radius 0.5 touching both corners of an outlet of width 0.6
    arch = arch_of(pts, 0.6)
    assert arch.particles.tolist() == [0] and arch.supports == ("corner", "corner")
    f = arch.features()
    assert f["n_grains"] == 1 and np.isnan(f["angle_min"]) and f["width"] == 0.0


def _wall_arch(alpha_deg, h, t):
    """Two end grains leaning on walls rising at alpha (touching them at distance t from the corner)
    and one grain on top touching both."""
    r = 0.5
    a = math.radians(alpha_deg)
    n_in = np.array([math.sin(a), math.cos(a)])
    left = np.array([-h, 0.0]) + t * np.array([-math.cos(a), math.sin(a)]) + r * n_in
    right = left * np.array([-1.0, 1.0])
    top = np.array([0.0, left[1] + math.sqrt(1 - left[0] ** 2)])
    return np.vstack([left, top, right])


def test_inclined_walls():
    """End grains on walls at 30 degrees; on a flat floor the same grains rest on nothing."""
    pts = _wall_arch(30.0, 0.59, 0.3)
    for definition in ("contact", "mutual_stability"):
        arch = arch_of(pts, 2 * 0.59, wall_angle=30.0, definition=definition)
        assert arch.status == "ok" and arch.particles.tolist() == [0, 1, 2], definition
        assert arch.supports == ("wall", "wall")
    assert arch_of(pts, 2 * 0.59, wall_angle=0.0).status == "no_arch"


def test_steep_walls_hold_by_friction_only():
    """Walls at 60 degrees and a bond at 53 degrees: 60 + 53 > 90, so normal forces cannot hold the end
    grains; the contact chain is an arch, mutual stability finds none."""
    pts = _wall_arch(60.0, 0.783, 0.5)
    assert arch_of(pts, 2 * 0.783, wall_angle=60.0).particles.tolist() == [0, 1, 2]
    assert arch_of(pts, 2 * 0.783, wall_angle=60.0, definition="mutual_stability").status == "no_arch"


def test_bad_parameters():
    o = Outlet(center=(0.0, 0.0), width=1.0)
    with pytest.raises(ParameterError, match="definition"):
        ArchFinder(o, definition="stable")
    with pytest.raises(ParameterError, match="contact_tol"):
        ArchFinder(o, contact_tol=-0.1)
    with pytest.raises(ParameterError, match="outlet width"):
        Outlet(center=(0.0, 0.0), width=0.0)
    with pytest.raises(ParameterError, match="wall_angle"):
        Outlet(center=(0.0, 0.0), width=1.0, wall_angle=95)
    with pytest.raises(AttributeError, match="compute"):
        ArchFinder(o).arch


@pytest.mark.parametrize("definition", ["contact", "mutual_stability"])
def test_fast_finder_agrees_with_all_pairs_on_synthetic_frames(definition):
    """Synthetic ~1,000-grain frames: the tree-and-radius finder equals the plain all-pairs one,
    and the contact chain is the constructed arch."""
    snaps, truth = synthetic_snapshots(6, n_bulk=1000, seed=11, differ=True, pause_fraction=0.5)
    o = Outlet(center=(0.0, 0.0), width=3.86 * 8.6)
    for (eid, g), true_ids in zip(snaps.groupby("event_id"), truth["arch_particles"]):
        args = (g["x"].to_numpy(), g["y"].to_numpy(), g["diameter"].to_numpy())
        fast = ArchFinder(o, definition=definition).compute(*args, g["particle"].to_numpy())
        slow = find_arch_allpairs(*args, o, particle=g["particle"].to_numpy(), definition=definition)
        assert fast.status == slow.status
        assert fast.particles.tolist() == slow.particles.tolist()
        if definition == "contact":
            assert fast.particles.tolist() == list(true_ids)


def test_rounded_corner():
    """End grains lean on corners rounded with radius 0.1 (a floor of small disks): they touch the
    rounded surface; with sharp corners the same positions overlap the corner points by 8 %."""
    rc, r = 0.1, 0.5
    c45 = math.cos(math.radians(45))
    p0 = np.array([-rc, -rc]) + (r + rc) * c45  # relative to the left corner, on the rounded surface
    h = p0[0] + 0.8  # the two end grains 1.6 apart, the top grain 0.6 above them (bonds at 36.9 deg)
    p0 = p0 + np.array([-h, 0.0])
    p2 = p0 * np.array([-1.0, 1.0])
    p1 = np.array([0.0, p0[1] + 0.6])
    pts = np.vstack([p0, p1, p2])
    o = Outlet(center=(0.0, 0.0), width=2 * h, y_up=True, corner_radius=rc)
    for definition in ("contact", "mutual_stability"):
        arch = find_arch(pts[:, 0], pts[:, 1], np.ones(3), o, definition=definition)
        assert arch.particles.tolist() == [0, 1, 2], definition
        assert arch.supports == ("corner", "corner")
    sharp = Outlet(center=(0.0, 0.0), width=2 * h, y_up=True)
    assert math.hypot(*(p0 - np.array([-h, 0.0]))) == pytest.approx(0.4586, abs=1e-4)
    assert find_arch(pts[:, 0], pts[:, 1], np.ones(3), sharp, overlap_tol=0.05).status == "overlap"
    with pytest.raises(ParameterError, match="corner_radius"):
        Outlet(center=(0.0, 0.0), width=1.0, corner_radius=-1)


# -- an independent check of "lowest": brute force over every spanning chain --------------------
def _lattice_with_hole(rng, rows=4, cols=8, vacancy=0.25, width=2.2):
    """Unit disks on a triangular lattice (spacing 1: neighbours touch) with random vacancies and a
    hole of random height over the outlet: random planar contact networks with many chains."""
    pts = []
    for i in range(rows):
        for j in range(cols):
            u = -(cols - 1) / 2 + j + 0.5 * (i % 2)
            v = 0.5 + i * S3 / 2
            if abs(u) < width / 2 + 0.2 and v < 0.5 + rng.uniform(0, 2.6):
                continue
            if rng.random() < vacancy:
                continue
            pts.append((u, v))
    return np.array(pts)


def _min_area_chain(P, width, tol=0.05, cap=5000):
    """Enumerate every spanning chain (simple path, left support -> right support, no interior grain
    on a support) and return the one enclosing the least area with the outlet line."""
    n = len(P)
    h = width / 2
    dist = np.hypot(*(P[:, None, :] - P[None, :, :]).transpose(2, 0, 1))
    adj = [[j for j in range(n) if j != i and dist[i, j] <= (1 + tol)] for i in range(n)]

    def foot(p, side):
        return np.array([p[0], 0.0]) if side * (p[0] - side * h) >= 0 else np.array([side * h, 0.0])

    def rests(p, side):
        return np.hypot(*(p - foot(p, side))) <= (1 + tol) * 0.5

    left = [i for i in range(n) if rests(P[i], -1)]
    right = {i for i in range(n) if rests(P[i], 1)}
    left_set = set(left)
    best = [np.inf, None]
    found = [0]

    def area(path):
        pts = np.vstack([foot(P[path[0]], -1), P[path], foot(P[path[-1]], 1)])
        return 0.5 * np.sum((pts[1:, 0] - pts[:-1, 0]) * (pts[1:, 1] + pts[:-1, 1]))

    def dfs(path, seen):
        cur = path[-1]
        if cur in right:
            found[0] += 1
            a = area(path)
            if a < best[0]:
                best[:] = [a, list(path)]
            return
        if found[0] > cap:
            return
        for b in adj[cur]:
            if b not in seen and b not in left_set:
                seen.add(b)
                path.append(b)
                dfs(path, seen)
                path.pop()
                seen.discard(b)

    for s in left:
        dfs([s], {s})
    return best[1], found[0]


def test_lowest_chain_is_the_least_area_chain_by_brute_force():
    """On random planar contact networks the boundary walk returns exactly the spanning chain of
    least area between chain and outlet line, found by enumerating all of them."""
    rng = np.random.default_rng(20240)
    o = Outlet(center=(0.0, 0.0), width=2.2, y_up=True)
    n_arches = n_chains = 0
    for _ in range(40):
        P = _lattice_with_hole(rng)
        expected, n_found = _min_area_chain(P, 2.2)
        if n_found > 5000:
            continue
        arch = find_arch(P[:, 0], P[:, 1], np.ones(len(P)), o)
        assert (arch.index.tolist() if arch.ok else None) == expected
        assert arch.status in ("ok", "no_arch")
        n_arches += arch.ok
        n_chains += n_found
    assert n_arches >= 8 and n_chains >= 1000  # the check was not vacuous


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("definition", ["contact", "mutual_stability"])
def test_symmetries(seed, definition):
    """Mirror image, change of unit, shift of origin and row order: the same arch, features mapped."""
    snaps, _ = synthetic_snapshots(1, n_bulk=300, seed=seed, y_up=True)
    x, y, d, p = (snaps[c].to_numpy() for c in ("x", "y", "diameter", "particle"))
    o = Outlet(center=(0.0, 0.0), width=D_LAB, y_up=True)
    ref = find_arch(x, y, d, o, particle=p, definition=definition)
    f = ref.features()
    mir = find_arch(-x, y, d, o, particle=p, definition=definition)
    assert mir.status == ref.status
    if not ref.ok:  # a synthetic arch with a defect has no mutually stable arch
        assert definition == "mutual_stability"
        return
    assert mir.particles.tolist() == ref.particles.tolist()[::-1]
    fm = mir.features()
    np.testing.assert_allclose(fm["angles"], f["angles"][::-1], atol=1e-9)
    assert fm["width"] == pytest.approx(f["width"]) and fm["asymmetry"] == pytest.approx(-f["asymmetry"])
    s, shift = 0.1, np.array([37.0, -5.0])  # mm -> cm, moved origin
    o2 = Outlet(center=tuple(shift), width=D_LAB * s, y_up=True)
    perm = np.random.default_rng(seed).permutation(x.size)
    sc = find_arch(x[perm] * s + shift[0], y[perm] * s + shift[1], d[perm] * s, o2, particle=p[perm],
                   definition=definition)
    assert sc.particles.tolist() == ref.particles.tolist()
    fs = sc.features()
    assert fs["width"] == pytest.approx(s * f["width"]) and fs["height"] == pytest.approx(s * f["height"])
    np.testing.assert_allclose(fs["angles"], f["angles"], atol=1e-9)


D_LAB = 3.86 * 8.6


def test_arch_whose_end_grain_stands_well_outside_the_corner():
    """The left end grain stands on the floor 0.3 d beyond the corner, the next grain leaning on it at
    30 degrees: both definitions take it as the end (its support is the floor straight below)."""
    # floor grain F at u = -1.6; the symmetric 3-grain bridge leaning on F from the right
    F = np.array([-1.6, 0.5])
    a = F + np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])  # leans on F
    top = a + np.array([math.cos(math.radians(-10)), math.sin(math.radians(-10))])
    dv = 0.5 - top[1]
    end = top + np.array([math.sqrt(1 - dv * dv), dv])
    pts = np.vstack([F, a, top, end])
    arch = arch_of(pts, 2.6, definition="mutual_stability")
    assert arch.particles.tolist() == [0, 1, 2, 3]
    assert arch_of(pts, 2.6).particles.tolist() == [0, 1, 2, 3]


def test_angle_convention_against_bond_angles():
    """theta_k = 180 - (phi_{k-1} - phi_k) for any chain whose bonds turn by less than 180 degrees,
    whatever the bond lengths (polydisperse grains)."""
    from hopperflow.arches import arch_angles

    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(3, 12))
        phi = np.cumsum(rng.uniform(-80, 80, n - 1))
        phi = phi - phi.mean() + rng.uniform(-30, 30)
        turn = np.diff(phi)
        if np.abs(turn).max() >= 179:
            continue
        lengths = rng.uniform(0.6, 1.0, n - 1)
        u = np.concatenate([[0.0], np.cumsum(lengths * np.cos(np.radians(phi)))])
        v = np.concatenate([[0.0], np.cumsum(lengths * np.sin(np.radians(phi)))])
        np.testing.assert_allclose(arch_angles(u, v), 180.0 - (phi[:-1] - phi[1:]), atol=1e-9)


def test_tracking_noise_needs_a_matching_tolerance():
    """Positions jittered by 0.1 mm (sd; grains 6-8.6 mm): a contact tolerance of 0.1 (about 5 sd of
    a centre distance over the mean diameter) recovers every constructed arch; 0.01 loses most."""
    snaps, truth = synthetic_snapshots(60, seed=3, jitter=0.1, n_bulk=60)
    o = Outlet(center=(0.0, 0.0), width=D_LAB)
    good = find_arches(snaps, o, contact_tol=0.1)
    assert [list(p) for p in good["arch_particles"]] == [list(p) for p in truth["arch_particles"]]
    tight = find_arches(snaps, o, contact_tol=0.01)
    assert (tight["status"] == "no_arch").mean() > 0.5


def test_random_frames_never_crash_and_agree_with_all_pairs():
    """Random frames (overlapping or not, any outlet, walls, rounded corners, tolerances): a status
    from STATUSES, never an exception; the same answer as the all-pairs reference; every reported
    arch is a chain of touching grains from one support to the other."""
    from hopperflow.arches import STATUSES

    rng = np.random.default_rng(8)
    seen = set()
    for _ in range(300):
        n = int(rng.integers(1, 50))
        x = rng.uniform(-4, 4, n)
        y = rng.uniform(-1, 4, n)
        d = rng.choice([0.7, 0.86, 1.0], n)
        y[: n // 2] = d[: n // 2] / 2  # some grains on the floor
        o = Outlet(center=(0.0, 0.0), width=float(rng.uniform(0.5, 4)), y_up=True,
                   wall_angle=float(rng.choice([0.0, 30.0])), corner_radius=float(rng.choice([0.0, 0.1])))
        for definition in ("contact", "mutual_stability"):
            ct, ot = float(rng.choice([0.05, 0.2])), float(rng.choice([0.1, 0.6, 0.9]))
            a = ArchFinder(o, definition=definition, contact_tol=ct, overlap_tol=ot, search_radius=100.0).compute(x, y, d)
            b = find_arch_allpairs(x, y, d, o, definition=definition, contact_tol=ct, overlap_tol=ot)
            assert a.status in STATUSES and a.status == b.status
            assert a.particles.tolist() == b.particles.tolist()
            seen.add(a.status)
            if a.ok:
                gaps = np.hypot(np.diff(a.u), np.diff(a.v)) / (0.5 * (a.diameter[1:] + a.diameter[:-1]))
                assert np.all(gaps <= 1 + ct + 1e-12)
                assert o.support_distance(a.u[:1], a.v[:1], -1)[0][0] <= (1 + ct) * a.diameter[0] / 2 + 1e-12
                assert o.support_distance(a.u[-1:], a.v[-1:], 1)[0][0] <= (1 + ct) * a.diameter[-1] / 2 + 1e-12
    assert {"ok", "no_arch", "overlap"} <= seen


def test_grain_on_the_corner_below_the_arch_is_left_out():
    """A grain on the corner that touches only the floor grain the arch starts from: the innermost
    support grain, but the walk passes through it onto the floor grain and the arch starts there."""
    from scipy.optimize import brentq

    h = 1.2
    F = np.array([-h - 0.45, 0.5])  # on the floor, 0.45 outside the corner

    def corner_grain(theta):
        return np.array([-h + 0.5 * math.cos(theta), 0.5 * math.sin(theta)])

    theta = brentq(lambda t: np.hypot(*(corner_grain(t) - F)) - 1.0, 0.0, math.pi / 2)
    C = corner_grain(theta)  # touches the corner and F
    chain_pts = chain(F, [70, 30, 0, -30])
    dv = 0.5 - chain_pts[-1, 1]
    end = chain_pts[-1] + np.array([math.sqrt(1 - dv * dv), dv])
    arch_pts = np.vstack([chain_pts, end])
    assert end[0] > h
    assert np.sort(np.hypot(*(arch_pts - C).T))[1] > 1.1  # C touches F only
    pts = np.vstack([arch_pts, C])
    for definition in ("contact", "mutual_stability"):
        arch = arch_of(pts, 2 * h, definition=definition)
        assert arch.particles.tolist() == [0, 1, 2, 3, 4, 5], definition
        assert arch.supports == ("floor", "floor")


def test_outlet_from_meta():
    meta = {"outlet_center": [129.0, 0.0], "outlet_width": 33.2, "y_up": True, "diameters_mm": [6.0, 7.4, 8.6],
            "config": {"cell": {"wall_disk_diameter": 0.2, "wedge_angle_deg": 0.0}}}
    o = Outlet.from_meta(meta)
    assert o.center == (129.0, 0.0) and o.width == 33.2 and o.y_up and o.corner_radius == pytest.approx(0.86)
    assert o.wall_angle == 0.0
    meta["config"]["cell"]["wedge_angle_deg"] = 20.0
    assert Outlet.from_meta(meta).wall_angle == 20.0
    assert Outlet.from_meta(meta, corner_radius=0.0, y_up=False).corner_radius == 0.0
    from hopperflow.errors import SchemaError

    with pytest.raises(SchemaError, match="outlet_center"):
        Outlet.from_meta({"outlet_width": 3.0})
