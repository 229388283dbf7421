"""The floating-point type of this copy of the kernels.

The Warp kernels of `atmos_warp.kernels` are written once, in terms of `real` and `vec3r`. The
package is imported twice (see `atmos_warp.kernels.variants`): as `atmos_warp.kernels` in float32
(the fast path) and as `atmos_warp._kernels_f64` in float64 (for gradient checks against finite
differences, which float32 cannot resolve). Every literal in kernel code is therefore written as
`real(0.5)`, since Warp refuses to mix float32 literals with float64 values.
"""

import warp as wp

IS_FLOAT64 = __package__.endswith("_f64")
real = wp.float64 if IS_FLOAT64 else wp.float32
vec2r = wp.types.vector(2, real)
vec3r = wp.types.vector(3, real)
vec4r = wp.types.vector(4, real)

# Rows of the per-channel parameter array `spectral` (one vec3 per row: 3 wavelengths at once).
SOLAR_IRRADIANCE = wp.constant(0)
RAYLEIGH_SCATTERING = wp.constant(1)
MIE_SCATTERING = wp.constant(2)
MIE_EXTINCTION = wp.constant(3)
OZONE_ABSORPTION = wp.constant(4)
GROUND_ALBEDO = wp.constant(5)
SPECTRAL_ROWS = 6

# Entries of the scalar parameter array `scalars`.
RAYLEIGH_SCALE_HEIGHT = wp.constant(0)
MIE_SCALE_HEIGHT = wp.constant(1)
MIE_PHASE_G = wp.constant(2)
OZONE_CENTER_ALTITUDE = wp.constant(3)
OZONE_WIDTH = wp.constant(4)
SCALAR_ENTRIES = 5

PI = wp.constant(real(3.14159265358979323846))
