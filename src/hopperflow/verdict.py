"""A run's numbers against a paper's printed ones: a z-score from both uncertainties, and a verdict.

A printed number has two errors of its own besides this run's Monte Carlo error:

* the **counting error** of the experiment that measured it.  Where the paper states how many flows
  went into a number (35,000 at D = 3.86 d_L), its standard error is that of the same statistic on
  that many flows, which this run estimates: se_paper = se_run sqrt(n_run / n_paper), se_run being
  this run's (half its 95% interval over 1.96).  That assumes the laboratory's flows scatter as the
  model's do, which is what a fair comparison with the model supposes anyway.
* the **rounding** of the printed digits: a value printed to d decimals is known to +- 0.5 10^-d,
  a uniform error of standard deviation 0.5 10^-d / sqrt(3).

Then z = (this run - paper) / sqrt(se_run^2 + se_paper^2 + se_round^2), and the verdict is
``agree`` for |z| < 2, ``tension`` for 2 <= |z| < 3 and ``disagree`` for |z| >= 3.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

__all__ = ["Verdict", "compare_with_paper", "printed_rounding_se", "AGREE_Z", "DISAGREE_Z"]

#: |z| below this: the run agrees with the printed number.
AGREE_Z = 2.0
#: |z| at or above this: it disagrees (between the two: tension).
DISAGREE_Z = 3.0
_Z95 = 1.959963984540054


def printed_rounding_se(printed: float) -> float:
    """Standard deviation of the rounding of a number printed with its shortest decimal form.

    Examples
    --------
    >>> round(printed_rounding_se(0.595) * 3**0.5, 6), round(printed_rounding_se(116.7) * 3**0.5, 6)
    (0.0005, 0.05)
    """
    text = repr(float(printed))
    if "e" in text or "E" in text:
        return 0.0
    return _rounding_se(len(text.split(".")[1].rstrip("0")) if "." in text else 0)


def _rounding_se(decimals: int) -> float:
    return 0.5 * 10.0 ** (-decimals) / math.sqrt(3.0)


@dataclass(frozen=True)
class Verdict:
    """The comparison of one number (:func:`compare_with_paper`).

    Attributes
    ----------
    reference : float
        The printed number compared with (in the form stated by ``compare_with_paper``'s caller).
    z : float
        (this run - reference) / combined standard error.
    se_run, se_paper, se_printed : float
        This run's standard error, the paper's counting error (NaN where it states no count; then
        not counted) and the rounding of the printed digits, in the quantity's unit.
    verdict : str
        ``agree``, ``tension`` or ``disagree``.
    """

    reference: float
    z: float
    se_run: float
    se_paper: float
    se_printed: float
    verdict: str

    def as_dict(self) -> dict:
        return asdict(self)


def compare_with_paper(this_run: float, ci: tuple[float, float], reference: float, *, n_run: int,
                       n_paper: int | None, decimals: int | None = None) -> Verdict:
    """Compare a run's estimate with a printed number from both uncertainties.

    Parameters
    ----------
    this_run : float
        The run's estimate.
    ci : (float, float)
        Its 95% interval (the standard error is taken as its half width over 1.96).
    reference : float
        The printed number, as printed (its decimals set the rounding error).
    n_run : int
        Flows of the run.
    n_paper : int or None
        Flows behind the printed number, or None where the paper does not say (then only its
        rounding is counted).
    decimals : int, optional
        Decimals of the printed number (default: those of its shortest form, which drops a
        printed trailing zero: give 3 for "0.580").

    Returns
    -------
    Verdict

    Examples
    --------
    >>> v = compare_with_paper(0.6012, (0.5976, 0.6048), 0.595, n_run=42_000, n_paper=35_000)
    >>> round(v.z, 2), v.verdict
    (2.26, 'tension')
    """
    lo, hi = float(ci[0]), float(ci[1])
    se_run = (hi - lo) / (2.0 * _Z95)
    se_paper = se_run * math.sqrt(n_run / n_paper) if n_paper else math.nan
    se_printed = printed_rounding_se(reference) if decimals is None else _rounding_se(decimals)
    total = math.sqrt(se_run**2 + (0.0 if math.isnan(se_paper) else se_paper**2) + se_printed**2)
    z = (float(this_run) - float(reference)) / total if total > 0 else math.inf
    a = abs(z)
    verdict = "agree" if a < AGREE_Z else "tension" if a < DISAGREE_Z else "disagree"
    return Verdict(reference=float(reference), z=float(z), se_run=se_run, se_paper=se_paper,
                   se_printed=se_printed, verdict=verdict)
