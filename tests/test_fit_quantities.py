"""The fit's quantities (fit/quantities.py): exact maps onto the kernel keys, bounds, priors and their files."""

import json
import math

import numpy as np
import pytest

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import earth
from atmos_warp.reference import vertical_optical_depth_exponential
from fit.quantities import DEFAULT_FREE, EARTH_PRIOR, QUANTITIES, QuantityMap, load_prior, parse_free, quantities_of


def test_earth_defaults_are_reproduced_exactly_by_their_quantities():
    base = earth()
    values = QuantityMap(base, tuple(QUANTITIES)).kernel_values({})
    for key, value in values.items():
        np.testing.assert_allclose(np.asarray(value), base.to_dict()[key], rtol=1e-12, err_msg=key)
    q = quantities_of(base)
    assert q["surface_pressure_pa"] == pytest.approx(101325.0, rel=1e-12)
    assert q["ozone_column_du"] == pytest.approx(300.0, rel=1e-12)
    assert q["aerosol_optical_depth_550nm"] == pytest.approx(4.44e-6 * 1200 * (1 - math.exp(-60000 / 1200)), rel=1e-9)


def test_aerosol_optical_depth_and_angstrom_exponent_map_onto_the_vertical_optical_depth():
    base = earth([440.0, 550.0, 680.0])
    chosen = {"aerosol_optical_depth_550nm": 0.3, "angstrom_exponent": 1.3, "aerosol_single_scattering_albedo": 0.9,
              "mie_scale_height_m": 2500.0, "ozone_column_du": 350.0, "surface_pressure_pa": 90000.0,
              "rayleigh_scale_height_m": 7200.0}
    fitted = QuantityMap(base, tuple(chosen)).parameters(chosen)
    depth = vertical_optical_depth_exponential(np.asarray(fitted.mie_extinction_per_m), 2500.0, 60000.0)
    np.testing.assert_allclose(depth, 0.3 * (np.array([440.0, 550.0, 680.0]) / 550.0) ** -1.3, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(fitted.mie_scattering_per_m) / np.asarray(fitted.mie_extinction_per_m), 0.9, rtol=1e-12)
    rayleigh = vertical_optical_depth_exponential(np.asarray(fitted.rayleigh_scattering_per_m), 7200.0, 60000.0)
    standard = vertical_optical_depth_exponential(np.asarray(base.rayleigh_scattering_per_m), 8000.0, 60000.0)
    np.testing.assert_allclose(rayleigh, standard * 90000.0 / 101325.0, rtol=1e-12)
    back = quantities_of(fitted)
    for name, value in chosen.items():
        assert back[name] == pytest.approx(value, rel=1e-9), name


def test_solver_coordinates_round_trip_and_bound_the_values():
    for q in QUANTITIES.values():
        low, high = q.coordinate_bounds
        assert float(q.value_of(low)) == pytest.approx(q.bounds[0], rel=1e-12)
        assert float(q.value_of(high)) == pytest.approx(q.bounds[1], rel=1e-12)
        middle = 0.5 * sum(q.clear_sky_range)
        assert float(q.value_of(q.coordinate_of(middle))) == pytest.approx(middle, rel=1e-12)


def test_every_clear_sky_range_lies_inside_its_bounds_and_is_the_prior_95_percent_interval():
    for q in QUANTITIES.values():
        low, high = q.clear_sky_range
        assert q.bounds[0] < low < high < q.bounds[1], q.name
        mean, sd = EARTH_PRIOR.mean_and_sd(q.name)
        assert float(q.prior_residual(low, mean, sd)) == pytest.approx(-2.0)
        assert float(q.prior_residual(high, mean, sd)) == pytest.approx(2.0)
        assert q.source


def test_free_names_are_checked():
    assert parse_free(",".join(DEFAULT_FREE)) == DEFAULT_FREE
    with pytest.raises(OptionError, match="'mie_optical_depth' is not a fit quantity"):
        parse_free("mie_optical_depth")
    with pytest.raises(OptionError, match="named twice"):
        parse_free("mie_phase_g,mie_phase_g")


def test_prior_files_give_their_own_ranges_and_bad_ones_one_clear_error(tmp_path):
    good = tmp_path / "prior.json"
    good.write_text(json.dumps({"aerosol_optical_depth_550nm": [0.05, 0.2]}))
    prior = load_prior(str(good))
    assert prior.mean_and_sd("aerosol_optical_depth_550nm")[1] == pytest.approx(math.log(4.0) / 4)
    assert prior.mean_and_sd("mie_phase_g") is None
    assert load_prior("none").ranges == {}
    cases = {
        "unknown.json": ({"aerosol_depth": [0.05, 0.2]}, "unknown quantity 'aerosol_depth'"),
        "inverted.json": ({"mie_phase_g": [0.8, 0.6]}, "inverted or empty"),
        "shape.json": ({"mie_phase_g": 0.7}, r"must be \[low, high\]"),
        "outside.json": ({"ground_albedo": [0.0, 0.5]}, "inside the bounds"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / name
        path.write_text(json.dumps(content))
        with pytest.raises(InputFileError, match=message):
            load_prior(str(path))
    with pytest.raises(InputFileError, match="no such file"):
        load_prior(str(tmp_path / "missing.json"))


def test_the_earth_defaults_are_inside_every_clear_sky_range_they_reach_up_to_rounding():
    """Bruneton's grey aerosol gives an Angstrom exponent of about -1e-14: the range's end, not outside it
    (else every fit from the defaults whose Angstrom exponent stays put started the multi-start)."""
    alpha = quantities_of(earth())["angstrom_exponent"]
    assert abs(alpha) < 1e-9
    assert QUANTITIES["angstrom_exponent"].is_clear_sky(alpha)
    assert not QUANTITIES["angstrom_exponent"].is_clear_sky(-1e-3)
