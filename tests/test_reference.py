"""Tests of atmos_warp.reference, the float64 table-free reference, against Bruneton's own values.

The test vectors in ../shared/data/peer/bruneton2017 come from Bruneton's CPU reference (double
precision, 47 wavelengths); their README gives the conventions. The measured errors are quoted
next to each tolerance, so that a regression shows up as a change of orders of magnitude.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from atmos_warp import reference as ref
from atmos_warp.parameters import SPECTRAL_WAVELENGTHS_NM, earth

PEER = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "peer" / "bruneton2017"
if not PEER.is_dir():  # The shared folder sits beside the repository (docs/conventions.md's ../shared).
    PEER = Path("/work/shared/data/peer/bruneton2017")

RGB_COLUMNS = ("680", "550", "440")
#: Indices of 680, 550, 440 nm in SPECTRAL_WAVELENGTHS_NM (360 + 10 i nm).
RGB_INDICES_IN_SPECTRAL = [SPECTRAL_WAVELENGTHS_NM.index(float(w)) for w in RGB_COLUMNS]


def load_csv(name: str) -> dict[str, np.ndarray]:
    path = PEER / name
    if not path.exists():
        pytest.fail(f"peer test vectors {path} are missing; they are part of the shared data")
    with path.open() as file:
        rows = list(csv.DictReader(file))
    return {key: np.array([float(row[key]) for row in rows]) for key in rows[0]}


def rgb(data: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.stack([data[f"{prefix}_{w}"] for w in RGB_COLUMNS], axis=-1)


def relative_error(value, expected) -> np.ndarray:
    return np.abs(np.asarray(value) - expected) / np.abs(expected)


@pytest.fixture(scope="module")
def params():
    return earth()


@pytest.fixture(scope="module")
def spectral_params():
    return earth(SPECTRAL_WAVELENGTHS_NM)


@pytest.fixture(scope="module")
def transmittance_data():
    return load_csv("transmittance_direct.csv")


# ------------------------------------------------------------------------------------ geometry


def test_distances_reach_the_boundaries(params):
    R, Rt = params.bottom_radius_m, params.top_radius_m
    r = np.array([R, R + 1000.0, R + 30e3, Rt - 1.0, Rt])
    mu = np.linspace(-1.0, 1.0, 41)[:, None]
    d_top = ref.distance_to_top_atmosphere_boundary(params, r, mu)
    end = np.sqrt(d_top**2 + 2 * r * mu * d_top + r**2)
    np.testing.assert_allclose(end, Rt, rtol=1e-12)
    np.testing.assert_allclose(ref.distance_to_top_atmosphere_boundary(params, r, 1.0), Rt - r, atol=1e-6)
    np.testing.assert_allclose(ref.distance_to_bottom_atmosphere_boundary(params, r, -1.0), r - R, atol=1e-6)
    ground = ref.ray_intersects_ground(params, r, mu)
    d_bottom = ref.distance_to_bottom_atmosphere_boundary(params, r, mu)
    end = np.sqrt(d_bottom**2 + 2 * r * mu * d_bottom + r**2)
    np.testing.assert_allclose(end[ground], R, rtol=1e-12)
    nearest = ref.distance_to_nearest_atmosphere_boundary(params, r, mu, ground)
    np.testing.assert_array_equal(nearest, np.where(ground, d_bottom, d_top))
    # Below the horizon mu_h = -sqrt(1 - R^2/r^2) every ray hits the ground, above none does.
    horizon = -np.sqrt(1 - (R / r[1:4]) ** 2)
    assert ref.ray_intersects_ground(params, r[1:4], horizon - 1e-9).all()
    assert not ref.ray_intersects_ground(params, r[1:4], horizon + 1e-9).any()


def test_ray_intersects_ground_is_bruneton_test_rounding_included(params, transmittance_data):
    # Including the grid-1 exact tangent rays at r > R, which Bruneton's ">= 0" calls ground rays.
    data = transmittance_data
    np.testing.assert_array_equal(ref.ray_intersects_ground(params, data["r_m"], data["mu"]), data["ray_intersects_ground"] == 1)
    tangent = (data["grid"] == 1) & (data["i_mu"] == 0) & (data["i_r"] > 0)
    assert tangent.sum() == 7 and (data["ray_intersects_ground"][tangent] == 1).all()
    single = load_csv("single_scattering_direct.csv")
    np.testing.assert_array_equal(ref.ray_intersects_ground(params, single["r_m"], single["mu"]), single["ray_intersects_ground"] == 1)


# ----------------------------------------------------------------------------------- densities


def read_bruneton_profiles() -> dict[str, list[dict[str, float]]]:
    """The density layers of params_scalar.txt, e.g. {'absorption_density': [layer0, layer1]}."""
    path = PEER / "params_scalar.txt"
    profiles: dict[str, list[dict[str, float]]] = {}
    for line in path.read_text().splitlines():
        if ".layers[" not in line:
            continue
        name, *fields = line.split()
        profiles.setdefault(name.split(".")[0], []).append({k: float(v) for k, v in (f.split("=") for f in fields)})
    return profiles


def bruneton_profile_density(layers, altitude):
    """Bruneton's GetProfileDensity: layer 0 below layers[0].width, layer 1 above, each clamped to [0, 1]."""

    def layer_density(layer):
        value = (layer["exp_term"] * np.exp(layer["exp_scale_per_m"] * altitude)
                 + layer["linear_term_per_m"] * altitude + layer["constant_term"])
        return np.clip(value, 0.0, 1.0)

    return np.where(altitude < layers[0]["width_m"], layer_density(layers[0]), layer_density(layers[1]))


def test_densities_equal_bruneton_two_layer_profiles(params):
    profiles = read_bruneton_profiles()
    altitude = np.concatenate([np.linspace(-2000.0, 60000.0, 6201), [0.0, 10e3, 25e3, 40e3, 60e3]])
    np.testing.assert_allclose(ref.ozone_density(params, altitude),
                               bruneton_profile_density(profiles["absorption_density"], altitude), rtol=0, atol=1e-13)
    np.testing.assert_allclose(ref.rayleigh_density(params, altitude),
                               bruneton_profile_density(profiles["rayleigh_density"], altitude), rtol=1e-13, atol=0)
    np.testing.assert_allclose(ref.mie_density(params, altitude),
                               bruneton_profile_density(profiles["mie_density"], altitude), rtol=1e-13, atol=0)
    # The tent itself: 1 at the centre, 0 at and beyond centre +- width/2, 1/2 halfway.
    np.testing.assert_allclose(ref.ozone_density(params, [25e3, 10e3, 40e3, 17.5e3, 32.5e3, 5e3, 50e3]),
                               [1, 0, 0, 0.5, 0.5, 0, 0], atol=1e-15)
    # Nothing below the ground, even where a low ozone tent would extend there.
    low_ozone = params.replace(ozone_center_altitude_m=5000.0)
    np.testing.assert_array_equal(ref.ozone_density(low_ozone, [-10.0, -1000.0]), 0.0)
    np.testing.assert_allclose(ref.ozone_density(low_ozone, [0.0, 5000.0]), [2.0 / 3.0, 1.0], rtol=1e-15)
    np.testing.assert_array_equal(ref.rayleigh_density(params, -1e-9), 0.0)
    np.testing.assert_array_equal(ref.mie_density(params, [-5.0, 0.0]), [0.0, 1.0])


# ------------------------------------------------------------------------------- transmittance


def test_transmittance_matches_bruneton_direct_integration(params, transmittance_data):
    # Rows whose ray misses the ground, plus the grid-1 tangent rows (flagged as ground rays by
    # rounding, but grazing rays all the same). The 32 grid-0 ground rows go through the planet
    # and are not meaningful (README); they are left out. Measured: max relative error 1.8e-14.
    data = transmittance_data
    meaningful = (data["grid"] == 1) | (data["ray_intersects_ground"] == 0)
    assert meaningful.sum() == 96
    expected = rgb(data, "T")[meaningful]
    value = ref.transmittance_to_top_atmosphere_boundary(params, data["r_m"][meaningful], data["mu"][meaningful])
    assert value.shape == expected.shape
    assert relative_error(value, expected).max() <= 1e-4
    assert relative_error(value, expected).max() <= 1e-10  # measured 1.8e-14: same algorithm in float64


def test_transmittance_spectral_reproduces_bruneton_at_rgb_wavelengths(spectral_params, transmittance_data):
    data = transmittance_data
    meaningful = (data["grid"] == 1) | (data["ray_intersects_ground"] == 0)
    value = ref.transmittance_to_top_atmosphere_boundary(spectral_params, data["r_m"][meaningful], data["mu"][meaningful])
    assert value.shape == (96, 47)
    assert relative_error(value[:, RGB_INDICES_IN_SPECTRAL], rgb(data, "T")[meaningful]).max() <= 1e-4


def test_spectral_earth_parameters_equal_params_spectral_csv(spectral_params):
    table = load_csv("params_spectral.csv")
    columns = {
        "lambda_nm": "wavelengths_nm",
        "solar_irradiance_W_m2_nm": "solar_irradiance_w_m2_nm",
        "rayleigh_scattering_per_m": "rayleigh_scattering_per_m",
        "mie_scattering_per_m": "mie_scattering_per_m",
        "mie_extinction_per_m": "mie_extinction_per_m",
        "absorption_extinction_per_m": "ozone_absorption_per_m",
        "ground_albedo": "ground_albedo",
    }
    for column, key in columns.items():
        np.testing.assert_allclose(spectral_params.array(key), table[column], rtol=1e-12, err_msg=key)


def test_vertical_optical_lengths_equal_closed_forms(params):
    R, thickness = params.bottom_radius_m, params.atmosphere_thickness_m
    # The trapezoid sum of exp(-h/H) with step h_s is exactly the integral times x coth x,
    # x = h_s / (2 H): this pins down the sample placement and the end weights.
    for intervals in (500, 600):
        lengths = ref.optical_length_to_top(params, R, 1.0, intervals)
        for length, scale_height in ((lengths.rayleigh, params.rayleigh_scale_height_m), (lengths.mie, params.mie_scale_height_m)):
            x = thickness / intervals / (2 * scale_height)
            exact = ref.vertical_optical_depth_exponential(1.0, scale_height, thickness)
            np.testing.assert_allclose(length, exact * x / math.tanh(x), rtol=1e-12)
    # With many intervals the trapezoid converges to the closed form itself.
    lengths = ref.optical_length_to_top(params, R, 1.0, 20000)
    np.testing.assert_allclose(lengths.rayleigh, 8000.0 * -math.expm1(-60000.0 / 8000.0), rtol=1e-7)  # x^2/3 = 1.2e-8
    np.testing.assert_allclose(lengths.mie, 1200.0 * -math.expm1(-50.0), rtol=1e-6)  # x^2/3 = 5.2e-7
    # The tent is piecewise linear: with nodes on its kinks (10, 25, 40 km) the trapezoid is exact.
    np.testing.assert_allclose(ref.optical_length_to_top(params, R, 1.0, 600).ozone, 15000.0, rtol=1e-12)
    np.testing.assert_allclose(ref.vertical_optical_length_tent(25e3, 30e3, 60e3), 15000.0, rtol=1e-15)
    low_ozone = params.replace(ozone_center_altitude_m=5000.0)  # cut by the ground: 15 km - 10 km * (2/3) / 2
    np.testing.assert_allclose(ref.optical_length_to_top(low_ozone, R, 1.0, 600).ozone,
                               ref.vertical_optical_length_tent(5e3, 30e3, 60e3), rtol=1e-12)
    np.testing.assert_allclose(ref.vertical_optical_length_tent(5e3, 30e3, 60e3), 15000.0 - 10000.0 / 3.0, rtol=1e-15)
    # And the vertical transmittance is exp(-sum of beta times those lengths).
    tau = (ref.vertical_optical_depth_exponential(params.array("rayleigh_scattering_per_m"), 8000.0, thickness)
           + ref.vertical_optical_depth_exponential(params.array("mie_extinction_per_m"), 1200.0, thickness)
           + params.array("ozone_absorption_per_m") * 15000.0)
    np.testing.assert_allclose(ref.transmittance_to_top_atmosphere_boundary(params, R, 1.0, 20000), np.exp(-tau), rtol=1e-8)


def test_transmittance_between_composes_along_the_ray(params):
    R = params.bottom_radius_m
    r = np.array([R + 500.0, R + 5e3, R + 20e3, R + 45e3])[:, None]
    mu = np.array([-0.9, -0.3, -0.05, 0.1, 0.5, 1.0])[None, :]
    ground = ref.ray_intersects_ground(params, r, mu)
    d_max = ref.distance_to_nearest_atmosphere_boundary(params, r, mu, ground)
    np.testing.assert_array_equal(ref.transmittance_between(params, r, mu, 0.0 * d_max, ground), 1.0)
    # T(p, q2) = T(p, q1) T(q1, q2) for q1, q2 at 0.4 and 0.9 of the segment.
    d1, d2 = 0.4 * d_max, 0.9 * d_max
    r1 = np.sqrt(d1**2 + 2 * r * mu * d1 + r**2)
    mu1 = (r * mu + d1) / r1
    whole = ref.transmittance_between(params, r, mu, d2, ground, intervals=4000)
    parts = (ref.transmittance_between(params, r, mu, d1, ground, intervals=4000)
             * ref.transmittance_between(params, r1, mu1, d2 - d1, ground, intervals=4000))
    np.testing.assert_allclose(whole, parts, rtol=1e-5)
    # For a ray that misses the ground, T(p, q) = T(p, top) / T(q, top): Bruneton's ratio.
    sky = ~ground
    to_top = ref.transmittance_to_top_atmosphere_boundary(params, r, mu, 4000)
    from_q = ref.transmittance_to_top_atmosphere_boundary(params, r1, mu1, 4000)
    np.testing.assert_allclose(ref.transmittance_between(params, r, mu, d1, ground, 4000)[sky], (to_top / from_q)[sky], rtol=1e-5)
    assert ((whole >= 0) & (whole <= 1)).all()


def test_transmittance_to_sun_has_the_solar_disc_fraction(params):
    R = params.bottom_radius_m
    r = R + 10e3
    mu_h = -math.sqrt(1 - (R / r) ** 2)
    band = R / r * params.sun_angular_radius_rad
    mu_s = mu_h + np.array([-2 * band, -band, 0.0, band, 2 * band, 0.5, 1.0 - mu_h])
    fraction = ref.sun_disc_fraction_above_horizon(params, r, mu_s)
    np.testing.assert_allclose(fraction, [0, 0, 0.5, 1, 1, 1, 1], atol=1e-12)
    to_sun = ref.transmittance_to_sun(params, r, mu_s)
    above = ref.transmittance_to_top_atmosphere_boundary(params, r, mu_s[3:])
    np.testing.assert_allclose(to_sun[3:], above, rtol=1e-14)
    # The half-visible sun at the horizon: the grazing ray's transmittance (not through the rock).
    np.testing.assert_allclose(to_sun[2], 0.5 * ref.transmittance_to_top_atmosphere_boundary(params, r, mu_h), rtol=1e-12)
    np.testing.assert_array_equal(to_sun[:2], 0.0)


# ----------------------------------------------------------------------------- phase functions


def sphere_integral(phase) -> float:
    """Integral of a phase function of nu over the sphere: 2 pi times its integral over nu in [-1, 1].

    Composite 20-point Gauss-Legendre on panels graded geometrically towards nu = +-1, where
    the Cornette-Shanks peak of width ~ (1 - |g|)^2 / (2 |g|) lies (1.3e-3 for g = 0.95).
    """
    grading = 1.0 - 0.7 ** np.arange(60)
    edges = np.concatenate([-grading, [0.0], grading[::-1]])
    edges = np.unique(np.concatenate([edges, [-1.0, 1.0]]))
    x, w = np.polynomial.legendre.leggauss(20)
    lo, hi = edges[:-1, None], edges[1:, None]
    nu = 0.5 * (hi + lo) + 0.5 * (hi - lo) * x
    return float(2 * math.pi * np.sum(0.5 * (hi - lo) * w * phase(nu)))


def test_phase_functions_integrate_to_one_over_the_sphere():
    assert sphere_integral(ref.rayleigh_phase) == pytest.approx(1.0, abs=1e-12)
    for g in (-0.9, -0.5, 0.0, 0.3, 0.76, 0.8, 0.9, 0.95):
        assert sphere_integral(lambda nu: ref.mie_phase(g, nu)) == pytest.approx(1.0, abs=1e-9), g
    np.testing.assert_allclose(ref.mie_phase(0.0, np.linspace(-1, 1, 11)), ref.rayleigh_phase(np.linspace(-1, 1, 11)), rtol=1e-15)
    # Forward scattering grows with g: the peak of the Cornette-Shanks function is at nu = 1.
    assert ref.mie_phase(0.8, 1.0) > ref.mie_phase(0.8, 0.99) > ref.mie_phase(0.8, -1.0)


def test_phase_functions_match_bruneton_values(params):
    data = load_csv("single_scattering_direct.csv")
    np.testing.assert_allclose(ref.rayleigh_phase(data["nu"]), data["phase_rayleigh"], rtol=1e-13)
    np.testing.assert_allclose(ref.mie_phase(params.mie_phase_g, data["nu"]), data["phase_mie"], rtol=1e-13)


# --------------------------------------------------------------------------- single scattering


def single_scattering_inputs(data):
    return data["r_m"], data["mu"], data["mu_s"], data["nu"], data["ray_intersects_ground"] == 1


#: The worst row against the 4096 x 1024-table file: a sky ray at 39.0 km with mu = -0.109739,
#: just above the horizon (mu_h = -0.110182), passing 313 m above the ground at its tangent point.
NEAR_HORIZON_ID = 13


def test_single_scattering_matches_bruneton_with_a_4096x1024_transmittance_table(params):
    # Bruneton's integrand transmittances come from his table, as ratios T(r, mu) / T(r_d, mu_d);
    # ours are integrated directly. Measured max relative errors (values > 1e-4): 3.7e-4
    # (Rayleigh), 4.8e-4 (Mie), both at id 13; every other row is below 2.1e-5. So every row meets
    # 1e-3, none needs a looser tolerance. Why id 13 is worse: along this near-horizon ray the
    # ratio divides table values near the horizon texel, where T varies fastest with mu, and even
    # the 4096 x 1024 table has not converged there (Bruneton's formula gives, at id 13 for 440 nm,
    # +2.7e-2 with 256 x 64, +1.8e-2 with 512 x 128, +5.0e-3 with 1024 x 256, +6.9e-4 with
    # 2048 x 512 relative to the 4096 x 1024 value, and -3.6e-4 with no table at all, i.e. exact
    # 500-interval T in the ratio; our direct integral gives -3.7e-4). The remaining difference is
    # the table's, not the reference's; the tighter check below excludes that row only.
    data = load_csv("single_scattering_direct_T4096x1024.csv")
    rayleigh, mie = ref.single_scattering(params, *single_scattering_inputs(data))
    for name, value in (("rayleigh", rayleigh), ("mie", mie)):
        expected = rgb(data, name)
        large = expected > 1e-4
        error = np.where(large, np.abs(value - expected) / np.where(large, expected, 1.0), 0.0)
        assert error.max() <= 1e-3, (name, data["id"][error.max(axis=1).argmax()])
        others = data["id"] != NEAR_HORIZON_ID
        assert error[others].max() <= 1e-4, name  # measured 1.8e-5 (Rayleigh), 2.1e-5 (Mie)
        # Values <= 1e-4 (faint, mostly low-sun rows): absolute agreement; measured 4.5e-10.
        assert np.abs(value - expected)[~large].max() <= 1e-8, name
    # The 9 rows where the sun is below the horizon at every point of the ray are exactly 0.
    zero = (rgb(data, "rayleigh") == 0).all(axis=1)
    assert zero.sum() == 9
    assert (rayleigh[zero] == 0).all() and (mie[zero] == 0).all()


def test_single_scattering_radiance_and_spectral_match_bruneton(params, spectral_params):
    data = load_csv("single_scattering_direct_T4096x1024.csv")
    expected = rgb(data, "radiance")
    large = expected > 1e-4
    radiance = ref.single_scattering_radiance(params, *single_scattering_inputs(data))
    assert relative_error(radiance[large], expected[large]).max() <= 1e-3  # measured 3.7e-4 (id 13)
    spectral = ref.single_scattering_radiance(spectral_params, *single_scattering_inputs(data))
    assert spectral.shape == (100, 47)
    np.testing.assert_allclose(spectral[:, RGB_INDICES_IN_SPECTRAL], radiance, rtol=1e-12, atol=1e-300)


def bruneton_transmittance_table(params, width: int = 256, height: int = 64):
    """Bruneton's transmittance texture, built from our direct T, and its bilinear lookup T(r, mu).

    Texel (i, j) centre -> unit ranges x_mu, x_r (half-texel mapping) -> rho = H x_r,
    r = sqrt(rho^2 + R^2), d = d_min + x_mu (d_max - d_min), mu = (H^2 - rho^2 - d^2) / (2 r d);
    lookup: x_r = rho / H, x_mu = (d(r, mu) - d_min) / (d_max - d_min), bilinear, clamp to edge
    (dimensional::BinaryFunction of Bruneton's CPU reference).
    """
    R, Rt = params.bottom_radius_m, params.top_radius_m
    H = math.sqrt(Rt * Rt - R * R)

    def unit_from_coord(u, n):
        return (u - 0.5 / n) / (1 - 1 / n)

    def coord_from_unit(x, n):
        return 0.5 / n + x * (1 - 1 / n)

    x_mu = unit_from_coord((np.arange(width) + 0.5) / width, width)[None, :]
    rho = H * unit_from_coord((np.arange(height) + 0.5) / height, height)[:, None]
    r = np.sqrt(rho * rho + R * R)
    d = (Rt - r) + x_mu * (rho + H - (Rt - r))
    mu = np.clip(np.where(d == 0, 1.0, (H * H - rho * rho - d * d) / np.where(d == 0, 1.0, 2 * r * d)), -1, 1)
    texels = ref.transmittance_to_top_atmosphere_boundary(params, np.broadcast_to(r, mu.shape), mu)

    def lookup(r, mu):
        r, mu = np.broadcast_arrays(np.asarray(r, float), np.asarray(mu, float))
        rho = np.sqrt(np.maximum(r * r - R * R, 0))
        d = ref.distance_to_top_atmosphere_boundary(params, r, mu)
        x = coord_from_unit((d - (Rt - r)) / (rho + H - (Rt - r)), width) * width - 0.5
        y = coord_from_unit(rho / H, height) * height - 0.5
        i, j = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = (x - i)[..., None], (y - j)[..., None]
        i0, i1 = np.clip(i, 0, width - 1), np.clip(i + 1, 0, width - 1)
        j0, j1 = np.clip(j, 0, height - 1), np.clip(j + 1, 0, height - 1)
        return (texels[j0, i0] * (1 - fx) * (1 - fy) + texels[j0, i1] * fx * (1 - fy)
                + texels[j1, i0] * (1 - fx) * fy + texels[j1, i1] * fx * fy)

    return lookup


def test_pluggable_table_transmittance_reproduces_bruneton_exactly(params, transmittance_data):
    # With Bruneton's own 256 x 64 table plugged in, `single_scattering` is his
    # ComputeSingleScattering: measured max relative error 6e-15 (table lookups: 2.6e-14).
    table = bruneton_transmittance_table(params)
    data = transmittance_data
    assert relative_error(table(data["r_m"], data["mu"]), rgb(data, "T_texture")).max() <= 1e-10
    single = load_csv("single_scattering_direct.csv")
    rayleigh, mie = ref.single_scattering(params, *single_scattering_inputs(single), transmittance=table)
    for name, value in (("rayleigh", rayleigh), ("mie", mie)):
        expected = rgb(single, name)
        np.testing.assert_allclose(value, expected, rtol=1e-10, atol=1e-18, err_msg=name)
    # ...whereas the direct reference differs from that 256 x 64 file by up to 2.7e-2 (Rayleigh)
    # and 4.3e-2 (Mie) at id 13, the README's table-versus-table figure: the table's error.
    direct = ref.single_scattering(params, *single_scattering_inputs(single))
    expected = rgb(single, "mie")
    row = list(single["id"]).index(NEAR_HORIZON_ID)
    assert 1e-2 < relative_error(direct.mie[row], expected[row]).max() < 1e-1


def test_single_scattering_converges_with_the_sample_counts(params):
    args = (params, params.bottom_radius_m + 1000.0, np.array([0.05, 0.4, -0.5, 0.9]), 0.3, np.array([0.2, 0.5, -0.2, 0.4]))
    base = ref.single_scattering(*args)
    assert all((value > 0).all() for value in base)
    # The direct transmittances are converged: 4x more intervals change the result by 2.2e-5.
    finer_transmittance = ref.single_scattering(*args, transmittance_intervals=2000)
    for value, finer in zip(base, finer_transmittance):
        assert relative_error(value, finer).max() < 1e-4
    # The ray integral is Bruneton's 50-interval trapezoid, whose own error is not small near the
    # ground (1e-2 for Mie, whose 1.2 km scale height is crossed in a few 12 km steps along this
    # mu = 0.05 ray); it is second order: each doubling of the intervals divides the change by 4.
    results = [ref.single_scattering(*args, intervals=n, transmittance_intervals=2000) for n in (100, 200, 400)]
    for component in range(2):
        coarse = np.abs(results[0][component] - results[1][component]).max()
        fine = np.abs(results[1][component] - results[2][component]).max()
        assert 3.5 < coarse / fine < 4.5


def test_single_scattering_broadcasts_and_keeps_the_shape(params):
    r = params.bottom_radius_m + np.array([[100.0], [20e3]])
    mu = np.linspace(-0.8, 0.9, 5)
    result = ref.single_scattering(params, r, mu, 0.5, 0.2)
    assert result.rayleigh.shape == (2, 5, 3) and result.mie.shape == (2, 5, 3)
    one = ref.single_scattering(params, r[1, 0], mu[3], 0.5, 0.2)
    np.testing.assert_allclose(result.rayleigh[1, 3], one.rayleigh, rtol=1e-14)


# ------------------------------------------------------------------------ property tests

scale_heights = st.floats(500.0, 20000.0)
coefficients = st.floats(0.0, 1e-4)
fractions = st.floats(0.0, 1.0)


@st.composite
def atmospheres(draw):
    mie_extinction = draw(coefficients)
    return earth().replace(
        rayleigh_scattering_per_m=[draw(coefficients) for _ in range(3)],
        rayleigh_scale_height_m=draw(scale_heights),
        mie_extinction_per_m=mie_extinction,
        mie_scattering_per_m=mie_extinction * draw(fractions),
        mie_scale_height_m=draw(scale_heights),
        mie_phase_g=draw(st.floats(-0.95, 0.95)),
        ozone_absorption_per_m=[draw(st.floats(0.0, 1e-5)) for _ in range(3)],
        ozone_center_altitude_m=draw(st.floats(0.0, 60000.0)),
        ozone_width_m=draw(st.floats(1000.0, 60000.0)),
    )


@st.composite
def views(draw, params):
    """A point in the atmosphere, a view and a sun direction: (r, mu, mu_s, nu) with nu in its valid range."""
    r = params.bottom_radius_m + draw(fractions) * params.atmosphere_thickness_m
    mu = draw(st.floats(-1.0, 1.0))
    mu_s = draw(st.floats(-1.0, 1.0))
    spread = math.sqrt(max(0.0, (1 - mu * mu) * (1 - mu_s * mu_s)))
    nu = float(np.clip(mu * mu_s + draw(st.floats(-1.0, 1.0)) * spread, -1.0, 1.0))
    return r, mu, mu_s, nu


PROPERTY_SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@PROPERTY_SETTINGS
@given(st.data())
def test_transmittances_lie_in_zero_one(data):
    params = data.draw(atmospheres())
    r, mu, mu_s, _ = data.draw(views(params))
    ground = bool(ref.ray_intersects_ground(params, r, mu))
    d = data.draw(fractions) * float(ref.distance_to_nearest_atmosphere_boundary(params, r, mu, ground))
    for value in (
        ref.transmittance_to_top_atmosphere_boundary(params, r, mu, 100),
        ref.transmittance_to_sun(params, r, mu_s, 100),
        ref.transmittance_between(params, r, mu, d, ground, 100),
    ):
        assert value.shape == (3,)
        assert np.isfinite(value).all() and (value >= 0).all() and (value <= 1).all()


@PROPERTY_SETTINGS
@given(st.data())
def test_single_scattering_is_non_negative_and_finite(data):
    params = data.draw(atmospheres())
    r, mu, mu_s, nu = data.draw(views(params))
    rayleigh, mie = ref.single_scattering(params, r, mu, mu_s, nu, intervals=20, transmittance_intervals=100)
    radiance = ref.single_scattering_radiance(params, r, mu, mu_s, nu, intervals=20, transmittance_intervals=100)
    for value in (rayleigh, mie, radiance):
        assert value.shape == (3,)
        assert np.isfinite(value).all() and (value >= 0).all()
    # No scatterers, no single scattering.
    if not params.mie_scattering_per_m[0]:
        assert (mie == 0).all()


@PROPERTY_SETTINGS
@given(g=st.floats(-0.95, 0.95), nu=st.floats(-1.0, 1.0))
def test_phase_functions_are_positive_and_finite(g, nu):
    for value in (ref.rayleigh_phase(nu), ref.mie_phase(g, nu)):
        assert np.isfinite(value) and value > 0
