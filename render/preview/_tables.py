"""The preview's tables and constants: the four tables in the layout of GL textures, and the
scalars the shaders need (lengths in km), the colour matrix among them.

Colour. The tables hold one channel per wavelength of the atmosphere, and a pixel's colour is
linear sRGB = M L, with L the spectral radiance of its view ray at every channel and M the
(3, C) matrix of atmos_warp.spectrum.spectral_radiance_to_linear_srgb_matrix (the CIE 1931
integral of the spectrum the samples stand for), the function render/image.py converts its
radiance with: so the preview and the renderer give the same colour for any list of
wavelengths, in any order. The shading is per channel (every function of
atmosphere_functions.glsl works channel by channel), so L can be shaded three channels at a
time and M applied to each group of three: M L = sum over groups g of M[:, g] L[g]. The
tables themselves must not be converted to colour before the shading: the shading multiplies
tables (the transmittance times the ground's irradiance, the aerial perspective S - T S_p),
and M (T S) is not (M T) (M S).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import AtmosphereParameters
from atmos_warp.spectrum import spectral_radiance_to_linear_srgb_matrix

#: The shader's length unit.
LENGTH_UNIT_M = 1000.0

TABLE_KEYS = ("transmittance", "scattering", "single_mie_scattering", "irradiance")


@dataclasses.dataclass(frozen=True)
class PreviewTables:
    """The four tables with all their C channels, float32, C-contiguous, GL layout.

    transmittance (R_T, MU_T, C) and irradiance (R_E, MU_S_E, C) are 2D textures (height, width,
    channel); scattering and single_mie (R, MU, NU * MU_S, C) are 3D textures (depth, height,
    width, channel) with x = nu_index * MU_S + mu_s_index, as Bruneton stores them.
    """

    transmittance: np.ndarray
    scattering: np.ndarray
    single_mie: np.ndarray
    irradiance: np.ndarray
    nu_size: int
    mu_s_size: int

    @property
    def r_size(self) -> int:
        return self.scattering.shape[0]

    @property
    def mu_size(self) -> int:
        return self.scattering.shape[1]

    @property
    def n_channels(self) -> int:
        return self.transmittance.shape[-1]


@dataclasses.dataclass(frozen=True)
class PreviewAtmosphere:
    """The scalars the shaders need, lengths in km, per-channel values for every channel, and the
    colour matrix from the channels to linear sRGB."""

    bottom_radius_km: float
    top_radius_km: float
    mu_s_min: float
    sun_angular_radius: float
    mie_phase_g: float
    solar_irradiance: np.ndarray  # (C,) W m^-2 nm^-1
    ground_albedo: np.ndarray  # (C,)
    colour_matrix: np.ndarray  # (3, C): linear sRGB = colour_matrix @ radiance

    @property
    def bottom_radius_m(self) -> float:
        return self.bottom_radius_km * LENGTH_UNIT_M

    @property
    def top_radius_m(self) -> float:
        return self.top_radius_km * LENGTH_UNIT_M


def prepare_tables(tables: Mapping[str, Any]) -> PreviewTables:
    """Check the tables' shapes (docs/conventions.md) and lay them out as the GL textures."""
    missing = [key for key in TABLE_KEYS if key not in tables]
    if missing:
        raise InputFileError(f"tables lack {', '.join(missing)}; they need {', '.join(TABLE_KEYS)}")
    arrays = {key: np.asarray(tables[key]) for key in TABLE_KEYS}
    expected_ndim = {"transmittance": 3, "scattering": 5, "single_mie_scattering": 5, "irradiance": 3}
    for key, ndim in expected_ndim.items():
        if arrays[key].ndim != ndim:
            raise InputFileError(f"table {key} has shape {arrays[key].shape}; expected {ndim} axes (docs/conventions.md)")
    n_channels = arrays["transmittance"].shape[-1]
    for key in TABLE_KEYS:
        if arrays[key].shape[-1] != n_channels:
            raise InputFileError(
                f"table {key} has {arrays[key].shape[-1]} channels but transmittance has {n_channels}; all must agree"
            )
    if n_channels < 1:
        raise InputFileError("tables have no channel; the preview needs one per wavelength")
    if arrays["scattering"].shape != arrays["single_mie_scattering"].shape:
        raise InputFileError(
            f"single_mie_scattering has shape {arrays['single_mie_scattering'].shape} but scattering has "
            f"{arrays['scattering'].shape}; they must be equal"
        )
    r_size, mu_size, nu_size, mu_s_size, _ = arrays["scattering"].shape
    if mu_size % 2 or mu_size < 4 or nu_size < 2 or min(r_size, mu_s_size) < 2:
        raise InputFileError(
            f"scattering shape {arrays['scattering'].shape} is unusable: MU must be even and >= 4, NU >= 2, R and MU_S >= 2"
        )
    for key in TABLE_KEYS:
        if min(arrays[key].shape[:-1]) < 2:
            raise InputFileError(f"table {key} has shape {arrays[key].shape}; every axis needs at least 2 samples")

    def texture(key: str) -> np.ndarray:
        array = np.ascontiguousarray(arrays[key], dtype=np.float32)
        if not np.all(np.isfinite(array)):
            raise InputFileError(f"table {key} has non-finite values")
        return array

    scattering = texture("scattering").reshape(r_size, mu_size, nu_size * mu_s_size, n_channels)
    single_mie = texture("single_mie_scattering").reshape(r_size, mu_size, nu_size * mu_s_size, n_channels)
    return PreviewTables(
        transmittance=texture("transmittance"),
        scattering=np.ascontiguousarray(scattering),
        single_mie=np.ascontiguousarray(single_mie),
        irradiance=texture("irradiance"),
        nu_size=int(nu_size),
        mu_s_size=int(mu_s_size),
    )


def _channel_values(name: str, params_key: str, explicit, tables: Mapping[str, Any], params: AtmosphereParameters,
                    n_channels: int) -> np.ndarray:
    """Per-channel value of a per-wavelength quantity: `explicit`, else a (C,) array of that name
    in the tables mapping (tables whose channels are not the parameters' wavelengths carry
    their own), else the parameters when they have one wavelength per channel."""
    if explicit is not None:
        values = np.asarray(explicit, dtype=np.float64).reshape(-1)
        if values.size != n_channels:
            raise OptionError(f"{name} has {values.size} values; give one per channel ({n_channels})")
        return values
    if name in tables:
        values = np.asarray(tables[name], dtype=np.float64).reshape(-1)
        if values.size != n_channels:
            raise InputFileError(f"tables entry {name} has {values.size} values; the tables have {n_channels} channels")
        return values
    if params.n_wavelengths == n_channels:
        return params.array(params_key)
    raise OptionError(
        f"the tables have {n_channels} channels but the parameters have {params.n_wavelengths} wavelengths, so "
        f"{name} per channel is unknown: pass {name} with {n_channels} values or put a ({n_channels},) '{name}' "
        "array in the tables"
    )


def _colour_matrix(explicit, params: AtmosphereParameters, n_channels: int) -> np.ndarray:
    """The (3, C) matrix from the channels to linear sRGB: `explicit`, else the one of the
    parameters' wavelengths (atmos_warp.spectrum, as render/image.py converts its radiance)."""
    if explicit is not None:
        matrix = np.asarray(explicit, dtype=np.float64)
        if matrix.shape != (3, n_channels) or not np.all(np.isfinite(matrix)):
            raise OptionError(f"colour_matrix has shape {matrix.shape}; give finite values of shape (3, {n_channels}) "
                              "(linear sRGB from the tables' channels)")
        return matrix
    if params.n_wavelengths != n_channels:
        raise OptionError(
            f"the tables have {n_channels} channels but the parameters have {params.n_wavelengths} wavelengths, so "
            f"their colour is unknown: pass colour_matrix of shape (3, {n_channels}) (linear sRGB from the channels)"
        )
    return np.asarray(spectral_radiance_to_linear_srgb_matrix(params.wavelengths_nm), dtype=np.float64)


def preview_atmosphere(params: AtmosphereParameters, tables: Mapping[str, Any], *, colour_matrix=None,
                       solar_irradiance=None, ground_albedo=None) -> PreviewAtmosphere:
    """The shader constants for `params` shown through `tables` (one channel per wavelength of
    `params`, unless `colour_matrix`, `solar_irradiance` and `ground_albedo` say otherwise)."""
    n_channels = int(np.asarray(tables["transmittance"]).shape[-1])
    return PreviewAtmosphere(
        bottom_radius_km=params.bottom_radius_m / LENGTH_UNIT_M,
        top_radius_km=params.top_radius_m / LENGTH_UNIT_M,
        mu_s_min=float(params.mu_s_min),
        sun_angular_radius=float(params.sun_angular_radius_rad),
        mie_phase_g=float(params.mie_phase_g),
        solar_irradiance=_channel_values("solar_irradiance", "solar_irradiance_w_m2_nm", solar_irradiance, tables,
                                         params, n_channels),
        ground_albedo=_channel_values("ground_albedo", "ground_albedo", ground_albedo, tables, params, n_channels),
        colour_matrix=_colour_matrix(colour_matrix, params, n_channels),
    )
