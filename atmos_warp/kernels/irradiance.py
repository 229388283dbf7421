"""Ground irradiance: direct (from the sun) and indirect (from the sky), on a horizontal surface.

Direct: E_sun T(r, mu_s) times the average cosine of the solar disc seen from the point, which
is mu_s when the disc is fully above the horizontal plane, 0 when fully below, and
(mu_s + alpha_s)^2 / (4 alpha_s) in between (a linear approximation of the visible part).

Indirect of order n: E_n(r, mu_s) = integral over the upper hemisphere of L_n(r, omega) omega_z
d omega, by the midpoint rule on `directions` (Bruneton: 16 theta x 64 phi).
"""

import warp as wp

from .geometry import Atmosphere, r_mu_s_from_irradiance_uv
from .precision import SOLAR_IRRADIANCE, real, vec2r, vec3r
from .scattering_lookup import scattering_of_order
from .transmittance import transmittance_to_top_atmosphere_boundary


@wp.func
def average_cosine_of_sun_disc(atmosphere: Atmosphere, mu_s: real) -> real:
    alpha_s = atmosphere.sun_angular_radius
    if mu_s < -alpha_s:
        return real(0.0)
    if mu_s > alpha_s:
        return mu_s
    return (mu_s + alpha_s) * (mu_s + alpha_s) / (real(4.0) * alpha_s)


@wp.func
def irradiance_texel_to_r_mu_s(atmosphere: Atmosphere, i_r: int, i_mu_s: int, size_r: int, size_mu_s: int) -> vec2r:
    uv = vec2r((real(i_mu_s) + real(0.5)) / real(size_mu_s), (real(i_r) + real(0.5)) / real(size_r))
    return r_mu_s_from_irradiance_uv(atmosphere, uv, size_mu_s, size_r)


@wp.kernel
def compute_direct_irradiance_table(
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    transmittance: wp.array2d(dtype=vec3r),
    table: wp.array2d(dtype=vec3r),
):
    i_r, i_mu_s = wp.tid()
    x = irradiance_texel_to_r_mu_s(atmosphere, i_r, i_mu_s, table.shape[0], table.shape[1])
    t = transmittance_to_top_atmosphere_boundary(atmosphere, transmittance, x[0], x[1])
    table[i_r, i_mu_s] = wp.cw_mul(spectral[SOLAR_IRRADIANCE], t) * average_cosine_of_sun_disc(atmosphere, x[1])


@wp.kernel
def compute_indirect_irradiance_table(
    atmosphere: Atmosphere,
    scalars: wp.array(dtype=real),
    single_rayleigh: wp.array4d(dtype=vec3r),
    single_mie: wp.array4d(dtype=vec3r),
    multiple: wp.array4d(dtype=vec3r),
    directions: wp.array(dtype=vec3r),
    solid_angles: wp.array(dtype=real),
    order: int,
    table: wp.array2d(dtype=vec3r),
):
    """Sky irradiance due to scattering of order `order` (the upper hemisphere, ground = false)."""
    i_r, i_mu_s = wp.tid()
    x = irradiance_texel_to_r_mu_s(atmosphere, i_r, i_mu_s, table.shape[0], table.shape[1])
    r = x[0]
    mu_s = x[1]
    omega_s = vec3r(wp.sqrt(wp.max(real(1.0) - mu_s * mu_s, real(0.0))), real(0.0), mu_s)
    total = vec3r(real(0.0), real(0.0), real(0.0))
    for k in range(directions.shape[0]):
        omega = directions[k]
        nu = wp.dot(omega, omega_s)
        radiance = scattering_of_order(
            atmosphere, scalars, single_rayleigh, single_mie, multiple, r, omega[2], mu_s, nu, False, order
        )
        total += radiance * (omega[2] * solid_angles[k])
    table[i_r, i_mu_s] = total


@wp.kernel
def add_2d(a: wp.array2d(dtype=vec3r), b: wp.array2d(dtype=vec3r), out: wp.array2d(dtype=vec3r)):
    i, j = wp.tid()
    out[i, j] = a[i, j] + b[i, j]
