"""Tests of atmos_warp.spectrum: the CIE table, XYZ <-> sRGB, the integration weights, and
a check against real measured sky spectra (../shared/data/kider2014)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest

from atmos_warp import spectrum
from atmos_warp.errors import ParameterError
from atmos_warp.parameters import RGB_WAVELENGTHS_NM, SPECTRAL_WAVELENGTHS_NM, earth

SPECTRAL = np.array(SPECTRAL_WAVELENGTHS_NM)  # 360, 370, ..., 820 nm
RGB = np.array(RGB_WAVELENGTHS_NM)  # 680, 550, 440 nm
D65_XYZ = np.array([0.9505, 1.0, 1.089])


def _dense_integral(function) -> np.ndarray:
    """XYZ of a continuous spectrum, by a 0.01 nm trapezoid rule: the reference for the others."""
    grid = np.linspace(360.0, 830.0, 47001)
    return np.trapezoid(spectrum.cie_1931_color_matching(grid) * function(grid)[:, None], grid, axis=0)


# --------------------------------------------------------------------- the CIE table
def test_cie_table_has_95_rows_at_5_nm_from_360_to_830():
    table = spectrum.cie_1931_color_matching_table()
    assert table.shape == (95, 4)
    np.testing.assert_array_equal(table[:, 0], np.arange(360.0, 831.0, 5.0))
    # ybar peaks at 1 at 555 nm; xbar at 1.0622 at 600 nm; zbar at 1.7826 at 445 nm.
    assert table[np.argmax(table[:, 2]), 0] == 555.0 and table[:, 2].max() == 1.0
    assert table[np.argmax(table[:, 1]), 0] == 600.0 and table[:, 1].max() == pytest.approx(1.0622)
    assert table[np.argmax(table[:, 3]), 0] == 445.0 and table[:, 3].max() == pytest.approx(1.7826)


def test_cie_functions_integrate_to_the_known_sums():
    # The CIE 1931 functions each integrate to about 106.86 nm over 360-830 nm (ybar: 106.857).
    one_nm = spectrum.cie_1931_color_matching(np.arange(360.0, 831.0, 1.0)).sum(axis=0)
    np.testing.assert_allclose(one_nm, [106.86, 106.86, 106.86], atol=0.04)
    assert one_nm[1] == pytest.approx(106.857, abs=2e-3)
    # The 5 nm table itself, as a Riemann sum, gives the same to 0.01 %.
    five_nm = 5.0 * spectrum.cie_1931_color_matching_table()[:, 1:].sum(axis=0)
    np.testing.assert_allclose(five_nm, one_nm, rtol=1e-4)


def test_cie_functions_interpolate_linearly_and_vanish_outside_360_830():
    values = spectrum.cie_1931_color_matching([357.5, 359.99, 552.5, 830.01, 1000.0])
    assert values.shape == (5, 3)
    np.testing.assert_array_equal(values[[0, 1, 3, 4]], 0.0)
    table = spectrum.cie_1931_color_matching_table()
    np.testing.assert_allclose(values[2], 0.5 * (table[38, 1:] + table[39, 1:]))  # 550 and 555 nm
    assert spectrum.cie_1931_color_matching(np.zeros((2, 4))).shape == (2, 4, 3)


# --------------------------------------------------------------------- XYZ <-> sRGB
def test_d65_white_is_srgb_white():
    np.testing.assert_allclose(spectrum.XYZ_TO_LINEAR_SRGB @ D65_XYZ, [1.0, 1.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(spectrum.LINEAR_SRGB_TO_XYZ @ [1.0, 1.0, 1.0], D65_XYZ, atol=1e-3)
    np.testing.assert_allclose(spectrum.XYZ_TO_LINEAR_SRGB @ spectrum.LINEAR_SRGB_TO_XYZ, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(spectrum.LINEAR_SRGB_LUMINANCE_WEIGHTS, [0.2126, 0.7152, 0.0722], atol=2e-4)
    assert spectrum.linear_srgb_to_luminance([[1.0, 1.0, 1.0]]) == pytest.approx([1.0], abs=1e-3)


def test_srgb_transfer_function_known_values():
    np.testing.assert_allclose(
        spectrum.srgb_encode([0.0, 0.0031308, 0.5, 1.0]), [0.0, 0.04045, 0.735357, 1.0], atol=2e-6
    )
    np.testing.assert_allclose(spectrum.srgb_decode([0.04045, 0.5, 1.0]), [0.0031308, 0.214041, 1.0], atol=2e-6)
    # Linear segment below the knee: 12.92 c.
    assert spectrum.srgb_encode(0.001) == pytest.approx(0.01292)


def test_srgb_encode_decode_round_trip_any_shape_sign_and_range():
    linear = np.concatenate([np.linspace(-2.0, 4.0, 6001), np.geomspace(1e-7, 1e3, 1001)]).reshape(1, -1, 2)
    encoded = spectrum.srgb_encode(linear)
    assert encoded.shape == linear.shape
    assert np.all(np.diff(spectrum.srgb_encode(np.linspace(0.0, 4.0, 4001))) > 0)  # monotonic
    np.testing.assert_allclose(spectrum.srgb_decode(encoded), linear, rtol=1e-12, atol=1e-15)
    # float32 images stay float32.
    image = np.random.default_rng(0).random((4, 5, 3), dtype=np.float32)
    assert spectrum.srgb_encode(image).dtype == np.float32
    np.testing.assert_allclose(spectrum.srgb_decode(spectrum.srgb_encode(image)), image, rtol=1e-5, atol=1e-7)


# --------------------------------------------------------------------- the integration weights
def test_equal_energy_spectrum_has_chromaticity_one_third():
    assert spectrum.conversion_method(SPECTRAL) == "cie-integral"
    xyz = spectrum.spectral_radiance_to_xyz_matrix(SPECTRAL) @ np.ones(SPECTRAL.size)
    np.testing.assert_allclose(spectrum.xyz_to_chromaticity(xyz), [1 / 3, 1 / 3], atol=0.005)
    # A constant spectrum is reconstructed exactly: XYZ = the integrals of the CMFs.
    np.testing.assert_allclose(xyz, _dense_integral(np.ones_like), rtol=1e-6)


def test_integral_weights_are_exact_for_piecewise_linear_spectra_on_any_grid():
    # An irregular, unsorted grid covering 360-830 nm: a linear ramp is reconstructed exactly.
    wavelengths = np.array([830.0, 360.0, 371.3, 402.0, 455.5, 480.0, 533.3, 560.0, 611.0, 640.0, 702.7, 790.0])
    ramp = lambda lam: 1.0 + (lam - 360.0) / 100.0  # noqa: E731
    xyz = spectrum.spectral_radiance_to_xyz(ramp(wavelengths), wavelengths)
    np.testing.assert_allclose(xyz, _dense_integral(ramp), rtol=1e-6)


def test_columns_follow_the_order_of_the_wavelengths():
    forward = spectrum.spectral_radiance_to_linear_srgb_matrix(RGB)
    backward = spectrum.spectral_radiance_to_linear_srgb_matrix(RGB[::-1])
    np.testing.assert_allclose(forward, backward[:, ::-1], rtol=1e-14)
    assert forward.shape == (3, 3)
    assert spectrum.spectral_radiance_to_xyz_matrix(SPECTRAL).shape == (3, 47)


def test_srgb_matrix_is_xyz_to_srgb_times_xyz_matrix():
    for wavelengths in (SPECTRAL, RGB):
        np.testing.assert_allclose(
            spectrum.spectral_radiance_to_linear_srgb_matrix(wavelengths),
            spectrum.XYZ_TO_LINEAR_SRGB @ spectrum.spectral_radiance_to_xyz_matrix(wavelengths),
            rtol=1e-14,
        )


def test_few_wavelengths_use_the_lambda_minus_3_reconstruction():
    assert spectrum.conversion_method(RGB) == "sparse-lambda-3"
    assert spectrum.conversion_method(np.linspace(400.0, 680.0, 9)) == "sparse-lambda-3"
    assert spectrum.conversion_method(np.linspace(400.0, 680.0, 10)) == "cie-integral"
    np.testing.assert_allclose(
        spectrum.spectral_radiance_to_linear_srgb_matrix(RGB), spectrum.three_wavelength_to_linear_srgb_matrix(RGB)
    )


def test_three_wavelengths_reproduce_a_lambda_minus_3_spectrum_exactly():
    # The reconstruction is built on the lambda^-3 law, so such a spectrum comes out exact;
    # a plain linear interpolation of 3 samples would be 4.5 % too bright.
    law = lambda lam: (lam / 550.0) ** -3.0  # noqa: E731
    srgb = spectrum.three_wavelength_to_linear_srgb_matrix(RGB) @ law(RGB)
    np.testing.assert_allclose(srgb, spectrum.XYZ_TO_LINEAR_SRGB @ _dense_integral(law), rtol=1e-6)


def test_three_wavelengths_give_the_colour_of_a_rayleigh_spectrum():
    rayleigh = lambda lam: (lam / 550.0) ** -4.0  # noqa: E731
    full = spectrum.spectral_radiance_to_xyz(rayleigh(SPECTRAL), SPECTRAL)
    sparse = spectrum.LINEAR_SRGB_TO_XYZ @ spectrum.spectral_radiance_to_linear_srgb(rayleigh(RGB), RGB)
    np.testing.assert_allclose(spectrum.xyz_to_chromaticity(sparse), spectrum.xyz_to_chromaticity(full), atol=0.01)
    assert sparse[1] == pytest.approx(full[1], rel=0.02)


def test_sunlight_with_lambda_power_zero_is_flat_between_and_beyond_samples():
    flat = spectrum.three_wavelength_to_linear_srgb_matrix(RGB, lambda_power=0.0) @ np.ones(3)
    np.testing.assert_allclose(flat, spectrum.XYZ_TO_LINEAR_SRGB @ _dense_integral(np.ones_like), rtol=1e-6)


def test_luminance_is_683_times_y():
    radiance = np.ones((2, SPECTRAL.size))
    luminance = spectrum.luminance_cd_m2(radiance, SPECTRAL)
    assert luminance.shape == (2,)
    np.testing.assert_allclose(luminance, 683.0 * 106.857, rtol=1e-3)
    srgb = spectrum.spectral_radiance_to_linear_srgb(radiance, SPECTRAL)
    np.testing.assert_allclose(683.0 * spectrum.linear_srgb_to_luminance(srgb), luminance, rtol=1e-12)


def test_bruneton_factors():
    # With a flat sun and p = 0, k_c is 683 times the integral of that channel's sRGB CMF.
    flat = spectrum.bruneton_radiance_to_luminance_factors(SPECTRAL, np.ones(SPECTRAL.size), 0.0)
    expected = 683.0 * spectrum.XYZ_TO_LINEAR_SRGB @ _dense_integral(np.ones_like)
    np.testing.assert_allclose(flat, expected, rtol=2e-3)  # his 1 nm rectangle sum
    # With p = -3 each channel is exact for a lambda^-3 sky.
    sky = spectrum.bruneton_radiance_to_luminance_factors(SPECTRAL, np.ones(SPECTRAL.size), -3.0)
    law = lambda lam: (lam / 550.0) ** -3.0  # noqa: E731
    expected = 683.0 * spectrum.XYZ_TO_LINEAR_SRGB @ _dense_integral(law)
    np.testing.assert_allclose(sky * law(RGB), expected, rtol=2e-3)


def test_bruneton_factors_match_his_demo_constants():
    # SKY_ and SUN_SPECTRAL_RADIANCE_TO_LUMINANCE of Bruneton's demo (its 47-sample solar
    # spectrum, lambda power -3 and 0), as printed in the shaders it generates.
    solar = np.array(earth(SPECTRAL_WAVELENGTHS_NM).solar_irradiance_w_m2_nm)
    sky = spectrum.bruneton_radiance_to_luminance_factors(SPECTRAL, solar, -3.0)
    sun = spectrum.bruneton_radiance_to_luminance_factors(SPECTRAL, solar, 0.0)
    np.testing.assert_allclose(sky, [114974.916437, 71305.954816, 65310.548555], rtol=1e-8)
    np.testing.assert_allclose(sun, [98242.786222, 69954.398112, 66475.012354], rtol=1e-8)


def test_bad_wavelengths_and_shapes_are_reported():
    for bad in ([], [550.0, 550.0], [440.0, np.nan], [-1.0, 500.0], [[440.0, 550.0]], "abc"):
        with pytest.raises(ParameterError):
            spectrum.spectral_radiance_to_xyz_matrix(bad)
    with pytest.raises(ParameterError, match="last axis"):
        spectrum.luminance_cd_m2(np.ones((4, 5)), RGB)
    with pytest.raises(ParameterError, match="method"):
        spectrum.spectral_radiance_to_xyz_matrix(RGB, method="nearest")


def test_returned_matrices_are_independent_copies():
    matrix = spectrum.spectral_radiance_to_xyz_matrix(SPECTRAL)
    matrix[:] = 0.0
    assert spectrum.spectral_radiance_to_xyz_matrix(SPECTRAL).sum() > 0.0


# --------------------------------------------------------------------- real measured skies
def _kider_folder() -> Path:
    shared = Path(os.environ.get("ATMOS_WARP_SHARED", Path(__file__).resolve().parents[2] / "shared"))
    folder = shared / "data" / "kider2014"
    if not (folder / "samples_2013-09-24.csv").is_file():
        pytest.skip(f"the measured spectra are not at {folder} (set ATMOS_WARP_SHARED)")
    return folder


def _kider_samples():
    """(wavelengths, spectra, sample rows), the spectra matched to the rows by capture and index."""
    folder = _kider_folder()
    with open(folder / "spectra_5nm_2013-09-24.csv", newline="") as file:
        spectra_rows = list(csv.DictReader(file))
    with open(folder / "samples_2013-09-24.csv", newline="") as file:
        samples = list(csv.DictReader(file))
    columns = [name for name in spectra_rows[0] if name.startswith("L")]
    wavelengths = np.array([float(name[1:]) for name in columns])
    by_key = {(row["capture"], row["sample_index"]): row for row in spectra_rows}
    spectra = np.array([[float(by_key[(s["capture"], s["sample_index"])][c]) for c in columns] for s in samples])
    return wavelengths, spectra, samples


def _columns(rows, names):
    return np.array([[float(row[name]) for name in names] for row in rows])


def test_measured_spectra_reproduce_the_published_xyz_luminance_and_srgb():
    wavelengths, spectra, samples = _kider_samples()
    assert wavelengths[0] == 350.0 and wavelengths[-1] == 1000.0 and len(samples) == 405
    assert spectrum.conversion_method(wavelengths) == "cie-integral"
    xyz = spectrum.spectral_radiance_to_xyz(spectra, wavelengths)
    # Asked: within 2 %; the 5 nm box means give 0.06 %, so hold them to 0.5 %.
    np.testing.assert_allclose(xyz, _columns(samples, "XYZ"), rtol=0.005)
    np.testing.assert_allclose(
        spectrum.luminance_cd_m2(spectra, wavelengths), _columns(samples, ["luminance_cd_m2"])[:, 0], rtol=0.02
    )
    srgb = spectrum.spectral_radiance_to_linear_srgb(spectra, wavelengths)
    np.testing.assert_allclose(srgb, _columns(samples, ["R_lin", "G_lin", "B_lin"]), rtol=0.02)


def test_three_measured_wavelengths_give_the_colour_of_the_measured_sky():
    # A real sky sampled only at 440, 550 and 680 nm (as the RGB model is): the lambda^-3
    # reconstruction recovers its luminance to 4 % and its chromaticity to 0.015.
    _, _, samples = _kider_samples()
    three = _columns(samples, ["L680", "L550", "L440"])
    xyz = three @ spectrum.spectral_radiance_to_xyz_matrix(RGB).T
    measured = _columns(samples, "XYZ")
    chromaticity_error = np.abs(spectrum.xyz_to_chromaticity(xyz) - spectrum.xyz_to_chromaticity(measured))
    assert chromaticity_error.max() < 0.015
    np.testing.assert_allclose(xyz[:, 1], measured[:, 1], rtol=0.04)


# --------------------------------------------------------------------- wavelengths without colour
@pytest.mark.parametrize("wavelengths", [[900.0, 1600.0, 2500.0], [850.0], [100.0, 200.0, 300.0, 359.0]])
def test_wavelengths_with_no_sample_in_the_colour_matching_range_make_no_colour(wavelengths):
    # Before, infrared samples gave a bright blue sky (the lambda^-3 extrapolation into the visible).
    for convert in (
        spectrum.spectral_radiance_to_linear_srgb_matrix,
        spectrum.spectral_radiance_to_xyz_matrix,
        spectrum.three_wavelength_to_linear_srgb_matrix,
        lambda w: spectrum.luminance_cd_m2(np.ones(len(w)), w),
    ):
        with pytest.raises(ParameterError) as error:
            convert(wavelengths)
        assert "no sample in the colour matching range [360, 830] nm" in str(error.value)
        assert str(wavelengths[0]) in str(error.value)


def test_one_sample_inside_the_colour_matching_range_is_enough():
    assert spectrum.check_colour_wavelengths([830.0, 900.0, 2500.0]).tolist() == [830.0, 900.0, 2500.0]
    matrix = spectrum.spectral_radiance_to_linear_srgb_matrix([360.0, 1000.0])
    assert np.all(np.isfinite(matrix))
