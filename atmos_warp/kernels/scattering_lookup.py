"""Lookups of the 4D scattering tables and of the irradiance table (Bruneton's GetScattering, GetIrradiance).

A scattering table holds, per texel, radiance without phase function. For the single-scattering
tables (order 1) the Rayleigh and Mie phase functions are applied after interpolation, at the
exact nu; the multiple-scattering tables of order >= 2 already contain their angular
dependence (they were integrated against the phase functions).
"""

import warp as wp

from .geometry import Atmosphere, irradiance_uv_from_r_mu_s, scattering_uvwz_from_r_mu_mu_s_nu
from .interpolation import fetch_bilinear, fetch_scattering, scatter_bilinear
from .phase import mie_phase, rayleigh_phase
from .precision import MIE_PHASE_G, real, vec3r


@wp.func
def scattering(
    atmosphere: Atmosphere, table: wp.array4d(dtype=vec3r), r: real, mu: real, mu_s: real, nu: real, ground: bool
) -> vec3r:
    uvwz = scattering_uvwz_from_r_mu_mu_s_nu(
        atmosphere, r, mu, mu_s, nu, ground, table.shape[0], table.shape[1], table.shape[3]
    )
    return fetch_scattering(table, uvwz)


@wp.func
def scattering_of_order(
    atmosphere: Atmosphere,
    scalars: wp.array(dtype=real),
    single_rayleigh: wp.array4d(dtype=vec3r),
    single_mie: wp.array4d(dtype=vec3r),
    multiple: wp.array4d(dtype=vec3r),
    r: real,
    mu: real,
    mu_s: real,
    nu: real,
    ground: bool,
    order: int,
) -> vec3r:
    """Radiance of scattering order `order` arriving at r from direction (mu, mu_s, nu)."""
    if order == 1:
        rayleigh = scattering(atmosphere, single_rayleigh, r, mu, mu_s, nu, ground)
        mie = scattering(atmosphere, single_mie, r, mu, mu_s, nu, ground)
        return rayleigh * rayleigh_phase(nu) + mie * mie_phase(scalars[MIE_PHASE_G], nu)
    return scattering(atmosphere, multiple, r, mu, mu_s, nu, ground)


@wp.func
def irradiance(atmosphere: Atmosphere, table: wp.array2d(dtype=vec3r), r: real, mu_s: real) -> vec3r:
    uv = irradiance_uv_from_r_mu_s(atmosphere, r, mu_s, table.shape[1], table.shape[0])
    return fetch_bilinear(table, uv)


@wp.func
def scatter_irradiance(atmosphere: Atmosphere, adj_table: wp.array2d(dtype=vec3r), r: real, mu_s: real, adj_value: vec3r):
    """Adjoint of irradiance with respect to the table."""
    uv = irradiance_uv_from_r_mu_s(atmosphere, r, mu_s, adj_table.shape[1], adj_table.shape[0])
    scatter_bilinear(adj_table, uv, adj_value)
