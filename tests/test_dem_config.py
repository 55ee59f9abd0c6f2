"""The virtual hopper's configuration: defaults, TOML round trip, unknown keys, domains (no LAMMPS)."""
import math

import pytest

from hopperflow.dem.config import DEMConfig, default_dem_config, load_dem_config
from hopperflow.errors import DataFileError, ParameterError


def test_shipped_default_is_the_dataclass_default():
    assert default_dem_config() == DEMConfig()


def test_toml_round_trip(tmp_path):
    cfg = DEMConfig().replace(cell={"outlet_width": 2.5, "wedge_angle_deg": 30.0},
                              output={"y_up": False}, grains={"n_grains": 321})
    p = tmp_path / "c.toml"
    p.write_text(cfg.to_toml())
    assert load_dem_config(p) == cfg


@pytest.mark.parametrize("text, needle", [
    ("[cell]\noutlet_widht = 3.0\n", "cell.outlet_widht"),
    ("[cel]\noutlet_width = 3.0\n", "[cel]"),
    ("[grains]\nn_grains = 10.5\n", "grains.n_grains"),
    ("[output]\ny_up = 1\n", "output.y_up"),
    ("[contact]\nkn = 'soft'\n", "contact.kn"),
    ("[cell]\noutlet_width = 31.0\n", "cell.outlet_width"),
    ("[contact]\nrestitution = 1.2\n", "contact.restitution"),
])
def test_bad_keys_and_values_name_the_key(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ParameterError) as exc:
        load_dem_config(p)
    assert needle in str(exc.value)
    assert "\n" not in str(exc.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(DataFileError):
        load_dem_config(tmp_path / "missing.toml")
    p = tmp_path / "x.toml"
    p.write_text("[cell\n")
    with pytest.raises(DataFileError):
        load_dem_config(p)


def test_timestep_is_a_fraction_of_the_contact_time_and_divides_a_frame():
    cfg = DEMConfig()
    spf = cfg.steps_per_frame()
    assert spf == math.ceil((1 / 130) / (cfg.contact_time() / cfg.contact.steps_per_contact))
    assert cfg.timestep() * spf == pytest.approx(1 / 130, rel=1e-12)
    assert cfg.timestep() <= cfg.contact_time() / cfg.contact.steps_per_contact
    # restitution of the reference d_M-d_M pair, from the damped oscillator in closed form
    m = cfg.masses()[1] / 2
    g = cfg.damping_gamma()
    w = math.sqrt(cfg.contact.kn / m - g * g / 4)
    assert math.exp(-g * math.pi / (2 * w)) == pytest.approx(cfg.contact.restitution, rel=1e-10)


def test_mass_by_area():
    m = DEMConfig().masses()
    assert m[0] / m[2] == pytest.approx((6.0 / 8.6) ** 2)
    assert m[1] / m[2] == pytest.approx((7.4 / 8.6) ** 2)
