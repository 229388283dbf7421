"""The preview's tables and constants: the four tables reduced to the shown channels in the
layout of GL textures, and the scalars the shaders need (lengths in km)."""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import AtmosphereParameters

#: The shader's length unit.
LENGTH_UNIT_M = 1000.0

TABLE_KEYS = ("transmittance", "scattering", "single_mie_scattering", "irradiance")


@dataclasses.dataclass(frozen=True)
class PreviewTables:
    """The four tables reduced to the three shown channels, float32, C-contiguous, GL layout.

    transmittance (R_T, MU_T, 3) and irradiance (R_E, MU_S_E, 3) are 2D textures (height, width,
    channel); scattering and single_mie (R, MU, NU * MU_S, 3) are 3D textures (depth, height,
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


@dataclasses.dataclass(frozen=True)
class PreviewAtmosphere:
    """The scalars the shaders need, lengths in km, per-channel values for the shown channels."""

    bottom_radius_km: float
    top_radius_km: float
    mu_s_min: float
    sun_angular_radius: float
    mie_phase_g: float
    solar_irradiance: np.ndarray  # (3,) W m^-2 nm^-1
    ground_albedo: np.ndarray  # (3,)

    @property
    def bottom_radius_m(self) -> float:
        return self.bottom_radius_km * LENGTH_UNIT_M

    @property
    def top_radius_m(self) -> float:
        return self.top_radius_km * LENGTH_UNIT_M


def _checked_channels(rgb_channels: Sequence[int], n_channels: int) -> tuple[int, int, int]:
    channels = tuple(int(c) for c in rgb_channels)
    if len(channels) != 3 or any(not 0 <= c < n_channels for c in channels):
        raise OptionError(
            f"rgb_channels {tuple(rgb_channels)!r} must be three channel indices in 0..{n_channels - 1} "
            f"(the tables have {n_channels} channels)"
        )
    return channels  # type: ignore[return-value]


def prepare_tables(tables: Mapping[str, Any], rgb_channels: Sequence[int] = (0, 1, 2)) -> PreviewTables:
    """Check the tables' shapes (docs/conventions.md) and keep the three shown channels."""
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
    if n_channels < 3:
        raise InputFileError(f"tables have {n_channels} channels; the preview needs at least 3")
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
    channels = list(_checked_channels(rgb_channels, n_channels))

    def shown(key: str) -> np.ndarray:
        array = np.ascontiguousarray(arrays[key][..., channels], dtype=np.float32)
        if not np.all(np.isfinite(array)):
            raise InputFileError(f"table {key} has non-finite values in the shown channels {tuple(channels)}")
        return array

    scattering = shown("scattering").reshape(r_size, mu_size, nu_size * mu_s_size, 3)
    single_mie = shown("single_mie_scattering").reshape(r_size, mu_size, nu_size * mu_s_size, 3)
    return PreviewTables(
        transmittance=shown("transmittance"),
        scattering=np.ascontiguousarray(scattering),
        single_mie=np.ascontiguousarray(single_mie),
        irradiance=shown("irradiance"),
        nu_size=int(nu_size),
        mu_s_size=int(mu_s_size),
    )


def _channel_values(name: str, params_key: str, explicit, tables: Mapping[str, Any], params: AtmosphereParameters,
                    channels: tuple[int, int, int], n_channels: int) -> np.ndarray:
    """Per-shown-channel value of a per-wavelength quantity (see the module notes for the order)."""
    if explicit is not None:
        values = np.asarray(explicit, dtype=np.float64).reshape(-1)
        if values.size == 3:
            return values
        if values.size == n_channels:
            return values[list(channels)]
        raise OptionError(f"{name} has {values.size} values; give 3 (the shown channels) or {n_channels} (all channels)")
    if name in tables:
        values = np.asarray(tables[name], dtype=np.float64).reshape(-1)
        if values.size != n_channels:
            raise InputFileError(f"tables entry {name} has {values.size} values; the tables have {n_channels} channels")
        return values[list(channels)]
    if params.n_wavelengths == n_channels:
        return params.array(params_key)[list(channels)]
    raise OptionError(
        f"the tables have {n_channels} channels but the parameters have {params.n_wavelengths} wavelengths, so "
        f"{name} per channel is unknown: pass {name}=(r, g, b) or put a ({n_channels},) '{name}' array in the tables"
    )


def preview_atmosphere(params: AtmosphereParameters, tables: Mapping[str, Any], rgb_channels: Sequence[int] = (0, 1, 2),
                       *, solar_irradiance=None, ground_albedo=None) -> PreviewAtmosphere:
    """The shader constants for `params` shown through `tables`' channels `rgb_channels`."""
    n_channels = int(np.asarray(tables["transmittance"]).shape[-1])
    channels = _checked_channels(rgb_channels, n_channels)
    return PreviewAtmosphere(
        bottom_radius_km=params.bottom_radius_m / LENGTH_UNIT_M,
        top_radius_km=params.top_radius_m / LENGTH_UNIT_M,
        mu_s_min=float(params.mu_s_min),
        sun_angular_radius=float(params.sun_angular_radius_rad),
        mie_phase_g=float(params.mie_phase_g),
        solar_irradiance=_channel_values("solar_irradiance", "solar_irradiance_w_m2_nm", solar_irradiance, tables,
                                         params, channels, n_channels),
        ground_albedo=_channel_values("ground_albedo", "ground_albedo", ground_albedo, tables, params, channels,
                                      n_channels),
    )

