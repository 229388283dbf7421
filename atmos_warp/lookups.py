"""What an observer sees, from precomputed tables: the user-facing lookups.

Angles in radians; `azimuth` is the view azimuth measured from the sun's azimuth. An observer at
altitude h above the ground sits at r = R + h; looking at view zenith angle theta_v with the sun
at zenith angle theta_s and relative azimuth phi:

  mu = cos theta_v,  mu_s = cos theta_s,  nu = mu mu_s + sin theta_v sin theta_s cos phi.

These functions wrap `AtmospherePrecomputation.from_tables` (Warp, float32) for numpy callers.
"""

from __future__ import annotations

import numpy as np

from .parameters import AtmosphereParameters
from .precompute import AtmospherePrecomputation
from .tables import AtmosphereTables


def sky_coordinates(parameters: AtmosphereParameters, altitude_m, view_zenith_rad, sun_zenith_rad, azimuth_rad):
    """(r, mu, mu_s, nu) arrays of an observer's view and sun directions."""
    altitude_m, view_zenith_rad, sun_zenith_rad, azimuth_rad = np.broadcast_arrays(
        *(np.asarray(x, dtype=np.float64) for x in (altitude_m, view_zenith_rad, sun_zenith_rad, azimuth_rad))
    )
    r = parameters.bottom_radius_m + altitude_m
    mu = np.cos(view_zenith_rad)
    mu_s = np.cos(sun_zenith_rad)
    nu = mu * mu_s + np.sin(view_zenith_rad) * np.sin(sun_zenith_rad) * np.cos(azimuth_rad)
    return r.ravel(), mu.ravel(), mu_s.ravel(), np.clip(nu, -1.0, 1.0).ravel()


class TableLookup:
    """Lookups on one set of tables; upload once, query many times."""

    def __init__(self, tables: AtmosphereTables) -> None:
        self.tables = tables
        self.parameters = tables.parameters
        self._atmosphere = AtmospherePrecomputation.from_tables(tables)

    def sky_radiance(self, altitude_m, view_zenith_rad, sun_zenith_rad, azimuth_rad) -> tuple[np.ndarray, np.ndarray]:
        """(radiance W m^-2 sr^-1 nm^-1, transmittance to the top along the view), (n, C) each.

        The sun's disc is not included; a view that hits the ground has transmittance 0 and
        sees the aerial perspective in front of the ground only (Bruneton's GetSkyRadiance).
        """
        coordinates = sky_coordinates(self.parameters, altitude_m, view_zenith_rad, sun_zenith_rad, azimuth_rad)
        return self.sky_radiance_at(*coordinates)

    def sky_radiance_at(self, r, mu, mu_s, nu) -> tuple[np.ndarray, np.ndarray]:
        radiance, transmittance = self._atmosphere.sky_radiance(r, mu, mu_s, nu)
        return self._atmosphere.to_channels(radiance), self._atmosphere.to_channels(transmittance)

    def sun_and_sky_irradiance(self, altitude_m, sun_zenith_rad) -> tuple[np.ndarray, np.ndarray]:
        """Irradiance on a horizontal surface: (sun, sky), (n, C) each, W m^-2 nm^-1."""
        altitude_m, sun_zenith_rad = np.broadcast_arrays(np.asarray(altitude_m, float), np.asarray(sun_zenith_rad, float))
        return self._atmosphere.sun_and_sky_irradiance(
            (self.parameters.bottom_radius_m + altitude_m).ravel(), np.cos(sun_zenith_rad).ravel()
        )

    def transmittance(self, r, mu) -> np.ndarray:
        """Transmittance to the top along (r, mu), from the table (rays that miss the ground)."""
        return self._atmosphere.transmittance_at_points(r, mu, direct=False)[0]

    def scattering(self, r, mu, mu_s, nu, ground) -> tuple[np.ndarray, np.ndarray]:
        """Raw 4D lookups (combined Rayleigh + multiple / P_R, single Mie), no phase functions."""
        return self._atmosphere.scattering_tables_at_points(r, mu, mu_s, nu, ground)
