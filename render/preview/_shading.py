"""The numpy twin of the preview's shaders: tone mapping, GL_LINEAR texture fetches and
Bruneton's rendering functions in float64, the expectation GL frames are tested against."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from atmos_warp.parameters import AtmosphereParameters
from atmos_warp.spectrum import srgb_encode

from ._camera import _checked_size, _unit_vector, pinhole_view_directions, vertical_fov_rad
from ._tables import LENGTH_UNIT_M, PreviewAtmosphere, PreviewTables, preview_atmosphere, prepare_tables

# ====================================================================== tone mapping
#: The default exposure of a frame, per unit of linear sRGB (W m^-2 sr^-1, Y without the 683 lm/W
#: factor, atmos_warp.spectrum). The colour of a flat spectrum of unit radiance (W m^-2 sr^-1
#: nm^-1) has Y = int ybar = 106.9 nm, so this is Bruneton's demo exposure of 10 per unit of
#: spectral radiance, for a grey sky: the frames look as bright as his.
DEFAULT_EXPOSURE = 0.1


def tone_map(radiance: np.ndarray, exposure: float) -> np.ndarray:
    """1 - exp(-L exposure), then the sRGB curve: float values in [0, 1]."""
    mapped = np.clip(1.0 - np.exp(-np.asarray(radiance, dtype=np.float64) * exposure), 0.0, 1.0)
    return srgb_encode(mapped)


def to_uint8(encoded: np.ndarray) -> np.ndarray:
    """[0, 1] values to bytes as GL writes them to an 8-bit colour buffer (round to nearest)."""
    return np.clip(np.rint(np.asarray(encoded) * 255.0), 0, 255).astype(np.uint8)


# ====================================================================== numpy reference
# A numpy port of atmosphere_functions.glsl and atmosphere.frag, vectorised over rays, in
# float64, following Bruneton's functions as written: the shaders' float32 rearrangements
# (r^2 - R^2 passed as rho2, the ground point's r_p = R and its 2D lookups, the transmittance
# lookups selected before fetching) compute the same quantities, which float64 resolves without
# them (r^2 ~ 4e7 km^2 to 1e-8 km^2). Texture fetches emulate GL_LINEAR with GL_CLAMP_TO_EDGE:
# a texture coordinate u on a size-n axis is the continuous texel index u n - 0.5 between the
# two nearest texel centres, whose indices are clamped to 0..n-1.
def _linear_weights(u: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(u, dtype=np.float64) * n - 0.5
    i0 = np.floor(x)
    f = x - i0
    i0 = i0.astype(np.int64)
    return np.clip(i0, 0, n - 1), np.clip(i0 + 1, 0, n - 1), f[..., None]


def sample_texture_2d(texture: np.ndarray, u, v) -> np.ndarray:
    """GL_LINEAR fetch of a (height, width, C) texture at coordinates u (width) and v (height)."""
    x0, x1, fx = _linear_weights(u, texture.shape[1])
    y0, y1, fy = _linear_weights(v, texture.shape[0])
    t = texture.astype(np.float64, copy=False)
    return (t[y0, x0] * (1 - fx) + t[y0, x1] * fx) * (1 - fy) + (t[y1, x0] * (1 - fx) + t[y1, x1] * fx) * fy


def sample_texture_3d(texture: np.ndarray, u, v, w) -> np.ndarray:
    """GL_LINEAR fetch of a (depth, height, width, C) texture at (u, v, w) = (width, height, depth)."""
    x0, x1, fx = _linear_weights(u, texture.shape[2])
    y0, y1, fy = _linear_weights(v, texture.shape[1])
    z0, z1, fz = _linear_weights(w, texture.shape[0])
    t = texture.astype(np.float64, copy=False)

    def plane(z):
        return (t[z, y0, x0] * (1 - fx) + t[z, y0, x1] * fx) * (1 - fy) + (t[z, y1, x0] * (1 - fx) + t[z, y1, x1] * fx) * fy

    return plane(z0) * (1 - fz) + plane(z1) * fz


class _NumpyAtmosphere:
    """The GLSL functions in numpy; method names follow Bruneton's functions."""

    def __init__(self, atmosphere: PreviewAtmosphere, tables: PreviewTables):
        self.a = atmosphere
        self.t = tables
        self.R = atmosphere.bottom_radius_km
        self.Rt = atmosphere.top_radius_km
        self.H = math.sqrt(self.Rt**2 - self.R**2)

    @staticmethod
    def _safe_sqrt(a):
        return np.sqrt(np.maximum(a, 0.0))

    @staticmethod
    def _coord(x, n):
        return 0.5 / n + x * (1.0 - 1.0 / n)

    def distance_to_top(self, r, mu):
        return np.maximum(-r * mu + self._safe_sqrt(r * r * (mu * mu - 1.0) + self.Rt**2), 0.0)

    def ray_intersects_ground(self, r, mu):
        return (mu < 0.0) & (r * r * (mu * mu - 1.0) + self.R**2 >= 0.0)

    def transmittance_to_top(self, r, mu):
        rho = self._safe_sqrt(r * r - self.R**2)
        d = self.distance_to_top(r, mu)
        d_min, d_max = self.Rt - r, rho + self.H
        x_mu, x_r = (d - d_min) / (d_max - d_min), rho / self.H
        height, width = self.t.transmittance.shape[:2]
        return sample_texture_2d(self.t.transmittance, self._coord(x_mu, width), self._coord(x_r, height))

    def transmittance(self, r, mu, d, ground):
        r_d = np.clip(np.sqrt(d * d + 2.0 * r * mu * d + r * r), self.R, self.Rt)
        mu_d = np.clip((r * mu + d) / r_d, -1.0, 1.0)
        g = ground[..., None]
        up = self.transmittance_to_top(r, mu) / self.transmittance_to_top(r_d, mu_d)
        down = self.transmittance_to_top(r_d, -mu_d) / self.transmittance_to_top(r, -mu)
        return np.minimum(np.where(g, down, up), 1.0)

    def transmittance_to_sun(self, r, mu_s):
        sin_h = self.R / r
        cos_h = -np.sqrt(np.maximum(1.0 - sin_h * sin_h, 0.0))
        edge = sin_h * self.a.sun_angular_radius
        x = np.clip((mu_s - cos_h + edge) / (2.0 * edge), 0.0, 1.0)
        return self.transmittance_to_top(r, mu_s) * (x * x * (3.0 - 2.0 * x))[..., None]

    @staticmethod
    def rayleigh_phase(nu):
        return 3.0 / (16.0 * math.pi) * (1.0 + nu * nu)

    def mie_phase(self, nu):
        g = self.a.mie_phase_g
        k = 3.0 / (8.0 * math.pi) * (1.0 - g * g) / (2.0 + g * g)
        return k * (1.0 + nu * nu) / (1.0 + g * g - 2.0 * g * nu) ** 1.5

    def scattering_uvwz(self, r, mu, mu_s, nu, ground):
        t = self.t
        rho = self._safe_sqrt(r * r - self.R**2)
        u_r = self._coord(rho / self.H, t.r_size)
        r_mu = r * mu
        disc = r_mu * r_mu - r * r + self.R**2
        half = t.mu_size // 2
        d_ground = -r_mu - self._safe_sqrt(disc)
        d_min_g, d_max_g = r - self.R, rho
        with np.errstate(divide="ignore", invalid="ignore"):
            x_ground = np.where(d_max_g == d_min_g, 0.0, (d_ground - d_min_g) / (d_max_g - d_min_g))
        u_mu_ground = 0.5 - 0.5 * self._coord(x_ground, half)
        d_sky = -r_mu + self._safe_sqrt(disc + self.H**2)
        d_min_s, d_max_s = self.Rt - r, rho + self.H
        u_mu_sky = 0.5 + 0.5 * self._coord((d_sky - d_min_s) / (d_max_s - d_min_s), half)
        u_mu = np.where(ground, u_mu_ground, u_mu_sky)
        d = self.distance_to_top(self.R, mu_s)
        d_min, d_max = self.Rt - self.R, self.H
        a = (d - d_min) / (d_max - d_min)
        big_a = (self.distance_to_top(self.R, self.a.mu_s_min) - d_min) / (d_max - d_min)
        u_mu_s = self._coord(np.maximum(1.0 - a / big_a, 0.0) / (1.0 + a), t.mu_s_size)
        u_nu = (nu + 1.0) / 2.0
        return u_nu, u_mu_s, u_mu, u_r

    def combined_scattering(self, r, mu, mu_s, nu, ground):
        u_nu, u_mu_s, u_mu, u_r = self.scattering_uvwz(r, mu, mu_s, nu, ground)
        n = self.t.nu_size
        tex_coord_x = u_nu * (n - 1)
        tex_x = np.floor(tex_coord_x)
        lerp = (tex_coord_x - tex_x)[..., None]
        u0, u1 = (tex_x + u_mu_s) / n, (tex_x + 1.0 + u_mu_s) / n
        scattering = (sample_texture_3d(self.t.scattering, u0, u_mu, u_r) * (1 - lerp)
                      + sample_texture_3d(self.t.scattering, u1, u_mu, u_r) * lerp)
        mie = (sample_texture_3d(self.t.single_mie, u0, u_mu, u_r) * (1 - lerp)
               + sample_texture_3d(self.t.single_mie, u1, u_mu, u_r) * lerp)
        return scattering, mie

    def irradiance(self, r, mu_s):
        x_r = (r - self.R) / (self.Rt - self.R)
        height, width = self.t.irradiance.shape[:2]
        return sample_texture_2d(self.t.irradiance, self._coord(mu_s * 0.5 + 0.5, width), self._coord(x_r, height))

    def _enter_atmosphere(self, camera, view):
        """Bruneton's move of a viewer in space to the top boundary: (camera, r, rmu, misses)."""
        r = np.linalg.norm(camera, axis=-1)
        rmu = np.sum(camera * view, axis=-1)
        disc = rmu * rmu - r * r + self.Rt**2
        to_top = -rmu - self._safe_sqrt(disc)
        move = (disc >= 0.0) & (to_top > 0.0)
        step = np.where(move, to_top, 0.0)
        camera = camera + view * step[..., None]
        r = np.where(move, self.Rt, r)
        rmu = rmu + step
        misses = ~move & (r > self.Rt)
        return camera, r, rmu, misses

    def sky_radiance(self, camera, view, sun):
        camera, r, rmu, misses = self._enter_atmosphere(camera, view)
        mu = rmu / r
        mu_s = np.sum(camera * sun, axis=-1) / r
        nu = np.sum(view * sun, axis=-1)
        ground = self.ray_intersects_ground(r, mu)
        transmittance = np.where(ground[..., None], 0.0, self.transmittance_to_top(r, mu))
        scattering, mie = self.combined_scattering(r, mu, mu_s, nu, ground)
        radiance = scattering * self.rayleigh_phase(nu)[..., None] + mie * self.mie_phase(nu)[..., None]
        radiance = np.where(misses[..., None], 0.0, radiance)
        transmittance = np.where(misses[..., None], 1.0, transmittance)
        return radiance, transmittance

    def sky_radiance_to_point(self, camera, point, sun):
        view = point - camera
        view = view / np.linalg.norm(view, axis=-1, keepdims=True)
        camera, r, rmu, _ = self._enter_atmosphere(camera, view)
        mu = rmu / r
        mu_s = np.sum(camera * sun, axis=-1) / r
        nu = np.sum(view * sun, axis=-1)
        d = np.linalg.norm(point - camera, axis=-1)
        ground = self.ray_intersects_ground(r, mu)
        transmittance = self.transmittance(r, mu, d, ground)
        scattering, mie = self.combined_scattering(r, mu, mu_s, nu, ground)
        r_p = np.clip(np.sqrt(d * d + 2.0 * r * mu * d + r * r), self.R, self.Rt)
        mu_p = (r * mu + d) / r_p
        mu_s_p = (r * mu_s + d * nu) / r_p
        scattering_p, mie_p = self.combined_scattering(r_p, mu_p, mu_s_p, nu, ground)
        scattering = scattering - transmittance * scattering_p
        mie = mie - transmittance * mie_p
        x = np.clip(mu_s / 0.01, 0.0, 1.0)
        mie = mie * (x * x * (3.0 - 2.0 * x))[..., None]
        radiance = scattering * self.rayleigh_phase(nu)[..., None] + mie * self.mie_phase(nu)[..., None]
        return radiance, transmittance

    def sun_and_sky_irradiance(self, point, normal, sun):
        r = np.linalg.norm(point, axis=-1)
        mu_s = np.sum(point * sun, axis=-1) / r
        sky = self.irradiance(r, mu_s) * ((1.0 + np.sum(normal * point, axis=-1) / r) * 0.5)[..., None]
        sun_irradiance = (self.a.solar_irradiance * self.transmittance_to_sun(r, mu_s)
                          * np.maximum(np.sum(normal * sun, axis=-1), 0.0)[..., None])
        return sun_irradiance, sky

    def view_ray_radiance(self, camera, view, sun):
        """atmosphere.frag's GetViewRayRadiance; camera (3,) and view (N, 3) relative to the centre, km."""
        camera = np.broadcast_to(camera, view.shape).astype(np.float64)
        p_dot_v = np.sum(camera * view, axis=-1)
        p_dot_p = np.sum(camera * camera, axis=-1)
        disc = self.R**2 - (p_dot_p - p_dot_v * p_dot_v)
        to_ground = -p_dot_v - self._safe_sqrt(disc)
        hits = (disc >= 0.0) & (to_ground > 0.0)
        radiance = np.zeros(view.shape[:-1] + (self.t.n_channels,))
        if np.any(hits):
            c, v = camera[hits], view[hits]
            point = c + v * to_ground[hits][:, None]
            normal = point / np.linalg.norm(point, axis=-1, keepdims=True)
            sun_irradiance, sky_irradiance = self.sun_and_sky_irradiance(point, normal, sun)
            ground = self.a.ground_albedo / math.pi * (sun_irradiance + sky_irradiance)
            in_scatter, transmittance = self.sky_radiance_to_point(c, point, sun)
            radiance[hits] = ground * transmittance + in_scatter
        sky = ~hits
        if np.any(sky):
            c, v = camera[sky], view[sky]
            sky_radiance, transmittance = self.sky_radiance(c, v, sun)
            in_sun = np.sum(v * sun, axis=-1) > math.cos(self.a.sun_angular_radius)
            solar = self.a.solar_irradiance / (math.pi * self.a.sun_angular_radius**2)
            radiance[sky] = sky_radiance + np.where(in_sun[:, None], transmittance * solar, 0.0)
        return radiance


def reference_view_ray_radiance(atmosphere: PreviewAtmosphere, tables: PreviewTables, camera_position_m,
                                directions, sun_direction) -> np.ndarray:
    """Spectral radiance (..., C), one value per channel of the tables, along unit world
    `directions` (..., 3) from `camera_position_m` (world, m), computed in numpy exactly as the
    preview's fragment shader does (float64), before the colour matrix."""
    directions = np.asarray(directions, dtype=np.float64)
    shape = directions.shape
    camera_km = (np.asarray(camera_position_m, dtype=np.float64).reshape(3)
                 - np.array([0.0, 0.0, -atmosphere.bottom_radius_m])) / LENGTH_UNIT_M
    sun = _unit_vector("sun_direction", sun_direction)
    radiance = _NumpyAtmosphere(atmosphere, tables).view_ray_radiance(camera_km, directions.reshape(-1, 3), sun)
    return radiance.reshape(shape[:-1] + (tables.n_channels,))


@dataclasses.dataclass(frozen=True)
class ReferenceFrame:
    """The numpy expectation of a preview frame.

    image: uint8 (H, W, 3) as the GL frame should be; encoded: the same before quantisation,
    float in [0, 1]; linear_srgb: (H, W, 3) before tone mapping, the colour matrix times
    radiance, the spectral radiance (H, W, C) of the view rays; stable: (H, W) bool, False
    within `margin_px` pixels of a discontinuity of the shading (the planet's limb, the top of
    the atmosphere seen from space, the Sun's limb), where float32 and float64 may classify a
    ray differently.
    """

    image: np.ndarray
    encoded: np.ndarray
    linear_srgb: np.ndarray
    radiance: np.ndarray
    stable: np.ndarray


def reference_preview_frame(params: AtmosphereParameters, tables: Mapping[str, Any], *, camera_position_m, look_at_m,
                            up=(0.0, 0.0, 1.0), fov_deg: float, sun_direction, width: int = 800, height: int = 600,
                            exposure: float = DEFAULT_EXPOSURE, colour_matrix=None, solar_irradiance=None,
                            ground_albedo=None, margin_px: float = 2.0) -> ReferenceFrame:
    """What `render_preview_frame` should return for the same arguments (at render_scale 1, every
    pixel shaded), computed in numpy."""
    width, height = _checked_size(width, height)
    vertical_fov_rad(fov_deg, width, height)
    atmosphere = preview_atmosphere(params, tables, colour_matrix=colour_matrix, solar_irradiance=solar_irradiance,
                                    ground_albedo=ground_albedo)
    prepared = prepare_tables(tables)
    directions = pinhole_view_directions(camera_position_m, look_at_m, up, fov_deg, width, height)
    radiance = reference_view_ray_radiance(atmosphere, prepared, camera_position_m, directions, sun_direction)
    linear_srgb = radiance @ atmosphere.colour_matrix.T
    encoded = tone_map(linear_srgb, exposure)

    # Angular distance of each pixel's ray to the discontinuities, against margin_px pixels.
    pixel_angle = math.radians(fov_deg) / width
    margin = margin_px * pixel_angle
    centre = np.array([0.0, 0.0, -atmosphere.bottom_radius_m])
    to_centre = centre - np.asarray(camera_position_m, dtype=np.float64)
    distance = np.linalg.norm(to_centre)
    angle_from_centre = np.arccos(np.clip(directions @ (to_centre / distance), -1.0, 1.0))
    stable = np.ones((height, width), dtype=bool)
    for radius in (atmosphere.bottom_radius_m, atmosphere.top_radius_m):
        if distance > radius:
            stable &= np.abs(angle_from_centre - math.asin(radius / distance)) > margin
    sun = _unit_vector("sun_direction", sun_direction)
    angle_from_sun = np.arccos(np.clip(directions @ sun, -1.0, 1.0))
    stable &= np.abs(angle_from_sun - atmosphere.sun_angular_radius) > margin
    return ReferenceFrame(image=to_uint8(encoded), encoded=encoded, linear_srgb=linear_srgb, radiance=radiance,
                          stable=stable)

