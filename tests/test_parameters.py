"""The parameter set: presets, JSON round trip, and clear errors for bad values."""

import json
import math

import pytest

from atmos_warp.errors import InputFileError, ParameterError
from atmos_warp.parameters import KEYS, SPECTRAL_WAVELENGTHS_NM, AtmosphereParameters, earth, hillaire_earth, preset


def test_earth_is_brunetons_demo_earth():
    p = earth()
    assert p.wavelengths_nm == (680.0, 550.0, 440.0)
    assert p.solar_irradiance_w_m2_nm == pytest.approx((1.474, 1.8504, 1.91198))
    assert p.rayleigh_scattering_per_m == pytest.approx((5.80234e-6, 1.35578e-5, 3.31e-5), rel=1e-5)
    assert p.mie_scattering_per_m == pytest.approx((3.996e-6,) * 3)
    assert p.mie_extinction_per_m == pytest.approx((4.44e-6,) * 3)
    assert p.ozone_absorption_per_m == pytest.approx((6.4972e-7, 1.8809e-6, 8.5017e-8), rel=1e-4)
    assert (p.rayleigh_scale_height_m, p.mie_scale_height_m, p.mie_phase_g) == (8000.0, 1200.0, 0.8)
    assert (p.bottom_radius_m, p.top_radius_m, p.sun_angular_radius_rad) == (6_360_000.0, 6_420_000.0, 0.004675)
    assert p.mu_s_min == pytest.approx(math.cos(math.radians(102)), abs=1e-6)


def test_spectral_earth_matches_brunetons_spectral_table(shared_data):
    import csv

    rows = list(csv.DictReader(open(shared_data / "peer/bruneton2017/params_spectral.csv")))
    p = earth(SPECTRAL_WAVELENGTHS_NM)
    assert p.n_wavelengths == 47
    for i, row in enumerate(rows):
        assert p.solar_irradiance_w_m2_nm[i] == pytest.approx(float(row["solar_irradiance_W_m2_nm"]), rel=1e-12)
        assert p.rayleigh_scattering_per_m[i] == pytest.approx(float(row["rayleigh_scattering_per_m"]), rel=1e-9)
        assert p.ozone_absorption_per_m[i] == pytest.approx(float(row["absorption_extinction_per_m"]), rel=1e-12)


def test_json_round_trip_and_presets(tmp_path):
    for name in ("earth", "earth-spectral", "hillaire"):
        p = preset(name)
        path = tmp_path / f"{name}.json"
        p.save(path)
        assert AtmosphereParameters.load(path) == p
    assert hillaire_earth().top_radius_m == 6_460_000.0


def test_scalar_broadcasts_to_every_wavelength():
    assert earth().replace(ground_albedo=0.3).ground_albedo == (0.3, 0.3, 0.3)


@pytest.mark.parametrize(
    "change,words",
    [
        ({"rayleigh_scale_height_m": -5.0}, ["rayleigh_scale_height_m", "-5.0", "[1, 1e+06]"]),
        ({"top_radius_m": 6_000_000.0}, ["top_radius_m", "bottom_radius_m"]),
        ({"mie_phase_g": 1.0}, ["mie_phase_g", "(-1, 1)"]),
        ({"ground_albedo": [0.1, 0.2]}, ["ground_albedo", "2 values", "3"]),
        ({"mie_scattering_per_m": 1e-5}, ["mie_scattering_per_m", "mie_extinction_per_m"]),
        ({"ground_albedo": 1.5}, ["ground_albedo", "1.5", "[0, 1]"]),
        ({"mie_phase_g": "a lot"}, ["mie_phase_g", "not a number"]),
    ],
)
def test_bad_values_name_the_key_the_value_and_the_range(change, words):
    with pytest.raises(ParameterError) as error:
        earth().replace(**change)
    for word in words:
        assert word in str(error.value)


def test_unknown_and_missing_keys_are_named(tmp_path):
    data = earth().to_dict()
    data["rayleigh_height"] = 8000
    del data["mie_phase_g"]
    with pytest.raises(ParameterError, match="unknown key.*rayleigh_height"):
        AtmosphereParameters.from_dict(data)
    del data["rayleigh_height"]
    with pytest.raises(ParameterError, match="missing key.*mie_phase_g"):
        AtmosphereParameters.from_dict(data)
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(InputFileError, match="not valid JSON"):
        AtmosphereParameters.load(bad)
    with pytest.raises(InputFileError, match="does not exist"):
        AtmosphereParameters.load(tmp_path / "missing.json")


def test_every_key_is_in_the_json():
    assert list(json.loads(earth().to_json())) == list(KEYS)


def test_the_json_and_the_wavelengths_option_accept_one_range():
    from app.options import parse_wavelengths
    from atmos_warp.errors import OptionError
    from atmos_warp.parameters import WAVELENGTH_RANGE_NM

    low, high = WAVELENGTH_RANGE_NM
    assert parse_wavelengths(f"{low:g},2500,{high:g}") == (low, 2500.0, high)
    assert earth((550.0, 2500.0, high)).wavelengths_nm == (550.0, 2500.0, high)
    for outside in (low - 1, high + 1):
        with pytest.raises(OptionError, match=r"\[100, 3000\] nm"):
            parse_wavelengths(f"550,{outside:g}")
        with pytest.raises(ParameterError, match=r"wavelengths_nm .* valid range is \[100, 3000\]"):
            earth().replace(wavelengths_nm=[550.0, 600.0, outside])
