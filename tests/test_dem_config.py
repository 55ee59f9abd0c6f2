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
    ("[vibration]\nbackground_direction = 'diagonal'\n", "vibration.background_direction"),
    ("[vibration]\nbackground_direction = 1\n", "vibration.background_direction"),
    ("[vibration]\nbackground_spectrum = 'white'\n", "vibration.background_spectrum"),
    ("[vibration]\nbackground_band = [60.0, 5.0]\n", "vibration.background_band"),
    ("[vibration]\nbackground_band = [0.0, 5.0]\n", "vibration.background_band"),
    ("[vibration]\nbackground_band = [5.0]\n", "vibration.background_band"),
    ("[vibration]\nbackground_components = 0\n", "vibration.background_components"),
    ("[vibration]\nbackground_components = 65\n", "vibration.background_components"),
    ("[vibration]\nbackground_components = 2.5\n", "vibration.background_components"),
    ("[protocol]\nrestart = 'fresh'\n", "protocol.restart"),
    ("[protocol]\nrestart = true\n", "protocol.restart"),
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


# ---- the screen's mechanisms (issue 15): background direction and spectrum, the restart protocol


def test_new_options_default_to_the_old_behaviour():
    v = DEMConfig().vibration
    assert (v.background_direction, v.background_spectrum) == ("angle", "sine")
    assert DEMConfig().protocol.restart == "checkpoint"


def test_new_options_round_trip(tmp_path):
    cfg = DEMConfig().replace(
        vibration={"background_direction": "both", "background_spectrum": "broadband",
                   "background_band": [2.0, 40.0], "background_components": 8},
        protocol={"restart": "previous_arch"})
    p = tmp_path / "c.toml"
    p.write_text(cfg.to_toml())
    back = load_dem_config(p)
    assert back == cfg and back.vibration.background_band == (2.0, 40.0)


def test_broadband_noise_is_seeded_flat_and_has_the_sines_power():
    import numpy as np

    from hopperflow.dem.hopper import VirtualHopper

    cfg = DEMConfig().replace(vibration={"background_spectrum": "broadband", "background_direction": "both",
                                         "background_gamma": 0.1, "background_band": [5.0, 60.0],
                                         "background_components": 24})
    a = VirtualHopper(cfg, np.random.default_rng(3))
    b = VirtualHopper(cfg, np.random.default_rng(3))
    a.noise, b.noise = a._draw_noise(), b._draw_noise()
    assert a.noise == b.noise and set(a.noise) == {"x", "y"}
    assert a.noise["x"]["freq"] != a.noise["y"]["freq"]  # independent axes
    f = np.array(a.noise["x"]["freq"])
    edges = np.linspace(5.0, 60.0, 25)
    assert ((f >= edges[:-1]) & (f < edges[1:])).all()  # one per slice: flat in the band
    t = np.arange(0, 200.0, 1e-3)
    s = a.background_signal(t)["x"]
    assert np.sqrt(np.mean(s ** 2)) == pytest.approx(0.1 * 9.81 / np.sqrt(2), rel=0.05)
