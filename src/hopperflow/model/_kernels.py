"""Compiled kernels of the Langevin simulator (private): one namespace over the modules by topic.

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

# The kernels live in modules by topic: ``_rng`` (random numbers), ``hopperflow._segkernel`` (the
# online segmentation), ``_steps`` (vector layouts, constants, steps of x, switching),
# ``_trajectory`` (one trajectory, its drivers) and ``_lanes`` (interleaved Euler-Maruyama).
# Callers use this one namespace, ``from hopperflow.model import _kernels as K``.
from pathlib import Path as _Path

from . import _cachestamp

# before the kernels are imported: their cached code embeds the segmenter (see _cachestamp)
_here = _Path(__file__).parent
# the trajectory kernels inline the segmenter, the steps and the random numbers of these files
_cachestamp.drop_stale_caches([_here.parent / "_segkernel.py", _here / "_steps.py", _here / "_rng.py"],
                              _here / "__pycache__")

from .. import _segkernel as _seg  # noqa: E402
from . import _lanes, _rng, _steps, _trajectory  # noqa: E402

for _m in (_rng, _seg, _steps, _trajectory, _lanes):
    globals().update({k: v for k, v in vars(_m).items() if not k.startswith("__") and k not in
                      ("annotations", "math", "np", "njit", "prange")})
del _m
