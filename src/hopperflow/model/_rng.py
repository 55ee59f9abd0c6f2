"""Random numbers of the compiled kernels (private): xoshiro256++ per trajectory, seeded by
splitmix64 from ``(seed keys, trajectory index)``, a 128-layer ziggurat for normals."""
from __future__ import annotations

import math

import numpy as np
from numba import njit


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


