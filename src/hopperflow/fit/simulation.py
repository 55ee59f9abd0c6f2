"""Calibration by simulation: adjust Langevin parameters until the *segmented* simulation
reproduces measured (p, tau_F, tau_P, m_F).

Measured statistics come from the segmentation of flow series (:func:`hopperflow.events.segment`):
a pause must last ``min_pause``, a restart must pass ``min_flow_mass``, W is a five-frame slope.
The first-passage statistics of :func:`hopperflow.model.first_passage.first_passage` use
threshold definitions on the instantaneous x instead, and the two differ (for the paper preset by
tens of percent, see ``docs/calibration.md``).  This module closes the gap: starting from a
first-passage calibration it solves S_sim(theta) = S_measured by a quasi-Newton iteration on the
simulator itself, with common random numbers (the same seed at every evaluation, so the map is
smooth), a finite-difference Jacobian at the start and Broyden updates after.

Unknowns: log x0, log tau0, log eps and log r0, with delta_tilde = delta tau0/x0^2 and the
switching speed r0 + r1 held fixed (the fifth, free parameter of the calibration).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .._validate import count, real
from ..errors import ConvergenceError, HopperflowError, ParameterError
from ..model.params import LangevinParams

__all__ = ["SimulationCalibration", "refine_by_simulation"]

log = logging.getLogger(__name__)
_NAMES = ("p", "tau_f", "tau_p", "m_f")


@dataclass(frozen=True)
class SimulationCalibration:
    """Result of :func:`refine_by_simulation`.

    Attributes
    ----------
    params : LangevinParams
        The calibrated parameters.
    targets : dict
        The measured statistics aimed at (p, tau_f in s, tau_p in s, m_f in m_L).
    achieved : dict
        The statistics of an independent validation ensemble (a seed not used in the iteration),
        with standard errors ``<name>_se``.
    max_rel_error : float
        Largest relative deviation of ``achieved`` from ``targets``.
    iterations : int
        Quasi-Newton iterations taken.
    history : list of dict
        Parameters and statistics at every iteration.
    """

    params: LangevinParams
    targets: dict
    achieved: dict
    max_rel_error: float
    iterations: int
    history: list = field(default_factory=list, repr=False)


def _unpack(base: LangevinParams, u: np.ndarray, dtil: float, rsum: float) -> LangevinParams:
    x0, tau0, eps, r0 = np.exp(u)
    if r0 >= rsum:
        raise ParameterError("calibration step left the admissible region (r0 >= r0 + r1)")
    return base.replace(x0=float(x0), tau0=float(tau0), delta=float(dtil * x0**2 / tau0), eps=float(eps),
                        r0=float(r0), r1=float(rsum - r0))


def _stats(params: LangevinParams, n_flows: int, seed, segment_kw: dict) -> tuple[np.ndarray, dict]:
    from ..model.fourstate import FourStateModel
    from ..model.langevin import simulate

    res = simulate(params, n_flows, seed=seed, **segment_kw)
    fit = FourStateModel.fit(res.events)
    if not math.isfinite(fit.tau_p):
        raise ConvergenceError("calibration: the simulated flows have no pause at this point")
    values = {k: getattr(fit, k) for k in _NAMES}
    values.update({f"{k}_se": fit.stderr[k] for k in _NAMES})
    return np.log([values[k] for k in _NAMES]), values


def refine_by_simulation(params: LangevinParams, targets: dict, *, n_flows: int = 20_000, seed: int = 7,
                         validation_flows: int | None = None, max_iter: int = 15, rtol: float = 0.005,
                         fd_step: float = 0.1, segment_kw: dict | None = None) -> SimulationCalibration:
    """Adjust ``params`` until the segmented simulation reproduces ``targets``.

    Parameters
    ----------
    params : LangevinParams
        Starting point (e.g. from :func:`hopperflow.fit.calibrate.calibrate`); its delta_tilde and
        r0 + r1 are kept.
    targets : dict
        Measured ``p`` (-), ``tau_f`` (s), ``tau_p`` (s), ``m_f`` (m_L).
    n_flows : int
        Flows per simulation in the iteration (the Monte Carlo error of the result scales as
        1/sqrt(n_flows)).
    seed : int
        Seed of the common random numbers of the iteration.
    validation_flows : int, optional
        Flows of the final, independent check (default ``2 * n_flows``).
    max_iter : int
        Most quasi-Newton iterations.
    rtol : float
        Stop when every statistic is within this relative distance of its target.
    fd_step : float
        Step in log-parameters of the initial finite-difference Jacobian.
    segment_kw : dict, optional
        Options passed to :func:`hopperflow.model.langevin.simulate` (segmentation thresholds).

    Returns
    -------
    SimulationCalibration

    Raises
    ------
    ConvergenceError
        If the iteration does not reach ``rtol`` in ``max_iter`` steps (the message gives the
        remaining deviations).
    """
    if not isinstance(params, LangevinParams):
        raise ParameterError(f"parameter 'params' must be a LangevinParams, got {type(params).__name__}")
    missing = [k for k in _NAMES if k not in targets]
    if missing:
        raise ParameterError(f"parameter 'targets' lacks {', '.join(missing)}")
    tgt = {k: real(f"targets.{k}", targets[k], positive=True) for k in _NAMES}
    if tgt["p"] > 1:
        raise ParameterError(f"parameter 'targets.p' must be in (0, 1], got {tgt['p']}")
    n_flows = count("n_flows", n_flows, minimum=100)
    max_iter = count("max_iter", max_iter, minimum=1)
    segment_kw = dict(segment_kw or {})
    dtil, rsum = params.delta_tilde, params.r0 + params.r1
    if params.r0 <= 0 or params.eps <= 0:
        raise ParameterError("calibration by simulation needs r0 > 0 and eps > 0 (pauses must be possible)")
    lt = np.log([tgt[k] for k in _NAMES])
    u = np.log([params.x0, params.tau0, params.eps, params.r0])
    s, vals = _stats(params, n_flows, seed, segment_kw)
    history = [{"params": params.to_dict(), **vals}]
    jac = np.zeros((4, 4))
    for j in range(4):
        du = np.zeros(4)
        du[j] = fd_step
        sj, _ = _stats(_unpack(params, u + du, dtil, rsum), n_flows, seed, segment_kw)
        jac[:, j] = (sj - s) / fd_step
    it = 0
    for it in range(1, max_iter + 1):
        if np.max(np.abs(np.expm1(s - lt))) < rtol:
            it -= 1
            break
        try:
            step = np.linalg.solve(jac, lt - s)
        except np.linalg.LinAlgError:
            raise ConvergenceError("calibration: the simulated statistics do not depend on the parameters "
                                   "(singular Jacobian); pauses or clogs may be missing") from None
        step = np.clip(step, -0.7, 0.7)  # a trust region in log space
        for _ in range(6):
            try:
                cand = _unpack(params, u + step, dtil, rsum)
                s_new, vals = _stats(cand, n_flows, seed, segment_kw)
                break
            except HopperflowError:
                step = step / 2
        else:
            raise ConvergenceError("calibration: every step left the region where pauses and clogs both occur")
        jac += np.outer((s_new - s) - jac @ step, step) / float(step @ step)
        u, s = u + step, s_new
        history.append({"params": cand.to_dict(), **vals})
        log.info("calibration iteration %d: %s", it, {k: round(vals[k], 4) for k in _NAMES})
    else:
        if np.max(np.abs(np.expm1(s - lt))) >= rtol:
            dev = {k: f"{np.expm1(s[i] - lt[i]):+.1%}" for i, k in enumerate(_NAMES)}
            raise ConvergenceError(f"calibration by simulation did not converge in {max_iter} iterations (deviations {dev})")
    final = _unpack(params, u, dtil, rsum)
    _, achieved = _stats(final, validation_flows or 2 * n_flows, seed + 1_000_003, segment_kw)
    rel = max(abs(achieved[k] / tgt[k] - 1) for k in _NAMES)
    return SimulationCalibration(params=final, targets=tgt, achieved=achieved, max_rel_error=float(rel),
                                 iterations=it, history=history)
