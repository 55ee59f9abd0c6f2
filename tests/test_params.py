"""LangevinParams: validation, the model functions, TOML round trip, presets."""
from __future__ import annotations

import numpy as np
import pytest

from hopperflow.errors import DataFileError, ParameterError
from hopperflow.model.params import LangevinParams
from hopperflow.model.presets import load_params, load_preset, preset_names

BASE = dict(x0=90.0, tau0=0.05, delta=40.0, eps=800.0, r0=1.0, r1=1.5)


def test_model_functions():
    p = LangevinParams(**BASE)
    x = np.array([-10.0, 0.0, 45.0, 90.0, 180.0])
    np.testing.assert_allclose(p.f(x), -(x**2) * (x - 90.0) / (0.05 * 90.0**2))
    np.testing.assert_allclose(p.g(x), [0, 0, 20.0, 40.0, 80.0])
    np.testing.assert_allclose(p.gamma0(x), [0, 0, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(p.replace(r10=0.3).gamma1(x), [0, 0, 1.05, 1.8, 3.3])
    assert p.delta_tilde == pytest.approx(40.0 * 0.05 / 8100.0)
    q = LangevinParams.from_delta_tilde(x0=90.0, tau0=0.05, delta_tilde=p.delta_tilde, eps=800.0, r0=1.0, r1=1.5)
    assert q.delta == pytest.approx(40.0)


def test_psi_families_and_callables():
    p = LangevinParams(**BASE, psi="exponential", psi_params={"a": 0.5})
    np.testing.assert_allclose(p.psi_of([90.0, 180.0]), [1.0, np.exp(0.5)])
    q = LangevinParams(**BASE, psi=lambda x: 1 + (x / 90.0) ** 2)
    assert q.psi_code == 3 and q.psi_of(90.0) == pytest.approx(2.0)
    with pytest.raises(ParameterError, match="psi"):
        LangevinParams(**BASE, psi=lambda x: x - 50.0)
    with pytest.raises(ParameterError, match="unknown family"):
        LangevinParams(**BASE, psi="cubic")
    with pytest.raises(ParameterError, match="needs"):
        LangevinParams(**BASE, psi="quadratic")
    with pytest.raises(ParameterError, match="TOML"):
        q.to_dict()


@pytest.mark.parametrize("key, value", [("x0", 0.0), ("tau0", -1.0), ("delta", float("nan")), ("eps", -1.0), ("r1", "x")])
def test_bad_values_name_the_parameter(key, value):
    with pytest.raises(ParameterError, match=repr(key)):
        LangevinParams(**{**BASE, key: value})


def test_toml_round_trip_and_errors(tmp_path):
    p = LangevinParams(**BASE, r10=0.2, psi="quadratic", psi_params={"a": 0.3})
    path = p.to_toml(tmp_path / "p.toml")
    assert LangevinParams.from_toml(path) == p
    (tmp_path / "bad.toml").write_text("x0 = 90.0\ntau0 = 0.05\ndelta = 1\neps = 1\nr0 = 1\nr1 = 1\nspeed = 3\n")
    with pytest.raises(ParameterError, match="bad.toml: unknown key.*speed"):
        LangevinParams.from_toml(tmp_path / "bad.toml")
    (tmp_path / "miss.toml").write_text("x0 = 90.0\n")
    with pytest.raises(ParameterError, match="missing key"):
        LangevinParams.from_toml(tmp_path / "miss.toml")
    (tmp_path / "garbage.toml").write_text("x0 = = 3")
    with pytest.raises(DataFileError, match="not valid TOML"):
        LangevinParams.from_toml(tmp_path / "garbage.toml")
    (tmp_path / "dt.toml").write_text("x0 = 90.0\ntau0 = 0.05\ndelta_tilde = 0.01\neps = 1\nr0 = 1\nr1 = 1\n")
    assert LangevinParams.from_toml(tmp_path / "dt.toml").delta_tilde == pytest.approx(0.01)


def test_presets():
    with pytest.raises(ParameterError, match="unknown preset 'nope'"):
        load_preset("nope")
    with pytest.raises(ParameterError, match="exactly one"):
        load_params(None, None)
    for name in preset_names():
        assert isinstance(load_preset(name), LangevinParams)
