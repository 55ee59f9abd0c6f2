"""Find the arch over the outlet in one frame of grain positions.

Two definitions (see ``docs/arches.md`` for the full statement and the edge cases):

``definition="contact"`` (default)
    The geometric contact chain: grains i, j touch when their centre distance is at most
    ``(1 + contact_tol) (r_i + r_j)``; a grain rests on a support when its distance to it is at
    most ``(1 + contact_tol) r_i``.  The arch is the chain of touching grains from a grain resting
    on the left support to one resting on the right support, no interior grain resting on either,
    that is *lowest*: the boundary of the empty region above the outlet, so that no grain of any
    other spanning chain lies between it and the outlet.  It is traced by walking the contact
    network from the innermost left-support grain (the one whose support point is nearest the
    outlet) with the outlet's void on the right-hand side: at each grain the next one is the first
    contact met rotating counter-clockwise from the direction back to the previous grain.

``definition="mutual_stability"``
    The criterion of Arevalo, Maza & Pugnaloni (PRE 74, 021303, 2006), adapted to a static frame:
    each grain's two supports are, on each side of its centre, the contact (grain or wall) whose
    direction is the most downward, kept only if normal forces alone can hold the grain (the
    contact points bracket its centre horizontally and the centre lies above the line joining
    them).  A grain that cannot be held so is removed and bears no load, and supports are chosen
    again until no grain is removed.  Two grains are mutually stable when each is a support of
    the other; an arch is a chain of mutually stable grains whose end grains are supported by the
    left and the right support.  Of several spanning arches the lowest (smallest area between
    arch and outlet line) is taken.

The result is an :class:`Arch` with a ``status``: ``'ok'`` or the reason there is no arch
(``STATUSES``); nothing is ever guessed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .._validate import real, reject_rows
from ..errors import ParameterError
from .geometry import Outlet

__all__ = ["Arch", "ArchFinder", "find_arch", "DEFINITIONS", "STATUSES", "find_arch_allpairs"]

#: The arch definitions :class:`ArchFinder` knows.
DEFINITIONS: tuple[str, ...] = ("contact", "mutual_stability")

#: Every value the ``status`` of an arch can take.
STATUSES: tuple[str, ...] = (
    "ok",                    # an arch was found
    "no_arch",               # grains near the outlet, but no chain spans it (within search_radius)
    "no_grains",             # no grain inside the hopper within search_radius of the outlet centre
    "overlap",               # two grains (or a grain and a support) overlap beyond overlap_tol
    "nan_position",          # a position or diameter in the frame is NaN / not finite
    "outlet_outside_field",  # the outlet is not inside the field of grains (wider than it, or off it)
    "traversal_failed",      # the contact network is not planar enough to trace (tolerance too large)
)

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Arch:
    """The arch found in one frame.

    Attributes
    ----------
    status : str
        ``'ok'`` or why there is no arch (one of :data:`STATUSES`).
    detail : str
        A one-line explanation (which grains overlap, which side has no support, ...); '' if ok.
    index : numpy.ndarray of int
        Row positions, in the arrays given to :meth:`ArchFinder.compute`, of the arch grains in
        order from left to right (empty unless ok).
    particles : numpy.ndarray
        The particle ids of the arch grains, left to right (``index`` if no ids were given).
    u, v : numpy.ndarray
        Centres of the arch grains in the outlet frame (length unit; u right, v up from the outlet
        line).
    diameter : numpy.ndarray
        Their diameters (length unit).
    supports : (str, str)
        How the end grains rest: ``'floor'``/``'wall'`` (on the flat part of the support) or
        ``'corner'`` (on the outlet corner itself); ``('', '')`` if no arch.
    outlet_width : float
        D, length unit.
    definition : str
        The definition used.
    """

    status: str
    detail: str = ""
    index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    particles: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    u: np.ndarray = field(default_factory=lambda: np.zeros(0))
    v: np.ndarray = field(default_factory=lambda: np.zeros(0))
    diameter: np.ndarray = field(default_factory=lambda: np.zeros(0))
    supports: tuple[str, str] = ("", "")
    outlet_width: float = float("nan")
    definition: str = "contact"

    @property
    def ok(self) -> bool:
        """True when an arch was found."""
        return self.status == "ok"

    @property
    def n_grains(self) -> int:
        """Number of grains in the arch (0 if none)."""
        return int(self.index.size)

    def features(self) -> dict:
        """The arch's shape statistics (see :func:`hopperflow.arches.arch_features`)."""
        from .features import arch_features

        return arch_features(self.u, self.v, self.diameter, outlet_width=self.outlet_width)


def _check_tol(name: str, value, upper: float) -> float:
    value = real(name, value, nonnegative=True)
    if value >= upper:
        raise ParameterError(f"parameter {name!r} must be in [0, {upper}), got {value!r}")
    return value


class ArchFinder:
    """Finds the arch over an outlet, frame after frame (a compute object).

    Parameters
    ----------
    outlet : Outlet
        Outlet position, width D, orientation of y and the supports.
    definition : {'contact', 'mutual_stability'}
        Arch definition (module docstring; ``docs/arches.md``).
    contact_tol : float
        Relative contact tolerance, in [0, 0.5): grains touch when their centre distance is at most
        ``(1 + contact_tol)`` times the sum of their radii (a grain touches a support within
        ``(1 + contact_tol) r``).  It absorbs tracking noise; default 0.05.
    overlap_tol : float
        Relative overlap beyond which a frame is rejected with status ``'overlap'``, in [0, 1):
        two grains closer than ``(1 - overlap_tol)`` times the sum of radii (or a grain closer
        than ``(1 - overlap_tol) r`` to a support).  Default 0.1.
    search_radius : float, optional
        Length unit: only grains whose centres lie within this distance of the outlet centre (and
        inside the hopper) are considered.  Default ``D/2 + 5 d_max`` with d_max the largest
        diameter in the frame.  An arch is found whenever one lies entirely within it (the result
        is then the same as with no limit); a spanning chain that leaves it is reported as
        ``'no_arch'``.

    Examples
    --------
    Three unit disks bridging an outlet of width 1.5 on a flat floor (y up):

    >>> finder = ArchFinder(Outlet(center=(0.0, 0.0), width=1.5, y_up=True))
    >>> arch = finder.compute([-0.8, 0.0, 0.8], [0.5, 1.1, 0.5], [1.0, 1.0, 1.0])
    >>> arch.status, arch.particles.tolist()
    ('ok', [0, 1, 2])
    """

    def __init__(self, outlet: Outlet, *, definition: str = "contact", contact_tol: float = 0.05,
                 overlap_tol: float = 0.1, search_radius: float | None = None) -> None:
        if not isinstance(outlet, Outlet):
            raise ParameterError(f"parameter 'outlet' must be an Outlet, got {type(outlet).__name__}")
        if definition not in DEFINITIONS:
            raise ParameterError(f"parameter 'definition' must be one of {', '.join(DEFINITIONS)}, got {definition!r}")
        self.outlet = outlet
        self.definition = definition
        self.contact_tol = _check_tol("contact_tol", contact_tol, 0.5)
        self.overlap_tol = _check_tol("overlap_tol", overlap_tol, 1.0)
        self.search_radius = None if search_radius is None else real("search_radius", search_radius, positive=True)
        self._arch: Arch | None = None

    def __repr__(self) -> str:
        return (f"ArchFinder(outlet={self.outlet!r}, definition={self.definition!r}, "
                f"contact_tol={self.contact_tol}, overlap_tol={self.overlap_tol}, "
                f"search_radius={self.search_radius})")

    @property
    def arch(self) -> Arch:
        """The arch of the last :meth:`compute` call."""
        if self._arch is None:
            raise AttributeError("no arch computed yet: call compute() first")
        return self._arch

    def compute(self, x, y, diameter, particle=None) -> Arch:
        """Find the arch in one frame.

        Parameters
        ----------
        x, y : array_like of float
            Grain centres in the input coordinates (length unit).
        diameter : array_like of float
            Grain diameters (length unit, > 0).
        particle : array_like, optional
            Particle ids, reported in :attr:`Arch.particles`; default the row positions.

        Returns
        -------
        Arch
            Also kept as :attr:`arch`.
        """
        x = np.asarray(x, float).ravel()
        y = np.asarray(y, float).ravel()
        d = np.asarray(diameter, float).ravel()
        if not (x.size == y.size == d.size):
            raise ParameterError(f"x, y and diameter must have the same length, got {x.size}, {y.size}, {d.size}")
        ids = np.arange(x.size) if particle is None else np.asarray(particle).ravel()
        if ids.size != x.size:
            raise ParameterError(f"particle must have the same length as x, got {ids.size} and {x.size}")
        self._arch = _find(x, y, d, ids, self.outlet, self.definition, self.contact_tol, self.overlap_tol,
                           self.search_radius, local=True)
        return self._arch


def find_arch(x, y, diameter, outlet: Outlet, *, particle=None, definition: str = "contact",
              contact_tol: float = 0.05, overlap_tol: float = 0.1, search_radius: float | None = None) -> Arch:
    """Find the arch over ``outlet`` in one frame (functional form of :class:`ArchFinder`).

    Parameters are those of :class:`ArchFinder` and :meth:`ArchFinder.compute`.

    Examples
    --------
    >>> arch = find_arch([-0.8, 0.0, 0.8], [0.5, 1.1, 0.5], [1.0, 1.0, 1.0],
    ...                  Outlet(center=(0.0, 0.0), width=1.5, y_up=True))
    >>> arch.n_grains, arch.supports
    (3, ('floor', 'floor'))
    """
    finder = ArchFinder(outlet, definition=definition, contact_tol=contact_tol, overlap_tol=overlap_tol,
                        search_radius=search_radius)
    return finder.compute(x, y, diameter, particle)


def find_arch_allpairs(x, y, diameter, outlet: Outlet, *, particle=None, definition: str = "contact",
                       contact_tol: float = 0.05, overlap_tol: float = 0.1) -> Arch:
    """Reference implementation: every pair of grains in the frame, no search radius, no tree.

    The plain O(N^2) version the benchmark and the tests compare :class:`ArchFinder` with; it
    finds the same arch whenever the fast one finds one within its search radius.
    """
    finder = ArchFinder(outlet, definition=definition, contact_tol=contact_tol, overlap_tol=overlap_tol)
    x = np.asarray(x, float).ravel()
    y = np.asarray(y, float).ravel()
    d = np.asarray(diameter, float).ravel()
    ids = np.arange(x.size) if particle is None else np.asarray(particle).ravel()
    return _find(x, y, d, ids, finder.outlet, finder.definition, finder.contact_tol, finder.overlap_tol,
                 None, local=False)


# -------------------------------------------------------------------------------------------
# the work
# -------------------------------------------------------------------------------------------
def _fail(status: str, detail: str, outlet: Outlet, definition: str) -> Arch:
    return Arch(status=status, detail=detail, outlet_width=outlet.width, definition=definition)


def _find(x, y, d, ids, outlet: Outlet, definition: str, ctol: float, otol: float,
          search_radius, *, local: bool) -> Arch:
    n_all = x.size
    if n_all == 0:
        return _fail("no_grains", "the frame has no grains", outlet, definition)
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(d)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        return _fail("nan_position", f"particle {ids[k]} has a NaN or infinite position or diameter",
                     outlet, definition)
    reject_rows(d <= 0, lambda k: f"particle {ids[k]}: diameter must be > 0, got {float(d[k])!r}", ParameterError)
    r_all = 0.5 * d
    r_max = float(r_all.max())
    u_all, v_all = outlet.to_outlet_frame(x, y)
    h = outlet.half_width
    # the field of grains must cover the outlet
    if u_all.min() - r_max > -h or u_all.max() + r_max < h:
        return _fail("outlet_outside_field",
                     f"the grains span u in [{u_all.min():.4g}, {u_all.max():.4g}] about the outlet centre, "
                     f"which does not cover the outlet [-{h:.4g}, {h:.4g}]", outlet, definition)
    sel = outlet.inside(u_all, v_all)
    if local:
        radius = search_radius if search_radius is not None else h + 10.0 * r_max
        sel &= u_all * u_all + v_all * v_all <= radius * radius
    idx = np.flatnonzero(sel)
    if idx.size == 0:
        return _fail("no_grains", "no grain inside the hopper near the outlet", outlet, definition)
    u = u_all[idx]
    v = v_all[idx]
    r = r_all[idx]
    n = idx.size

    # contacts
    if local:
        pairs = cKDTree(np.column_stack([u, v])).query_pairs((1.0 + ctol) * 2.0 * r_max,
                                                             output_type="ndarray")
        i, j = (pairs[:, 0], pairs[:, 1]) if pairs.size else (np.zeros(0, np.int64), np.zeros(0, np.int64))
        dist = np.hypot(u[i] - u[j], v[i] - v[j])
    else:
        du = u[:, None] - u[None, :]
        dv = v[:, None] - v[None, :]
        dd = np.hypot(du, dv)
        i, j = np.triu_indices(n, 1)
        dist = dd[i, j]
    rsum = r[i] + r[j]
    bad = dist < (1.0 - otol) * rsum
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        return _fail("overlap", f"particles {ids[idx[i[k]]]} and {ids[idx[j[k]]]} overlap by "
                     f"{100 * (1 - dist[k] / rsum[k]):.3g}% of the sum of their radii "
                     f"(more than overlap_tol={otol})", outlet, definition)
    touch = dist <= (1.0 + ctol) * rsum
    i = i[touch]
    j = j[touch]

    # supports
    sup = {}
    for side in (-1, 1):
        sd, fu, fv, t = outlet.support_distance(u, v, side)
        bad = sd < (1.0 - otol) * r
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            name = "left" if side < 0 else "right"
            return _fail("overlap", f"particle {ids[idx[k]]} penetrates the {name} support by "
                         f"{100 * (1 - sd[k] / r[k]):.3g}% of its radius (more than overlap_tol={otol})",
                         outlet, definition)
        on = sd <= (1.0 + ctol) * r
        sup[side] = (on, fu, fv, t)

    left_on, right_on = sup[-1][0], sup[1][0]
    if not left_on.any() or not right_on.any():
        which = "left" if not left_on.any() else "right"
        return _fail("no_arch", f"no grain rests on the {which} support near the outlet", outlet, definition)
    radius = radius if local else float("inf")

    nbrs: list[list[int]] = [[] for _ in range(n)]
    for a, b in zip(i.tolist(), j.tolist()):
        nbrs[a].append(b)
        nbrs[b].append(a)

    if definition == "contact":
        chain, status, detail = _contact_chain(u, v, nbrs, sup)
    else:
        chain, status, detail = _mutual_stability_chain(u, v, r, nbrs, sup)
    if status != "ok":
        if status == "no_arch" and local:
            detail += f" within {radius:.4g} of the outlet centre (search_radius)"
        return _fail(status, detail, outlet, definition)

    chain = np.asarray(chain, np.int64)
    kinds = []
    wall = "floor" if outlet.wall_angle == 0 else "wall"
    for end, side in ((chain[0], -1), (chain[-1], 1)):
        kinds.append("corner" if sup[side][3][end] <= 0 else wall)
    rows = idx[chain]
    return Arch(status="ok", index=rows, particles=ids[rows], u=u[chain], v=v[chain], diameter=d[rows],
                supports=(kinds[0], kinds[1]), outlet_width=outlet.width, definition=definition)


def _components(n: int, nbrs) -> np.ndarray:
    comp = [-1] * n
    c = 0
    for s in range(n):
        if comp[s] >= 0:
            continue
        stack = [s]
        comp[s] = c
        while stack:
            a = stack.pop()
            for b in nbrs[a]:
                if comp[b] < 0:
                    comp[b] = c
                    stack.append(b)
        c += 1
    return np.array(comp, np.int64)


def _closer(uu, vv, cur, b, c) -> bool:
    """Is grain b nearer to grain cur than grain c is (c on b's tie)?"""
    return (uu[b] - uu[cur]) ** 2 + (vv[b] - vv[cur]) ** 2 < (uu[c] - uu[cur]) ** 2 + (vv[c] - vv[cur]) ** 2


def _contact_chain(u, v, nbrs, sup):
    n = u.size
    left_on, lfu, lfv, lt = sup[-1]
    right_on = sup[1][0]
    comp = _components(n, nbrs)
    n_comp = int(comp.max()) + 1
    has_left = np.zeros(n_comp, bool)
    has_right = np.zeros(n_comp, bool)
    has_left[comp[left_on]] = True
    has_right[comp[right_on]] = True
    spanning = has_left & has_right
    if not spanning.any():
        return None, "no_arch", "no chain of touching grains connects the two supports"
    cand = np.flatnonzero(left_on & spanning[comp])
    # innermost left-support grain: smallest position along the support (<= 0: on the corner),
    # ties broken by the lower centre
    order = np.lexsort((v[cand], lt[cand]))
    start = int(cand[order[0]])
    is_left = left_on.tolist()
    is_right = right_on.tolist()
    if is_right[start]:
        return [start], "ok", ""
    uu = u.tolist()
    vv = v.tolist()
    # the direction back to the support the start grain rests on
    back = math.atan2(lfv[start] - vv[start], lfu[start] - uu[start])
    path = [start]
    pos = {start: 0}
    prev = -1
    cur = start
    max_steps = 12 * n + 8  # a face walk crosses each directed contact once; planar: <= 6n of them
    for _ in range(max_steps):
        best = -1
        best_delta = 10.0
        for b in nbrs[cur]:
            delta = (math.atan2(vv[b] - vv[cur], uu[b] - uu[cur]) - back) % _TWO_PI
            if b == prev or delta < 1e-12:
                delta = _TWO_PI if b == prev else delta + _TWO_PI
            if delta < best_delta - 1e-12 or (delta <= best_delta + 1e-12 and best >= 0 and
                                               _closer(uu, vv, cur, b, best)):
                # equal directions (grains in line, possible only with large overlaps): the nearer
                best_delta = delta
                best = b
        if best < 0:  # an isolated start grain cannot be in a spanning component
            break
        prev, cur = cur, best
        back = math.atan2(vv[prev] - vv[cur], uu[prev] - uu[cur])
        if is_left[cur]:
            if is_right[cur]:
                return [cur], "ok", ""
            path = [cur]
            pos = {cur: 0}
            continue
        if cur in pos:  # came back round a dangling branch: cut the loop
            k = pos[cur]
            for g in path[k + 1:]:
                del pos[g]
            del path[k + 1:]
        else:
            pos[cur] = len(path)
            path.append(cur)
        if is_right[cur]:
            return path, "ok", ""
    return None, "traversal_failed", ("could not trace the lowest chain (the contact network is not planar; "
                                      "reduce contact_tol)")


def _mutual_stability_chain(u, v, r, nbrs, sup):
    n = u.size
    LEFT, RIGHT = -1, -2  # support ids
    left_on, lfu, lfv, _ = sup[-1]
    right_on, rfu, rfv, _ = sup[1]
    uu, vv, rr = u.tolist(), v.tolist(), r.tolist()
    # every contact of every grain, once: (id, side, downwardness, contact point u, v, straight below)
    contacts = []
    for a in range(n):
        ua, va = uu[a], vv[a]
        cont = []
        for b in nbrs[a]:
            w = rr[a] / (rr[a] + rr[b])
            cu, cv = ua + w * (uu[b] - ua), va + w * (vv[b] - va)
            du, dv = cu - ua, cv - va
            if du != 0.0:
                cont.append((b, -1 if du < 0 else 1, dv / math.hypot(du, dv), cu, cv, False))
        for on, fu, fv, cid, side in ((left_on, lfu, lfv, LEFT, -1), (right_on, rfu, rfv, RIGHT, 1)):
            if on[a]:
                cu, cv = float(fu[a]), float(fv[a])
                du, dv = cu - ua, cv - va
                # a support acts on its own side; a grain standing on a flat one needs nothing else
                below = abs(du) <= 1e-9 * rr[a] and dv < 0
                cont.append((cid, side, dv / math.hypot(du, dv), cu, cv, below))
        contacts.append(cont)
    s_left = np.full(n, -3, np.int64)
    s_right = np.full(n, -3, np.int64)
    alive = [True] * n

    def supports(a):
        best = {-1: None, 1: None}
        for cid, side, down, cu, cv, _ in contacts[a]:
            if cid >= 0 and not alive[cid]:
                continue
            if (best[side] is None or down < best[side][0] - 1e-12
                    or (down <= best[side][0] + 1e-12 and cid < best[side][1])):  # ties: a fixed order
                best[side] = (down, cid, cu, cv)
        for side in (-1, 1):
            if best[side] is None:
                for cid, _, down, cu, cv, below in contacts[a]:
                    if below:
                        best[side] = (down, cid, cu, cv)
        if best[-1] is None or best[1] is None:
            return None
        _, lid, lu, lv = best[-1]
        _, rid, ru, rv = best[1]
        ua, va = uu[a], vv[a]
        # normal forces alone hold the grain: its centre lies above the line through the contacts
        if (ua - lu) * (va - rv) - (va - lv) * (ua - ru) <= 0:
            return None
        return lid, rid

    # a grain that normal forces cannot hold is removed and bears no load; its neighbours are
    # looked at again, until no grain is removed
    queue = list(range(n - 1, -1, -1))
    while queue:
        a = queue.pop()
        if not alive[a]:
            continue
        res = supports(a)
        if res is None:
            alive[a] = False
            s_left[a] = s_right[a] = -3
            queue.extend(b for b in nbrs[a] if alive[b])
        else:
            s_left[a], s_right[a] = res
    cands = []
    for a in np.flatnonzero(s_left == LEFT):
        chain = [int(a)]
        cur = int(a)
        seen = {cur}
        while True:
            nxt = int(s_right[cur])
            if nxt == RIGHT:
                cands.append(chain)
                break
            if nxt < 0 or nxt in seen or s_left[nxt] != cur:
                break
            chain.append(nxt)
            seen.add(nxt)
            cur = nxt
    if not cands:
        return None, "no_arch", "no chain of mutually stable grains connects the two supports"

    def area(ch):
        uc = np.concatenate([[lfu[ch[0]]], u[ch], [rfu[ch[-1]]]])
        vc = np.concatenate([[lfv[ch[0]]], v[ch], [rfv[ch[-1]]]])
        return 0.5 * float(np.sum((uc[1:] - uc[:-1]) * (vc[1:] + vc[:-1])))

    best = min(cands, key=area)
    return best, "ok", ""
