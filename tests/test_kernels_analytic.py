"""Analytic cases in the spirit of Bruneton's functions_test.cc, on the Warp kernels (float64).

Each test feeds a stage inputs whose answer is known in closed form: uniform radiance, uniform
sky, an exponential layer seen vertically, and the texel <-> (r, mu, mu_s, nu) round trips.
"""

import math

import numpy as np
import pytest
import warp as wp

from atmos_warp import kernel_variants
from atmos_warp.parameters import earth
from atmos_warp.precompute import AtmospherePrecomputation

k = kernel_variants.load("float64")
f64 = wp.float64
vec3d = k.precision.vec3r
vec4d = k.precision.vec4r


@pytest.fixture(scope="module")
def setup():
    return AtmospherePrecomputation(earth(), "tiny", orders=1, precision="float64")


@wp.kernel
def scattering_round_trip(
    atmosphere: k.geometry.Atmosphere,
    size_r: int,
    size_mu: int,
    size_nu: int,
    size_mu_s: int,
    out: wp.array(dtype=vec4d),
    ref: wp.array(dtype=vec4d),
):
    i_r, i_mu, i_nu, i_mu_s = wp.tid()
    x = k.geometry.scattering_texel_to_r_mu_mu_s_nu(atmosphere, i_r, i_mu, i_nu, i_mu_s, size_r, size_mu, size_nu, size_mu_s)
    ground = k.geometry.scattering_texel_is_ground_half(i_mu, size_mu)
    uvwz = k.geometry.scattering_uvwz_from_r_mu_mu_s_nu(atmosphere, x[0], x[1], x[2], x[3], ground, size_r, size_mu, size_mu_s)
    index = ((i_r * size_mu + i_mu) * size_nu + i_nu) * size_mu_s + i_mu_s
    out[index] = uvwz
    ref[index] = vec4d(
        f64(i_nu) / f64(size_nu - 1),
        (f64(i_mu_s) + f64(0.5)) / f64(size_mu_s),
        (f64(i_mu) + f64(0.5)) / f64(size_mu),
        (f64(i_r) + f64(0.5)) / f64(size_r),
    )


def test_scattering_parametrization_round_trips_at_texel_centres(setup):
    shape = (8, 32, 4, 16)
    n = int(np.prod(shape))
    out = wp.zeros(n, dtype=vec4d)
    ref = wp.zeros(n, dtype=vec4d)
    wp.launch(scattering_round_trip, dim=shape, inputs=[setup.atmosphere, *shape, out, ref])
    out, ref = out.numpy().reshape(shape + (4,)), ref.numpy().reshape(shape + (4,))
    # nu is clamped to the geometrically possible range, so only r, mu, mu_s must round-trip.
    assert np.max(np.abs(out[..., 1:] - ref[..., 1:])[:, :, :, :, [0, 2]]) < 1e-9
    assert np.all((out[..., 0] >= 0) & (out[..., 0] <= 1))
    # mu: at r = R (first r row) every ground ray has length 0, so the ground half collapses to
    # one point, as in Bruneton's parametrization; everywhere else it round-trips.
    mu_error = np.abs(out[..., 2] - ref[..., 2])
    assert np.max(mu_error[1:]) < 1e-6  # (rounding near the nadir of the ground half)
    assert np.max(mu_error[0, shape[1] // 2 :]) < 1e-9


@wp.kernel
def transmittance_round_trip(atmosphere: k.geometry.Atmosphere, size_mu: int, size_r: int, out: wp.array2d(dtype=wp.vec2d)):
    i, j = wp.tid()
    uv = wp.vec2d((f64(i) + f64(0.5)) / f64(size_mu), (f64(j) + f64(0.5)) / f64(size_r))
    x = k.geometry.r_mu_from_transmittance_uv(atmosphere, uv, size_mu, size_r)
    back = k.geometry.transmittance_uv_from_r_mu(atmosphere, x[0], x[1], size_mu, size_r)
    out[i, j] = back - uv


def test_transmittance_parametrization_round_trips(setup):
    out = wp.zeros((64, 16), dtype=wp.vec2d)
    wp.launch(transmittance_round_trip, dim=(64, 16), inputs=[setup.atmosphere, 64, 16, out])
    assert np.max(np.abs(out.numpy())) < 1e-9


@wp.kernel
def phase_integrals(g: f64, n_theta: int, out: wp.array(dtype=f64)):
    """Midpoint rule over the sphere of P_R and P_M (they only depend on theta here)."""
    i = wp.tid()
    theta = (f64(i) + f64(0.5)) * k.precision.PI / f64(n_theta)
    d_omega = f64(2.0) * k.precision.PI * wp.sin(theta) * k.precision.PI / f64(n_theta)
    nu = wp.cos(theta)
    wp.atomic_add(out, 0, k.phase.rayleigh_phase(nu) * d_omega)
    wp.atomic_add(out, 1, k.phase.mie_phase(g, nu) * d_omega)


@pytest.mark.parametrize("g", [-0.5, 0.0, 0.5, 0.8, 0.9])
def test_phase_functions_integrate_to_one(g):
    out = wp.zeros(2, dtype=f64)
    wp.launch(phase_integrals, dim=20000, inputs=[g, 20000, out])
    rayleigh, mie = out.numpy()
    assert rayleigh == pytest.approx(1.0, abs=1e-6)
    assert mie == pytest.approx(1.0, abs=1e-4)


@wp.kernel
def vertical_optical_lengths(
    atmosphere: k.geometry.Atmosphere, scalars: wp.array(dtype=f64), intervals: int, out: wp.array(dtype=vec3d)
):
    out[0] = k.transmittance.optical_lengths_to_top_atmosphere_boundary(atmosphere, scalars, atmosphere.bottom_radius, f64(1.0), intervals)


def test_vertical_optical_depth_of_an_exponential_layer(setup):
    parameters = earth()
    out = wp.zeros(1, dtype=vec3d)
    wp.launch(vertical_optical_lengths, dim=1, inputs=[setup.atmosphere, setup.scalars, 20000, out])
    lengths = out.numpy()[0]
    thickness = parameters.atmosphere_thickness_m
    for length, scale_height in ((lengths[0], parameters.rayleigh_scale_height_m), (lengths[1], parameters.mie_scale_height_m)):
        # optical depth / beta = H (1 - exp(-(top - bottom) / H))
        # (the trapezoid rule's error at 3 m steps is (dx / H)^2 / 12 ~ 5e-7 for H_M)
        assert length == pytest.approx(scale_height * (1 - math.exp(-thickness / scale_height)), rel=1e-6)
    # The ozone tent integrates to half its base width.
    assert lengths[2] == pytest.approx(0.5 * parameters.ozone_width_m, rel=1e-6)


def constant_table(shape, value):
    return wp.array(np.full(shape + (3,), value, dtype=np.float64), dtype=vec3d)


@pytest.mark.parametrize("frame", ["view", "sun"])
def test_uniform_incoming_radiance_gives_density_beta_times_radiance(frame):
    """J = L (beta_R rho_R + beta_M rho_M) when L is the same from every direction and the ground is black."""
    parameters = earth().replace(ground_albedo=0.0, mie_phase_g=0.0)
    p = AtmospherePrecomputation(parameters, "tiny", orders=2, precision="float64", density_scheme=frame)
    shape = p.sizes.scattering_shape
    radiance = 0.7
    density = wp.zeros(shape, dtype=vec3d)
    transmittance = constant_table((p.sizes.transmittance_r, p.sizes.transmittance_mu), 1.0)
    irradiance = constant_table((p.sizes.irradiance_r, p.sizes.irradiance_mu_s), 0.0)
    incoming = constant_table(shape, radiance)
    p.run()  # for its view phase table; the tables it computes are not used here
    tables = [p.atmosphere, p.groups[0].spectral, p.scalars, transmittance, incoming, incoming, incoming, irradiance]
    if frame == "view":
        wp.launch(
            k.multiple_scattering.compute_scattering_density_table,
            dim=shape,
            inputs=[
                *tables, p.density_cos_thetas, p.density_sin_thetas, p.density_cos_phis, p.density_sin_phis,
                p.view_phases, 3, density, 0,
            ],
        )
    else:
        directions = p.density_sun_frame_directions
        incident = wp.zeros((shape[0], shape[3], directions.shape[1]), dtype=vec3d)
        wp.launch(k.scattering_density.compute_incident_radiance_grid, dim=incident.shape, inputs=[*tables, directions, 3, incident, 0])
        np.testing.assert_allclose(incident.numpy(), radiance, rtol=1e-12)
        wp.launch(
            k.scattering_density.compute_scattering_density_from_incident_radiance,
            dim=shape,
            inputs=[*tables[:3], incident, directions, p.density_sun_frame_solid_angles, density, 0],
        )
    j = density.numpy()
    # r of each texel row, from the texture mapping
    rho = np.sqrt(parameters.top_radius_m**2 - parameters.bottom_radius_m**2) * np.arange(shape[0]) / (shape[0] - 1)
    altitude = np.sqrt(rho**2 + parameters.bottom_radius_m**2) - parameters.bottom_radius_m
    beta_r = np.array(parameters.rayleigh_scattering_per_m)
    beta_m = np.array(parameters.mie_scattering_per_m)
    expected = radiance * (
        beta_r[None, :] * np.exp(-altitude / parameters.rayleigh_scale_height_m)[:, None]
        + beta_m[None, :] * np.exp(-altitude / parameters.mie_scale_height_m)[:, None]
    )
    # 6 x 12 midpoint directions integrate the phase functions to about 1% (Bruneton: 16 x 32).
    np.testing.assert_allclose(j, np.broadcast_to(expected[:, None, None, None, :], j.shape), rtol=2e-2)


def test_uniform_sky_radiance_gives_ground_irradiance_pi_l():
    # Bruneton's hemisphere sampling (16 x 64 midpoints) integrates cos theta to 0.2%.
    p = AtmospherePrecomputation(earth(), "tiny,irradiance_hemisphere_samples=32", orders=1, precision="float64")
    shape = p.sizes.scattering_shape
    radiance = 0.3
    sky = constant_table(shape, radiance)
    out = wp.zeros((p.sizes.irradiance_r, p.sizes.irradiance_mu_s), dtype=vec3d)
    wp.launch(
        k.irradiance.compute_indirect_irradiance_table,
        dim=out.shape,
        inputs=[p.atmosphere, p.scalars, sky, sky, sky, p.irradiance_directions, p.irradiance_solid_angles, 2, out],
    )
    np.testing.assert_allclose(out.numpy(), math.pi * radiance, rtol=5e-3)


@wp.kernel
def compare_fetches(
    table: wp.array4d(dtype=vec3d),
    atmosphere: k.geometry.Atmosphere,
    u_mu: wp.array(dtype=f64),
    u_nu: wp.array(dtype=f64),
    fast: wp.array(dtype=vec3d),
    general: wp.array(dtype=vec3d),
):
    i = wp.tid()
    i_r = i % table.shape[0]
    i_mu_s = (i / 3) % table.shape[3]
    u_r = (f64(i_r) + f64(0.5)) / f64(table.shape[0])
    u_mu_s = (f64(i_mu_s) + f64(0.5)) / f64(table.shape[3])
    fast[i] = k.interpolation.fetch_scattering_at_texel_r_mu_s(table, i_r, i_mu_s, u_mu[i], u_nu[i])
    general[i] = k.interpolation.fetch_scattering(table, vec4d(u_nu[i], u_mu_s, u_mu[i], u_r))


def test_texel_centre_fetch_equals_general_fetch():
    rng = np.random.default_rng(3)
    table = wp.array(rng.uniform(size=(4, 16, 4, 8, 3)), dtype=vec3d)
    n = 500
    u_mu = wp.array(rng.uniform(0, 1, n), dtype=f64)
    u_nu = wp.array(rng.uniform(0, 1, n), dtype=f64)
    fast = wp.zeros(n, dtype=vec3d)
    general = wp.zeros(n, dtype=vec3d)
    atmosphere = AtmospherePrecomputation(earth(), "tiny", 1, precision="float64").atmosphere
    wp.launch(compare_fetches, dim=n, inputs=[table, atmosphere, u_mu, u_nu, fast, general])
    np.testing.assert_allclose(fast.numpy(), general.numpy(), rtol=1e-12, atol=1e-12)


def test_float32_tables_agree_with_float64_tables():
    """The fast path (float32) against the same precompute in float64.

    The texels of the exact horizon rays are apart: a ray tangent to the ground has one
    integration sample exactly at the ground, which rounding puts above or below it (density
    there or not), in float32 and float64 alike (as in Bruneton's code). Elsewhere 1e-3.
    """
    tables32 = AtmospherePrecomputation(earth(), "small", 3, precision="float32").run().tables()
    tables64 = AtmospherePrecomputation(earth(), "small", 3, precision="float64").run().tables()
    for name in ("transmittance", "scattering", "single_mie_scattering", "irradiance"):
        a, b = getattr(tables32, name), getattr(tables64, name)
        horizon = np.zeros(a.shape, dtype=bool)
        if name == "transmittance":
            horizon[:, -1] = True
        elif name != "irradiance":
            horizon[:, [0, -1]] = True
        scale = np.max(np.abs(b))
        assert np.max(np.abs(a - b)[~horizon]) <= 1e-3 * scale, name
        assert np.max(np.abs(a - b)[horizon], initial=0.0) <= 3e-2 * scale, name
