"""Parameters of the Langevin model (paper Eqs. 1-2), validated, with TOML round trip.

The model, in the Ito sense::

    dx = f(x) dt + sqrt(2 (g(x) + eps * y)) dW
    f(x) = -x^2 (x - x0) Psi(x) / (tau0 x0^2)
    g(x) = delta * x / x0  for x > 0, 0 otherwise
    y: 0 -> 1 at rate gamma_0(x) = r0 x/x0 H(x),  1 -> 0 at rate gamma_1(x) = (r10 + r1 x/x0) H(x)

and x = y = 0 is absorbing (the clog).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable

import numpy as np

from .._validate import real
from ..errors import ParameterError

__all__ = ["LangevinParams", "PSI_FAMILIES"]

#: Named families of the nonlinearity Psi(x) and their parameters.  ``u = x / x0``.
#:
#: - ``constant``: Psi = 1 (the paper's default);
#: - ``exponential``: Psi = exp(a (u - 1)), any real ``a``;
#: - ``quadratic``: Psi = 1 + a (u - 1)^2, ``a >= 0``;
#: - ``backstop``: Psi = 1 for u >= 0 and 1 + a / (|u| (1 + |u|)) for u < 0, ``a >= 0``: the drift
#:   below zero flow gains a linear restoring term, f(x < 0) = x^2 (x0 - x) / (tau0 x0^2) + a |x| / tau0,
#:   which keeps the back-flow of a pause small (rate a / tau0); the flow itself (x >= 0) is unchanged.
PSI_FAMILIES: dict[str, tuple[str, ...]] = {
    "constant": (),
    "exponential": ("a",),
    "quadratic": ("a",),
    "backstop": ("a",),
}
_PSI_CODES = {"constant": 0, "exponential": 1, "quadratic": 2, "callable": 3, "backstop": 4}
_KEYS = ("x0", "tau0", "delta", "eps", "r0", "r1", "r10")


def _psi_eval(family: str, a: float, u: np.ndarray) -> np.ndarray:
    if family == "constant":
        return np.ones_like(u)
    if family == "exponential":
        return np.exp(a * (u - 1.0))
    if family == "quadratic":
        return 1.0 + a * (u - 1.0) ** 2
    if family == "backstop":
        au = np.abs(np.minimum(u, 0.0))
        with np.errstate(divide="ignore"):
            return np.where(u < 0, 1.0 + a / np.maximum(au * (1.0 + au), 1e-300), 1.0)
    raise AssertionError(family)


@dataclass(frozen=True)
class LangevinParams:
    """Parameters of the Langevin model of the flow rate x = W/m_L and hidden mode y.

    Parameters
    ----------
    x0 : float
        Steady flow rate, m_L/s (> 0).
    tau0 : float
        Correlation time at x = x0, s (> 0).
    delta : float
        Multiplicative noise amplitude Delta, (m_L/s)^2/s (> 0); g(x) = delta x / x0.
    eps : float
        Additive noise in the hidden mode y = 1, (m_L/s)^2/s (>= 0).
    r0 : float
        Rate coefficient of y: 0 -> 1, 1/s (>= 0); gamma_0(x) = r0 x/x0 H(x).
    r1 : float
        Rate coefficient of y: 1 -> 0, 1/s (>= 0); gamma_1(x) = (r10 + r1 x/x0) H(x).
    r10 : float
        Flow-independent part of gamma_1, 1/s (>= 0, default 0).
    psi : str or callable
        The nonlinearity Psi(x) > 0: a family name from :data:`PSI_FAMILIES` or a vectorised
        function of x (m_L/s) returning positive values (a callable cannot be written to TOML).
    psi_params : dict
        Parameters of a named family, e.g. ``{"a": 0.5}``.

    Examples
    --------
    >>> p = LangevinParams(x0=90.0, tau0=0.05, delta=40.0, eps=800.0, r0=1.0, r1=1.5)
    >>> round(p.delta_tilde, 6)
    0.000247
    >>> float(p.f(np.array([0.0, 90.0]))[1])
    -0.0
    """

    x0: float
    tau0: float
    delta: float
    eps: float
    r0: float
    r1: float
    r10: float = 0.0
    psi: str | Callable = "constant"
    psi_params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("x0", "tau0", "delta"):
            object.__setattr__(self, name, real(name, getattr(self, name), positive=True))
        for name in ("eps", "r0", "r1", "r10"):
            object.__setattr__(self, name, real(name, getattr(self, name), nonnegative=True))
        if self.r1 == 0 and self.r10 == 0 and self.r0 > 0:
            raise ParameterError(
                "parameters 'r1' and 'r10' are both 0 while 'r0' > 0: the hidden mode would never "
                "return to y = 0, so the flow could never clog"
            )
        params = dict(self.psi_params or {})
        if callable(self.psi):
            test = np.asarray(self.psi(np.linspace(-0.5 * self.x0, 3.0 * self.x0, 64)), float)
            if test.shape != (64,) or not np.all(np.isfinite(test)) or np.any(test <= 0):
                raise ParameterError("parameter 'psi': the function must be vectorised and return finite values > 0")
            if params:
                raise ParameterError("parameter 'psi_params' is only for a named psi family")
        else:
            if self.psi not in PSI_FAMILIES:
                raise ParameterError(
                    f"parameter 'psi': unknown family {self.psi!r} (choose from {', '.join(PSI_FAMILIES)})"
                )
            need = PSI_FAMILIES[self.psi]
            unknown = set(params) - set(need)
            if unknown:
                raise ParameterError(f"parameter 'psi_params': unknown key(s) {sorted(unknown)} for family {self.psi!r}")
            missing = set(need) - set(params)
            if missing:
                raise ParameterError(f"parameter 'psi_params': family {self.psi!r} needs {sorted(missing)}")
            for key in need:
                params[key] = real(f"psi_params.{key}", params[key])
            if self.psi in ("quadratic", "backstop") and params["a"] < 0:
                raise ParameterError(f"parameter 'psi_params.a' must be >= 0 for the {self.psi} family (Psi > 0)")
        object.__setattr__(self, "psi_params", params)

    # ---- derived quantities -------------------------------------------------------------
    @property
    def delta_tilde(self) -> float:
        """Dimensionless noise delta * tau0 / x0**2."""
        return self.delta * self.tau0 / self.x0**2

    @classmethod
    def from_delta_tilde(cls, *, x0: float, tau0: float, delta_tilde: float, eps: float, r0: float,
                         r1: float, r10: float = 0.0, psi="constant", psi_params=None) -> "LangevinParams":
        """Build from the dimensionless noise ``delta_tilde = delta tau0 / x0^2`` instead of ``delta``.

        Examples
        --------
        >>> p = LangevinParams.from_delta_tilde(x0=90.0, tau0=0.05, delta_tilde=0.075, eps=800.0, r0=1.0, r1=1.5)
        >>> round(p.delta, 3)
        12150.0
        """
        dt_ = real("delta_tilde", delta_tilde, positive=True)
        x0_ = real("x0", x0, positive=True)
        tau0_ = real("tau0", tau0, positive=True)
        return cls(x0=x0_, tau0=tau0_, delta=dt_ * x0_**2 / tau0_, eps=eps, r0=r0, r1=r1, r10=r10,
                   psi=psi, psi_params=dict(psi_params or {}))

    @property
    def psi_code(self) -> int:
        """Integer code of the Psi family for compiled kernels (3 means a Python callable)."""
        return _PSI_CODES["callable" if callable(self.psi) else self.psi]

    @property
    def psi_a(self) -> float:
        """The family parameter ``a`` (0 for families without one)."""
        return float(self.psi_params.get("a", 0.0))

    def psi_of(self, x) -> np.ndarray:
        """Psi(x) (dimensionless) at flow rates ``x`` (m_L/s)."""
        x = np.asarray(x, float)
        if callable(self.psi):
            return np.asarray(self.psi(x), float)
        return _psi_eval(self.psi, self.psi_a, x / self.x0)

    def f(self, x) -> np.ndarray:
        """Drift f(x), (m_L/s)/s."""
        x = np.asarray(x, float)
        return -(x**2) * (x - self.x0) * self.psi_of(x) / (self.tau0 * self.x0**2)

    def g(self, x) -> np.ndarray:
        """Multiplicative noise g(x) = delta x/x0 for x > 0, else 0; (m_L/s)^2/s."""
        x = np.asarray(x, float)
        return np.where(x > 0, self.delta * x / self.x0, 0.0)

    def gamma0(self, x) -> np.ndarray:
        """Switching rate y: 0 -> 1, 1/s."""
        x = np.asarray(x, float)
        return np.where(x > 0, self.r0 * x / self.x0, 0.0)

    def gamma1(self, x) -> np.ndarray:
        """Switching rate y: 1 -> 0, 1/s."""
        x = np.asarray(x, float)
        return np.where(x > 0, self.r10 + self.r1 * x / self.x0, 0.0)

    def replace(self, **changes) -> "LangevinParams":
        """A copy with some fields changed (validated again)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return LangevinParams(**values)

    # ---- TOML ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The parameters as a TOML-ready dict (keys x0, tau0, delta, eps, r0, r1, r10, psi)."""
        if callable(self.psi):
            raise ParameterError("parameter 'psi': a Python callable cannot be written to TOML; use a named family")
        out = {k: getattr(self, k) for k in _KEYS}
        out["psi"] = {"family": self.psi, **self.psi_params}
        return out

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "parameters") -> "LangevinParams":
        """Build from a dict with the keys of :meth:`to_dict` (``psi`` and ``r10`` optional).

        ``delta_tilde`` may be given instead of ``delta``.
        """
        data = dict(data)
        allowed = set(_KEYS) | {"psi", "delta_tilde"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ParameterError(f"{source}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")
        psi = data.pop("psi", "constant")
        if isinstance(psi, dict):
            psi = dict(psi)
            family = psi.pop("family", "constant")
            psi_params = psi
        elif isinstance(psi, str):
            family, psi_params = psi, {}
        else:
            raise ParameterError(f"{source}: key 'psi' must be a family name or a table with 'family'")
        required = {"x0", "tau0", "eps", "r0", "r1"}
        missing = sorted(required - set(data))
        if "delta" not in data and "delta_tilde" not in data:
            missing.append("delta")
        if missing:
            raise ParameterError(f"{source}: missing key(s) {', '.join(missing)}")
        try:
            if "delta_tilde" in data:
                if "delta" in data:
                    raise ParameterError(f"{source}: give either 'delta' or 'delta_tilde', not both")
                return cls.from_delta_tilde(psi=family, psi_params=psi_params, **data)
            return cls(psi=family, psi_params=psi_params, **data)
        except ParameterError as exc:
            if str(exc).startswith(source):
                raise
            raise ParameterError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, path) -> "LangevinParams":
        """Read parameters from a TOML file (flat keys, optional ``[psi]`` table)."""
        from ..io._toml import load_toml

        return cls.from_dict(load_toml(path), source=str(path))

    def toml_text(self, comments=None) -> str:
        """The parameters as TOML text, after ``comments`` (lines starting with ``#``; default a
        one-line header with the units)."""
        d = self.to_dict()
        lines = list(comments) if comments is not None else \
            ["# hopperflow Langevin parameters (units: m_L/s, s, (m_L/s)^2/s, 1/s)"]
        for k in _KEYS:
            lines.append(f"{k} = {d[k]!r}")
        lines.append("")
        lines.append("[psi]")
        lines.append(f'family = "{d["psi"]["family"]}"')
        for k, v in d["psi"].items():
            if k != "family":
                lines.append(f"{k} = {float(v)!r}")
        return "\n".join(lines) + "\n"

    def to_toml(self, path, *, comments=None) -> Path:
        """Write the parameters to a TOML file atomically (after ``comments``, see
        :meth:`toml_text`); returns the path."""
        from ..io._atomic import atomic_path

        path = Path(path)
        with atomic_path(path) as tmp:
            tmp.write_text(self.toml_text(comments))
        return path
