"""Warp kernels and functions of the precomputation and the lookups (one module per stage).

Import through `atmos_warp.kernel_variants.load(precision)`, which gives this package in float32
or its float64 twin.
"""

from . import geometry, interpolation, irradiance, multiple_scattering, multiple_scattering_adjoint, phase, precision, profiles, scattering_density, scattering_density_adjoint, scattering_lookup, single_scattering, single_scattering_adjoint, sky, transmittance  # noqa: F401
