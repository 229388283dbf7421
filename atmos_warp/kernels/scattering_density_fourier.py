"""Pass 2 of the sun-frame density with the azimuth integral done in Fourier space.

`scattering_density.py` sums the incident radiance grid I[r, mu_s, (l, m)] against the phase
functions at every texel, 2 N^2 terms with two phase evaluations each. For a fixed zenith
theta_l of the grid and a view of zenith theta_v (cos theta_v = mu) at azimuth phi_v about the
sun, the azimuth part is a circular convolution:

  J_l(phi_v) = integral_0^2pi I_l(phi) P(sin theta_v sin theta_l cos(phi - phi_v) + cos theta_v cos theta_l) d phi.

I_l is even in phi (the sun is at phi = 0) and sampled at phi_m = (m + 1/2) pi / N, m < 2N: its
trigonometric interpolant is I_l(phi) = a_0 / 2 + sum_{k=1}^{N-1} a_k cos(k phi) with

  a_k = (1 / N) sum_m I_lm cos(k phi_m)                      (`compute_incident_radiance_cosine_coefficients`).

The kernel P(.. cos psi ..) is even in psi; with p_k = integral_0^2pi P(psi) cos(k psi) d psi
(`compute_phase_cosine_coefficients`, a Q-point midpoint rule of a smooth periodic function, hence
spectrally accurate; per (r, mu, l) and independent of mu_s, the wavelength and the order),

  J_l(phi_v) = a_0 p_0 / 2 + sum_{k=1}^{N-1} a_k p_k cos(k phi_v),

exactly the azimuth integral of the interpolated I against the phase function (no phase lobe
falls between samples). The zenith integral stays Bruneton's midpoint rule split at the horizon:

  J = beta_R rho_R sum_l w_l J_l,R + beta_M rho_M sum_l w_l J_l,M,   w_l = d theta_l sin theta_l
                                                         (`compute_scattering_density_from_cosine_coefficients`),

N^2 products per texel instead of 2 N^2 phase evaluations (and N cosines cos(k phi_v)).

All three kernels are linear sums in loops (no carried nonlinear state): Warp's own adjoints are
used. The float64 numpy reference is `atmos_warp.reference.scattering_density_by_cosine_series`.
"""

import warp as wp

from .geometry import Atmosphere, scattering_texel_to_r_mu_mu_s_nu
from .multiple_scattering import PhaseIntegrals, phase_integrals
from .phase import mie_phase, rayleigh_phase
from .precision import MIE_PHASE_G, MIE_SCATTERING, PI, RAYLEIGH_SCATTERING, real, vec2r, vec3r
from .profiles import mie_density, rayleigh_density
from .scattering_density import view_in_sun_frame


@wp.func
def zenith_of_row(directions: wp.array2d(dtype=vec3r), i_r: int, l: int, n_phi: int) -> vec2r:
    """(cos theta_l, sin theta_l) of the grid's zenith l at row i_r (its direction m = 0)."""
    omega = directions[i_r, l * n_phi]
    return vec2r(omega[2], wp.sqrt(omega[0] * omega[0] + omega[1] * omega[1]))


@wp.func
def incident_radiance_cosine_coefficient(incident: wp.array3d(dtype=vec3r), i_r: int, i_mu_s: int, l: int, k: int, n_theta: int) -> vec3r:
    """a_k of I[i_r, i_mu_s, l, .] (the weight 1 / N inside the loop: the sum is all Warp's
    adjoint needs to see)."""
    n_phi = 2 * n_theta
    total = vec3r(real(0.0), real(0.0), real(0.0))
    for m in range(n_phi):
        phi = (real(m) + real(0.5)) * PI / real(n_theta)
        total += incident[i_r, i_mu_s, l * n_phi + m] * (wp.cos(real(k) * phi) / real(n_theta))
    return total


@wp.kernel
def compute_incident_radiance_cosine_coefficients(
    incident: wp.array3d(dtype=vec3r),
    n_theta: int,
    coefficients: wp.array3d(dtype=vec3r),
    r_offset: int,
):
    """a[r, mu_s, l N + k] = (1 / N) sum_m I[r, mu_s, l 2N + m] cos(k phi_m)."""
    i_r_local, i_mu_s, lk = wp.tid()
    i_r = i_r_local + r_offset
    l = lk / n_theta
    coefficients[i_r, i_mu_s, lk] = incident_radiance_cosine_coefficient(incident, i_r, i_mu_s, l, lk - l * n_theta, n_theta)


@wp.func
def phase_cosine_coefficient(g: real, spread: real, offset: real, k: int, samples: int) -> vec2r:
    """(p_k of P_R, p_k of P_M) for P(spread cos psi + offset), by the midpoint rule on [0, 2 pi)."""
    total = vec2r(real(0.0), real(0.0))
    step = real(2.0) * PI / real(samples)
    for q in range(samples):
        psi = (real(q) + real(0.5)) * step
        cosine = spread * wp.cos(psi) + offset
        total += vec2r(rayleigh_phase(cosine), mie_phase(g, cosine)) * (wp.cos(real(k) * psi) * step)
    return total


@wp.kernel
def compute_phase_cosine_coefficients(
    atmosphere: Atmosphere,
    scalars: wp.array(dtype=real),
    directions: wp.array2d(dtype=vec3r),
    n_theta: int,
    samples: int,
    size_nu: int,
    size_mu_s: int,
    coefficients: wp.array3d(dtype=vec2r),
    r_offset: int,
):
    """p[r, mu, l N + k]: the phase functions' cosine coefficients in the azimuth between the
    view of texel (r, mu) and the grid's zenith l (they depend on g only)."""
    i_r_local, i_mu, lk = wp.tid()
    i_r = i_r_local + r_offset
    x = scattering_texel_to_r_mu_mu_s_nu(atmosphere, i_r, i_mu, 0, 0, coefficients.shape[0], coefficients.shape[1], size_nu, size_mu_s)
    mu = x[1]
    l = lk / n_theta
    k = lk - l * n_theta
    zenith = zenith_of_row(directions, i_r, l, 2 * n_theta)
    sin_view = wp.sqrt(wp.max(real(1.0) - mu * mu, real(0.0)))
    coefficients[i_r, i_mu, lk] = phase_cosine_coefficient(
        scalars[MIE_PHASE_G], sin_view * zenith[1], mu * zenith[0], k, samples
    )


@wp.func
def cosine_series_phase_sums(
    incident_coefficients: wp.array3d(dtype=vec3r),
    phase_coefficients: wp.array3d(dtype=vec2r),
    zenith_weights: wp.array2d(dtype=real),
    n_theta: int,
    i_r: int,
    i_mu: int,
    i_mu_s: int,
    phi_v: real,
) -> PhaseIntegrals:
    """sum_l w_l (a_0 p_0 / 2 + sum_k a_k p_k cos(k phi_v)), for P_R (row 0) and P_M (row 1)."""
    with_rayleigh_phase = vec3r(real(0.0), real(0.0), real(0.0))
    with_mie_phase = vec3r(real(0.0), real(0.0), real(0.0))
    # cos(k phi_v) afresh for each k: a recurrence would carry state through the loop, which
    # Warp's adjoint replays wrongly (docs/warp_notes.md).
    for k in range(n_theta):
        t_k = wp.cos(real(k) * phi_v)
        if k == 0:
            t_k = real(0.5)  # the k = 0 term counts half
        for l in range(n_theta):
            lk = l * n_theta + k
            a = incident_coefficients[i_r, i_mu_s, lk] * (zenith_weights[i_r, l] * t_k)
            p = phase_coefficients[i_r, i_mu, lk]
            with_rayleigh_phase += a * p[0]
            with_mie_phase += a * p[1]
    return phase_integrals(with_rayleigh_phase, with_mie_phase)


@wp.kernel
def compute_scattering_density_from_cosine_coefficients(
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    scalars: wp.array(dtype=real),
    incident_coefficients: wp.array3d(dtype=vec3r),
    phase_coefficients: wp.array3d(dtype=vec2r),
    zenith_weights: wp.array2d(dtype=real),
    n_theta: int,
    density: wp.array4d(dtype=vec3r),
    r_offset: int,
):
    """J at every texel from the cosine coefficients of its (r, mu_s) row and (r, mu) row.

    The loops live in a function of their own (Warp's adjoint of this kernel is then right; see
    compute_scattering_density_table).
    """
    i_r_local, i_mu, i_nu, i_mu_s = wp.tid()
    i_r = i_r_local + r_offset
    x = scattering_texel_to_r_mu_mu_s_nu(
        atmosphere, i_r, i_mu, i_nu, i_mu_s, density.shape[0], density.shape[1], density.shape[2], density.shape[3]
    )
    view = view_in_sun_frame(x[1], x[2], x[3])
    sin_view = wp.sqrt(view[0] * view[0] + view[1] * view[1])
    phi_v = real(0.0)
    if sin_view > real(0.0):
        phi_v = wp.acos(wp.clamp(view[0] / sin_view, real(-1.0), real(1.0)))
    sums = cosine_series_phase_sums(incident_coefficients, phase_coefficients, zenith_weights, n_theta, i_r, i_mu, i_mu_s, phi_v)
    altitude = x[0] - atmosphere.bottom_radius
    rayleigh_coefficient = spectral[RAYLEIGH_SCATTERING] * rayleigh_density(scalars, altitude)
    mie_coefficient = spectral[MIE_SCATTERING] * mie_density(scalars, altitude)
    density[i_r, i_mu, i_nu, i_mu_s] = wp.cw_mul(sums[0], rayleigh_coefficient) + wp.cw_mul(sums[1], mie_coefficient)
