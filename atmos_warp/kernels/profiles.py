"""Density profiles of the three constituents, as functions of the altitude h = r - R.

Rayleigh and Mie: exp(-h / H) with the scale heights H_R, H_M (differentiable). Ozone: a tent,
1 at its centre altitude and 0 beyond centre +- width / 2 (Bruneton's two linear layers for
centre 25 km, width 30 km). All are 0 below the ground, which only matters for rays that pass
through the planet.
"""

import warp as wp

from .precision import MIE_SCALE_HEIGHT, OZONE_CENTER_ALTITUDE, OZONE_WIDTH, RAYLEIGH_SCALE_HEIGHT, real, vec3r


@wp.func
def rayleigh_density(scalars: wp.array(dtype=real), altitude: real) -> real:
    if altitude < real(0.0):
        return real(0.0)
    return wp.exp(-altitude / scalars[RAYLEIGH_SCALE_HEIGHT])


@wp.func
def mie_density(scalars: wp.array(dtype=real), altitude: real) -> real:
    if altitude < real(0.0):
        return real(0.0)
    return wp.exp(-altitude / scalars[MIE_SCALE_HEIGHT])


@wp.func
def ozone_density(scalars: wp.array(dtype=real), altitude: real) -> real:
    if altitude < real(0.0):
        return real(0.0)
    half_width = real(0.5) * scalars[OZONE_WIDTH]
    return wp.clamp(real(1.0) - wp.abs(altitude - scalars[OZONE_CENTER_ALTITUDE]) / half_width, real(0.0), real(1.0))


@wp.func
def densities(scalars: wp.array(dtype=real), altitude: real) -> vec3r:
    """(Rayleigh, Mie, ozone) densities at one altitude."""
    return vec3r(rayleigh_density(scalars, altitude), mie_density(scalars, altitude), ozone_density(scalars, altitude))
