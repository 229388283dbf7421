"""What a viewer sees, from the precomputed tables (Bruneton's GetSkyRadiance, GetSunAndSkyIrradiance).

Sky radiance towards (r, mu) with the sun at (mu_s, nu):
  L = S(r, mu, mu_s, nu) P_R(nu) + S_M(r, mu, mu_s, nu) P_M(g, nu),
with S the combined table (single Rayleigh + multiple / P_R) and S_M the single Mie table.
A viewer above the atmosphere is first moved along the ray to where it enters; a ray that misses
the atmosphere sees nothing. The sun's disc itself is not included.

Irradiance on a surface with normal n at a point p (|p| = r): sky = E_sky(r, mu_s) (1 + n . p / r) / 2
(the table holds irradiance on a horizontal surface; the factor is the fraction of the sky the
tilted surface sees), sun = E_sun T_sun(r, mu_s) max(n . s, 0).
"""

import warp as wp

from .geometry import Atmosphere, ray_intersects_ground
from .phase import mie_phase, rayleigh_phase
from .precision import MIE_PHASE_G, SOLAR_IRRADIANCE, real, vec3r, vec4r
from .scattering_lookup import irradiance, scattering
from .transmittance import (
    compute_transmittance_to_top_atmosphere_boundary,
    transmittance_to_sun,
    transmittance_to_top_atmosphere_boundary,
)


@wp.func
def viewer_at_atmosphere_entry(atmosphere: Atmosphere, r: real, mu: real, mu_s: real, nu: real) -> vec4r:
    """(r, mu, mu_s, 1) where the view ray of a viewer above the atmosphere enters it; (.., 0) if it misses.

    The entry is the nearer root of d^2 + 2 r mu d + r^2 = Rt^2; along the ray the cosines become
    (r mu + d) / Rt and (r mu_s + d nu) / Rt.
    """
    rt = atmosphere.top_radius
    r_mu = r * mu
    discriminant = r_mu * r_mu - (r - rt) * (r + rt)
    if discriminant < real(0.0) or r_mu > real(0.0):
        return vec4r(r, mu, mu_s, real(0.0))
    d = -r_mu - wp.sqrt(discriminant)
    return vec4r(rt, wp.clamp((r_mu + d) / rt, real(-1.0), real(1.0)), wp.clamp((r * mu_s + d * nu) / rt, real(-1.0), real(1.0)), real(1.0))


@wp.func
def viewer_in_atmosphere(atmosphere: Atmosphere, r: real, mu: real, mu_s: real, nu: real) -> vec4r:
    """(r, mu, mu_s, 1) of the viewer, moved to where its view enters the atmosphere if it is above; (.., 0) if the view misses it."""
    if r > atmosphere.top_radius:
        return viewer_at_atmosphere_entry(atmosphere, r, mu, mu_s, nu)
    return vec4r(r, mu, mu_s, real(1.0))


@wp.func
def sky_radiance(
    atmosphere: Atmosphere,
    scalars: wp.array(dtype=real),
    scattering_table: wp.array4d(dtype=vec3r),
    single_mie_table: wp.array4d(dtype=vec3r),
    r: real,
    mu: real,
    mu_s: real,
    nu: real,
) -> vec3r:
    viewer = viewer_in_atmosphere(atmosphere, r, mu, mu_s, nu)
    if viewer[3] == real(0.0):
        return vec3r(real(0.0), real(0.0), real(0.0))
    ground = ray_intersects_ground(atmosphere, viewer[0], viewer[1])
    s = scattering(atmosphere, scattering_table, viewer[0], viewer[1], viewer[2], nu, ground)
    s_mie = scattering(atmosphere, single_mie_table, viewer[0], viewer[1], viewer[2], nu, ground)
    return s * rayleigh_phase(nu) + s_mie * mie_phase(scalars[MIE_PHASE_G], nu)


@wp.func
def multiple_scattering_radiance(
    atmosphere: Atmosphere,
    scattering_table: wp.array4d(dtype=vec3r),
    single_rayleigh_table: wp.array4d(dtype=vec3r),
    r: real,
    mu: real,
    mu_s: real,
    nu: real,
) -> vec3r:
    """The orders >= 2 of `sky_radiance`: (S - S_R,single)(r, mu, mu_s, nu) P_R(nu).

    The combined table S holds single Rayleigh plus multiple / P_R, and a lookup is linear in
    the table, so the lookup of the difference is the multiple-scattering radiance alone (the
    fit adds single scattering integrated exactly along each sample's ray, fit/direct_single_scattering.py).
    """
    viewer = viewer_in_atmosphere(atmosphere, r, mu, mu_s, nu)
    if viewer[3] == real(0.0):
        return vec3r(real(0.0), real(0.0), real(0.0))
    ground = ray_intersects_ground(atmosphere, viewer[0], viewer[1])
    s = scattering(atmosphere, scattering_table, viewer[0], viewer[1], viewer[2], nu, ground)
    s_single = scattering(atmosphere, single_rayleigh_table, viewer[0], viewer[1], viewer[2], nu, ground)
    return (s - s_single) * rayleigh_phase(nu)


@wp.kernel
def evaluate_multiple_scattering(
    atmosphere: Atmosphere,
    scattering_table: wp.array4d(dtype=vec3r),
    single_rayleigh_table: wp.array4d(dtype=vec3r),
    r: wp.array(dtype=real),
    mu: wp.array(dtype=real),
    mu_s: wp.array(dtype=real),
    nu: wp.array(dtype=real),
    radiance: wp.array(dtype=vec3r),
):
    i = wp.tid()
    radiance[i] = multiple_scattering_radiance(atmosphere, scattering_table, single_rayleigh_table, r[i], mu[i], mu_s[i], nu[i])


@wp.func
def view_transmittance_to_top(
    atmosphere: Atmosphere, transmittance: wp.array2d(dtype=vec3r), r: real, mu: real
) -> vec3r:
    """Transmittance from the viewer to the top along the view; 0 if the ray hits the ground."""
    if r > atmosphere.top_radius:
        entry = viewer_at_atmosphere_entry(atmosphere, r, mu, real(0.0), real(0.0))
        if entry[3] == real(0.0):
            return vec3r(real(1.0), real(1.0), real(1.0))
        r = entry[0]
        mu = entry[1]
    if ray_intersects_ground(atmosphere, r, mu):
        return vec3r(real(0.0), real(0.0), real(0.0))
    return transmittance_to_top_atmosphere_boundary(atmosphere, transmittance, r, mu)


@wp.kernel
def evaluate_sky(
    atmosphere: Atmosphere,
    scalars: wp.array(dtype=real),
    transmittance: wp.array2d(dtype=vec3r),
    scattering_table: wp.array4d(dtype=vec3r),
    single_mie_table: wp.array4d(dtype=vec3r),
    r: wp.array(dtype=real),
    mu: wp.array(dtype=real),
    mu_s: wp.array(dtype=real),
    nu: wp.array(dtype=real),
    radiance: wp.array(dtype=vec3r),
    view_transmittance: wp.array(dtype=vec3r),
):
    i = wp.tid()
    radiance[i] = sky_radiance(atmosphere, scalars, scattering_table, single_mie_table, r[i], mu[i], mu_s[i], nu[i])
    view_transmittance[i] = view_transmittance_to_top(atmosphere, transmittance, r[i], mu[i])


@wp.kernel
def evaluate_sun_and_sky_irradiance(
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    transmittance: wp.array2d(dtype=vec3r),
    irradiance_table: wp.array2d(dtype=vec3r),
    r: wp.array(dtype=real),
    mu_s: wp.array(dtype=real),
    sun_irradiance: wp.array(dtype=vec3r),
    sky_irradiance: wp.array(dtype=vec3r),
):
    """Irradiance on a horizontal surface at (r, mu_s): the sun's (direct) and the sky's."""
    i = wp.tid()
    sun_irradiance[i] = wp.cw_mul(spectral[SOLAR_IRRADIANCE], transmittance_to_sun(atmosphere, transmittance, r[i], mu_s[i])) * wp.max(mu_s[i], real(0.0))
    sky_irradiance[i] = irradiance(atmosphere, irradiance_table, r[i], mu_s[i])


@wp.kernel
def evaluate_scattering_tables(
    atmosphere: Atmosphere,
    scattering_table: wp.array4d(dtype=vec3r),
    single_mie_table: wp.array4d(dtype=vec3r),
    r: wp.array(dtype=real),
    mu: wp.array(dtype=real),
    mu_s: wp.array(dtype=real),
    nu: wp.array(dtype=real),
    ground: wp.array(dtype=wp.int32),
    scattering_out: wp.array(dtype=vec3r),
    single_mie_out: wp.array(dtype=vec3r),
):
    """Raw 4D lookups (no phase functions), with the ground flag given, as the tests need."""
    i = wp.tid()
    scattering_out[i] = scattering(atmosphere, scattering_table, r[i], mu[i], mu_s[i], nu[i], ground[i] != 0)
    single_mie_out[i] = scattering(atmosphere, single_mie_table, r[i], mu[i], mu_s[i], nu[i], ground[i] != 0)


@wp.kernel
def evaluate_transmittance(
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    scalars: wp.array(dtype=real),
    transmittance: wp.array2d(dtype=vec3r),
    intervals: int,
    r: wp.array(dtype=real),
    mu: wp.array(dtype=real),
    from_table: wp.array(dtype=vec3r),
    direct: wp.array(dtype=vec3r),
):
    """Transmittance to the top at points: from the table, and by direct integration (intervals > 0)."""
    i = wp.tid()
    from_table[i] = transmittance_to_top_atmosphere_boundary(atmosphere, transmittance, r[i], mu[i])
    if intervals > 0:
        direct[i] = compute_transmittance_to_top_atmosphere_boundary(atmosphere, spectral, scalars, r[i], mu[i], intervals)
