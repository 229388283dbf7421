"""From spectral radiance to colour: CIE 1931 XYZ, linear and encoded sRGB, luminance.

The atmosphere model computes spectral radiance L(lambda) in W m^-2 sr^-1 nm^-1 at a few
wavelengths (3 for the RGB model, 47 for the spectral one). A colour is a set of integrals of
L against the CIE 1931 2-degree colour matching functions xbar, ybar, zbar:

    X = int L(lambda) xbar(lambda) dlambda,   Y = ...,   Z = ...   (360 nm to 830 nm)

Since L is known only at the samples, we must choose how to fill in the spectrum between and
beyond them. Whatever the choice, as long as it is linear in the samples, the integrals are a
fixed (3, n) matrix M with XYZ = M @ L, computed once per wavelength set. This file builds
that matrix for the two regimes that matter:

  * many samples ("cie-integral"): the samples resolve the spectrum, so we interpolate it
    linearly between them and hold it constant beyond the first and last, exactly as
    Bruneton's `Model::ConvertSpectrumToLinearSrgb` does (model.cc), but with an exact
    quadrature instead of a 1 nm rectangle sum;
  * few samples ("sparse-lambda-3", fewer than 10, e.g. 680, 550, 440 nm): a plain
    interpolation of 3 samples is a poor spectrum. Bruneton (model.cc,
    `ComputeSpectralRadianceToLuminanceFactors`, and Section 14.3 of arXiv 1612.04336)
    assumes that sky light follows a lambda^-3 law around each sample. We use that law as
    the *shape* of the spectrum: we interpolate L(lambda) / lambda^-3 linearly between the
    samples and extrapolate with lambda^-3 beyond them. A lambda^-3 spectrum is then
    reconstructed exactly (as with Bruneton's factors), and a measured sky is reproduced to
    a few percent (see tests/test_spectrum.py). Bruneton's own diagonal factors are also
    given, in `bruneton_radiance_to_luminance_factors`, to match his renderings.

XYZ here is in radiometric units, WITHOUT the 683 lm/W factor (as the X, Y, Z columns of
../shared/data/kider2014): Y is in W m^-2 sr^-1 and the luminance is 683 Y cd m^-2. Linear sRGB
is XYZ_TO_LINEAR_SRGB @ XYZ, on the same absolute scale. Arrays are channel last, as in
docs/conventions.md.

The CIE table (data/cie1931_2deg_5nm.csv) holds the CIE 1931 2-degree colour matching
functions at 5 nm from 360 to 830 nm, as tabulated by CVRL (ciexyz31.txt) and used by Bruneton
(atmosphere/constants.h).
"""

from __future__ import annotations

import csv
import functools
from importlib import resources
from typing import Sequence

import numpy as np

from .errors import ParameterError

# --------------------------------------------------------------------- constants
#: The maximum luminous efficacy of radiation, lm/W: luminance (cd m^-2) = 683 Y.
MAX_LUMINOUS_EFFICACY_LM_W = 683.0

#: The conversion from CIE XYZ to linear sRGB of IEC 61966-2-1 (D65 white), with the 4-digit
#: coefficients of the standard (as Bruneton's XYZ_TO_SRGB in constants.h).
XYZ_TO_LINEAR_SRGB = np.array(
    [
        [+3.2406, -1.5372, -0.4986],
        [-0.9689, +1.8758, +0.0415],
        [+0.0557, -0.2040, +1.0570],
    ]
)
XYZ_TO_LINEAR_SRGB.setflags(write=False)

#: Its exact inverse (not the standard's rounded RGB -> XYZ matrix), so that the round trip
#: XYZ -> sRGB -> XYZ is the identity to rounding.
LINEAR_SRGB_TO_XYZ = np.linalg.inv(XYZ_TO_LINEAR_SRGB)
LINEAR_SRGB_TO_XYZ.setflags(write=False)

#: Bruneton's name for the same matrix.
XYZ_TO_SRGB = XYZ_TO_LINEAR_SRGB

#: Y of a linear sRGB colour: the second row of LINEAR_SRGB_TO_XYZ (about 0.2126, 0.7152, 0.0722).
LINEAR_SRGB_LUMINANCE_WEIGHTS = LINEAR_SRGB_TO_XYZ[1].copy()
LINEAR_SRGB_LUMINANCE_WEIGHTS.setflags(write=False)

#: The range of the colour matching functions, nm: they are 0 outside.
CIE_MIN_WAVELENGTH_NM = 360.0
CIE_MAX_WAVELENGTH_NM = 830.0

#: The names `conversion_method` returns.
CIE_INTEGRAL_METHOD = "cie-integral"
SPARSE_LAMBDA_3_METHOD = "sparse-lambda-3"
CONVERSION_METHODS = (CIE_INTEGRAL_METHOD, SPARSE_LAMBDA_3_METHOD)

#: With fewer samples than this, the spectrum is reconstructed with the lambda^-3 law.
SPARSE_SPECTRUM_SAMPLE_LIMIT = 10

#: The power law assumed for sky light between and beyond sparse samples (Bruneton's -3).
SKY_LAMBDA_POWER = -3.0


# --------------------------------------------------------------------- the CIE table
@functools.cache
def _cie_table() -> np.ndarray:
    """The (95, 4) table: wavelength in nm, xbar, ybar, zbar (read once, from the package)."""
    text = resources.files("atmos_warp").joinpath("data/cie1931_2deg_5nm.csv").read_text()
    rows = list(csv.reader(text.splitlines()))
    table = np.array([[float(value) for value in row] for row in rows[1:]], dtype=np.float64)
    table.setflags(write=False)
    return table


def cie_1931_color_matching_table() -> np.ndarray:
    """A copy of the tabulated CIE 1931 2-degree functions: columns lambda_nm, xbar, ybar, zbar."""
    return _cie_table().copy()


def cie_1931_color_matching(wavelengths_nm) -> np.ndarray:
    """xbar, ybar, zbar at `wavelengths_nm` (any shape): an array of that shape + (3,).

    Linear interpolation in the 5 nm table, as Bruneton's CieColorMatchingFunctionTableValue,
    and 0 outside [360, 830] nm (the table's own end values are kept at the ends).
    """
    wavelengths = np.asarray(wavelengths_nm, dtype=np.float64)
    table = _cie_table()
    values = np.stack(
        [np.interp(wavelengths, table[:, 0], table[:, k], left=0.0, right=0.0) for k in (1, 2, 3)],
        axis=-1,
    )
    return values


# --------------------------------------------------------------------- checking inputs
def _as_wavelengths(wavelengths_nm) -> np.ndarray:
    """A 1-D float64 array of distinct, finite, positive wavelengths, or a ParameterError."""
    try:
        wavelengths = np.asarray(wavelengths_nm, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"wavelengths_nm = {wavelengths_nm!r} is not a list of numbers") from None
    if wavelengths.ndim != 1 or wavelengths.size == 0:
        raise ParameterError(
            f"wavelengths_nm has shape {wavelengths.shape}; give a non-empty 1-D list of wavelengths in nm"
        )
    if not np.all(np.isfinite(wavelengths)) or np.any(wavelengths <= 0.0):
        raise ParameterError(f"wavelengths_nm = {wavelengths.tolist()} must be finite and positive (nm)")
    if np.unique(wavelengths).size != wavelengths.size:
        raise ParameterError(f"wavelengths_nm = {wavelengths.tolist()} has repeated values; give each once")
    return wavelengths


def check_colour_wavelengths(wavelengths_nm) -> np.ndarray:
    """The wavelengths as for `_as_wavelengths`, refused (ParameterError) if none is in [360, 830] nm.

    Outside that range the colour matching functions are 0, so a colour of such samples would be
    made entirely by the reconstruction's extrapolation (held constant, or lambda^-3: a bright
    blue sky from infrared samples). Every conversion to XYZ, sRGB or luminance calls this;
    commands that make colour can call it up front. Radiance itself has no such limit.
    """
    wavelengths = _as_wavelengths(wavelengths_nm)
    inside = (wavelengths >= CIE_MIN_WAVELENGTH_NM) & (wavelengths <= CIE_MAX_WAVELENGTH_NM)
    if not inside.any():
        raise ParameterError(
            f"wavelengths_nm = {[float(w) for w in wavelengths]} has no sample in the colour matching range "
            f"[{CIE_MIN_WAVELENGTH_NM:g}, {CIE_MAX_WAVELENGTH_NM:g}] nm; colour output (images, previews, colour "
            "fits) needs at least one"
        )
    return wavelengths


def _as_spectra(radiance, wavelengths: np.ndarray) -> np.ndarray:
    """`radiance` as a float array whose last axis has one value per wavelength."""
    spectra = np.asarray(radiance, dtype=np.float64)
    if spectra.ndim == 0 or spectra.shape[-1] != wavelengths.size:
        raise ParameterError(
            f"radiance has shape {spectra.shape} but there are {wavelengths.size} wavelengths; "
            "its last axis must hold one value per wavelength"
        )
    return spectra


# --------------------------------------------------------------------- choosing the method
def conversion_method(wavelengths_nm) -> str:
    """The name of the spectrum -> colour method used for this wavelength set.

    "cie-integral" when there are at least 10 samples (they resolve the spectrum),
    "sparse-lambda-3" below that (the lambda^-3 reconstruction of sparse sky samples).
    """
    wavelengths = _as_wavelengths(wavelengths_nm)
    return CIE_INTEGRAL_METHOD if wavelengths.size >= SPARSE_SPECTRUM_SAMPLE_LIMIT else SPARSE_LAMBDA_3_METHOD


def _checked_method(wavelengths: np.ndarray, method: str | None) -> str:
    if method is None:
        return conversion_method(wavelengths)
    if method not in CONVERSION_METHODS:
        raise ParameterError(f"method = {method!r} is unknown; valid methods are {', '.join(CONVERSION_METHODS)}")
    return method


# --------------------------------------------------------------------- the integration weights
#
# Both methods reconstruct the spectrum as a combination of basis functions, one per sample:
#
#     L(lambda) = sum_i L_i phi_i(lambda),   phi_i(lambda) = hat_i(lambda) (lambda / lambda_i)^p
#
# where hat_i is the piecewise-linear "hat" of sample i (1 at lambda_i, 0 at its neighbours),
# with the first and last hats held at 1 beyond the outermost samples. Between two samples
# this interpolates L(lambda) / lambda^p linearly; beyond them it extrapolates with the
# lambda^p law. p = 0 is Bruneton's plain interpolation (ConvertSpectrumToLinearSrgb), p = -3
# his sky-light law. Then
#
#     M[:, i] = int cmf(lambda) phi_i(lambda) dlambda.
#
# The integrand is smooth between the table's 5 nm knots and the sample wavelengths, so a
# 4-point Gauss-Legendre rule on each interval between these knots is exact for p = 0 (a
# product of two linear functions) and exact to about 1e-12 for p = -3.

_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(4)


def _quadrature(wavelengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights (nm) over [360, 830] nm, with a knot at each table row and sample."""
    table_wavelengths = _cie_table()[:, 0]
    inside = wavelengths[(wavelengths > CIE_MIN_WAVELENGTH_NM) & (wavelengths < CIE_MAX_WAVELENGTH_NM)]
    knots = np.union1d(table_wavelengths, inside)
    low, high = knots[:-1, None], knots[1:, None]
    nodes = 0.5 * (low + high) + 0.5 * (high - low) * _GAUSS_NODES
    weights = 0.5 * (high - low) * _GAUSS_WEIGHTS
    return nodes.ravel(), weights.ravel()


def _reconstruction_basis(wavelengths: np.ndarray, lambda_power: float, nodes: np.ndarray) -> np.ndarray:
    """phi_i at the nodes, shape (n, m), in the caller's order of wavelengths."""
    order = np.argsort(wavelengths)
    sorted_wavelengths = wavelengths[order]
    identity = np.eye(wavelengths.size)
    # np.interp holds the end values beyond the first and last samples: the clamped hats.
    hats = np.stack([np.interp(nodes, sorted_wavelengths, identity[i]) for i in range(wavelengths.size)])
    basis = np.empty_like(hats)
    basis[order] = hats
    if lambda_power != 0.0:
        basis *= (nodes[None, :] / wavelengths[:, None]) ** lambda_power
    return basis


@functools.lru_cache(maxsize=64)
def _xyz_matrix(wavelengths: tuple[float, ...], lambda_power: float) -> np.ndarray:
    wavelengths_array = np.array(wavelengths, dtype=np.float64)
    nodes, weights = _quadrature(wavelengths_array)
    weighted_cmf = cie_1931_color_matching(nodes).T * weights  # (3, m)
    matrix = weighted_cmf @ _reconstruction_basis(wavelengths_array, lambda_power, nodes).T
    matrix.setflags(write=False)
    return matrix


def spectral_radiance_to_xyz_matrix(wavelengths_nm, method: str | None = None) -> np.ndarray:
    """The (3, n) matrix M with XYZ = M @ L for radiance L sampled at `wavelengths_nm`.

    The wavelengths may be in any order and spacing; the columns follow their order. XYZ is
    without the 683 lm/W factor. `method` (default: `conversion_method(wavelengths_nm)`)
    selects the plain integral ("cie-integral") or the lambda^-3 reconstruction of sparse
    sky samples ("sparse-lambda-3"). At least one wavelength must be in [360, 830] nm
    (`check_colour_wavelengths`).
    """
    wavelengths = check_colour_wavelengths(wavelengths_nm)
    method = _checked_method(wavelengths, method)
    lambda_power = 0.0 if method == CIE_INTEGRAL_METHOD else SKY_LAMBDA_POWER
    return _xyz_matrix(tuple(float(w) for w in wavelengths), lambda_power).copy()


def three_wavelength_to_linear_srgb_matrix(wavelengths_nm, lambda_power: float = SKY_LAMBDA_POWER) -> np.ndarray:
    """The (3, n) matrix from a few radiance samples (e.g. at 680, 550, 440 nm) to linear sRGB.

    The spectrum is L(lambda) = lambda^p times the linear interpolation of L_i / lambda_i^p
    between the samples, and L_end (lambda / lambda_end)^p beyond them, integrated against the
    CMFs. p = -3 (the default) is Bruneton's law for sky light: a lambda^-3 spectrum comes out
    exactly, and a lambda^-4 (Rayleigh) one within about 0.002 in chromaticity. Use
    `lambda_power=0` for direct sunlight, whose spectrum has no such slope (Bruneton's sun
    factors also use 0). Works for any number of samples, one included, if one at least is in
    [360, 830] nm (`check_colour_wavelengths`).
    """
    wavelengths = check_colour_wavelengths(wavelengths_nm)
    lambda_power = float(lambda_power)
    if not np.isfinite(lambda_power):
        raise ParameterError(f"lambda_power = {lambda_power!r} must be a finite number")
    return XYZ_TO_LINEAR_SRGB @ _xyz_matrix(tuple(float(w) for w in wavelengths), lambda_power)


def spectral_radiance_to_linear_srgb_matrix(wavelengths_nm, method: str | None = None) -> np.ndarray:
    """The (3, n) matrix from radiance at `wavelengths_nm` to linear sRGB: XYZ_TO_SRGB @ M_xyz.

    The one conversion from an atmosphere's wavelengths (any order, any number) to colour that
    every image, preview and colour fit uses. The method is picked by `conversion_method` unless
    given, as in `spectral_radiance_to_xyz_matrix`; wavelengths with no sample in [360, 830] nm
    are refused (`check_colour_wavelengths`).
    """
    return XYZ_TO_LINEAR_SRGB @ spectral_radiance_to_xyz_matrix(wavelengths_nm, method)


# --------------------------------------------------------------------- applying them
def spectral_radiance_to_xyz(radiance, wavelengths_nm, method: str | None = None) -> np.ndarray:
    """XYZ (last axis 3, no 683 factor) of radiance whose last axis holds the wavelengths."""
    wavelengths = _as_wavelengths(wavelengths_nm)
    spectra = _as_spectra(radiance, wavelengths)
    return spectra @ spectral_radiance_to_xyz_matrix(wavelengths, method).T


def spectral_radiance_to_linear_srgb(radiance, wavelengths_nm, method: str | None = None) -> np.ndarray:
    """Linear sRGB (last axis 3, same absolute scale as XYZ) of radiance, wavelengths last."""
    return spectral_radiance_to_xyz(radiance, wavelengths_nm, method) @ XYZ_TO_LINEAR_SRGB.T


def xyz_to_chromaticity(xyz) -> np.ndarray:
    """The chromaticity (x, y) = (X, Y) / (X + Y + Z), last axis 3 -> last axis 2."""
    xyz = np.asarray(xyz, dtype=np.float64)
    return xyz[..., :2] / np.sum(xyz, axis=-1, keepdims=True)


def linear_srgb_to_luminance(linear_srgb) -> np.ndarray:
    """Y of linear sRGB colours (last axis 3), in the units of the input (x 683 for cd m^-2)."""
    return np.asarray(linear_srgb, dtype=np.float64) @ LINEAR_SRGB_LUMINANCE_WEIGHTS


def luminance_cd_m2(radiance, wavelengths_nm, method: str | None = None) -> np.ndarray:
    """Luminance in cd m^-2 = 683 Y of spectral radiance (W m^-2 sr^-1 nm^-1, wavelengths last)."""
    return MAX_LUMINOUS_EFFICACY_LM_W * spectral_radiance_to_xyz(radiance, wavelengths_nm, method)[..., 1]


# --------------------------------------------------------------------- the sRGB transfer function
#
# IEC 61966-2-1 encodes a linear value c in [0, 1] as 12.92 c below 0.0031308 and
# 1.055 c^(1/2.4) - 0.055 above; the two pieces meet (to 4 digits) at c = 0.0031308, where the
# encoded value is 0.04045. We apply the curve to |c| and keep the sign (as "extended sRGB"
# does), and do not clip above 1, so that out-of-gamut and HDR values survive a round trip;
# clipping and tone mapping are the caller's choice.


def _as_float(values) -> np.ndarray:
    array = np.asarray(values)
    return array if np.issubdtype(array.dtype, np.floating) else array.astype(np.float64)


def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function: linear values (any shape) to encoded values."""
    linear = _as_float(linear)
    magnitude = np.abs(linear)
    encoded = np.where(
        magnitude <= 0.0031308,
        12.92 * magnitude,
        1.055 * np.power(np.maximum(magnitude, 0.0031308), 1.0 / 2.4) - 0.055,
    )
    return (np.sign(linear) * encoded).astype(linear.dtype, copy=False)


def srgb_decode(encoded) -> np.ndarray:
    """The inverse sRGB transfer function: encoded values (any shape) to linear values."""
    encoded = _as_float(encoded)
    magnitude = np.abs(encoded)
    linear = np.where(
        magnitude <= 0.04045,
        magnitude / 12.92,
        np.power((np.maximum(magnitude, 0.04045) + 0.055) / 1.055, 2.4),
    )
    return (np.sign(encoded) * linear).astype(encoded.dtype, copy=False)


# --------------------------------------------------------------------- Bruneton's own factors
def bruneton_radiance_to_luminance_factors(
    wavelengths_nm: Sequence[float],
    solar_irradiance_w_m2_nm: Sequence[float],
    lambda_power: float,
    channel_wavelengths_nm: Sequence[float] = (680.0, 550.0, 440.0),
) -> np.ndarray:
    """Bruneton's k_r, k_g, k_b (model.cc ComputeSpectralRadianceToLuminanceFactors), lm nm / W.

    His 3-wavelength renderer converts the radiance L_c at each channel wavelength lambda_c to
    the sRGB luminance of that channel alone, assuming that the whole spectrum has the shape
    L_c S(lambda) / S(lambda_c) (lambda / lambda_c)^p (S the solar spectrum, p = -3 for the
    sky, 0 for the sun):

        k_c = 683 sum_{lambda = 360..829 nm, 1 nm} cbar(lambda) S(lambda) / S(lambda_c) (lambda / lambda_c)^p

    with cbar = the row of XYZ_TO_SRGB @ (xbar, ybar, zbar) for channel c, and S interpolated
    linearly in `solar_irradiance_w_m2_nm` (held constant beyond its ends). Then sRGB luminance
    = (k_r L_r, k_g L_g, k_b L_b). This is a diagonal conversion; use it to match Bruneton's
    images. `three_wavelength_to_linear_srgb_matrix` couples the channels and reproduces
    measured skies better (tests/test_spectrum.py).
    """
    wavelengths = _as_wavelengths(wavelengths_nm)
    solar = np.asarray(solar_irradiance_w_m2_nm, dtype=np.float64)
    if solar.shape != wavelengths.shape:
        raise ParameterError(
            f"solar_irradiance_w_m2_nm has {solar.size} values but wavelengths_nm has {wavelengths.size}; "
            "give one per wavelength"
        )
    channels = _as_wavelengths(channel_wavelengths_nm)
    if channels.size != 3:
        raise ParameterError(f"channel_wavelengths_nm = {channels.tolist()} must hold 3 wavelengths (R, G, B)")
    order = np.argsort(wavelengths)

    def solar_at(lam):
        return np.interp(lam, wavelengths[order], solar[order])

    grid = np.arange(CIE_MIN_WAVELENGTH_NM, CIE_MAX_WAVELENGTH_NM, 1.0)
    cmf = cie_1931_color_matching(grid)
    # Bruneton's table lookup returns 0 at exactly 360 nm (its test is lambda <= 360).
    cmf[grid <= CIE_MIN_WAVELENGTH_NM] = 0.0
    srgb_cmf = cmf @ XYZ_TO_LINEAR_SRGB.T  # (m, 3): rbar, gbar, bbar
    factors = np.empty(3)
    for c, channel in enumerate(channels):
        shape = solar_at(grid) / solar_at(channel) * (grid / channel) ** float(lambda_power)
        factors[c] = MAX_LUMINOUS_EFFICACY_LM_W * np.sum(srgb_cmf[:, c] * shape) * 1.0  # dlambda = 1 nm
    return factors
