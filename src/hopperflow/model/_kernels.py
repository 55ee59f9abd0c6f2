"""Compiled kernels of the Langevin simulator (private).

Everything here is numba code working on plain arrays; the public wrapper is
:mod:`hopperflow.model.langevin`.  The pieces:

- an inline xoshiro256++ generator per trajectory, seeded by splitmix64 from two 64-bit keys
  (derived from ``numpy.random.SeedSequence(seed)``) and the trajectory's global index, so that a
  trajectory's random stream depends only on ``(seed, flow_id)``: never on the thread count,
  the chunking or the order of evaluation; normals by a 128-layer ziggurat;
- the step of the flow rate x (two schemes, see ``docs/langevin.md``):

  * ``SCHEME_CIR`` (default), by region.  Far from x = 0 (either y): the Lamperti variable
    z = sqrt(2 (x + eps y / b) / b), b = delta / x0, has additive noise; for Psi = 1 there (the
    constant and backstop families) the simplified weak order-2 Taylor step, else a stochastic
    Heun step (the same order), on the large step.  y = 0 near x = 0: f = x h(x) with h frozen at
    the step's start makes the step a zero-level CIR process whose transition is exact,
    x_new = c chi'^2_0(lam), a Poisson(lam/2) mixture of Gamma laws with an atom at 0 that is the
    clog (probability exp(-lam/2)).  y = 1 below x = 0 (pauses): whole Brownian steps with the
    passage to 0 sampled exactly (Brownian bridge), except where the drift below 0 is not weak
    (the backstop family) or eps = 0.  y = 1 above x = 0, and below it in those cases: the noise
    sqrt(2 (b x+ + eps)) has a kink at 0; the step keeps it KAPPA standard deviations away (Heun
    with additive noise for x < 0, Lamperti Heun for x > 0) down to a fine Euler-Maruyama step
    next to it;
  * ``SCHEME_EM``: plain Euler-Maruyama, dx = f dt + sqrt(2 max(g + eps y, 0) dt) N(0, 1),
    absorbed when y = 0 and x <= 0 (the reference scheme, compiled).

- the switching of y by its integrated hazard (trapezoid rule over each step) against an
  Exp(1) clock;
- the online segmentation of the sampled mass series into flows and pauses, shared with
  :func:`hopperflow.events.segment` (one implementation of the definitions; same arithmetic).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# --------------------------------------------------------------------------------------------
# random numbers
# --------------------------------------------------------------------------------------------
_U11 = np.uint64(11)
_U17 = np.uint64(17)
_U23 = np.uint64(23)
_U41 = np.uint64(41)
_U45 = np.uint64(45)
_U19 = np.uint64(19)
_U30 = np.uint64(30)
_U27 = np.uint64(27)
_U31 = np.uint64(31)
_U64 = np.uint64(64)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_TWO53 = 1.0 / 9007199254740992.0


@njit(cache=True)
def _mix64(z):
    z = (z ^ (z >> _U30)) * _MIX1
    z = (z ^ (z >> _U27)) * _MIX2
    return z ^ (z >> _U31)


@njit(cache=True)
def rng_seed(s, o, key0, key1, index):
    """Seed the xoshiro256++ state ``s[o:o + 4]`` (uint64) for trajectory ``index``.

    Every generator function takes the state array and the offset ``o`` of its four words, so
    that many generators live in one flat array (one per lane of the kernel) without views."""
    z = _mix64(key0 ^ _mix64(key1 + np.uint64(index) * _GOLDEN))
    for i in range(4):
        z = z + _GOLDEN
        s[o + i] = _mix64(z)
    if s[o] == 0 and s[o + 1] == 0 and s[o + 2] == 0 and s[o + 3] == 0:  # pragma: no cover (prob. 2^-256)
        s[o] = _GOLDEN


@njit(cache=True, inline="always")
def _next(s, o):
    s0 = s[o]
    s1 = s[o + 1]
    s2 = s[o + 2]
    s3 = s[o + 3]
    a = s0 + s3
    result = ((a << _U23) | (a >> _U41)) + s0
    t = s1 << _U17
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s[o] = s0
    s[o + 1] = s1
    s[o + 2] = s2
    s[o + 3] = (s3 << _U45) | (s3 >> _U19)
    return result


@njit(cache=True, inline="always")
def rng_uniform(s, o):
    """A uniform number in (0, 1] (53 random bits)."""
    return (float(_next(s, o) >> _U11) + 1.0) * _TWO53


def _ziggurat_tables():
    # Marsaglia & Tsang (2000), "The ziggurat method for generating random variables", 128 layers
    m1 = 2147483648.0
    dn = 3.442619855899
    tn = dn
    vn = 9.91256303526217e-3
    kn = np.zeros(128, np.int64)
    wn = np.zeros(128)
    fn = np.zeros(128)
    q = vn / math.exp(-0.5 * dn * dn)
    kn[0] = int((dn / q) * m1)
    kn[1] = 0
    wn[0] = q / m1
    wn[127] = dn / m1
    fn[0] = 1.0
    fn[127] = math.exp(-0.5 * dn * dn)
    for i in range(126, 0, -1):
        dn = math.sqrt(-2.0 * math.log(vn / dn + math.exp(-0.5 * dn * dn)))
        kn[i + 1] = int((dn / tn) * m1)
        tn = dn
        fn[i] = math.exp(-0.5 * dn * dn)
        wn[i] = dn / m1
    return kn, wn, fn


_ZKN, _ZWN, _ZFN = _ziggurat_tables()
_ZR = 3.442619855899
_U32 = np.uint64(32)
_U127 = np.uint64(127)


@njit(cache=True, inline="always")
def _int32_hi(r):
    # the upper 32 bits of a 64-bit draw as a signed integer
    v = np.int64(r >> _U32)
    return v - 4294967296 if v >= 2147483648 else v


@njit(cache=True, inline="always")
def rng_normal(s, o):
    """A standard normal number (128-layer ziggurat, Marsaglia & Tsang 2000): the layer from the
    low 7 bits and the abscissa from the high 32 bits of one 64-bit draw."""
    r = _next(s, o)
    iz = np.int64(r & _U127)
    hz = _int32_hi(r)
    if abs(hz) < _ZKN[iz]:
        return hz * _ZWN[iz]
    while True:
        if iz == 0:
            while True:
                xx = -math.log(rng_uniform(s, o)) / _ZR
                yy = -math.log(rng_uniform(s, o))
                if yy + yy >= xx * xx:
                    break
            return _ZR + xx if hz > 0 else -_ZR - xx
        xx = hz * _ZWN[iz]
        if _ZFN[iz] + rng_uniform(s, o) * (_ZFN[iz - 1] - _ZFN[iz]) < math.exp(-0.5 * xx * xx):
            return xx
        r = _next(s, o)
        iz = np.int64(r & _U127)
        hz = _int32_hi(r)
        if abs(hz) < _ZKN[iz]:
            return hz * _ZWN[iz]


@njit(cache=True)
def normals(s, n):
    """n standard normal numbers from the generator state ``s[0:4]`` (for tests)."""
    out = np.empty(n)
    for i in range(n):
        out[i] = rng_normal(s, 0)
    return out


@njit(cache=True)
def rng_exponential(s, o):
    return -math.log(rng_uniform(s, o))


@njit(cache=True)
def _poisson_small(s, o, mu):
    # inversion by sequential search; used for mu < LAM_SWITCH / 2 only
    u = rng_uniform(s, o)
    p = math.exp(-mu)
    cdf = p
    n = 0
    while u > cdf and n < 1000:
        n += 1
        p *= mu / n
        cdf += p
    return n


@njit(cache=True)
def _gamma_int(s, o, n):
    # Gamma(n, 1) for a small integer n: sum of n exponentials
    prod = 1.0
    acc = 0.0
    for _ in range(n):
        prod *= rng_uniform(s, o)
        if prod < 1e-280:
            acc -= math.log(prod)
            prod = 1.0
    return acc - math.log(prod)


# --------------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------------
# layout of the parameter vector P
# (P_CF = 1/(tau0 x0^2), P_INVX0 = 1/x0, P_R0U = r0/x0, P_R1U = r1/x0, P_TWOB = 2/b: precomputed
# so that the hot loop multiplies instead of dividing)
(P_X0, P_TAU0, P_DELTA, P_EPS, P_R0, P_R1, P_R10, P_PSI, P_A, P_B, P_E, P_CF, P_INVX0, P_R0U, P_R1U,
 P_TWOB) = range(16)
N_P = 16
# layout of the settings vector S
(S_FPS, S_NSUB, S_M, S_XB, S_WZERO, S_LMIN, S_LEND, S_KMAX, S_SCHEME, S_CAP, S_FCAP, S_STORE,
 S_TABLO, S_TABHI, S_MMIN, S_EVMODE, S_XSTOP, S_XRESTART, S_TMINP, S_TEND, S_FAR, S_PAUSE) = range(22)
N_S = 22
#: The step in pauses below the kink of the noise (y = 1, x < 0): refined towards the kink
#: (PAUSE_REFINED), or whole Brownian steps with the passage to x = 0 sampled exactly.
PAUSE_REFINED = 0
PAUSE_BROWNIAN = 1
#: The step far from x = 0 (in the Lamperti variable): stochastic Heun, or for Psi = 1 the
#: simplified weak order-2 Taylor scheme (the same order, a shorter dependency chain).
FAR_HEUN = 0
FAR_TAYLOR = 1
#: Event definitions: the segmentation of the sampled mass series (as an experiment), or the
#: threshold crossings of x of the first-passage theory (:mod:`hopperflow.model.first_passage`).
EV_FRAMES = 0
EV_THRESHOLDS = 1

SCHEME_CIR = 0
SCHEME_EM = 1
#: Above this noncentrality the exact noncentral chi-square step is replaced by a moment-matched
#: squared Gaussian (absorption probability exp(-LAM_SWITCH/2) < 3e-9 per step is neglected).
LAM_SWITCH = 40.0
#: The Lamperti (Heun) step is used where 2 (x + eps y / b) / (b dt) >= LAM_REGION, i.e. where the
#: Lamperti variable z is at least sqrt(LAM_REGION dt), four standard deviations of a step, from 0.
LAM_REGION = 16.0
#: In pauses the step keeps the kink of the noise at x = 0 this many standard deviations away.
KAPPA = 4.0


@njit(cache=True)
def _cir_step(x, shift, hs, k, b, s, o):
    """Frozen-coefficient CIR step of x' = x + shift: dx' = k (x'- shift) dt + sqrt(2 b x') dW.

    Returns the new x (for shift = 0: exact transition of dx = k x dt + sqrt(2 b x) dW)."""
    kh = k * hs
    if abs(kh) < 1e-12:
        c = 0.5 * b * hs
        ek = 1.0
    else:
        c = 0.5 * b * math.expm1(kh) / k
        ek = math.exp(kh)
    xs = x + shift
    lam = xs * ek / c
    if lam >= LAM_SWITCH:
        # (sig z + mu)^2 with mean lam and variance 4 lam, as chi'^2_0(lam)
        s2 = 2.0 / (1.0 + math.sqrt(1.0 - 2.0 / lam))
        mu = math.sqrt(lam - s2)
        z = math.sqrt(s2) * rng_normal(s, o) + mu
        return x * ek + c * (z * z - lam)
    n = _poisson_small(s, o, 0.5 * lam)
    if n == 0:
        return -shift
    return 2.0 * c * _gamma_int(s, o, n) - shift


# --------------------------------------------------------------------------------------------
# online segmentation (shared with hopperflow.events.segment)
# --------------------------------------------------------------------------------------------
# layout of the segmenter state vector (float64)
G_RING = 0  # 5 slots: the last five masses
G_J = 5  # frames received
G_INZERO = 6  # 1 inside a zero-flow run (including a tentative restart)
G_A = 7  # first frame of the current zero-flow run
G_MA = 8  # mass at frame G_A
G_FS = 9  # first frame of the current flow segment
G_MFS = 10  # mass at frame G_FS
G_NSEG = 11
G_OVER = 12  # 1 once the flow is over (a zero-flow run reached L_END frames)
G_CENS = 13
G_TENT = 14  # 1 while a restart is tentative (W >= w_zero again, but less than m_min passed)
G_R = 15  # first frame of the tentative restart
G_MR = 16  # mass at frame G_R
N_G = 17


@njit(cache=True)
def _emit(g, a, length, mass, o_start, o_len, o_mass):
    n = int(g[G_NSEG])
    if n < o_start.shape[0]:
        o_start[n] = a
        o_len[n] = length
        o_mass[n] = mass
    g[G_NSEG] = n + 1


@njit(cache=True)
def seg_push(g, m, fps, w_zero, l_min, l_end, m_min, o_start, o_len, o_mass):
    """Feed the mass ``m`` (m_L) of the next frame; returns True once the flow is over.

    Frame k is a zero-flow frame when W_k < w_zero, W_k being the slope of the least-squares
    parabola through the masses of frames k-2..k+2 (which equals the slope of the least-squares
    line: (2 (M[k+2] - M[k-2]) + M[k+1] - M[k-1]) fps / 10).  Frames 0 and 1 flow by definition.
    A zero-flow run is ended by a restart only once the restart has passed m_min (m_L); a
    restart that falls back to zero flow before that is part of the run.
    """
    j = int(g[G_J])
    g[G_RING + j % 5] = m
    g[G_J] = j + 1
    if j == 0:
        g[G_MFS] = m  # the first flow segment starts at frame 0
    if j < 4:
        return False
    k = j - 2
    w = (2.0 * (g[G_RING + j % 5] - g[G_RING + (j - 4) % 5])
         + (g[G_RING + (j - 1) % 5] - g[G_RING + (j - 3) % 5])) * fps / 10.0
    mk = g[G_RING + k % 5]
    if w < w_zero:
        if g[G_INZERO] == 0.0:
            g[G_INZERO] = 1.0
            g[G_A] = k
            g[G_MA] = mk
        g[G_TENT] = 0.0  # a tentative restart that fell back is part of the run
        a = int(g[G_A])
        if k - a + 1 >= l_end:
            fs = int(g[G_FS])
            _emit(g, fs, a - fs, g[G_MA] - g[G_MFS], o_start, o_len, o_mass)
            g[G_OVER] = 1.0
            return True
    elif g[G_INZERO] != 0.0:
        if g[G_TENT] == 0.0:
            g[G_TENT] = 1.0
            g[G_R] = k
            g[G_MR] = mk
        if mk - g[G_MR] >= m_min:
            # the restart is confirmed: it began at frame r
            a = int(g[G_A])
            r = int(g[G_R])
            if r - a >= l_min:
                fs = int(g[G_FS])
                _emit(g, fs, a - fs, g[G_MA] - g[G_MFS], o_start, o_len, o_mass)
                _emit(g, a, r - a, g[G_MR] - g[G_MA], o_start, o_len, o_mass)
                g[G_FS] = r
                g[G_MFS] = g[G_MR]
            g[G_INZERO] = 0.0
            g[G_TENT] = 0.0
    return False


@njit(cache=True)
def seg_finish(g, l_min, o_start, o_len, o_mass):
    """Close a record that ended before the flow was over: its last segment is censored.

    An unconfirmed restart at the end counts as part of the zero-flow run."""
    if g[G_OVER] != 0.0:
        return
    j_last = int(g[G_J]) - 1
    if j_last < 0:
        return
    e = j_last - 1 if j_last >= 4 else j_last
    me = g[G_RING + e % 5]
    fs = int(g[G_FS])
    a = int(g[G_A])
    if g[G_INZERO] != 0.0 and e - a >= l_min:
        _emit(g, fs, a - fs, g[G_MA] - g[G_MFS], o_start, o_len, o_mass)
        _emit(g, a, e - a, me - g[G_MA], o_start, o_len, o_mass)
    else:
        _emit(g, fs, e - fs, me - g[G_MFS], o_start, o_len, o_mass)
    g[G_CENS] = 1.0


@njit(cache=True)
def segment_many(mass, offsets, fps, w_zero, l_min, l_end, m_min, cap, o_nseg, o_start, o_len, o_mass,
                 o_cens, o_used):
    """Segment many concatenated mass series (flow i is mass[offsets[i]:offsets[i+1]])."""
    n = offsets.shape[0] - 1
    for i in prange(n):
        g = np.zeros(N_G)
        lo = offsets[i]
        hi = offsets[i + 1]
        used = hi - lo
        # row views taken once: slicing inside the per-frame loop cost 3.5x in throughput
        st_i = o_start[i]
        ln_i = o_len[i]
        ms_i = o_mass[i]
        for jj in range(lo, hi):
            if seg_push(g, mass[jj], fps, w_zero, l_min, l_end, m_min, st_i, ln_i, ms_i):
                used = jj - lo + 1
                break
        seg_finish(g, l_min, st_i, ln_i, ms_i)
        o_nseg[i] = int(g[G_NSEG])
        o_cens[i] = g[G_CENS] != 0.0
        o_used[i] = used


segment_many_parallel = njit(cache=True, parallel=True)(segment_many.py_func)


# --------------------------------------------------------------------------------------------
# trajectories
# --------------------------------------------------------------------------------------------
# The step loop reads every model constant from a local, never from P: numba gives LLVM no type
# aliasing information, so each store into the generator state could alias P and forced P to be
# re-read after every random draw (with the other per-step overheads, 2.7x slower than the bare
# Euler-Maruyama loop).  The Lamperti variable z and the switching rate at the current x are
# carried from step to step instead of being recomputed.

@njit(cache=True, inline="always")
def _psi(x, code, a, invx0, table, tlo, thi):
    if code == 0:
        return 1.0
    u = x * invx0
    if code == 1:
        return math.exp(a * (u - 1.0))
    if code == 2:
        d = u - 1.0
        return 1.0 + a * d * d
    n = table.shape[0]
    pos = (u - tlo) / (thi - tlo) * (n - 1)
    if pos <= 0.0:
        return table[0]
    if pos >= n - 1:
        return table[n - 1]
    i = int(pos)
    w = pos - i
    return table[i] * (1.0 - w) + table[i + 1] * w


@njit(cache=True, inline="always")
def _h(x, x0, cf, code, a, invx0, table, tlo, thi):
    # f(x) = x h(x)
    if code == 4:
        # backstop: Psi = 1 at x >= 0; below, the linear restoring term a |x| / tau0 = a cf x0^2 |x|
        # (written without Psi's pole at 0-)
        if x < 0.0:
            return -x * (x - x0) * cf - a * cf * x0 * x0
        return -x * (x - x0) * cf
    return -x * (x - x0) * _psi(x, code, a, invx0, table, tlo, thi) * cf


@njit(cache=True, inline="always")
def _mu_z(z, shift, b_half, invb, x0, cf, code, a, invx0, table, tlo, thi):
    # drift of z = sqrt(2 (x + shift) / b): mu = (f(x) - b/2) / (b z) = h(x) (z/2 - shift/(b z)) - 1/(2 z)
    # (one reciprocal, computed beside the polynomial rather than after it)
    r = 1.0 / z
    x = b_half * z * z - shift
    if code == 0:
        # Psi = 1: h = x (cf x0 - cf x), one multiply shorter on the step's dependency chain
        h = x * (cf * x0 - cf * x)
    else:
        h = _h(x, x0, cf, code, a, invx0, table, tlo, thi)
    return h * (0.5 * z - shift * invb * r) - 0.5 * r


@njit(cache=True, inline="always")
def _taylor_z(z, dw, hs, shift, b, b_half, invb, x0, cf):
    """One step of the simplified weak order-2 Taylor scheme for additive noise (Kloeden & Platen
    1992, Eq. 14.2.1), z' = z + mu h + dW + mu' dW h / 2 + (mu mu' + mu'' / 2) h^2 / 2, in the
    Lamperti variable z for Psi = 1.  mu, mu', mu'' all depend on z alone, so they are evaluated
    side by side: the step's dependency chain is about half the stochastic Heun step's (whose
    corrector must wait for the predictor), at the same weak order."""
    c2 = cf * x0
    x = b_half * z * z - shift
    h = x * (c2 - cf * x)
    hx = c2 - 2.0 * cf * x
    bz = b * z
    h1 = hx * bz  # dh/dz
    h2 = hx * b - 2.0 * cf * bz * bz  # d2h/dz2
    r = 1.0 / z
    ei = shift * invb
    q = 0.5 * z - ei * r  # x / (b z)
    q1 = 0.5 + ei * r * r
    q2 = -2.0 * ei * r * r * r
    mu = h * q - 0.5 * r
    mu1 = h1 * q + h * q1 + 0.5 * r * r
    mu2 = h2 * q + 2.0 * h1 * q1 + h * q2 - r * r * r
    return z + mu * hs + dw + 0.5 * mu1 * dw * hs + 0.5 * (mu * mu1 + 0.5 * mu2) * hs * hs


@njit(cache=True)
def _bridge_passage(d, nu, sig2, h, s, o):
    """Time of the first passage to 0 of a Brownian motion (variance sig2 per unit time) started at
    -d < 0 and bridged to an endpoint at distance nu h from 0 after time h, given that it passes.

    With the time change s = t h / (h - t) the bridge becomes a Brownian motion B with
    B(s) + (b/h) s = d at the passage (b the endpoint), i.e. the first passage of a Brownian
    motion with drift nu = |b|/h to the level d: inverse Gaussian IG(d/nu, d^2/sig2) (for b < 0
    conditioned on passing, which flips the drift), Levy d^2 / (sig2 Z^2) for b = 0; sampled by
    Michael, Schucany & Haas (1976), in a form without cancellation.  Returns t = S h / (h + S)."""
    lam = d * d / sig2
    z = rng_normal(s, o)
    if nu <= 0.0:
        sp = lam / (z * z) if z != 0.0 else math.inf
    else:
        mu = d / nu
        a = 0.5 * mu * z * z / lam
        xr = mu / (1.0 + a + math.sqrt(a * a + 2.0 * a))
        sp = xr if rng_uniform(s, o) * (mu + xr) <= mu else mu * mu / xr
    if math.isinf(sp):
        return h
    return sp * h / (h + sp)


@njit(cache=True, inline="always")
def _rate(x, y, r0u, r1u, r10):
    if x <= 0.0:
        return 0.0
    if y == 0:
        return r0u * x
    return r10 + r1u * x


@njit(cache=True, inline="always")
def _switch(x, xn, y, hz, left, hs, r0u, r1u, r10, s, o):
    """The hidden mode's switches within a step whose integrated hazard ``hz`` reaches the
    exponential clock (``left`` of it remains, ``left <= hz``): y switches at that point and the
    rest of the step runs in the other mode against a fresh clock, so several switches per step are
    possible when rate * dt is not small.  Returns the new (y, left, rate at xn)."""
    rem = 1.0
    while True:
        rem *= 1.0 - left / hz
        y = 1 - y
        left = rng_exponential(s, o)
        if rem <= 0.0:
            break
        hz = 0.5 * (_rate(x, y, r0u, r1u, r10) + _rate(xn, y, r0u, r1u, r10)) * hs * rem
        if hz < left:
            left -= hz
            break
    return y, left, _rate(xn, y, r0u, r1u, r10)


@njit(cache=True, inline="always")
def _heun_z(z, dw, hs, shift, b_half, invb, x0, cf, code, pa, invx0, table, tlo, thi):
    """Stochastic Heun step (weak order 2 for additive noise) of the Lamperti variable z; returns
    the new z, or -1 when the predictor or the corrector leaves z > 0 (the caller falls back)."""
    mu = _mu_z(z, shift, b_half, invb, x0, cf, code, pa, invx0, table, tlo, thi)
    zp = z + mu * hs + dw
    if zp <= 0.0:
        return -1.0
    zn = z + 0.5 * (mu + _mu_z(zp, shift, b_half, invb, x0, cf, code, pa, invx0, table, tlo, thi)) * hs + dw
    return zn if zn > 0.0 else -1.0


@njit(cache=True, inline="always")
def _heun_additive(x, dw, hs, x0, cf, code, pa, invx0, table, tlo, thi):
    """Stochastic Heun step of x where the noise is additive (y = 1, x < 0); ``dw`` is its noise."""
    f = x * _h(x, x0, cf, code, pa, invx0, table, tlo, thi)
    xp = x + f * hs + dw
    return x + 0.5 * (f + xp * _h(xp, x0, cf, code, pa, invx0, table, tlo, thi)) * hs + dw


@njit(cache=True, inline="always")
def _em_x(x, y, hs, sq2h, zn, b, eps, x0, cf, code, pa, invx0, table, tlo, thi):
    """Euler-Maruyama step of x with the standard normal ``zn`` (sq2h = sqrt(2 hs)): one
    implementation for the one-trajectory and the interleaved kernels, which must agree bit for bit."""
    f = x * _h(x, x0, cf, code, pa, invx0, table, tlo, thi)
    v = (b * x if x > 0.0 else 0.0) + eps * y
    return x + f * hs + math.sqrt(v) * sq2h * zn


@njit(cache=True, inline="always")
def _start_state(s, o, start, x0, r0u, r1u, r10):
    """Initial (x, y) of a flow: x = x0 with y from the flow-state balance
    P(y = 1) = gamma_0 / (gamma_0 + gamma_1) at x0, or a draw from the tabulated start
    distribution ``start`` (rows cdf, x, half width, y)."""
    if start.shape[0] == 0:
        g0 = _rate(x0, 0, r0u, r1u, r10)
        g1 = _rate(x0, 1, r0u, r1u, r10)
        y = 0
        if g0 > 0.0 and rng_uniform(s, o) * (g0 + g1) <= g0:
            y = 1
        return x0, y
    u = rng_uniform(s, o)
    lo = 0
    hi = start.shape[0] - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if start[mid, 0] < u:
            lo = mid + 1
        else:
            hi = mid
    x = start[lo, 1] + (2.0 * rng_uniform(s, o) - 1.0) * start[lo, 2]
    return x, int(start[lo, 3])


@njit(cache=True, inline="always")
def _clog_shortcut(g, n_after, l_end, o_start, o_len, o_mass):
    """After the clog M is constant: once five constant frames are in the window (``n_after``
    frames pushed since), W = 0 for ever, so a zero-flow run in progress (not a tentative restart)
    will reach l_end frames.  Emit what pushing those frames would emit, without pushing them;
    returns the frame at which the flow is then over, or -1 if it is not yet certain."""
    if n_after < 6 or g[G_INZERO] == 0.0 or g[G_TENT] != 0.0:
        return -1
    a = int(g[G_A])
    fs = int(g[G_FS])
    _emit(g, fs, a - fs, g[G_MA] - g[G_MFS], o_start, o_len, o_mass)
    g[G_OVER] = 1.0
    return a + l_end + 1


@njit(cache=True, inline="always")
def _write_diag(g, diag, steps, frame, absorbed):
    # diag = n_segments, censored, n_steps, n_frames, absorbed (diag[5], y at start, is set at the start)
    diag[0] = int(g[G_NSEG])
    diag[1] = 1 if g[G_CENS] != 0.0 else 0
    diag[2] = steps
    diag[3] = frame + 1
    diag[4] = 1 if absorbed else 0


@njit(cache=True, error_model="numpy")
def _trajectory(gid, key0, key1, P, S, table, start, o_start, o_len, o_mass, f_mass, f_x, f_y, diag):
    """Simulate flow ``gid``; fill its segment rows and (if stored) its frames.

    diag: int64[6] = n_segments, censored, n_steps, n_frames, absorbed, y at start."""
    s = np.empty(4, np.uint64)
    rng_seed(s, 0, key0, key1, gid)
    g = np.zeros(N_G)

    # model constants
    x0 = P[P_X0]
    cf = P[P_CF]
    b = P[P_B]
    b_half = 0.5 * b
    invb = 1.0 / b
    twob = P[P_TWOB]
    eps = P[P_EPS]
    e_shift = P[P_E]
    r0u = P[P_R0U]
    r1u = P[P_R1U]
    r10 = P[P_R10]
    code = int(P[P_PSI])
    pa = P[P_A]
    invx0 = P[P_INVX0]
    tlo = S[S_TABLO]
    thi = S[S_TABHI]
    inv_sig0 = 1.0 / math.sqrt(2.0 * eps) if eps > 0.0 else 1e300
    z0 = math.sqrt(2.0 * e_shift / b)
    # settings
    fps = S[S_FPS]
    fdt = 1.0 / fps
    m_big = int(S[S_M])  # a big step is m_big fine sub-steps
    n_sub = int(S[S_NSUB])  # fine sub-steps per frame
    h1 = 1.0 / (fps * n_sub)
    h_big = m_big * h1
    inv_k2h1 = 1.0 / (KAPPA * KAPPA * h1)
    sq_big = math.sqrt(h_big)
    # square roots of the step sizes u h1 (u = 1 .. m_big): looked up, not computed, because in
    # pauses the step size depends on x, which puts its square root on the step's dependency chain
    sq_tab = np.empty(m_big + 1)
    for k in range(m_big + 1):
        sq_tab[k] = math.sqrt(k * h1)
    sq_eps = math.sqrt(2.0 * eps)
    sq2h = math.sqrt(2.0 * h_big)  # Euler-Maruyama: sqrt(2 v h) = sqrt(v) sqrt(2 h), one root on the chain
    xb = S[S_XB]
    w_zero = S[S_WZERO]
    l_min = int(S[S_LMIN])
    l_end = int(S[S_LEND])
    m_min = S[S_MMIN]
    k_max = int(S[S_KMAX])
    em = int(S[S_SCHEME]) == SCHEME_EM
    # the exact Brownian pause step needs a weak drift below 0: not with the backstop's
    brown = S[S_PAUSE] == PAUSE_BROWNIAN and eps > 0.0 and code != 4
    # Psi = 1 wherever the far region lies (x + shift >= xb > shift means x > 0): the backstop too
    taylor = S[S_FAR] == FAR_TAYLOR and (code == 0 or (code == 4 and xb > e_shift))
    store = S[S_STORE] != 0.0
    fcap = f_mass.shape[0]
    thr = int(S[S_EVMODE]) == EV_THRESHOLDS
    xs = S[S_XSTOP]
    xr = S[S_XRESTART]
    t_minp = S[S_TMINP]
    t_end = S[S_TEND]
    d_stop0 = b * max(xs, 0.0)  # diffusion coefficient at the thresholds (without eps y)
    d_rest0 = b * max(xr, 0.0)

    x, y = _start_state(s, 0, start, x0, r0u, r1u, r10)
    diag[5] = y
    left = rng_exponential(s, 0)  # of the exponential clock of the next switch
    rc = _rate(x, y, r0u, r1u, r10)
    z = 0.0
    zok = False  # z is the Lamperti variable of (x, y)
    mass = 0.0
    absorbed = False
    steps = 0
    frame = 0
    n_after = 0  # frames pushed after the clog
    # threshold events: phase (0 flow, 1 zero-flow run), run start (time, mass), flow segment
    # start (time, mass) and the mass of short interruptions inside the current flow segment
    ph = 0
    ta = 0.0
    ma = 0.0
    fs = 0.0
    mfs = 0.0
    mex = 0.0
    if store and fcap > 0:
        f_mass[0] = 0.0
        f_x[0] = x
        f_y[0] = y
    over = False
    if not thr:
        over = seg_push(g, mass, fps, w_zero, l_min, l_end, m_min, o_start, o_len, o_mass)
    while not over:
        if frame >= k_max and not absorbed:
            break
        if not absorbed:
            pos = 0.0  # fine sub-steps done in this frame (fractional after a passage time)
            while pos < n_sub - 1e-9:
                u = m_big if pos + m_big <= n_sub else n_sub - pos
                hs = h_big if u == m_big else u * h1
                shift = e_shift if y == 1 else 0.0
                if em:
                    xn = _em_x(x, y, hs, sq2h, rng_normal(s, 0), b, eps, x0, cf, code, pa, invx0, table, tlo, thi)
                    zok = False
                elif y == 0 or x + e_shift >= xb:
                    xn = math.nan
                    if x + shift >= xb:
                        # far from x = 0: in z the noise is additive; a weak order-2 step
                        if not zok:
                            z = math.sqrt((x + shift) * twob)
                        dw = (sq_big if u == m_big else math.sqrt(hs)) * rng_normal(s, 0)
                        if taylor:
                            zn = _taylor_z(z, dw, hs, shift, b, b_half, invb, x0, cf)
                        else:
                            zn = _heun_z(z, dw, hs, shift, b_half, invb, x0, cf, code, pa, invx0, table, tlo, thi)
                        if zn > 0.0:
                            z = zn
                            zok = True
                            xn = b_half * zn * zn - shift
                    if math.isnan(xn):
                        k = _h(x, x0, cf, code, pa, invx0, table, tlo, thi)
                        xn = _cir_step(x, shift, hs, k, b, s, 0)
                        zok = False
                elif brown and x < 0.0:
                    # y = 1, x < 0 (a pause, below the kink of the noise at x = 0): the noise is
                    # additive there and the switching rates vanish, so the path is a Brownian
                    # motion with a weak drift until it reaches 0.  Whole step (stochastic Heun
                    # for the drift), and the first passage to 0 within it exactly: certain if
                    # the endpoint is >= 0, else with the Brownian-bridge probability
                    # exp(-x x' / (eps h)); the passage time from the bridge's law
                    # (_bridge_passage).  The step then ends there, at x = 0.
                    zok = False
                    dw = sq_eps * (sq_big if u == m_big else math.sqrt(hs)) * rng_normal(s, 0)
                    xn = _heun_additive(x, dw, hs, x0, cf, code, pa, invx0, table, tlo, thi)
                    cross = xn >= 0.0
                    if not cross:
                        arg = x * xn / (eps * hs)
                        cross = arg < 40.0 and rng_uniform(s, 0) < math.exp(-arg)
                    if cross:
                        tau = _bridge_passage(-x, abs(xn) / hs, 2.0 * eps, hs, s, 0)
                        hs = tau
                        u = tau / h1
                        xn = 0.0
                else:
                    # y = 1 near x = 0 (a pause): the noise sqrt(2 (b x+ + eps)) has a kink at
                    # x = 0.  Away from it the step grows with the distance d to the kink
                    # (in units of sqrt(time) of the local noise) so that the kink is KAPPA
                    # standard deviations away: additive-noise Heun for x < 0, Lamperti Heun
                    # for x > 0; next to it Euler-Maruyama on the fine step h1.
                    zok = False
                    if x <= 0.0:
                        d = -x * inv_sig0
                    else:
                        d = math.sqrt((x + e_shift) * twob) - z0
                    qq = d * d * inv_k2h1  # (d / KAPPA)^2 / h1, without a division on the step's chain
                    u = m_big if qq >= m_big else int(qq)
                    if u < 1:
                        u = 1
                    if u > n_sub - pos:
                        u = n_sub - pos  # (fractional after a step that ended at a passage time)
                    hs = u * h1
                    sqh = sq_tab[int(u)] if u == int(u) else math.sqrt(hs)
                    xn = math.nan
                    if u > 1 and x <= 0.0:
                        dw = sq_eps * sqh * rng_normal(s, 0)
                        xn = _heun_additive(x, dw, hs, x0, cf, code, pa, invx0, table, tlo, thi)
                    elif u > 1:
                        zs = math.sqrt((x + e_shift) * twob)
                        dw = sqh * rng_normal(s, 0)
                        zn = _heun_z(zs, dw, hs, e_shift, b_half, invb, x0, cf, code, pa, invx0, table, tlo, thi)
                        if zn > 0.0:
                            xn = b_half * zn * zn - e_shift
                        else:
                            u = 1
                            hs = h1
                            sqh = sq_tab[1]
                    if math.isnan(xn):
                        f = x * _h(x, x0, cf, code, pa, invx0, table, tlo, thi)
                        v = (b * x if x > 0.0 else 0.0) + eps
                        xn = x + f * hs + math.sqrt(2.0 * v) * sqh * rng_normal(s, 0)
                if thr:
                    t0 = frame * fdt + pos * h1
                steps += 1
                pos += u
                m_prev = mass
                mass += 0.5 * (x + xn) * hs
                # integrated hazard of the current mode over the step (trapezoid) against the
                # Exp(1) clock, of which `left` remains
                rn = _rate(xn, y, r0u, r1u, r10)
                hz = 0.5 * (rc + rn) * hs
                if hz < left:
                    left -= hz
                else:
                    y, left, rn = _switch(x, xn, y, hz, left, hs, r0u, r1u, r10, s, 0)
                    zok = False
                x_prev = x
                x = xn
                rc = rn
                if y == 0 and x <= 0.0:
                    # the clog x = y = 0: absorbing (no noise, no switching, no return)
                    mass -= 0.5 * x * hs  # the continuous path stops at x = 0
                    x = 0.0
                    absorbed = True
                if thr:
                    # threshold events (first-passage definitions): crossings of x_stop down and
                    # of x_restart up, located by linear interpolation within the step, and
                    # crossings between two steps on the same side caught by the Brownian-bridge
                    # probability exp(-(a - x)(a - x') / (D h)), which removes the O(sqrt(dt))
                    # bias of monitoring a diffusion at discrete times
                    t1 = t0 + hs
                    if ph == 0:
                        frac = -1.0
                        if x <= xs:
                            frac = (x_prev - xs) / (x_prev - x) if x_prev > xs else 0.0
                        else:
                            dd = (x_prev - xs) * (x - xs)
                            dx = d_stop0 + eps * y
                            if dx > 0.0 and dd < 30.0 * dx * hs and rng_uniform(s, 0) < math.exp(-dd / (dx * hs)):
                                frac = 0.5
                        if frac >= 0.0:
                            ph = 1
                            ta = t0 + frac * hs
                            ma = m_prev + frac * (mass - m_prev)
                    if ph == 1 and not absorbed:
                        frac = -1.0
                        if x >= xr:
                            frac = (xr - x_prev) / (x - x_prev) if x_prev < xr else 0.0
                        else:
                            dd = (xr - x_prev) * (xr - x)
                            dr = d_rest0 + eps * y
                            if dd < 30.0 * dr * hs and rng_uniform(s, 0) < math.exp(-dd / (dr * hs)):
                                frac = 0.5
                        tc = t0 + frac * hs
                        if frac >= 0.0 and tc - ta < t_end:
                            mc = m_prev + frac * (mass - m_prev)
                            if tc - ta < t_minp:
                                mex += mc - ma  # a short interruption: part of the flow segment
                            else:
                                _emit(g, fs * fps, (ta - fs) * fps, ma - mfs - mex, o_start, o_len, o_mass)
                                _emit(g, ta * fps, (tc - ta) * fps, mc - ma, o_start, o_len, o_mass)
                                fs = tc
                                mfs = mc
                                mex = 0.0
                            ph = 0
                    if ph == 1 and (absorbed or t1 - ta >= t_end):
                        # the run never restarts (the clog) or lasted end_quiet: the flow is over
                        _emit(g, fs * fps, (ta - fs) * fps, ma - mfs - mex, o_start, o_len, o_mass)
                        g[G_OVER] = 1.0
                        over = True
                        break
                if absorbed:
                    break
        frame += 1
        if store and frame < fcap:
            f_mass[frame] = mass
            f_x[frame] = x
            f_y[frame] = y
        if thr:
            continue
        over = seg_push(g, mass, fps, w_zero, l_min, l_end, m_min, o_start, o_len, o_mass)
        if absorbed and not store and not over:
            n_after += 1
            f_over = _clog_shortcut(g, n_after, l_end, o_start, o_len, o_mass)
            if f_over >= 0:
                over = True
                frame = f_over
    if not over:
        if thr:
            # cut by t_max: the last segment is censored (a run shorter than min_pause so far
            # counts as flow, as in seg_finish)
            te = frame * fdt
            if ph == 1 and te - ta >= t_minp:
                _emit(g, fs * fps, (ta - fs) * fps, ma - mfs - mex, o_start, o_len, o_mass)
                _emit(g, ta * fps, (te - ta) * fps, mass - ma, o_start, o_len, o_mass)
            elif ph == 1:
                _emit(g, fs * fps, (te - fs) * fps, ma - mfs - mex, o_start, o_len, o_mass)
            else:
                _emit(g, fs * fps, (te - fs) * fps, mass - mfs - mex, o_start, o_len, o_mass)
            g[G_CENS] = 1.0
        else:
            seg_finish(g, l_min, o_start, o_len, o_mass)
    _write_diag(g, diag, steps, frame, absorbed)


@njit(cache=True, parallel=True)
def run_chunk(gid0, n, key0, key1, P, S, table, start, o_start, o_len, o_mass, f_mass, f_x, f_y, diag):
    """Simulate flows gid0 .. gid0 + n - 1 in parallel (one trajectory per iteration)."""
    for i in prange(n):
        _trajectory(gid0 + i, key0, key1, P, S, table, start, o_start[i], o_len[i], o_mass[i], f_mass[i],
                    f_x[i], f_y[i], diag[i])


@njit(cache=True)
def run_chunk_serial(gid0, n, key0, key1, P, S, table, start, o_start, o_len, o_mass, f_mass, f_x,
                     f_y, diag):
    for i in range(n):
        _trajectory(gid0 + i, key0, key1, P, S, table, start, o_start[i], o_len[i], o_mass[i], f_mass[i],
                    f_x[i], f_y[i], diag[i])


# --------------------------------------------------------------------------------------------
# Euler-Maruyama on interleaved lanes
# --------------------------------------------------------------------------------------------
#: Trajectories stepped side by side by one thread in the Euler-Maruyama kernel.  One step of
#: one trajectory is a chain of dependent operations (a square root, the drift) that leaves most
#: of the core idle; stepping several trajectories in turn lets the out-of-order core overlap
#: their chains.  The uniform step keeps the lanes in lockstep (n_sub steps per frame each).
EM_LANES = 4
#: Rows per parallel block of the Euler-Maruyama kernel (a block's lanes refill from its rows).
EM_BLOCK = 256


@njit(cache=True, inline="always")
def _em_lane_begin(i, row, gid0, key0, key1, rs, gs, start, x0, r0u, r1u, r10, fps, w_zero, l_min, l_end, m_min,
                   o_start, o_len, o_mass, diag, lx, ly, lclk, lrc):
    so = 4 * i
    rng_seed(rs, so, key0, key1, gid0 + row)
    g = gs[i]
    g[:] = 0.0
    x, y = _start_state(rs, so, start, x0, r0u, r1u, r10)
    diag[row, 5] = y
    lx[i] = x
    ly[i] = y
    lclk[i] = rng_exponential(rs, so)
    lrc[i] = _rate(x, y, r0u, r1u, r10)
    seg_push(g, 0.0, fps, w_zero, l_min, l_end, m_min, o_start[row], o_len[row], o_mass[row])


@njit(cache=True, error_model="numpy")
def run_em_lanes(lo, hi, lanes, gid0, key0, key1, P, S, table, start, o_start, o_len, o_mass, diag):
    """Euler-Maruyama flows of rows ``lo .. hi - 1`` (``flow_id = gid0 + row``) on ``lanes`` lanes,
    events by segmentation, no series.  Each trajectory's arithmetic and random stream are those
    of :func:`_trajectory` with ``SCHEME_EM``, so the two give identical results (tested)."""
    x0 = P[P_X0]
    cf = P[P_CF]
    b = P[P_B]
    eps = P[P_EPS]
    r0u = P[P_R0U]
    r1u = P[P_R1U]
    r10 = P[P_R10]
    code = int(P[P_PSI])
    pa = P[P_A]
    invx0 = P[P_INVX0]
    tlo = S[S_TABLO]
    thi = S[S_TABHI]
    fps = S[S_FPS]
    n_sub = int(S[S_NSUB])
    h1 = 1.0 / (fps * n_sub)
    hs = int(S[S_M]) * h1  # the scalar kernel's big step (one fine sub-step for EM)
    sq2h = math.sqrt(2.0 * hs)
    w_zero = S[S_WZERO]
    l_min = int(S[S_LMIN])
    l_end = int(S[S_LEND])
    m_min = S[S_MMIN]
    k_max = int(S[S_KMAX])
    lx = np.zeros(lanes)
    ly = np.zeros(lanes, np.int64)
    lm = np.zeros(lanes)
    lclk = np.zeros(lanes)
    lrc = np.zeros(lanes)
    lsteps = np.zeros(lanes, np.int64)
    lframe = np.zeros(lanes, np.int64)
    lnaft = np.zeros(lanes, np.int64)
    labs = np.zeros(lanes, np.bool_)
    lrow = np.full(lanes, -1, np.int64)
    rs = np.zeros(4 * lanes, np.uint64)
    gs = np.zeros((lanes, N_G))
    nxt = lo
    live = 0
    for i in range(lanes):
        if nxt < hi and k_max > 0:
            _em_lane_begin(i, nxt, gid0, key0, key1, rs, gs, start, x0, r0u, r1u, r10, fps, w_zero, l_min, l_end,
                           m_min, o_start, o_len, o_mass, diag, lx, ly, lclk, lrc)
            lrow[i] = nxt
            nxt += 1
            live += 1
    while live > 0:
        for _k in range(n_sub):
            for i in range(lanes):
                if lrow[i] < 0 or labs[i]:
                    continue
                so = 4 * i
                x = lx[i]
                y = ly[i]
                xn = _em_x(x, y, hs, sq2h, rng_normal(rs, so), b, eps, x0, cf, code, pa, invx0, table, tlo, thi)
                lm[i] += 0.5 * (x + xn) * hs
                rc = lrc[i]
                rn = _rate(xn, y, r0u, r1u, r10)
                hz = 0.5 * (rc + rn) * hs
                left = lclk[i]
                if hz < left:
                    lclk[i] = left - hz
                else:
                    y, left, rn = _switch(x, xn, y, hz, left, hs, r0u, r1u, r10, rs, so)
                    ly[i] = y
                    lclk[i] = left
                lrc[i] = rn
                if y == 0 and xn <= 0.0:
                    lm[i] -= 0.5 * xn * hs  # the continuous path stops at x = 0
                    xn = 0.0
                    labs[i] = True
                    lsteps[i] += _k + 1  # the steps of this frame, up to the clog
                lx[i] = xn
        for i in range(lanes):
            row = lrow[i]
            if row < 0:
                continue
            if not labs[i]:
                lsteps[i] += n_sub  # a whole frame of steps (one with the clog was counted there)
            g = gs[i]
            frame = lframe[i] + 1
            lframe[i] = frame
            over = seg_push(g, lm[i], fps, w_zero, l_min, l_end, m_min, o_start[row], o_len[row], o_mass[row])
            if labs[i] and not over:
                lnaft[i] += 1
                f_over = _clog_shortcut(g, lnaft[i], l_end, o_start[row], o_len[row], o_mass[row])
                if f_over >= 0:
                    over = True
                    lframe[i] = f_over
            if not over and (frame < k_max or labs[i]):
                continue
            if not over:
                seg_finish(g, l_min, o_start[row], o_len[row], o_mass[row])
            _write_diag(g, diag[row], lsteps[i], lframe[i], labs[i])
            lrow[i] = -1
            live -= 1
            if nxt < hi:
                lx[i] = 0.0
                lm[i] = 0.0
                lsteps[i] = 0
                lframe[i] = 0
                lnaft[i] = 0
                labs[i] = False
                _em_lane_begin(i, nxt, gid0, key0, key1, rs, gs, start, x0, r0u, r1u, r10, fps, w_zero, l_min, l_end,
                               m_min, o_start, o_len, o_mass, diag, lx, ly, lclk, lrc)
                lrow[i] = nxt
                nxt += 1
                live += 1
    # k_max = 0: every flow is censored at its start
    for row in range(nxt, hi):
        _em_lane_begin(0, row, gid0, key0, key1, rs, gs, start, x0, r0u, r1u, r10, fps, w_zero, l_min, l_end,
                       m_min, o_start, o_len, o_mass, diag, lx, ly, lclk, lrc)
        seg_finish(gs[0], l_min, o_start[row], o_len[row], o_mass[row])
        _write_diag(gs[0], diag[row], 0, 0, False)


@njit(cache=True, parallel=True)
def run_chunk_em(gid0, n, key0, key1, P, S, table, start, o_start, o_len, o_mass, diag):
    """Euler-Maruyama flows gid0 .. gid0 + n - 1 in parallel (blocks of EM_BLOCK rows, EM_LANES lanes)."""
    nb = (n + EM_BLOCK - 1) // EM_BLOCK
    for k in prange(nb):
        lo = k * EM_BLOCK
        run_em_lanes(lo, min(n, lo + EM_BLOCK), EM_LANES, gid0, key0, key1, P, S, table, start, o_start, o_len,
                     o_mass, diag)
