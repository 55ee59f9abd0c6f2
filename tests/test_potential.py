"""Tests of the effective potential Phi(x) = -int (f - g')/g dx and its barrier."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from hopperflow.errors import ParameterError
from hopperflow.model.params import LangevinParams
from hopperflow.model.potential import (barrier, barrier_height_asymptotic, effective_potential,
                                        effective_potential_closed_form)


def params(delta_tilde=0.075, **kw):
    base = dict(x0=90.0, tau0=0.03, delta_tilde=delta_tilde, eps=50.0, r0=2.0, r1=3.0)
    base.update(kw)
    return LangevinParams.from_delta_tilde(**base)


@pytest.mark.parametrize("dt", [0.01, 0.05, 0.075, 0.12])
def test_closed_form_for_constant_psi(dt):
    par = params(dt)
    u = np.concatenate([np.geomspace(1e-4, 0.99, 40), np.linspace(1.0, 3.0, 21)])
    np.testing.assert_allclose(effective_potential(par, u * par.x0), effective_potential_closed_form(u, dt),
                               rtol=1e-11, atol=1e-9)


@pytest.mark.parametrize("psi,pp", [("quadratic", {"a": 0.7}), ("exponential", {"a": -0.4})])
def test_any_psi_against_quadrature(psi, pp):
    par = params(0.06, psi=psi, psi_params=pp)

    def integrand(s):
        return -(float(par.f(s)) - par.delta / par.x0) / float(par.g(s))

    for x in (3.0, 40.0, 150.0):
        ref = integrate.quad(integrand, par.x0, x, epsabs=1e-13, epsrel=1e-11, limit=200)[0]
        assert float(effective_potential(par, x)[0]) == pytest.approx(ref, rel=1e-9, abs=1e-9)
    # the hidden mode y = 1 adds eps to the noise: check the derivative
    x = np.array([5.0, 60.0])
    h = 1e-4
    d = (effective_potential(par, x + h, y=1) - effective_potential(par, x - h, y=1)) / (2 * h)
    np.testing.assert_allclose(d, -(par.f(x) - par.delta / par.x0) / (par.g(x) + par.eps), rtol=1e-6)


def test_barrier_location_curvature_and_height():
    par = params(0.03)
    b = barrier(par)
    ub, um = b.x_barrier / par.x0, b.x_minimum / par.x0
    assert ub**2 * (1 - ub) == pytest.approx(0.03, rel=1e-10)
    assert um**2 * (1 - um) == pytest.approx(0.03, rel=1e-10)
    assert 0 < ub < 2 / 3 < um < 1
    h = 1e-3 * par.x0
    phi = lambda x: float(effective_potential(par, x)[0])
    for x, sign in ((b.x_barrier, -1), (b.x_minimum, +1)):
        d1 = (phi(x + h) - phi(x - h)) / (2 * h)
        d2 = (phi(x + h) - 2 * phi(x) + phi(x - h)) / h**2
        assert abs(d1) < 1e-5 * abs(d2) * par.x0
        assert np.sign(d2) == sign
    assert b.height == pytest.approx(phi(b.x_barrier) - phi(b.x_minimum))


def test_barrier_height_is_proportional_to_inverse_noise():
    dts = np.array([0.004, 0.006, 0.01, 0.015, 0.02])
    heights = np.array([barrier(params(d)).height for d in dts])
    # leading order 1/(6 dt); the next terms are ln(dt)/2 - 1/2 + sqrt(dt)/3 + O(dt)
    for d, hgt in zip(dts, heights):
        assert hgt == pytest.approx(barrier_height_asymptotic(d), abs=2 * d)
    # slope of height - ln(dt)/2 against 1/dt is 1/6
    slope = np.polyfit(1 / dts, heights - 0.5 * np.log(dts), 1)[0]
    assert slope == pytest.approx(1 / 6, rel=2e-3)
    assert heights[0] * dts[0] == pytest.approx(1 / 6, rel=0.2)


def test_no_barrier_and_bad_input():
    with pytest.raises(ParameterError, match="no barrier"):
        barrier(params(0.16))  # above max u^2 (1-u) = 4/27
    assert barrier(params(0.14)).height > 0
    with pytest.raises(ParameterError, match="x > 0"):
        effective_potential(params(), [-1.0, 2.0])
    with pytest.raises(ParameterError, match="'y'"):
        effective_potential(params(), [1.0], y=2)
    assert math.isfinite(float(effective_potential(params(), [-1.0], y=1)[0]))
