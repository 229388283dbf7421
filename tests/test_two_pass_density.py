"""The two-pass scattering density (kernels/scattering_density.py) against its float64 numpy
reference and against Bruneton's one-pass density, to which it converges as the grids refine."""

import numpy as np
import pytest
import warp as wp

from atmos_warp import kernel_variants, reference
from atmos_warp.errors import OptionError
from atmos_warp.parameters import earth
from atmos_warp.precompute import AtmospherePrecomputation


@pytest.fixture(scope="module", params=["float32", "float64"])
def order_two(request):
    """A tiny precompute of order 2 with its incident radiance grid and density (sun frame)."""
    run = AtmospherePrecomputation(earth(), "tiny", orders=2, precision=request.param, workers=1).run()
    k = run.k
    a = run.groups[0].arrays
    directions = run.density_sun_frame_directions
    s = run.sizes
    incident = wp.zeros((s.scattering_r, s.scattering_mu_s, directions.shape[1]), dtype=k.precision.vec3r)
    tables = [a["transmittance"], a["single_rayleigh"], a["single_mie"], a["single_rayleigh"], a["direct_irradiance"]]
    wp.launch(
        k.scattering_density.compute_incident_radiance_grid, dim=incident.shape,
        inputs=[run.atmosphere, run.groups[0].spectral, run.scalars, *tables, directions, 2, incident, 0],
    )
    return run, incident.numpy().astype(np.float64)


k64 = kernel_variants.load("float64")


@wp.kernel
def texel_coordinates(atmosphere: k64.geometry.Atmosphere, out: wp.array4d(dtype=wp.vec4d)):
    i_r, i_mu, i_nu, i_mu_s = wp.tid()
    out[i_r, i_mu, i_nu, i_mu_s] = k64.geometry.scattering_texel_to_r_mu_mu_s_nu(
        atmosphere, i_r, i_mu, i_nu, i_mu_s, out.shape[0], out.shape[1], out.shape[2], out.shape[3]
    )


def texel_r_mu_mu_s_nu(sizes) -> np.ndarray:
    run = AtmospherePrecomputation(earth(), sizes, orders=1, precision="float64", workers=1)
    out = wp.zeros(run.sizes.scattering_shape, dtype=wp.vec4d)
    wp.launch(texel_coordinates, dim=out.shape, inputs=[run.atmosphere, out])
    return out.numpy()


def test_sun_frame_sphere_integrates_the_sphere():
    for horizon in (None, 1.7):
        directions, solid_angles = reference.sun_frame_sphere(64, horizon)
        np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1.0, rtol=1e-14)
        np.testing.assert_allclose(solid_angles.sum(), 4 * np.pi, rtol=1e-3)


def test_density_rows_split_theta_at_the_horizon_of_their_texel_radius():
    parameters = earth()
    x = texel_r_mu_mu_s_nu("tiny")
    radii = reference.scattering_texel_radii(parameters, x.shape[0])
    np.testing.assert_allclose(radii, x[:, 0, 0, 0, 0], rtol=1e-14)
    directions, _ = reference.density_sphere_of_rows(parameters, x.shape[0], 6)
    for row, r in enumerate(radii):
        cos_horizon = np.cos(reference.horizon_zenith_angle(parameters, r))
        cosines = directions[row, :, 2]
        # no direction on the horizon, and some on either side of it
        assert np.all(np.abs(cosines - cos_horizon) > 1e-3)
        assert np.any(cosines < cos_horizon) and np.any(cosines > cos_horizon)


def test_pass_two_equals_its_float64_numpy_reference(order_two):
    """The Warp density from the incident radiance grid against reference.scattering_density_from_incident_radiance."""
    run, incident = order_two
    a = run.groups[0].arrays
    density = run.scattering_density(2, a["single_rayleigh"], a["direct_irradiance"]).astype(np.float64)
    x = texel_r_mu_mu_s_nu("tiny")
    r, mu, nu, mu_s = x[..., 0], x[..., 1], x[..., 3], x[..., 2]
    n_theta = run.sizes.density_sphere_samples
    directions, solid_angles = reference.density_sphere_of_rows(run.parameters, x.shape[0], n_theta)
    # the incident grid and directions of each texel's (r, mu_s) row
    i_r, i_mu, i_nu, i_mu_s = np.indices(x.shape[:4])
    rows = (incident[i_r, i_mu_s], directions[i_r], solid_angles[i_r])
    expected = reference.scattering_density_from_incident_radiance(run.parameters, r, mu, mu_s, nu, *rows)
    # float32: the view's sun-frame coordinates cancel digits and the Mie lobe (g = 0.8) turns a
    # cosine error into a 60x larger relative one (measured 7.5e-5 of the largest texel).
    tolerance = 1e-12 if run.precision == "float64" else 3e-4
    scale = np.abs(expected).max()
    assert scale > 0.0
    assert np.abs(density - expected).max() <= tolerance * scale


def test_precompute_rejects_an_unknown_density_scheme():
    with pytest.raises(OptionError, match="density_scheme 'moon' is unknown; valid values are sun, view"):
        AtmospherePrecomputation(earth(), "tiny", density_scheme="moon")


def relative_errors(values: np.ndarray, converged: np.ndarray) -> np.ndarray:
    significant = converged > 1e-3 * converged.max()
    return np.abs(values[significant] / converged[significant] - 1.0)


def test_both_frames_converge_to_the_same_density():
    """Bruneton's one-pass density (view frame, midpoints) and the two-pass one (sun frame,
    Gauss-Legendre zeniths split at the horizon) are quadratures of the same integral: refining
    both, they meet. Measured (tiny, float64, order 2): median |view / sun - 1| 3.6e-2 at
    16 x 32 directions (mostly the view frame's error), 1.2e-3 at 64 x 128."""
    run = AtmospherePrecomputation(earth(), "tiny", orders=2, precision="float64", workers=1).run()
    a = run.groups[0].arrays
    densities = {}
    for frame in ("view", "sun"):
        run.density_scheme = frame
        for n_theta in (16, 64):
            run.set_density_sphere(n_theta)
            densities[frame, n_theta] = run.scattering_density(2, a["single_rayleigh"], a["direct_irradiance"])
    coarse = np.median(relative_errors(densities["view", 16], densities["sun", 16]))
    fine = np.median(relative_errors(densities["view", 64], densities["sun", 64]))
    assert fine < 5e-3, f"median |view / sun - 1| at 64 x 128 directions: {fine:.2e}"
    assert fine < coarse / 5, f"the frames do not converge together: {coarse:.2e} -> {fine:.2e}"


def test_skies_of_both_schemes_approach_a_converged_sky():
    """Full 4-order float32 tables (small): the sky radiance on a ground grid by Bruneton's scheme
    and the two-pass one at 16 x 32 directions, against the two-pass one at 64 x 128.
    Measured: the two-pass sky is within 5.6e-4 (median) and 4.9e-3 (max), Bruneton's within
    4.9e-3 and 3.6e-2 (docs/density_quadrature.md has the same against 128 x 256). A bug in either
    scheme, or a grid that stopped converging, would show as more."""
    parameters = earth()
    view_zenith, sun_zenith, azimuth = np.meshgrid(
        np.radians(np.linspace(0, 89, 12)), np.radians(np.linspace(0, 100, 12)), np.radians(np.linspace(0, 180, 7)), indexing="ij"
    )
    mu, mu_s = np.cos(view_zenith).ravel(), np.cos(sun_zenith).ravel()
    nu = mu * mu_s + (np.sin(view_zenith) * np.sin(sun_zenith) * np.cos(azimuth)).ravel()
    queries = (np.full(mu.shape, parameters.bottom_radius_m), mu, mu_s, nu)
    skies = {}
    for scheme, n_theta in (("view", 16), ("sun", 16), ("sun", 64)):
        run = AtmospherePrecomputation(parameters, f"small,density_sphere_samples={n_theta}", orders=4, density_scheme=scheme).run()
        skies[scheme, n_theta] = run.to_channels(run.sky_radiance(*queries)[0])
    two_pass = relative_errors(skies["sun", 16], skies["sun", 64])
    bruneton = relative_errors(skies["view", 16], skies["sun", 64])
    assert np.median(two_pass) < 1e-3 and two_pass.max() < 1e-2, (np.median(two_pass), two_pass.max())
    assert np.median(bruneton) < 1e-2 and bruneton.max() < 6e-2, (np.median(bruneton), bruneton.max())
