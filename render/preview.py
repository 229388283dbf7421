"""Real-time OpenGL preview of a precomputed atmosphere: offscreen frames, a benchmark, a viewer.

The tables of Bruneton & Neyret's precomputed scattering (docs/conventions.md) are uploaded as
float textures and sampled by a GLSL port of Bruneton's rendering functions
(render/shaders/atmosphere_functions.glsl, after atmosphere/functions.glsl of
github.com/ebruneton/precomputed_atmospheric_scattering), and the scene is shaded as in his
demo (render/shaders/atmosphere.frag, after atmosphere/demo/demo.glsl): a spherical Lambertian
planet lit by GetSunAndSkyIrradiance and seen through GetSkyRadianceToPoint, the sky from
GetSkyRadiance, the solar disc, and exposure tone mapping 1 - exp(-L exposure) with the sRGB
transfer curve.

Entry points:

* `render_preview_frame(params, tables, ...)`: one offscreen (EGL) frame, uint8 (H, W, 3), and
  the seconds it took.
* `preview_frame_rate(params, tables, ...)`: frames per second over N offscreen frames.
* `PreviewRenderer`: the offscreen renderer kept open, for many frames or new tables. Each has
  its own GL context; any number can be open at once, and closing one leaves the others working.
* `run_viewer(params_path, reload_tables, ...)`: an interactive window (pyrender's Viewer):
  the mouse orbits the camera (pyrender's trackball), the arrow keys or j/l/i/k move the Sun,
  p reloads the parameters file through `reload_tables(params) -> tables`, +/- change the
  exposure, x toggles full resolution; the frame rate is shown in the window caption.
* `reference_preview_frame(...)` and `reference_view_ray_radiance(...)`: the same shading in
  numpy (float64, with GL_LINEAR texture sampling emulated texel for texel), the expectation
  the GL frames are tested against, and reusable to compare any other renderer with.

The frame. World frame in metres: x east, y north, z up, the planet centre at
(0, 0, -bottom_radius) so that z = 0 is the ground under the origin. Every pixel is the view
ray through its centre, intersected in the fragment shader with the exact spheres of the ground
and of the top of the atmosphere (as Bruneton's demo does with its full-screen quad), and is of
one of three kinds: ground, sky, or space (a ray from a camera above the atmosphere that misses
it). A frame is four passes of one full-screen triangle (no meshes: nothing but the rays decides
a colour): a classification pass writes each pixel's kind as its depth, then one shading pass
per kind draws at that depth with GL_EQUAL and early fragment tests, so each pixel is shaded once
and runs only the code of its kind (atmosphere.frag explains why this matters on software GL).
Inside the shaders lengths are in km (as Bruneton's demo); the camera's altitude comes from
float64 so that r^2 - R^2, which decides the horizon, is exact (atmosphere_functions.glsl), and
float32 then resolves the camera's distance to the planet centre to ~0.5 m elsewhere.

Render scale. `render_scale` s in (0, 1] shades the frame at round(W s) x round(H s) pixels (the
same field of view) and draws that image, tone mapped and sRGB encoded, over the W x H output
with bilinear filtering (GL_LINEAR, render/shaders/upscale.frag). The sky and the aerial
perspective vary smoothly, so s = 0.5 mostly softens the horizon line and the Sun's limb, at a
quarter of the shading cost. Offscreen frames default to s = 1 (every pixel shaded, what the
tests compare); the interactive viewer defaults to VIEWER_RENDER_SCALE = 0.5.

Tables. A mapping with float32 arrays 'transmittance' (R_T, MU_T, C), 'scattering'
(R, MU, NU, MU_S, C), 'single_mie_scattering' (same) and 'irradiance' (R_E, MU_S_E, C), C >= 3;
`rgb_channels` picks the three channels shown as red, green and blue (default the first
three). The solar irradiance and the ground albedo per shown channel come from, in order: the
`solar_irradiance` / `ground_albedo` arguments, optional (C,) arrays of the same names in the
tables mapping (so a table set converted to, say, linear sRGB can carry its own), or the
parameters when they have exactly C wavelengths.

Cameras: pinhole, `fov_deg` is the *horizontal* field of view, square pixels, pixel centres at
+0.5 from the top-left corner (docs/conventions.md), looking from `camera_position_m` at
`look_at_m` with `up` as the image's up direction.

Platform notes (pyrender 0.1.45 with NumPy 2, Mesa): pyrender needs `np.infty`, which NumPy 2
removed, so it is restored before pyrender is imported. Offscreen rendering uses EGL
(PYOPENGL_PLATFORM=egl, set before OpenGL is first imported; Mesa's llvmpipe works without a
GPU) through pyrender's EGL platform, except that closing a renderer destroys only its own
context: every EGL context of a process shares one EGL display, which pyrender's
`delete_context` terminates, breaking every other open renderer; here the display stays
initialised until the process ends. The viewer needs an X display (Xvfb will do:
`xvfb-run -s "-screen 0 1280x800x24"`) and must run in a process where OpenGL was *not*
imported for EGL: PyOpenGL binds its platform on first import, so call it from a fresh process
or use `python -m render.preview view ...`; pyrender provides its window and trackball, and the
frames are drawn by this module. The tables are uploaded with PyOpenGL (`pyrender.Texture`
stores float data as 8 bits) as GL_RGBA32F (alpha unused: llvmpipe filters 16-byte texels
faster than 12-byte ones), GL_LINEAR, GL_CLAMP_TO_EDGE.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import AtmosphereParameters

SHADER_DIR = Path(__file__).resolve().parent / "shaders"
VERTEX_SHADER = "atmosphere.vert"
FRAGMENT_SHADER = "atmosphere.frag"
UPSCALE_SHADER = "upscale.frag"

#: The passes of a frame: atmosphere.frag compiled with PASS_<name> defined (see _AtmosphereGL).
FRAME_PASSES = ("CLASSIFY", "GROUND", "SKY", "SPACE")
#: The window depth the classification pass writes for each kind of view ray, at which the
#: shading pass of that kind draws (GL_EQUAL); exact in the float32 depth buffer.
KIND_DEPTHS = {"GROUND": 0.25, "SKY": 0.5, "SPACE": 0.75}
#: The interactive viewer's default render_scale (`run_viewer`): the window's pixels shaded at
#: half the resolution per axis and upscaled bilinearly (the x key toggles full resolution).
VIEWER_RENDER_SCALE = 0.5
#: The farthest camera, from the planet centre, in top-of-atmosphere radii (the viewer keeps its
#: camera within; float32 km positions and the planet's few pixels make farther views useless).
MAX_CAMERA_DISTANCE_IN_TOP_RADII = 50.0
#: Texture units used for the four tables (unit 0 is the upscaling's source image).
FIRST_TEXTURE_UNIT = 8
#: The shader's length unit.
LENGTH_UNIT_M = 1000.0

TABLE_KEYS = ("transmittance", "scattering", "single_mie_scattering", "irradiance")
#: The shaders' samplers and the textures bound to them, on texture units FIRST_TEXTURE_UNIT + 0, 1, ...
#: All 2D: the scattering tables are read one r layer at a time, their r = R layers at ground
#: points and, at the start of the view rays, the layers interpolated at the r where every ray
#: of the frame starts (`_AtmosphereGL._update_ray_start_layers`; see
#: GetCombinedScatteringOnLayer in atmosphere_functions.glsl).
_SAMPLER_NAMES = ("transmittance_texture", "irradiance_texture", "scattering_ground_texture",
                  "single_mie_scattering_ground_texture", "scattering_camera_texture",
                  "single_mie_scattering_camera_texture")
_TEXTURE_KEYS = ("transmittance", "irradiance", "scattering_ground", "single_mie_ground", "scattering_camera",
                 "single_mie_camera")


# ====================================================================== tables and constants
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


# ====================================================================== cameras
def _unit_vector(name: str, value) -> np.ndarray:
    vector = np.asarray(value, dtype=np.float64).reshape(-1)
    if vector.size != 3 or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0.0:
        raise OptionError(f"{name} {value!r} must be a finite, non-zero 3-vector")
    return vector / np.linalg.norm(vector)


def look_at_pose(camera_position_m, look_at_m, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world 4x4 pose in pyrender's convention (the camera looks along its -z, y up)."""
    position = np.asarray(camera_position_m, dtype=np.float64).reshape(3)
    forward = _unit_vector("look_at_m - camera_position_m", np.asarray(look_at_m, dtype=np.float64) - position)
    up = _unit_vector("up", up)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise OptionError(f"up {tuple(up)} is parallel to the view direction {tuple(forward)}; choose another up")
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, -forward, position
    return pose


def vertical_fov_rad(fov_deg: float, width: int, height: int) -> float:
    """pyrender's yfov for a horizontal field of view `fov_deg` and square pixels."""
    if not 0.0 < float(fov_deg) < 180.0:
        raise OptionError(f"fov_deg {fov_deg!r} is out of range: valid 0 < fov_deg < 180 (horizontal)")
    return 2.0 * math.atan(math.tan(math.radians(fov_deg) / 2.0) * height / width)


def pinhole_view_directions(camera_position_m, look_at_m, up, fov_deg: float, width: int, height: int) -> np.ndarray:
    """Unit world directions (H, W, 3) of the pixel centres, row 0 at the top (conventions.md)."""
    pose = look_at_pose(camera_position_m, look_at_m, up)
    right, true_up, forward = pose[:3, 0], pose[:3, 1], -pose[:3, 2]
    focal = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    x = (np.arange(width) + 0.5 - width / 2.0) / focal
    y = (height / 2.0 - (np.arange(height) + 0.5)) / focal
    directions = forward + x[None, :, None] * right + y[:, None, None] * true_up
    return directions / np.linalg.norm(directions, axis=-1, keepdims=True)


def _checked_size(width, height) -> tuple[int, int]:
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or int(value) != value or not 1 <= int(value) <= 16384:
            raise OptionError(f"{name} {value!r} must be a whole number of pixels in 1..16384")
    return int(width), int(height)


# ====================================================================== tone mapping
def tone_map(radiance: np.ndarray, exposure: float) -> np.ndarray:
    """1 - exp(-L exposure), then the sRGB curve: float values in [0, 1]."""
    mapped = np.clip(1.0 - np.exp(-np.asarray(radiance, dtype=np.float64) * exposure), 0.0, 1.0)
    return np.where(mapped <= 0.0031308, 12.92 * mapped, 1.055 * mapped ** (1.0 / 2.4) - 0.055)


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
        radiance = np.zeros(view.shape)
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
    """Radiance (..., 3) along unit world `directions` (..., 3) from `camera_position_m` (world, m),
    computed in numpy exactly as the preview's fragment shader does (float64)."""
    directions = np.asarray(directions, dtype=np.float64)
    shape = directions.shape
    camera_km = (np.asarray(camera_position_m, dtype=np.float64).reshape(3)
                 - np.array([0.0, 0.0, -atmosphere.bottom_radius_m])) / LENGTH_UNIT_M
    sun = _unit_vector("sun_direction", sun_direction)
    radiance = _NumpyAtmosphere(atmosphere, tables).view_ray_radiance(camera_km, directions.reshape(-1, 3), sun)
    return radiance.reshape(shape)


@dataclasses.dataclass(frozen=True)
class ReferenceFrame:
    """The numpy expectation of a preview frame.

    image: uint8 (H, W, 3) as the GL frame should be; encoded: the same before quantisation,
    float in [0, 1]; radiance: linear (H, W, 3) before tone mapping; stable: (H, W) bool, False
    within `margin_px` pixels of a discontinuity of the shading (the planet's limb, the top of
    the atmosphere seen from space, the Sun's limb), where float32 and float64 may classify a
    ray differently.
    """

    image: np.ndarray
    encoded: np.ndarray
    radiance: np.ndarray
    stable: np.ndarray


def reference_preview_frame(params: AtmosphereParameters, tables: Mapping[str, Any], *, camera_position_m, look_at_m,
                            up=(0.0, 0.0, 1.0), fov_deg: float, sun_direction, width: int = 800, height: int = 600,
                            exposure: float = 10.0, rgb_channels: Sequence[int] = (0, 1, 2), solar_irradiance=None,
                            ground_albedo=None, margin_px: float = 2.0) -> ReferenceFrame:
    """What `render_preview_frame` should return for the same arguments (at render_scale 1, every
    pixel shaded), computed in numpy."""
    width, height = _checked_size(width, height)
    vertical_fov_rad(fov_deg, width, height)
    atmosphere = preview_atmosphere(params, tables, rgb_channels, solar_irradiance=solar_irradiance,
                                    ground_albedo=ground_albedo)
    prepared = prepare_tables(tables, rgb_channels)
    directions = pinhole_view_directions(camera_position_m, look_at_m, up, fov_deg, width, height)
    radiance = reference_view_ray_radiance(atmosphere, prepared, camera_position_m, directions, sun_direction)
    encoded = tone_map(radiance, exposure)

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
    return ReferenceFrame(image=to_uint8(encoded), encoded=encoded, radiance=radiance, stable=stable)


# ====================================================================== OpenGL
def _import_pyrender(offscreen: bool):
    """Import pyrender and PyOpenGL for offscreen EGL rendering or for an on-screen window."""
    if not hasattr(np, "infty"):
        np.infty = np.inf  # pyrender 0.1.45 still uses the alias NumPy 2 removed
    platform = os.environ.get("PYOPENGL_PLATFORM")
    if offscreen:
        if platform is None:
            if "OpenGL" in sys.modules:
                raise RuntimeError(
                    "PyOpenGL was already imported without PYOPENGL_PLATFORM; offscreen previews need "
                    "PYOPENGL_PLATFORM=egl (or osmesa) set before OpenGL is first imported"
                )
            os.environ["PYOPENGL_PLATFORM"] = "egl"
    elif platform in ("egl", "osmesa"):
        raise RuntimeError(
            f"the viewer needs a window, but PYOPENGL_PLATFORM={platform} binds PyOpenGL to offscreen "
            "rendering in this process; run the viewer in a fresh process without it "
            "(python -m render.preview view ...)"
        )
    import pyrender  # noqa: F401  (after the environment is set)

    return pyrender


def _gl():
    from OpenGL import GL

    return GL


def checked_render_scale(render_scale) -> float:
    """`render_scale` as a float, or an OptionError: it must be in (0, 1]."""
    try:
        value = float(render_scale)
    except (TypeError, ValueError):
        value = float("nan")
    if not 0.0 < value <= 1.0:
        raise OptionError(f"render_scale {render_scale!r} is out of range: valid 0 < render_scale <= 1 "
                          "(the share of the output resolution, per axis, at which the frame is shaded)")
    return value


def internal_size(width: int, height: int, render_scale: float) -> tuple[int, int]:
    """The size at which a `width` x `height` frame is shaded: round(width s) x round(height s), >= 1."""
    scale = checked_render_scale(render_scale)
    return max(1, int(round(width * scale))), max(1, int(round(height * scale)))


@dataclasses.dataclass(frozen=True)
class _FrameView:
    """One frame's camera and Sun in the shader's terms (float64 here, float32 in the shader)."""

    camera_km: np.ndarray  # camera position relative to the planet centre, km
    altitude_km: float  # |camera| - bottom radius, km, in float64 (the shader's r^2 - R^2 = h (2R + h))
    right: np.ndarray  # world directions of the image's right and up and of the view axis
    up: np.ndarray
    forward: np.ndarray
    tan_half_fov: tuple[float, float]  # tan of half the horizontal and half the vertical field of view
    sun_direction: np.ndarray
    exposure: float


def _frame_view(atmosphere: PreviewAtmosphere, pose: np.ndarray, tan_half_x: float, tan_half_y: float,
                sun_direction, exposure: float) -> _FrameView:
    """The view of a camera at `pose` (camera-to-world, pyrender's convention: it looks along -z)."""
    offset_m = np.asarray(pose[:3, 3], dtype=np.float64) - np.array([0.0, 0.0, -atmosphere.bottom_radius_m])
    return _FrameView(camera_km=offset_m / LENGTH_UNIT_M,
                      altitude_km=(float(np.linalg.norm(offset_m)) - atmosphere.bottom_radius_m) / LENGTH_UNIT_M,
                      right=np.asarray(pose[:3, 0], dtype=np.float64), up=np.asarray(pose[:3, 1], dtype=np.float64),
                      forward=-np.asarray(pose[:3, 2], dtype=np.float64),
                      tan_half_fov=(float(tan_half_x), float(tan_half_y)),
                      sun_direction=_unit_vector("sun_direction", sun_direction), exposure=float(exposure))


def _shader_source(filename: str, defines: Sequence[str] = ()) -> str:
    """A shader's text with `#include "file"` expanded and `#define NAME` lines after `#version`."""
    path = SHADER_DIR / filename
    lines = []
    for line in path.read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("#include"):
            included = stripped.split(None, 1)[1].strip().strip('"<>')
            lines.append((path.parent / included).read_text())
        else:
            lines.append(line)
        if stripped.startswith("#version"):
            lines.extend(f"#define {name}" for name in defines)
    return "\n".join(lines) + "\n"


class _Program:
    """A linked GLSL program and its uniform locations (the context must be current)."""

    def __init__(self, vertex_source: str, fragment_source: str, samplers: Mapping[str, int] | None = None):
        GL = _gl()
        from OpenGL.GL import shaders as gl_shader_utils

        # Linked without PyOpenGL's compileProgram, which validates the program before any
        # uniform is set: the 2D and 3D samplers all still point at unit 0 then, which fails.
        shader_ids = [gl_shader_utils.compileShader(vertex_source, GL.GL_VERTEX_SHADER),
                      gl_shader_utils.compileShader(fragment_source, GL.GL_FRAGMENT_SHADER)]
        program = GL.glCreateProgram()
        for shader in shader_ids:
            GL.glAttachShader(program, shader)
        GL.glLinkProgram(program)
        for shader in shader_ids:
            GL.glDetachShader(program, shader)
            GL.glDeleteShader(shader)
        if GL.glGetProgramiv(program, GL.GL_LINK_STATUS) != GL.GL_TRUE:
            log = GL.glGetProgramInfoLog(program)
            GL.glDeleteProgram(program)
            raise RuntimeError(f"linking the preview shaders failed: {log!r}")
        self.id = int(program)
        self._locations: dict[str, int] = {}
        self._values: dict[str, tuple] = {}  # the values last set, to skip unchanged uniforms
        GL.glUseProgram(self.id)
        for name, unit in (samplers or {}).items():
            GL.glUniform1i(self.location(name), unit)
        GL.glUseProgram(0)

    def location(self, name: str) -> int:
        if name not in self._locations:  # -1 (ignored by glUniform) where the pass does not use it
            self._locations[name] = int(_gl().glGetUniformLocation(self.id, name))
        return self._locations[name]

    def set_uniforms(self, ints: Mapping[str, int], floats: Mapping[str, tuple[float, ...]]) -> None:
        """glUniform1i for `ints`; glUniform1f .. 4f for `floats` (tuples, see `uniform_values`)
        by the number of values; a uniform already holding its value is not set again."""
        GL = _gl()
        for name, value in ints.items():
            if self._values.get(name) != (value,) and self.location(name) >= 0:
                GL.glUniform1i(self.location(name), value)
                self._values[name] = (value,)
        setters = {1: GL.glUniform1f, 2: GL.glUniform2f, 3: GL.glUniform3f, 4: GL.glUniform4f}
        for name, values in floats.items():
            if self._values.get(name) != values and self.location(name) >= 0:
                setters[len(values)](self.location(name), *values)
                self._values[name] = values

    @staticmethod
    def uniform_values(ints: Mapping[str, Any], floats: Mapping[str, Any]) -> tuple[dict, dict]:
        """`ints` as Python ints and `floats` as tuples of Python floats, for `set_uniforms`."""
        return ({name: int(value) for name, value in ints.items()},
                {name: tuple(float(x) for x in np.asarray(value, dtype=np.float64).reshape(-1))
                 for name, value in floats.items()})

    def delete(self) -> None:
        _gl().glDeleteProgram(self.id)


class _RenderTarget:
    """A framebuffer of one size: an RGBA8 colour texture (GL_LINEAR, for upscaling) and, if
    asked, a float32 depth buffer (the classification's depths are compared exactly)."""

    def __init__(self, width: int, height: int, depth: bool):
        GL = _gl()
        self.size = (int(width), int(height))
        self.texture = int(GL.glGenTextures(1))
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.texture)
        GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA8, width, height, 0, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, None)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
        for wrap in (GL.GL_TEXTURE_WRAP_S, GL.GL_TEXTURE_WRAP_T):
            GL.glTexParameteri(GL.GL_TEXTURE_2D, wrap, GL.GL_CLAMP_TO_EDGE)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self.depth = None
        if depth:
            self.depth = int(GL.glGenRenderbuffers(1))
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self.depth)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT32F, width, height)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)
        self.framebuffer = int(GL.glGenFramebuffers(1))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.framebuffer)
        GL.glFramebufferTexture2D(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_TEXTURE_2D, self.texture, 0)
        if self.depth is not None:
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, self.depth)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            self.delete()
            raise RuntimeError(f"the preview's {width}x{height} framebuffer is incomplete (status {int(status):#x})")

    def delete(self) -> None:
        GL = _gl()
        GL.glDeleteFramebuffers(1, [self.framebuffer])
        GL.glDeleteTextures([self.texture])
        if self.depth is not None:
            GL.glDeleteRenderbuffers(1, [self.depth])


def _rgba(array: np.ndarray) -> np.ndarray:
    """(..., 3) -> float32 (..., 4), alpha 1. The tables are uploaded as RGBA (alpha unused):
    llvmpipe filters 16-byte float texels about a quarter faster than 12-byte RGB ones
    (measured on 2 cores: 67 -> 52 ms of CPU per 800x600 frame from the ground)."""
    rgba = np.ones(array.shape[:-1] + (4,), dtype=np.float32)
    rgba[..., :3] = array
    return rgba


class _AtmosphereGL:
    """Everything the preview keeps in one GL context: the table textures, the programs, the
    framebuffers, and the drawing of a frame.

    `set` only queues tables; they are uploaded at the next frame, with the context current, so
    new tables can be given at any time, from any callback. Every other method needs the context
    current.

    A frame (see atmosphere.frag): at the internal size (the output size times render_scale,
    rounded), a classification pass writes each pixel's kind (ground, sky, space) as its depth
    in a float32 depth buffer, then three full-screen passes, one per kind, each draw at their
    kind's depth with GL_EQUAL and early fragment tests, so each pixel runs the shading of its
    own kind once (from inside the atmosphere the space pass is skipped, having no pixels).
    The scattering tables are sampled one r layer at a time (2D): the ground's, uploaded with
    the tables, and the layer at the r where the frame's rays start, blended on the CPU when
    that r changes (`_update_ray_start_layers`).
    The result is tone mapped and sRGB encoded in an RGBA8 texture, which is
    read back directly (render_scale 1) or drawn into the output with bilinear filtering
    (upscale.frag): the output framebuffer of an offscreen frame, or the window.
    """

    def __init__(self):
        self.textures: dict[str, int] = {}
        self.tables: PreviewTables | None = None
        self.atmosphere: PreviewAtmosphere | None = None
        self.pending: tuple[PreviewAtmosphere, PreviewTables] | None = None
        self.programs: dict[str, _Program] = {}
        self.targets: dict[str, _RenderTarget] = {}
        self._vao: int | None = None
        self._ray_start_layer: tuple[int, int, float] | None = None  # what the *_camera textures hold

    # ------------------------------------------------------------------ resources
    def set(self, atmosphere: PreviewAtmosphere, tables: PreviewTables) -> None:
        """Queue new tables; they are uploaded at the next frame (context current)."""
        self.pending = (atmosphere, tables)

    def _upload_pending(self) -> None:
        if self.pending is None:
            return
        GL = _gl()
        atmosphere, tables = self.pending
        self.pending = None
        self._delete_textures()
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        arrays = {"transmittance": tables.transmittance, "irradiance": tables.irradiance,
                  "scattering_ground": tables.scattering[0], "single_mie_ground": tables.single_mie[0],
                  "scattering_camera": tables.scattering[0], "single_mie_camera": tables.single_mie[0]}
        for name in _TEXTURE_KEYS:
            array = arrays[name]  # (height, width, 3)
            texture = int(GL.glGenTextures(1))
            GL.glBindTexture(GL.GL_TEXTURE_2D, texture)
            GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR)
            GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
            for wrap in (GL.GL_TEXTURE_WRAP_S, GL.GL_TEXTURE_WRAP_T):
                GL.glTexParameteri(GL.GL_TEXTURE_2D, wrap, GL.GL_CLAMP_TO_EDGE)
            GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA32F, array.shape[1], array.shape[0], 0, GL.GL_RGBA,
                            GL.GL_FLOAT, _rgba(array))
            GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
            self.textures[name] = texture
        self.atmosphere, self.tables = atmosphere, tables
        self._ray_start_layer = None

    def _update_ray_start_layers(self, view: _FrameView, above: bool) -> None:
        """Fill the *_camera textures with the scattering tables at the r where every view ray
        of the frame starts: the camera's, or the top of the atmosphere for a camera above it
        (the shaders move such rays there). Bruneton's u_r = 0.5/n + (rho/H)(1 - 1/n), and the
        layer blended as GL_LINEAR blends it, at the exact weight (numpy, float64)."""
        a, t = self.atmosphere, self.tables
        h2 = a.top_radius_km**2 - a.bottom_radius_km**2
        rho2 = h2 if above else min(max(view.altitude_km * (2.0 * a.bottom_radius_km + view.altitude_km), 0.0), h2)
        n = t.r_size
        u_r = 0.5 / n + math.sqrt(rho2 / h2) * (1.0 - 1.0 / n)
        lower, upper, weight = _linear_weights(np.array(u_r), n)
        key = (int(lower), int(upper), float(weight[0]))
        if key == self._ray_start_layer:
            return
        GL = _gl()
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        for name, table in (("scattering_camera", t.scattering), ("single_mie_camera", t.single_mie)):
            f = key[2]
            layer = table[key[0]] if f == 0.0 else (table[key[0]].astype(np.float64) * (1.0 - f)
                                                    + table[key[1]].astype(np.float64) * f)
            GL.glBindTexture(GL.GL_TEXTURE_2D, self.textures[name])
            GL.glTexSubImage2D(GL.GL_TEXTURE_2D, 0, 0, 0, layer.shape[1], layer.shape[0], GL.GL_RGBA, GL.GL_FLOAT,
                               _rgba(layer))
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self._ray_start_layer = key

    def _program(self, name: str) -> _Program:
        """The program of a pass (one of FRAME_PASSES, or "UPSCALE"), compiled on first use."""
        if name not in self.programs:
            vertex = _shader_source(VERTEX_SHADER)
            if name == "UPSCALE":
                self.programs[name] = _Program(vertex, _shader_source(UPSCALE_SHADER), {"shaded_image": 0})
            else:
                samplers = {sampler: FIRST_TEXTURE_UNIT + offset for offset, sampler in enumerate(_SAMPLER_NAMES)}
                self.programs[name] = _Program(vertex, _shader_source(FRAGMENT_SHADER, [f"PASS_{name}"]), samplers)
        return self.programs[name]

    def _target(self, name: str, size: tuple[int, int], depth: bool) -> _RenderTarget:
        target = self.targets.get(name)
        if target is not None and target.size != tuple(size):
            target.delete()
            target = None
        if target is None:
            target = self.targets[name] = _RenderTarget(size[0], size[1], depth)
        return target

    def _delete_textures(self) -> None:
        if self.textures:
            _gl().glDeleteTextures(list(self.textures.values()))
        self.textures = {}

    def _delete_programs(self) -> None:
        for program in self.programs.values():
            program.delete()
        self.programs = {}

    def delete(self) -> None:
        """Free every GL object of this state (the context must be current)."""
        self._delete_textures()
        self._delete_programs()
        for target in self.targets.values():
            target.delete()
        self.targets = {}
        if self._vao is not None:
            _gl().glDeleteVertexArrays(1, [self._vao])
            self._vao = None
        self.tables = self.atmosphere = None

    # ------------------------------------------------------------------ drawing
    def _uniforms(self, view: _FrameView, size: tuple[int, int]) -> tuple[dict, dict]:
        a, t = self.atmosphere, self.tables
        d_min, d_max = a.top_radius_km - a.bottom_radius_km, math.sqrt(a.top_radius_km**2 - a.bottom_radius_km**2)
        # Bruneton's A of the mu_s mapping (commit d9954923), in float64.
        mu_s_min_distance = (-a.bottom_radius_km * a.mu_s_min
                             + math.sqrt(a.bottom_radius_km**2 * (a.mu_s_min**2 - 1.0) + a.top_radius_km**2))
        ints = {
            "transmittance_texture_width": t.transmittance.shape[1],
            "transmittance_texture_height": t.transmittance.shape[0],
            "scattering_texture_r_size": t.r_size,
            "scattering_texture_mu_size": t.mu_size,
            "scattering_texture_mu_s_size": t.mu_s_size,
            "scattering_texture_nu_size": t.nu_size,
            "irradiance_texture_width": t.irradiance.shape[1],
            "irradiance_texture_height": t.irradiance.shape[0],
        }
        floats = {
            "sun_angular_radius": a.sun_angular_radius,
            "bottom_radius": a.bottom_radius_km,
            "top_radius": a.top_radius_km,
            "atmosphere_h": d_max,
            "mu_s_mapping_a": (mu_s_min_distance - d_min) / (d_max - d_min),
            "mie_phase_function_g": a.mie_phase_g,
            "solar_irradiance": a.solar_irradiance,
            "ground_albedo": a.ground_albedo,
            "sun_size": (math.tan(a.sun_angular_radius), math.cos(a.sun_angular_radius)),
            "kind_depths": tuple(KIND_DEPTHS[kind] for kind in ("GROUND", "SKY", "SPACE")),
            "viewport_size": size,
            "camera": view.camera_km,
            "camera_altitude": view.altitude_km,
            "view_right": view.right,
            "view_up": view.up,
            "view_forward": view.forward,
            "view_tan_half_fov": view.tan_half_fov,
            "sun_direction": view.sun_direction,
            "exposure": view.exposure,
        }
        return _Program.uniform_values(ints, floats)

    def shade(self, view: _FrameView, size: tuple[int, int]) -> _RenderTarget:
        """The four passes of a frame of `size` pixels into the 'shaded' target, which is returned."""
        GL = _gl()
        self._upload_pending()
        if self.tables is None or self.atmosphere is None:
            raise RuntimeError("preview tables were never given to the renderer")
        if self._vao is None:
            self._vao = int(GL.glGenVertexArrays(1))  # no attributes: the corners come from gl_VertexID
        target = self._target("shaded", size, depth=True)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, target.framebuffer)
        GL.glViewport(0, 0, size[0], size[1])
        for capability in (GL.GL_BLEND, GL.GL_CULL_FACE, GL.GL_SCISSOR_TEST, GL.GL_STENCIL_TEST, GL.GL_MULTISAMPLE):
            GL.glDisable(capability)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthRange(0.0, 1.0)
        GL.glBindVertexArray(self._vao)
        # The shader's test of a camera above the atmosphere, r > top_radius with r = bottom_radius
        # + camera_altitude, in float32. From above, every shaded ray starts on the top of the
        # atmosphere; from inside, at the camera, and no ray can miss the atmosphere, so there
        # are no SPACE pixels and that pass is skipped.
        a = self.atmosphere
        above = bool(np.float32(a.bottom_radius_km) + np.float32(view.altitude_km) > np.float32(a.top_radius_km))
        self._update_ray_start_layers(view, above)
        for offset, key in enumerate(_TEXTURE_KEYS):
            GL.glActiveTexture(GL.GL_TEXTURE0 + FIRST_TEXTURE_UNIT + offset)
            GL.glBindTexture(GL.GL_TEXTURE_2D, self.textures[key])
        GL.glActiveTexture(GL.GL_TEXTURE0)
        ints, floats = self._uniforms(view, size)
        for name in FRAME_PASSES:
            if name == "SPACE" and not above:
                continue
            program = self._program(name)
            GL.glUseProgram(program.id)
            if name == "CLASSIFY":  # every pixel's kind as its depth, no colour
                GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
                GL.glDepthMask(GL.GL_TRUE)
                GL.glDepthFunc(GL.GL_ALWAYS)
                depth = 0.5
            else:  # the pixels of this pass's kind only
                GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
                GL.glDepthMask(GL.GL_FALSE)
                GL.glDepthFunc(GL.GL_EQUAL)
                depth = KIND_DEPTHS[name]
            floats["pass_depth"] = (2.0 * depth - 1.0,)
            program.set_uniforms(ints, floats)
            GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glUseProgram(0)
        GL.glBindVertexArray(0)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return target

    def upscale(self, source: _RenderTarget, framebuffer: int, size: tuple[int, int]) -> None:
        """Draw `source` over the whole of `framebuffer` (0: the window) of `size`, bilinearly."""
        GL = _gl()
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, framebuffer)
        GL.glViewport(0, 0, size[0], size[1])
        for capability in (GL.GL_DEPTH_TEST, GL.GL_BLEND, GL.GL_CULL_FACE, GL.GL_SCISSOR_TEST, GL.GL_STENCIL_TEST,
                           GL.GL_MULTISAMPLE):
            GL.glDisable(capability)
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
        program = self._program("UPSCALE")
        GL.glUseProgram(program.id)
        program.set_uniforms({}, {"output_size": (float(size[0]), float(size[1])), "pass_depth": (0.0,)})
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, source.texture)
        GL.glBindVertexArray(self._vao)
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
        GL.glBindVertexArray(0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glUseProgram(0)
        GL.glEnable(GL.GL_DEPTH_TEST)

    def draw(self, view: _FrameView, framebuffer: int, size: tuple[int, int], render_scale: float) -> None:
        """A frame shaded at `size` times `render_scale` and drawn over `framebuffer` of `size`."""
        shaded = self.shade(view, internal_size(size[0], size[1], render_scale))
        self.upscale(shaded, framebuffer, size)

    def render_offscreen(self, view: _FrameView, size: tuple[int, int], render_scale: float) -> np.ndarray:
        """A frame of `size`, read back: uint8 (height, width, 3), row 0 at the top."""
        GL = _gl()
        width, height = size
        shaded_size = internal_size(width, height, render_scale)
        source = self.shade(view, shaded_size)
        if shaded_size != (width, height):
            output = self._target("output", size, depth=False)
            self.upscale(source, output.framebuffer, size)
            source = output
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, source.framebuffer)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        data = GL.glReadPixels(0, 0, width, height, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, 0)
        return np.ascontiguousarray(np.flip(np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3), axis=0))


# ====================================================================== offscreen contexts
@functools.lru_cache(maxsize=None)
def _context_only_egl_platform():
    """pyrender's EGLPlatform, except that deleting a context leaves the EGL display initialised.

    Every EGL context of a process lives on the same EGLDisplay (eglGetDisplay returns one
    display per device), and pyrender's EGLPlatform.delete_context calls eglTerminate on it,
    which pulls the display from under every other context still open: closing one preview
    renderer would break all the others. This one destroys its own context only; the display
    stays initialised, for the renderers still open and for later ones, until the process ends
    (eglInitialize of an initialised display is a no-op, so each new context just uses it).
    """
    from pyrender.platforms.egl import EGLPlatform

    class ContextOnlyEGLPlatform(EGLPlatform):
        def delete_context(self):
            from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

            if self._egl_display is None:
                return
            if self._egl_context is not None:
                # Release the thread's current context (each renderer makes its own current
                # before it draws), then destroy ours; never eglTerminate the shared display.
                eglMakeCurrent(self._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
                eglDestroyContext(self._egl_display, self._egl_context)
                self._egl_context = None
            self._egl_display = None

    return ContextOnlyEGLPlatform


class _OffscreenContext:
    """A GL context of its own for one offscreen renderer: EGL (PYOPENGL_PLATFORM=egl, the
    default; Mesa's llvmpipe works without a GPU) or OSMesa, through pyrender's platforms."""

    def __init__(self, width: int = 8, height: int = 8):
        _import_pyrender(offscreen=True)
        name = os.environ.get("PYOPENGL_PLATFORM")
        if name == "egl":
            from pyrender.platforms import egl

            device = egl.get_device_by_index(int(os.environ.get("EGL_DEVICE_ID", "0")))
            platform = _context_only_egl_platform()(width, height, device=device)
        elif name == "osmesa":
            from pyrender.platforms.osmesa import OSMesaPlatform  # each context its own buffer

            platform = OSMesaPlatform(width, height)
        else:
            raise RuntimeError(f"offscreen previews need PYOPENGL_PLATFORM=egl or osmesa, not {name!r}")
        platform.init_context()
        self._platform = platform

    def make_current(self) -> None:
        self._platform.make_current()

    def delete(self) -> None:
        self._platform.delete_context()


# ====================================================================== offscreen rendering
def _check_camera_position(position_m, atmosphere: PreviewAtmosphere) -> None:
    """The camera must be above the ground and not too far away."""
    r = float(np.linalg.norm(np.asarray(position_m) - np.array([0.0, 0.0, -atmosphere.bottom_radius_m])))
    if r < atmosphere.bottom_radius_m:
        raise OptionError(f"camera_position_m {tuple(float(x) for x in position_m)} is "
                          f"{atmosphere.bottom_radius_m - r:.1f} m below the ground (the planet centre is at "
                          f"(0, 0, -{atmosphere.bottom_radius_m:g}) m); valid: altitude >= 0")
    limit = MAX_CAMERA_DISTANCE_IN_TOP_RADII * atmosphere.top_radius_m
    if r > limit:
        raise OptionError(f"camera_position_m is {r:.4g} m from the planet centre; valid: at most {limit:.4g} m")


class PreviewRenderer:
    """An offscreen (EGL) preview renderer kept open across frames.

        with PreviewRenderer(params, tables, width=800, height=600) as renderer:
            image = renderer.render(camera_position_m=(0, 0, 100), look_at_m=(1e4, 0, 100),
                                    fov_deg=90, sun_direction=(0, 0.5, 0.87))

    `render_scale` (default 1: every output pixel shaded) shades the frame at round(width s) x
    round(height s) pixels and upscales it bilinearly to width x height (see the module notes);
    `render(..., render_scale=...)` overrides it for one frame. The first `render` compiles the
    shaders (slow on software GL); later ones only draw. Each renderer has its own GL context;
    closing one leaves the others working.
    """

    def __init__(self, params: AtmosphereParameters, tables: Mapping[str, Any], *, width: int = 800,
                 height: int = 600, rgb_channels: Sequence[int] = (0, 1, 2), solar_irradiance=None,
                 ground_albedo=None, render_scale: float = 1.0):
        self.width, self.height = _checked_size(width, height)
        self.render_scale = checked_render_scale(render_scale)
        self._gl_state = _AtmosphereGL()
        self._atmosphere: PreviewAtmosphere | None = None
        self._context: _OffscreenContext | None = None
        self.set_tables(params, tables, rgb_channels=rgb_channels, solar_irradiance=solar_irradiance,
                        ground_albedo=ground_albedo)
        self._context = _OffscreenContext(self.width, self.height)

    def set_tables(self, params: AtmosphereParameters, tables: Mapping[str, Any], *,
                   rgb_channels: Sequence[int] = (0, 1, 2), solar_irradiance=None, ground_albedo=None) -> None:
        """Replace the atmosphere (uploaded at the next frame). The planet's radii must not change."""
        atmosphere = preview_atmosphere(params, tables, rgb_channels, solar_irradiance=solar_irradiance,
                                        ground_albedo=ground_albedo)
        current = self._atmosphere
        if current is not None and (current.bottom_radius_km, current.top_radius_km) != (
                atmosphere.bottom_radius_km, atmosphere.top_radius_km):
            raise OptionError("set_tables cannot change the planet's radii; make a new PreviewRenderer")
        self._gl_state.set(atmosphere, prepare_tables(tables, rgb_channels))
        self._atmosphere = atmosphere

    def render(self, *, camera_position_m, look_at_m, up=(0.0, 0.0, 1.0), fov_deg: float, sun_direction,
               exposure: float = 10.0, render_scale: float | None = None) -> np.ndarray:
        """One frame, uint8 (height, width, 3), row 0 at the top."""
        if self._context is None:
            raise RuntimeError("this PreviewRenderer is closed")
        scale = self.render_scale if render_scale is None else checked_render_scale(render_scale)
        pose = look_at_pose(camera_position_m, look_at_m, up)
        _check_camera_position(pose[:3, 3], self._atmosphere)
        tan_half_y = math.tan(vertical_fov_rad(fov_deg, self.width, self.height) / 2.0)
        view = _frame_view(self._atmosphere, pose, math.tan(math.radians(fov_deg) / 2.0), tan_half_y, sun_direction,
                           exposure)
        self._context.make_current()
        return self._gl_state.render_offscreen(view, (self.width, self.height), scale)

    def gl_info(self) -> dict[str, str]:
        """GL_RENDERER, GL_VERSION and GL_SHADING_LANGUAGE_VERSION of this renderer's context."""
        if self._context is None:
            raise RuntimeError("this PreviewRenderer is closed")
        self._context.make_current()
        return _gl_strings()

    def close(self) -> None:
        """Free this renderer's GL objects and context (other renderers are not affected)."""
        if self._context is None:
            return
        try:
            self._context.make_current()
            self._gl_state.delete()
        finally:
            self._context.delete()
            self._context = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # a renderer never closed frees its context when collected
        try:
            self.close()
        except Exception:
            pass


def _gl_strings() -> dict[str, str]:
    GL = _gl()
    return {name: GL.glGetString(getattr(GL, f"GL_{name}")).decode()
            for name in ("RENDERER", "VERSION", "SHADING_LANGUAGE_VERSION")}


def render_preview_frame(params: AtmosphereParameters, tables: Mapping[str, Any], *, camera_position_m, look_at_m,
                         up=(0.0, 0.0, 1.0), fov_deg: float, sun_direction, width: int = 800, height: int = 600,
                         exposure: float = 10.0, rgb_channels: Sequence[int] = (0, 1, 2), solar_irradiance=None,
                         ground_albedo=None, render_scale: float = 1.0) -> tuple[np.ndarray, float]:
    """One offscreen frame, uint8 (height, width, 3), and the seconds it took to render.

    The seconds exclude creating the context, uploading the tables and compiling the shaders
    (a first, untimed frame does those), and include reading the frame back. `render_scale`
    < 1 shades fewer pixels and upscales (see PreviewRenderer); the default 1 shades them all.
    """
    view = dict(camera_position_m=camera_position_m, look_at_m=look_at_m, up=up, fov_deg=fov_deg,
                sun_direction=sun_direction, exposure=exposure)
    with PreviewRenderer(params, tables, width=width, height=height, rgb_channels=rgb_channels,
                         solar_irradiance=solar_irradiance, ground_albedo=ground_albedo,
                         render_scale=render_scale) as renderer:
        renderer.render(**view)
        start = time.perf_counter()
        image = renderer.render(**view)
        seconds = time.perf_counter() - start
    return image, seconds


def preview_frame_rate(params: AtmosphereParameters, tables: Mapping[str, Any], *, n_frames: int = 20,
                       camera_position_m=(0.0, 0.0, 1000.0), look_at_m=(100e3, 0.0, 1000.0), up=(0.0, 0.0, 1.0),
                       fov_deg: float = 90.0, sun_zenith_deg: float = 70.0, width: int = 800, height: int = 600,
                       exposure: float = 10.0, rgb_channels: Sequence[int] = (0, 1, 2), solar_irradiance=None,
                       ground_albedo=None, render_scale: float = 1.0) -> float:
    """Frames per second of the offscreen preview over `n_frames` frames (the Sun turning in
    azimuth from frame to frame), after one untimed frame that compiles the shaders."""
    if int(n_frames) != n_frames or n_frames < 1:
        raise OptionError(f"n_frames {n_frames!r} must be a whole number >= 1")
    zenith = math.radians(sun_zenith_deg)

    def sun(i: int) -> np.ndarray:
        azimuth = 2.0 * math.pi * i / max(int(n_frames), 1)
        return np.array([math.sin(azimuth) * math.sin(zenith), math.cos(azimuth) * math.sin(zenith), math.cos(zenith)])

    view = dict(camera_position_m=camera_position_m, look_at_m=look_at_m, up=up, fov_deg=fov_deg, exposure=exposure)
    with PreviewRenderer(params, tables, width=width, height=height, rgb_channels=rgb_channels,
                         solar_irradiance=solar_irradiance, ground_albedo=ground_albedo,
                         render_scale=render_scale) as renderer:
        renderer.render(sun_direction=sun(0), **view)
        start = time.perf_counter()
        for i in range(int(n_frames)):
            renderer.render(sun_direction=sun(i), **view)
        seconds = time.perf_counter() - start
    return int(n_frames) / seconds


def gl_context_available() -> tuple[bool, str]:
    """Whether an offscreen GL context can be created here, and the renderer string or the reason."""
    try:
        context = _OffscreenContext(8, 8)
    except Exception as error:  # any failure means "no GL here"
        return False, f"{type(error).__name__}: {error}"
    try:
        context.make_current()
        strings = _gl_strings()
        info = f"{strings['RENDERER']} / {strings['VERSION']}"
    finally:
        context.delete()
    return True, info


# ====================================================================== interactive viewer
def sun_direction_from_angles(zenith_deg: float, azimuth_deg: float) -> np.ndarray:
    """ENU unit vector towards the Sun: (sin az sin zen, cos az sin zen, cos zen)."""
    zen, az = math.radians(zenith_deg), math.radians(azimuth_deg)
    return np.array([math.sin(az) * math.sin(zen), math.cos(az) * math.sin(zen), math.cos(zen)])


def run_viewer(params_path, reload_tables: Callable[[AtmosphereParameters], Mapping[str, Any]], *,
               tables: Mapping[str, Any] | None = None, rgb_channels: Sequence[int] = (0, 1, 2),
               camera_position_m=None, look_at_m=None, up=(0.0, 0.0, 1.0), view_center_m=None,
               fov_deg: float = 50.0, sun_zenith_deg: float = 60.0, sun_azimuth_deg: float = 135.0,
               width: int = 1024, height: int = 768, exposure: float = 10.0, solar_irradiance=None,
               ground_albedo=None, render_scale: float = VIEWER_RENDER_SCALE, close_after_s: float | None = None,
               screenshot_path=None, on_start: Callable[[Any], None] | None = None,
               report: Callable[[str], None] | None = None) -> dict[str, Any]:
    """An interactive preview window (pyrender's Viewer); returns when the window closes.

    `params_path`: the JSON parameters file, read now and again on each `p` key press;
    `reload_tables(params) -> tables` turns parameters into tables (the precompute), called at
    start (unless `tables` is given) and on each reload; a failing reload keeps the old tables
    and shows the error.

    `render_scale` (default VIEWER_RENDER_SCALE = 0.5): the window is shaded at this share of
    its resolution per axis and upscaled bilinearly (the sky and the aerial perspective are
    smooth; software GL reaches interactive rates only so); 1 shades every pixel.

    Controls: mouse = pyrender's trackball (left drag orbits about `view_center_m`, default
    the look-at point; wheel or right drag zooms; shift/middle drag pans; ctrl drag rolls);
    arrow keys or j/l (azimuth) and i/k (zenith) move the Sun; p reloads the parameters;
    +/- change the exposure; x toggles between `render_scale` and full resolution; z resets
    the view; q quits. The window caption shows the frame rate, the render time of a frame,
    the Sun's angles, the exposure, the render scale and the last key's effect (not a text
    overlay: pyrender 0.1.45's font loading fails with current freetype).

    The default view is from space, 2.5 planet radii from the planet's centre, orbiting it.
    `close_after_s` closes the window by itself (for tests and benchmarks), `screenshot_path`
    saves the last frame shown as a PNG, `on_start(viewer)` is called once the window is up
    (to script it: dispatch key or mouse events), `report` receives the reload messages
    (default: stderr). Returns {'frames', 'fps', 'render_ms'} measured over the session (the
    first frame, which compiles the shaders, not counted) and the final 'sun_zenith_deg',
    'sun_azimuth_deg', 'exposure', 'render_scale', 'reloads' (successful reloads) and
    'camera_position_m'.

    Needs an X display and a process in which PyOpenGL was not imported for EGL.
    """
    pyrender = _import_pyrender(offscreen=False)
    import pyglet
    from pyrender.trackball import Trackball

    params_path = Path(params_path)
    params = AtmosphereParameters.load(params_path)
    if tables is None:
        tables = reload_tables(params)
    width, height = _checked_size(width, height)
    scales = [checked_render_scale(render_scale), 1.0]  # [current, the other one of the x key]
    overrides = dict(solar_irradiance=solar_irradiance, ground_albedo=ground_albedo)
    atmosphere = preview_atmosphere(params, tables, rgb_channels, **overrides)
    gl_state = _AtmosphereGL()
    gl_state.set(atmosphere, prepare_tables(tables, rgb_channels))
    centre = np.array([0.0, 0.0, -atmosphere.bottom_radius_m])
    if camera_position_m is None:
        camera_position_m = centre + 2.5 * atmosphere.bottom_radius_m * np.array([0.0, -0.94, 0.34])
    if look_at_m is None:
        look_at_m = centre
    if view_center_m is None:
        view_center_m = look_at_m
    pose = look_at_pose(camera_position_m, look_at_m, up)
    # The scene holds only the camera: the frame is drawn by _AtmosphereGL, not by pyrender.
    scene = pyrender.Scene(bg_color=np.array([0.0, 0.0, 0.0, 1.0]), ambient_light=np.zeros(3))
    scene.add(pyrender.PerspectiveCamera(yfov=vertical_fov_rad(fov_deg, width, height), znear=1.0, zfar=None),
              name="camera", pose=pose)
    say = report or (lambda message: print(message, file=sys.stderr))
    stats = {"frames": 0, "render_seconds": 0.0, "start": None, "reloads": 0, "camera": pose[:3, 3].copy()}
    sun_angles = [float(sun_zenith_deg), float(sun_azimuth_deg)]
    view_state = {"exposure": float(exposure)}
    key = pyglet.window.key

    class AtmosphereViewer(pyrender.Viewer):
        """pyrender's Viewer (window, trackball) drawing the atmosphere with _AtmosphereGL, with
        Sun / reload / exposure / render-scale keys and a frame-rate caption."""

        def _init_and_start_app(self):
            self._fps, self._caption_time, self._frames_since_caption = 0.0, 0.0, 0
            self._note, self._note_until = "", 0.0
            self._screenshot_pending = False
            if close_after_s is not None:
                pyglet.clock.schedule_once(lambda dt: self._finish(), float(close_after_s))
            if on_start is not None:
                pyglet.clock.schedule_once(lambda dt: on_start(self), 0.0)
            super()._init_and_start_app()

        def _reset_view(self):
            # pyrender scales panning with the scene's bounding box, which is empty here; scale
            # it with the distance to the orbit centre instead.
            super()._reset_view()
            distance = float(np.linalg.norm(self._default_camera_pose[:3, 3] - np.asarray(view_center_m)))
            self._trackball = Trackball(self._default_camera_pose, self.viewport_size, max(distance, 1000.0),
                                        np.asarray(view_center_m, dtype=np.float64))

        def _finish(self):
            if screenshot_path is None:
                self.on_close()
            else:  # the next frame saves itself from the back buffer, then the window closes
                self._screenshot_pending = True

        def _frame_size(self) -> tuple[int, int]:
            return tuple(int(v) for v in self.get_framebuffer_size())

        def _render(self):
            camera_pose = self._trackball.pose
            # Keep the camera between 1 m above the ground and MAX_CAMERA_DISTANCE_IN_TOP_RADII.
            offset = camera_pose[:3, 3] - centre
            r = float(np.linalg.norm(offset))
            r_ok = min(max(r, atmosphere.bottom_radius_m + 1.0),
                       MAX_CAMERA_DISTANCE_IN_TOP_RADII * atmosphere.top_radius_m)
            if r_ok != r and r > 0.0:
                camera_pose[:3, 3] = centre + offset * (r_ok / r)  # the trackball's own pose, moved
            self._camera_node.matrix = camera_pose.copy()
            stats["camera"] = camera_pose[:3, 3].copy()
            frame_width, frame_height = self._frame_size()
            tan_half_y = math.tan(self._default_persp_cam.yfov / 2.0)
            view = _frame_view(atmosphere, camera_pose, tan_half_y * frame_width / frame_height, tan_half_y,
                               sun_direction_from_angles(*sun_angles), view_state["exposure"])
            GL = _gl()
            start = time.perf_counter()
            gl_state.draw(view, 0, (frame_width, frame_height), scales[0])
            GL.glFinish()
            now = time.perf_counter()
            if stats["start"] is None:
                stats["start"] = now  # the first frame compiles the shaders: not counted
            else:
                stats["frames"] += 1
                stats["render_seconds"] += now - start
            self._frames_since_caption += 1
            self._message_text = None  # pyrender's own key messages would need its broken fonts
            if now - self._caption_time > 0.5:
                if self._caption_time > 0.0:
                    self._fps = self._frames_since_caption / (now - self._caption_time)
                note = f"  |  {self._note}" if now < self._note_until else ""
                self.set_caption(f"atmos-warp preview: {self._fps:.1f} fps, {1e3 * (now - start):.0f} ms/frame  |  "
                                 f"sun zenith {sun_angles[0]:.0f} azimuth {sun_angles[1]:.0f} deg  |  "
                                 f"exposure {view_state['exposure']:.3g}  |  render scale {scales[0]:g}{note}")
                self._caption_time, self._frames_since_caption = now, 0

        def on_draw(self):
            # pyrender's on_draw, without its text: pyrender 0.1.45's font loading fails with
            # current freetype (IndexError on an empty glyph bitmap), so the frame rate and the
            # key messages go to the window caption instead of an overlay.
            if self._renderer is None:
                return
            if self.run_in_thread:
                self.render_lock.acquire()
            self.switch_to()
            self._render()  # covers every pixel of the window: no clear needed
            if self._screenshot_pending:
                self._save_back_buffer(screenshot_path)
                self._screenshot_pending = False
                pyglet.clock.schedule_once(lambda dt: self.on_close(), 0.0)
            if self.run_in_thread:
                self.render_lock.release()

        def on_close(self):
            if self._renderer is not None:  # the context is still there: free our GL objects
                self.switch_to()
                gl_state.delete()
            super().on_close()

        def _save_back_buffer(self, path):
            from PIL import Image

            GL = _gl()
            w, h = self._frame_size()
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, 0)
            GL.glReadBuffer(GL.GL_BACK)
            GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
            data = GL.glReadPixels(0, 0, w, h, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
            image = np.flip(np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3), axis=0)
            Image.fromarray(np.ascontiguousarray(image)).save(str(path))

        def _message(self, text: str):
            self._note, self._note_until = text, time.perf_counter() + 3.0
            self._caption_time = 0.0  # refresh the caption at the next frame

        def on_key_press(self, symbol, modifiers):
            moves = {key.LEFT: (0, -5.0), key.J: (0, -5.0), key.RIGHT: (0, 5.0), key.L: (0, 5.0),
                     key.UP: (1, -2.0), key.I: (1, -2.0), key.DOWN: (1, 2.0), key.K: (1, 2.0)}
            if symbol in moves:
                axis, step = moves[symbol]
                if axis == 0:
                    sun_angles[1] = (sun_angles[1] + step) % 360.0
                else:
                    sun_angles[0] = min(max(sun_angles[0] + step, 0.0), 180.0)
                self._message(f"Sun zenith {sun_angles[0]:.0f}, azimuth {sun_angles[1]:.0f} deg")
            elif symbol in (key.PLUS, key.EQUAL, key.NUM_ADD):
                view_state["exposure"] *= 1.25
                self._message(f"exposure {view_state['exposure']:.3g}")
            elif symbol in (key.MINUS, key.NUM_SUBTRACT):
                view_state["exposure"] /= 1.25
                self._message(f"exposure {view_state['exposure']:.3g}")
            elif symbol == key.X:
                scales.reverse()
                self._message(f"render scale {scales[0]:g}")
            elif symbol == key.P:
                self._reload()
            elif symbol == key.O:  # pyrender's orthographic camera: the shading is a pinhole's
                self._message("orthographic view not available")
            else:
                super().on_key_press(symbol, modifiers)

        def _reload(self):
            try:
                new_params = AtmosphereParameters.load(params_path)
                new_tables = reload_tables(new_params)
                new_atmosphere = preview_atmosphere(new_params, new_tables, rgb_channels, **overrides)
                if (new_atmosphere.bottom_radius_km, new_atmosphere.top_radius_km) != (
                        atmosphere.bottom_radius_km, atmosphere.top_radius_km):
                    raise OptionError("the planet's radii changed; restart the viewer to see a new planet size")
                gl_state.set(new_atmosphere, prepare_tables(new_tables, rgb_channels))
            except Exception as error:  # keep the old tables; show why
                say(f"reload of {params_path} failed: {error}")
                self._message("reload failed (see the terminal)")
                return
            stats["reloads"] += 1
            self._message(f"reloaded {params_path.name}")
            say(f"reloaded {params_path}")

    AtmosphereViewer(scene, viewport_size=(width, height), window_title="atmos-warp preview",
                     refresh_rate=60.0, view_center=np.asarray(view_center_m, dtype=np.float64),
                     use_raymond_lighting=False, use_direct_lighting=False)
    frames = stats["frames"]
    render_s = stats["render_seconds"]
    return {"frames": float(frames), "fps": frames / render_s if render_s > 0 else 0.0,
            "render_ms": 1e3 * render_s / frames if frames else 0.0, "sun_zenith_deg": sun_angles[0],
            "sun_azimuth_deg": sun_angles[1], "exposure": view_state["exposure"], "render_scale": scales[0],
            "reloads": float(stats["reloads"]), "camera_position_m": [float(x) for x in stats["camera"]]}


# ====================================================================== command line
def _load_tables_npz(path) -> dict[str, np.ndarray]:
    path = Path(path)
    try:
        with np.load(path) as data:
            return {key: np.asarray(data[key]) for key in data.files}
    except FileNotFoundError:
        raise InputFileError(f"tables file {path} does not exist") from None
    except (OSError, ValueError) as error:
        raise InputFileError(f"tables file {path} cannot be read as .npz: {error}") from None


def _callable_from_name(name: str) -> Callable:
    module_name, _, attribute = name.partition(":")
    if not attribute:
        raise OptionError(f"--reload {name!r} must be module:function")
    return getattr(importlib.import_module(module_name), attribute)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m render.preview", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p):
        p.add_argument("params", help="parameters JSON")
        p.add_argument("--tables", help="tables .npz (docs/conventions.md)")
        p.add_argument("--rgb-channels", type=int, nargs=3, default=(0, 1, 2))
        p.add_argument("--width", type=int, default=800)
        p.add_argument("--height", type=int, default=600)
        p.add_argument("--exposure", type=float, default=10.0)
        p.add_argument("--fov-deg", type=float, default=60.0)
        p.add_argument("--sun-zenith-deg", type=float, default=60.0)
        p.add_argument("--sun-azimuth-deg", type=float, default=135.0)
        p.add_argument("--render-scale", type=float, default=None,
                       help=f"shade at this share of the resolution and upscale (default: 1 offscreen, "
                            f"{VIEWER_RENDER_SCALE:g} in the window)")

    view = sub.add_parser("view", help="interactive window")
    common(view)
    view.add_argument("--reload", help="module:function turning parameters into tables (default: re-read --tables)")
    view.add_argument("--close-after-s", type=float)
    view.add_argument("--screenshot")
    frame = sub.add_parser("frame", help="one offscreen frame to a PNG")
    common(frame)
    frame.add_argument("output", help="PNG path")
    frame.add_argument("--camera-m", type=float, nargs=3, default=(0.0, 0.0, 1000.0))
    frame.add_argument("--look-at-m", type=float, nargs=3, default=(100e3, 0.0, 1000.0))
    bench = sub.add_parser("bench", help="offscreen frames per second")
    common(bench)
    bench.add_argument("--frames", type=int, default=20)
    args = parser.parse_args(argv)

    params = AtmosphereParameters.load(args.params)
    if args.command == "view":
        if args.reload:
            reload_tables = _callable_from_name(args.reload)
        elif args.tables:
            reload_tables = lambda _params: _load_tables_npz(args.tables)  # noqa: E731
        else:
            raise OptionError("view needs --tables or --reload")
        result = run_viewer(args.params, reload_tables, rgb_channels=args.rgb_channels, fov_deg=args.fov_deg,
                            sun_zenith_deg=args.sun_zenith_deg, sun_azimuth_deg=args.sun_azimuth_deg,
                            width=args.width, height=args.height, exposure=args.exposure,
                            close_after_s=args.close_after_s, screenshot_path=args.screenshot,
                            render_scale=VIEWER_RENDER_SCALE if args.render_scale is None else args.render_scale)
        print(f"viewer: {result['frames']:.0f} frames, {result['fps']:.1f} fps, {result['render_ms']:.1f} ms/frame")
        return 0
    if not args.tables:
        raise OptionError(f"{args.command} needs --tables")
    tables = _load_tables_npz(args.tables)
    offscreen_scale = 1.0 if args.render_scale is None else args.render_scale
    sun = sun_direction_from_angles(args.sun_zenith_deg, args.sun_azimuth_deg)
    if args.command == "frame":
        image, seconds = render_preview_frame(params, tables, camera_position_m=args.camera_m,
                                              look_at_m=args.look_at_m, fov_deg=args.fov_deg, sun_direction=sun,
                                              width=args.width, height=args.height, exposure=args.exposure,
                                              rgb_channels=args.rgb_channels, render_scale=offscreen_scale)
        from PIL import Image

        Image.fromarray(image).save(args.output)
        print(f"{args.output}: {args.width}x{args.height}, {1e3 * seconds:.1f} ms")
        return 0
    fps = preview_frame_rate(params, tables, n_frames=args.frames, sun_zenith_deg=args.sun_zenith_deg,
                             width=args.width, height=args.height, exposure=args.exposure,
                             rgb_channels=args.rgb_channels, fov_deg=args.fov_deg, render_scale=offscreen_scale)
    print(f"{fps:.2f} frames per second at {args.width}x{args.height} (render scale {offscreen_scale:g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
