"""The coupled Fokker-Planck operator of the Langevin model and its quasi-stationary state (paper Eq. 5).

For the hidden mode y = 0, 1 the densities P_y(x, t) obey (Ito)::

    dP_y/dt = -d(f P_y)/dx + d^2(g_y P_y)/dx^2 + R(y -> 1 - y),   g_y = g + eps y,
    R = gamma_{1-y} P_{1-y} - gamma_y P_y   (only for x > 0),

and x = y = 0 is absorbing (the clog).  The operator is discretised by finite volumes on a
non-uniform vertex-centred grid refined near x = 0, with Scharfetter-Gummel (exponentially fitted)
fluxes.  The discrete operator is the generator of a continuous-time Markov chain on the grid
nodes: every off-diagonal rate is >= 0 and every column sums to zero except the columns of the
nodes beside the clog, whose deficit is exactly the discrete probability flux into x = y = 0.
The same matrix therefore serves the forward (quasi-stationary state, this module) and the
backward (first-passage, :mod:`hopperflow.model.first_passage`) equations.  Derivations:
``docs/fokker_planck.md``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy import special

from .._validate import count, real
from ..errors import ConvergenceError, ParameterError
from .params import LangevinParams

__all__ = ["FPGrid", "FPOperator", "QSDResult", "OccupationResult", "make_grid", "assemble", "quasi_stationary",
           "occupation_density"]

# The densities are neglected where their log-decay from the bulk exceeds this.
_TAIL_LOG = 36.0


@dataclass(frozen=True)
class FPGrid:
    """A non-uniform grid of nodes (m_L/s) containing 0 and the special points exactly.

    Attributes
    ----------
    x : ndarray
        Nodes, strictly increasing, m_L/s.
    w : ndarray
        Control-volume widths, m_L/s (half cells at both ends).
    i0 : int
        Index of the node x = 0.
    """

    x: np.ndarray
    w: np.ndarray
    i0: int

    def index(self, value: float) -> int:
        """Index of the node nearest to ``value`` (m_L/s)."""
        return int(np.argmin(np.abs(self.x - value)))


@dataclass(frozen=True)
class FPOperator:
    """The discrete Fokker-Planck operator acting on node masses m = P w.

    ``A`` (sparse CSC) gives dm/dt = A m; ``A[i, j] >= 0`` for i != j is the rate of the jump
    j -> i.  ``states`` lists (node index, y) for each unknown, ``exit_rate`` the rate of each
    unknown into the clog (nonzero only beside x = 0).
    """

    grid: FPGrid
    A: sp.csc_matrix
    node: np.ndarray
    y: np.ndarray
    exit_rate: np.ndarray

    @property
    def x(self) -> np.ndarray:
        """Flow rate of each unknown, m_L/s."""
        return self.grid.x[self.node]

    @property
    def size(self) -> int:
        return self.A.shape[0]

    def state(self, node: int, y: int) -> int:
        """Unknown index of (node, y); raises KeyError if that state is not part of the model."""
        hit = np.flatnonzero((self.node == node) & (self.y == y))
        if hit.size != 1:
            raise KeyError((node, y))
        return int(hit[0])


def _bernoulli(z: np.ndarray) -> np.ndarray:
    """B(z) = z / (exp(z) - 1), stable for all z (B(0) = 1)."""
    with np.errstate(over="ignore"):
        return 1.0 / special.exprel(z)


def _tail_negative(params: LangevinParams) -> float:
    """Most negative node: where exp(-int_x^0 f/eps) has decayed below exp(-_TAIL_LOG)."""
    if params.eps == 0:
        return 0.0
    x0 = params.x0
    s = -np.geomspace(1e-6 * x0, 50.0 * x0, 4000)[::-1]  # from -50 x0 to ~0
    fs = params.f(s)
    # F(x) = int_x^0 f(s)/eps ds, f > 0 for x < 0 (drift back towards 0)
    seg = 0.5 * (fs[1:] + fs[:-1]) * np.diff(s) / params.eps
    F = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    ok = np.flatnonzero(F >= _TAIL_LOG)
    if ok.size == 0:
        raise ParameterError(
            "no quasi-stationary state on a bounded domain: with these parameters the flow rate in the "
            "hidden mode y = 1 is not confined at negative x (parameters 'eps', 'psi')"
        )
    return float(s[ok[-1]])


def _tail_positive(params: LangevinParams) -> float:
    """Largest node: where the density has decayed by exp(-_TAIL_LOG) beyond x0 (noise g + eps)."""
    x0 = params.x0
    s = np.linspace(x0, 60.0 * x0, 20000)
    fs = params.f(s) / (params.g(s) + params.eps)
    F = np.concatenate([[0.0], np.cumsum(0.5 * (fs[1:] + fs[:-1]) * np.diff(s))])
    ok = np.flatnonzero(F <= -_TAIL_LOG)
    if ok.size == 0:
        raise ParameterError(
            "no quasi-stationary state on a bounded domain: the drift does not confine large flow rates "
            "(parameter 'psi')"
        )
    return float(max(s[ok[0]], 1.5 * x0))


def make_grid(params: LangevinParams, n: int = 2000, *, points=(), x_min: float | None = None,
              x_max: float | None = None, refine: float | None = None) -> FPGrid:
    """A grid for the Fokker-Planck problem, refined near x = 0 (x = c sinh(xi), xi uniform).

    Parameters
    ----------
    params : LangevinParams
        The model.
    n : int
        Number of nodes (>= 50).
    points : sequence of float
        Flow rates (m_L/s) that must be nodes (thresholds, the start x0); each replaces its nearest node.
    x_min, x_max : float, optional
        Domain ends, m_L/s; default where the densities have decayed by e^-36.
    refine : float, optional
        Refinement scale c near x = 0, m_L/s; default min(0.02 x0, |x_min| / 4).

    Examples
    --------
    >>> p = LangevinParams(x0=90.0, tau0=0.03, delta=2e4, eps=5.0, r0=2.0, r1=3.0)
    >>> g = make_grid(p, 400, points=[9.0])
    >>> float(g.x[g.i0]), bool(np.isclose(g.x[g.index(9.0)], 9.0))
    (0.0, True)
    """
    n = count("n", n, minimum=50)
    lo = _tail_negative(params) if x_min is None else real("x_min", x_min)
    hi = _tail_positive(params) if x_max is None else real("x_max", x_max, positive=True)
    if lo > 0:
        raise ParameterError(f"parameter 'x_min' must be <= 0, got {lo!r}")
    c = min(0.02 * params.x0, abs(lo) / 4.0) if refine is None else real("refine", refine, positive=True)
    if c <= 0:
        c = 0.02 * params.x0
    xi_lo, xi_hi = math.asinh(lo / c), math.asinh(hi / c)
    span = xi_hi - xi_lo
    n_neg = int(round((n - 1) * (-xi_lo) / span))
    n_pos = n - 1 - n_neg
    if n_pos < 10:
        raise ParameterError("parameter 'n': too few nodes at positive flow rates")
    xi = np.concatenate([np.linspace(xi_lo, 0.0, n_neg + 1)[:-1] if n_neg > 0 else np.empty(0),
                         np.linspace(0.0, xi_hi, n_pos + 1)])
    x = c * np.sinh(xi)
    i0 = n_neg
    x[i0] = 0.0
    for value in points:
        value = float(value)
        if not (x[0] <= value <= x[-1]):
            raise ParameterError(f"point {value!r} m_L/s lies outside the grid [{x[0]:.4g}, {x[-1]:.4g}]")
        k = int(np.argmin(np.abs(x - value)))
        if k == i0 and value != 0.0:
            k = i0 + 1 if value > 0 else i0 - 1
        x[k] = value
    if np.any(np.diff(x) <= 0):
        raise ParameterError("grid points collide: increase 'n' or separate the thresholds")
    w = np.empty_like(x)
    w[1:-1] = 0.5 * (x[2:] - x[:-2])
    w[0] = 0.5 * (x[1] - x[0])
    w[-1] = 0.5 * (x[-1] - x[-2])
    return FPGrid(x=x, w=w, i0=i0)


def assemble(params: LangevinParams, grid: FPGrid) -> FPOperator:
    """Assemble the conservative discrete operator on ``grid`` (see module docstring).

    Unknowns are ordered by node, y fastest (bandwidth 2), which keeps sparse LU fill-in minimal.
    The y = 0 mode lives on x > 0 only (x = 0, y = 0 is the clog; x < 0, y = 0 cannot be
    reached because neither noise nor switching acts there); y = 1 lives on the whole grid when
    eps > 0, and on x > 0 with an absorbing x = 0 when eps = 0.

    Examples
    --------
    >>> p = LangevinParams(x0=90.0, tau0=0.03, delta=2e4, eps=5.0, r0=2.0, r1=3.0)
    >>> op = assemble(p, make_grid(p, 300))
    >>> colsum = np.asarray(op.A.sum(axis=0)).ravel()
    >>> bool(np.allclose(colsum, -op.exit_rate, atol=1e-9 * abs(op.A.diagonal()).max()))
    True
    """
    x, w, i0 = grid.x, grid.w, grid.i0
    nx = x.size
    lo = {0: i0 + 1, 1: (0 if params.eps > 0 else i0 + 1)}
    # state index of (node, y), -1 if absent; node-major order, y fastest
    present = np.zeros((nx, 2), bool)
    present[lo[0]:, 0] = True
    present[lo[1]:, 1] = True
    sid = -np.ones((nx, 2), np.int64)
    sid[present] = np.arange(int(present.sum()))
    rows, cols, vals = [], [], []
    exit_rate = np.zeros(int(present.sum()))
    for y in (0, 1):
        nodes = np.arange(lo[y], nx)
        gy = params.g(x) + params.eps * y
        # faces between consecutive nodes
        i, j = nodes[:-1], nodes[1:]
        h = x[j] - x[i]
        xm = 0.5 * (x[i] + x[j])
        gm = params.g(xm) + params.eps * y
        a = params.f(xm) / gm
        right = _bernoulli(-a * h) * gy[i] / (h * w[i])  # rate i -> j
        left = _bernoulli(a * h) * gy[j] / (h * w[j])    # rate j -> i
        rows += [sid[j, y], sid[i, y]]
        cols += [sid[i, y], sid[j, y]]
        vals += [right, left]
        # outflow from the diagonal
        out = np.zeros(nx)
        np.add.at(out, i, right)
        np.add.at(out, j, left)
        if lo[y] > i0 or (y == 1 and params.eps == 0):
            # face between the absorbing node x = 0 (g_y = 0 there, so g_y P = 0) and the first node
            k = lo[y]
            hk = x[k] - x[i0]
            xmk = 0.5 * (x[k] + x[i0])
            ak = params.f(xmk) / (params.g(xmk) + params.eps * y)
            kap = float(_bernoulli(ak * hk) * gy[k] / (hk * w[k]))
            out[k] += kap
            exit_rate[sid[k, y]] += kap
        rows.append(sid[nodes, y])
        cols.append(sid[nodes, y])
        vals.append(-out[nodes])
    # switching, x > 0 only
    pos = np.arange(i0 + 1, nx)
    g0 = params.gamma0(x[pos])
    g1 = params.gamma1(x[pos])
    s0, s1 = sid[pos, 0], sid[pos, 1]
    rows += [s1, s0, s0, s1]
    cols += [s0, s1, s0, s1]
    vals += [g0, g1, -g0, -g1]
    A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(exit_rate.size,) * 2)
    A.sum_duplicates()
    node_of, y_of = np.nonzero(present)
    return FPOperator(grid=grid, A=A, node=node_of.astype(np.int64), y=y_of.astype(np.int64),
                      exit_rate=exit_rate)


class _Density:
    """Densities P_0, P_1 on the grid nodes with exact piecewise-linear bin integrals (shared methods)."""

    @property
    def density(self) -> np.ndarray:
        """P(x) = P_0 + P_1, the predicted flow-rate distribution, 1/(m_L/s)."""
        return self.p0 + self.p1

    @property
    def fraction_y1(self) -> float:
        """Probability of y = 1."""
        return float(self.p1 @ self.weights)

    def mean(self) -> float:
        """Mean flow rate, m_L/s."""
        return float((self.density * self.x) @ self.weights)

    def histogram(self, edges) -> np.ndarray:
        """Probability of each bin ``[edges[k], edges[k+1])`` (m_L/s), by integrating the
        piecewise-linear density exactly (normalised over the grid)."""
        edges = np.asarray(edges, float)
        if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
            raise ParameterError("argument 'edges' must be a strictly increasing 1-d array of >= 2 values")
        x, d = self.x, self.density
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (d[1:] + d[:-1]) * np.diff(x))])

        def cdf(e):
            e = np.clip(e, x[0], x[-1])
            k = np.clip(np.searchsorted(x, e, side="right") - 1, 0, x.size - 2)
            t = e - x[k]
            hk = x[k + 1] - x[k]
            slope = (d[k + 1] - d[k]) / hk
            return cum[k] + d[k] * t + 0.5 * slope * t * t

        return np.maximum(np.diff(cdf(edges)), 0.0) / cum[-1]


@dataclass(frozen=True)
class QSDResult(_Density):
    """The slowest-decaying mode of the Fokker-Planck operator.

    Attributes
    ----------
    eigenvalue : float
        lambda_1 < 0, 1/s; the survival probability decays as exp(lambda_1 t) at long times.
    x : ndarray
        Grid nodes, m_L/s.
    p0, p1 : ndarray
        Densities of the mode in y = 0 and y = 1 on the nodes, 1/(m_L/s); p0 is 0 for x <= 0.
        Normalised: the integral of p0 + p1 over x is 1.
    weights : ndarray
        Control-volume widths (m_L/s), so that ``(p0 + p1) @ weights == 1``.
    gap : float
        Re(lambda_2) / lambda_1 (> 1), the separation from the next mode (nan unless asked for).
    """

    eigenvalue: float
    x: np.ndarray
    p0: np.ndarray
    p1: np.ndarray
    weights: np.ndarray
    gap: float = math.nan

    @property
    def decay_time(self) -> float:
        """``1/|lambda_1|``, s."""
        return -1.0 / self.eigenvalue


@dataclass(frozen=True)
class OccupationResult(_Density):
    """Time-averaged flow-rate distribution of trajectories from the start until absorption.

    ``p0 + p1`` is the expected time spent per unit flow rate before the clog, divided by the
    mean absorption time ``mean_time`` (s): the histogram of all sampled frames of an ensemble of
    flows run until they clog (the final clog's own frames excluded only in the limit of an
    instantaneous clog).
    """

    mean_time: float
    x: np.ndarray
    p0: np.ndarray
    p1: np.ndarray
    weights: np.ndarray


def _check_reachable(params: LangevinParams) -> None:
    if params.r1 == 0 and params.r10 == 0 and params.eps > 0:
        raise ParameterError(
            "no quasi-stationary state: with r1 = r10 = 0 the hidden mode y = 1 never returns to y = 0, "
            "so a flow in y = 1 never clogs (parameters 'r1', 'r10')"
        )


def _factor(M: sp.csc_matrix, what: str):
    try:
        lu = spla.splu(M, permc_spec="NATURAL", options={"SymmetricMode": False})
    except RuntimeError as exc:
        raise ConvergenceError(f"{what}: sparse LU failed ({exc}); the operator is singular, so no state is "
                               "absorbed (no quasi-stationary state)") from None
    return lu


def _inverse_iteration(lu, start: np.ndarray, tol: float, maxiter: int = 200):
    """Inverse iteration about 0 for the Perron mode (positive vector); None if it converges slowly."""
    v = start / start.sum()
    mu_old = 0.0
    for _ in range(maxiter):
        u = lu.solve(v)
        su = u.sum()
        if not np.isfinite(su) or su == 0:
            return None, None
        mu = su / v.sum()
        u = u / su
        if abs(mu - mu_old) <= tol * abs(mu) and np.max(np.abs(u - v)) <= 10 * tol * np.max(np.abs(u)):
            return 1.0 / mu + 0j, u
        v, mu_old = u, mu
    return None, None


def quasi_stationary(params: LangevinParams, *, n: int = 2000, grid: FPGrid | None = None,
                     operator: FPOperator | None = None, method: str = "sparse", gap: bool = False,
                     tol: float = 1e-10) -> QSDResult:
    """The quasi-stationary flow-rate distribution and its decay rate (slowest mode of L_FP).

    Parameters
    ----------
    params : LangevinParams
        The model.
    n : int
        Number of grid nodes per mode (ignored if ``grid`` or ``operator`` is given).
    grid : FPGrid, optional
        A grid from :func:`make_grid`.
    operator : FPOperator, optional
        A pre-assembled operator (for repeated solves).
    method : {"sparse", "dense"}
        ``sparse``: shift-invert Arnoldi about 0 (ARPACK) with a sparse LU; ``dense``: all
        eigenvalues with LAPACK (for comparison; O(n^3)).
    gap : bool
        Also compute the second mode and report the spectral gap (sparse: k = 2).
    tol : float
        Relative tolerance of the eigen-solve.

    Returns
    -------
    QSDResult

    Raises
    ------
    ParameterError
        When no quasi-stationary state exists (nothing is ever absorbed, unconfined drift).
    ConvergenceError
        When the eigen-solve fails or returns a mode that is not a positive density with lambda < 0.

    Notes
    -----
    The discrete operator is a Metzler matrix (off-diagonals >= 0) with column sums <= 0, so its
    eigenvalue of largest real part is real, <= 0, with a non-negative eigenvector (Perron-Frobenius);
    every other eigenvalue has a larger modulus, so the eigenvalue nearest 0 found by shift-invert is it.

    Examples
    --------
    >>> p = LangevinParams(x0=90.0, tau0=0.03, delta=2e4, eps=5.0, r0=2.0, r1=3.0)
    >>> q = quasi_stationary(p, n=600)
    >>> bool(q.eigenvalue < 0), round(float(q.density @ q.weights), 12)
    (True, 1.0)
    """
    _check_reachable(params)
    if operator is None:
        operator = assemble(params, grid if grid is not None else make_grid(params, n))
    A = operator.A
    if method == "sparse":
        lu = _factor(A, "quasi-stationary eigen-solve")
        lam1 = v = None
        if not gap:
            lam1, v = _inverse_iteration(lu, operator.grid.w[operator.node], tol)
        lam2 = math.nan
        if lam1 is None:
            # slow convergence (small spectral gap) or a gap estimate asked for: Arnoldi on A^-1
            op = spla.LinearOperator(A.shape, matvec=lu.solve, dtype=float)
            k = 2 if gap else 1
            v0 = operator.grid.w[operator.node].copy()  # positive: the Perron vector has no sign change
            try:
                vals, vecs = spla.eigs(op, k=k, which="LM", v0=v0, tol=tol, ncv=min(A.shape[0] - 1, 20),
                                       maxiter=2000)
            except spla.ArpackNoConvergence as exc:
                raise ConvergenceError(f"quasi-stationary eigen-solve: ARPACK did not converge ({exc})") from None
            lam = 1.0 / vals  # eigenvalues of A from those of A^-1
            order = np.argsort(-lam.real)
            lam, vecs = lam[order], vecs[:, order]
            lam1, v = lam[0], vecs[:, 0]
            lam2 = lam[1] if gap else math.nan
    elif method == "dense":
        import scipy.linalg as sla

        M = A.toarray()
        vals = sla.eigvals(M)
        order = np.argsort(-vals.real)
        lam1, lam2 = vals[order[0]], vals[order[1]]
        # the eigenvector by two steps of dense inverse iteration just beside lambda_1
        shift = lam1.real * (1.0 + 1e-10) - 1e-300
        lu_piv = sla.lu_factor(M - shift * np.eye(M.shape[0]))
        v = sla.lu_solve(lu_piv, operator.grid.w[operator.node])
        v = sla.lu_solve(lu_piv, v / np.abs(v).max())
    else:
        raise ParameterError(f"parameter 'method' must be 'sparse' or 'dense', got {method!r}")
    scale = float(np.max(np.abs(A.diagonal())))
    if not np.isfinite(lam1) or abs(lam1.imag) > 1e-8 * max(abs(lam1.real), 1e-300) + 1e-12 * scale:
        raise ConvergenceError(f"quasi-stationary eigen-solve: the slowest mode is not real (lambda = {lam1})")
    if not lam1.real < 0 or abs(lam1.real) < 1e-13 * scale:
        raise ParameterError(
            f"no quasi-stationary state: the slowest mode does not decay (lambda_1 = {lam1.real:.3g} 1/s); "
            "probability is not absorbed at the clog"
        )
    v = v.real
    v = v / v[np.argmax(np.abs(v))]
    if v.min() < -1e-7:
        raise ConvergenceError("quasi-stationary eigen-solve: the slowest mode changes sign (not a density); "
                               "refine the grid")
    v = np.clip(v, 0.0, None)
    v /= v.sum()
    g = operator.grid
    p0 = np.zeros(g.x.size)
    p1 = np.zeros(g.x.size)
    m0 = operator.y == 0
    p0[operator.node[m0]] = v[m0] / g.w[operator.node[m0]]
    p1[operator.node[~m0]] = v[~m0] / g.w[operator.node[~m0]]
    gap_ratio = float(lam2.real / lam1.real) if np.isfinite(lam2) else math.nan
    return QSDResult(eigenvalue=float(lam1.real), x=g.x.copy(), p0=p0, p1=p1, weights=g.w.copy(), gap=gap_ratio)


def occupation_density(params: LangevinParams, *, n: int = 2000, y1_fraction=None,
                       operator: FPOperator | None = None) -> OccupationResult:
    """The time-averaged flow-rate distribution of trajectories started in steady flow (x = x0).

    Solves A m = -m_start (the Green's function of the absorbed process): m is the expected time
    spent in each cell before the clog.  The initial hidden mode is y = 1 with probability
    ``y1_fraction`` (default r0/(r0 + r1 + r10), the flow-state balance at x0).

    Examples
    --------
    >>> p = LangevinParams(x0=90.0, tau0=0.03, delta=2e4, eps=50.0, r0=2.0, r1=3.0)
    >>> occ = occupation_density(p, n=600)
    >>> round(float(occ.density @ occ.weights), 12), occ.mean_time > 0
    (1.0, True)
    """
    _check_reachable(params)
    if operator is None:
        operator = assemble(params, make_grid(params, n, points=[params.x0]))
    q1 = (params.r0 / (params.r0 + params.r1 + params.r10) if params.r0 > 0 else 0.0) if y1_fraction is None \
        else real("y1_fraction", y1_fraction, nonnegative=True)
    k0 = operator.grid.index(params.x0)
    start = np.zeros(operator.size)
    start[operator.state(k0, 0)] = 1.0 - q1
    start[operator.state(k0, 1)] = q1
    lu = _factor(operator.A, "occupation density")
    m = -lu.solve(start)
    if not np.all(np.isfinite(m)) or m.min() < -1e-9 * np.abs(m).max():
        raise ConvergenceError("occupation density: the linear solve returned an invalid occupation; refine the grid")
    m = np.clip(m, 0.0, None)
    total = float(m.sum())
    g = operator.grid
    p0 = np.zeros(g.x.size)
    p1 = np.zeros(g.x.size)
    m0 = operator.y == 0
    p0[operator.node[m0]] = m[m0] / g.w[operator.node[m0]] / total
    p1[operator.node[~m0]] = m[~m0] / g.w[operator.node[~m0]] / total
    return OccupationResult(mean_time=total, x=g.x.copy(), p0=p0, p1=p1, weights=g.w.copy())
