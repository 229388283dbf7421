"""Images of a precomputed atmosphere: skies, sunsets, planets from orbit, seas; HDR out.

`render_image(tables, camera, ...)` renders what a camera (atmos_warp/cameras.py: pinhole,
fisheye, equirect) sees, on Warp's CPU backend, one thread per pixel (render/image_kernels.py
holds the kernel and its derivations). Every pixel is a few lookups in the tables, with
Bruneton 2017's rendering functions:

* sky: GetSkyRadiance, the scattering tables times the phase functions; plus the sun's disc;
* ground: albedo / pi (sun + sky irradiance), GetSunAndSkyIrradiance, or a sea (the sky
  mirrored through Schlick's Fresnel, n = 1.33, plus a sun glint lobe), seen through the
  transmittance of the path and behind the light scattered into it (GetSkyRadianceToPoint);
* space: a camera above the atmosphere sees it from where each ray enters it; rays that miss it
  see black (and the sun). The night side, the terminator and the limb's glow are not special
  cases: they come out of the same lookups.

Where the camera is. The world frame is the ENU frame (x east, y north, z up) at a point of the
ground, the origin; the planet centre is at (0, 0, -R). `camera_altitude_m` puts the camera
above the origin; `camera_position_m` anywhere in this frame (a space view). The camera's
yaw, pitch and roll and the sun's zenith angle and compass azimuth are all in this frame.

What comes out. `RenderResult.radiance` is spectral radiance (H, W, C), one channel per
wavelength of the tables, W m^-2 sr^-1 nm^-1; `rgb` is linear sRGB on the same absolute scale
(atmos_warp.spectrum.spectral_radiance_to_linear_srgb_matrix: the CIE 1931 integral, or the
lambda^-3 reconstruction for 3 wavelengths, XYZ without the 683 lm/W factor). Exposure is the
caller's: `write_render` writes the EXR (linear sRGB, parameters and camera in the header, the
standard chromaticities, whiteLuminance and, for panoramas, envmap attributes; float or half)
and a PNG preview at an exposure given or chosen from the image.

The sun. Its disc is drawn with its radiance integrated over each pixel's solid angle
(`sun_weight_per_pixel`), so that the image holds the sun's irradiance exactly at any size;
`RenderResult.sun` describes it as a directional light (`SunLight`), which `write_render`
writes beside the EXR for a render without the disc (`atmos-warp render --sun separate`), in
the axes of the panorama's frame (atmos_warp.cameras.PANORAMA_FRAMES, docs/conventions.md).

Pixels off the image (outside a fisheye's circle) are black.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp

from atmos_warp.atomic_io import write_text_atomic
from atmos_warp.cameras import Camera, PanoramaFrame, direction_from_zenith_azimuth
from atmos_warp.errors import OptionError
from atmos_warp.image_io import PIXEL_TYPES, write_hdr_and_preview
from atmos_warp.precompute import AtmospherePrecomputation
from atmos_warp.spectrum import (
    MAX_LUMINOUS_EFFICACY_LM_W,
    conversion_method,
    linear_srgb_to_luminance,
    spectral_radiance_to_linear_srgb_matrix,
)
from atmos_warp.tables import AtmosphereTables

from . import image_kernels

GROUND_MODELS = {"albedo": 0, "water": 1}

#: A sun smaller than this many pixel spacings across its radius is integrated over the pixels
#: (`sun_weight_per_pixel`); a larger one is drawn where pixel centres fall inside it.
SUN_RADIUS_IN_PIXELS_DRAWN_BY_CENTRES = 32.0

#: Points of the disc per pixel it covers, and at least, when the sun is integrated over pixels.
SUN_SAMPLES_PER_PIXEL, MIN_SUN_SAMPLES = 64, 16384

#: Default rms slope of the sea's facets (Beckmann m): Cox and Munk's mean square slope is
#: 0.003 + 5.12e-3 W for a wind of W m/s, so 0.1 is a calm sea (~1.4 m/s), 0.2 a breeze (7 m/s).
DEFAULT_WATER_ROUGHNESS = 0.1


@dataclass(frozen=True)
class SunLight:
    """The sun as the camera sees it: what a directional light needs.

    `spectral_irradiance_w_m2_nm` is the solar irradiance on a surface facing the sun at the
    camera, E_sun T(camera -> sun), one value per wavelength of the tables (0 where the planet
    hides the sun); `irradiance_linear_srgb_w_m2` the same in the image's linear sRGB (the
    XYZ of the spectrum without the 683 lm/W factor, so its Y is in W m^-2 weighted by the
    luminous efficiency curve, and on the scale of the image's radiances in W m^-2 sr^-1).
    """

    direction_enu: tuple[float, float, float]  # unit vector towards the sun's centre
    zenith_rad: float
    azimuth_rad: float  # compass, clockwise from north
    angular_radius_rad: float
    spectral_irradiance_w_m2_nm: tuple[float, ...]
    irradiance_linear_srgb_w_m2: tuple[float, float, float]

    @property
    def irradiance_w_m2(self) -> float:
        """Y of the sun's irradiance, W m^-2 (luminous-efficiency weighted, no 683 factor)."""
        return float(linear_srgb_to_luminance(self.irradiance_linear_srgb_w_m2))

    @property
    def illuminance_lux(self) -> float:
        """The illuminance of a surface facing the sun, lx = 683 lm/W x irradiance_w_m2."""
        return MAX_LUMINOUS_EFFICACY_LM_W * self.irradiance_w_m2


@dataclass
class RenderResult:
    """A rendered image: spectral radiance (H, W, C), linear sRGB (H, W, 3), and what made it."""

    radiance: np.ndarray
    rgb: np.ndarray
    metadata: dict[str, str | float | int] = field(default_factory=dict)
    wavelengths_nm: tuple[float, ...] = ()
    seconds: dict[str, float] = field(default_factory=dict)
    camera: Camera | None = None
    sun: SunLight | None = None


@dataclass
class SingleVsMultiple:
    """The same view with single scattering only and with all orders, and the two side by side."""

    single: RenderResult
    multiple: RenderResult
    side_by_side: RenderResult


# ----------------------------------------------------------------------------- the tables on the device
class _UploadedTables:
    """The tables as Warp arrays, per group of three wavelengths (AtmospherePrecomputation's layout).

    Uploading Bruneton-size tables takes ~0.1 s, so the last two table sets rendered are kept
    (`_uploaded`: two, for render_single_vs_multiple), keyed by the object's identity through a
    weak reference, so a set that is no longer used is neither kept alive nor mistaken for a new
    one that happens to reuse its id. Tables are taken as immutable: arrays changed in place
    after a render are not seen by the next one (make a new AtmosphereTables instead).
    """

    def __init__(self, tables: AtmosphereTables) -> None:
        self.lookups = AtmospherePrecomputation.from_tables(tables)


_recent_uploads: list[tuple[weakref.ref, _UploadedTables]] = []
_KEPT_UPLOADS = 2


def _uploaded(tables: AtmosphereTables) -> _UploadedTables:
    for reference, upload in _recent_uploads:
        if reference() is tables:
            return upload
    upload = _UploadedTables(tables)
    _recent_uploads.insert(0, (weakref.ref(tables), upload))
    del _recent_uploads[_KEPT_UPLOADS:]
    return upload


# ----------------------------------------------------------------------------- inputs
def camera_position_from_options(camera_altitude_m: float, camera_position_m) -> np.ndarray:
    """The camera in the world frame (ENU at the origin, planet centre at (0, 0, -R)), m."""
    if camera_position_m is None:
        altitude = float(camera_altitude_m)
        if not math.isfinite(altitude):
            raise OptionError(f"camera_altitude_m {camera_altitude_m!r} is not a finite number of metres")
        return np.array([0.0, 0.0, altitude])
    position = np.asarray(camera_position_m, dtype=np.float64)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise OptionError(f"camera_position_m {camera_position_m!r} is not a finite (x, y, z) position in metres")
    if float(camera_altitude_m) != 0.0:
        raise OptionError("give camera_altitude_m or camera_position_m, not both")
    return position


def _points_on_the_sun(sun_direction: np.ndarray, angular_radius_rad: float, count: int) -> np.ndarray:
    """`count` unit directions (count, 3) spread evenly over the sun's disc, equal solid angles.

    The cap of half-angle alpha about s has the solid angle 2 pi (1 - cos alpha), uniform in
    cos theta, so the Fibonacci spiral cos theta_i = 1 - (i + 1/2) / n (1 - cos alpha),
    phi_i = i x the golden angle gives every point the same share of it, with no clumps.
    """
    index = np.arange(count, dtype=np.float64)
    cos_theta = 1.0 - (index + 0.5) / count * (1.0 - math.cos(angular_radius_rad))
    sin_theta = np.sqrt(np.maximum(1.0 - cos_theta**2, 0.0))
    phi = index * (math.pi * (3.0 - math.sqrt(5.0)))
    s = sun_direction / np.linalg.norm(sun_direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(s[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    first = np.cross(s, helper)
    first /= np.linalg.norm(first)
    second = np.cross(s, first)
    return (
        cos_theta[:, None] * s
        + (sin_theta * np.cos(phi))[:, None] * first
        + (sin_theta * np.sin(phi))[:, None] * second
    )


def _hidden_by_the_planet(directions: np.ndarray, camera_from_centre, bottom_radius_m: float) -> np.ndarray:
    """Whether rays from the camera (position from the planet centre, m) along `directions` hit the ground.

    The ray x + t d meets the sphere of radius R where t^2 + 2 (x.d) t + |x|^2 - R^2 = 0: it
    hits the ground if that has a root t >= 0, i.e. the discriminant (x.d)^2 - (|x|^2 - R^2)
    is >= 0 and the ray goes towards the centre (x.d < 0).
    """
    x = np.asarray(camera_from_centre, dtype=np.float64)
    along = directions @ x
    return (along < 0.0) & (along**2 - (x @ x - bottom_radius_m**2) >= 0.0)


def _pixel_solid_angle_at(camera: Camera, direction: np.ndarray, solid_angles: np.ndarray) -> float:
    """The solid angle (sr) of the pixel that `direction` falls in (the nearest one if off the image)."""
    col, row, _ = camera.direction_to_pixel(direction)
    nearest = (int(np.clip(np.nan_to_num(row), 0, camera.height - 1)), int(np.clip(np.nan_to_num(col), 0, camera.width - 1)))
    return max(float(solid_angles[nearest]), 1e-300)


def sun_drawn_by_pixel_centres(
    camera: Camera, sun_direction, angular_radius_rad: float, integrated_over_pixels: bool = True, solid_angles=None
) -> bool:
    """Whether the disc is drawn where pixel centres fall inside it rather than integrated over pixels.

    So it is with `integrated_over_pixels` False (as the preview draws it), or where the pixels
    are fine enough to resolve the disc: its radius is more than
    SUN_RADIUS_IN_PIXELS_DRAWN_BY_CENTRES pixel spacings (sqrt of the pixel's solid angle), and
    pixel centres then count its area to ~0.3 %. A resolved disc is seen through the
    transmittance along each pixel's view (its lower limb redder near the horizon).
    """
    if not integrated_over_pixels:
        return True
    s = np.asarray(sun_direction, dtype=np.float64)
    solid_angles = camera.solid_angle_per_pixel() if solid_angles is None else solid_angles
    spacing = math.sqrt(_pixel_solid_angle_at(camera, s / np.linalg.norm(s), solid_angles))
    return angular_radius_rad > SUN_RADIUS_IN_PIXELS_DRAWN_BY_CENTRES * spacing


def sun_weight_per_pixel(
    camera: Camera,
    sun_direction,
    angular_radius_rad: float,
    integrated_over_pixels: bool = True,
    camera_from_centre=None,
    bottom_radius_m: float = 0.0,
    pixel_directions: np.ndarray | None = None,
    solid_angles: np.ndarray | None = None,
) -> np.ndarray:
    """Per pixel (H*W,), the share of the sun's disc that it sees per steradian, sr^-1.

    A pixel of radiance L over the solid angle Omega receives L Omega of irradiance; the sun
    of irradiance E_sun must therefore give pixel i the radiance E_sun f_i / Omega_i, f_i the
    fraction of the disc inside the pixel, so that the image holds sum_i f_i E_sun = E_sun
    wherever the sun falls inside a pixel and however small it is. (Drawing the disc where
    pixel centres fall inside it puts 0 to 4 pixels of a 1024-wide panorama under a sun of
    0.27 deg radius: 0 to several times its energy as it moves.) f_i is counted from n points
    spread evenly over the disc (`_points_on_the_sun`), each mapped to the pixel it falls in,
    n at least SUN_SAMPLES_PER_PIXEL per pixel the disc covers: the image's total is exact
    (each point carries 1/n of the sun; the points that fall off the image are the part of
    the sun it does not show), the shape of the disc inside the pixels is good to 1/n.

    Where `sun_drawn_by_pixel_centres` (pixels that resolve the disc, or `integrated_over_pixels`
    False), the disc is drawn where pixel centres fall inside it, at the radiance
    E_sun / (2 pi (1 - cos alpha)) of a uniform disc. With `camera_from_centre` given (m, from the planet centre),
    the part of the disc that the planet hides from the camera is left out (a sun half set).
    `pixel_directions` (H, W, 3) and `solid_angles` (H, W), when the caller has them, save
    computing them again.
    """
    s = np.asarray(sun_direction, dtype=np.float64)
    s = s / np.linalg.norm(s)
    width, height = camera.width, camera.height
    solid_angles = camera.solid_angle_per_pixel() if solid_angles is None else solid_angles
    disc_solid_angle = 2.0 * math.pi * (1.0 - math.cos(angular_radius_rad))
    if sun_drawn_by_pixel_centres(camera, s, angular_radius_rad, integrated_over_pixels, solid_angles):
        directions = (camera.pixel_directions()[0] if pixel_directions is None else pixel_directions).reshape(-1, 3)
        inside = directions @ s > math.cos(angular_radius_rad)
        if camera_from_centre is not None:
            inside &= ~_hidden_by_the_planet(directions, camera_from_centre, bottom_radius_m)
        return inside / disc_solid_angle
    spacing_squared = _pixel_solid_angle_at(camera, s, solid_angles)
    count = max(MIN_SUN_SAMPLES, int(math.ceil(SUN_SAMPLES_PER_PIXEL * disc_solid_angle / spacing_squared)))
    points = _points_on_the_sun(s, angular_radius_rad, count)
    col, row, visible = camera.direction_to_pixel(points)
    if camera_from_centre is not None:
        visible = visible & ~_hidden_by_the_planet(points, camera_from_centre, bottom_radius_m)
    column_index = np.floor(np.nan_to_num(col, nan=-1.0)).astype(np.int64)
    row_index = np.floor(np.nan_to_num(row, nan=-1.0)).astype(np.int64)
    if camera.model == "equirect":  # every direction is on the map; the last row's edge belongs to it
        column_index %= width
        row_index = np.clip(row_index, 0, height - 1)
    on_image = visible & (column_index >= 0) & (column_index < width) & (row_index >= 0) & (row_index < height)
    counts = np.bincount((row_index * width + column_index)[on_image], minlength=width * height).astype(np.float64)
    solid = solid_angles.ravel()
    return np.divide(counts / count, solid, out=np.zeros_like(counts), where=solid > 0)


def _metadata(tables: AtmosphereTables, camera: Camera, position: np.ndarray, sun_zenith_rad, sun_azimuth_rad, ground, include_sun_disc, integrated, roughness) -> dict:
    p = tables.parameters
    return {
        "renderer": "atmos-warp render.image (Warp CPU, Bruneton 2017 rendering functions)",
        "parameters_json": json.dumps(p.to_dict()),
        "camera_json": json.dumps(dataclasses.asdict(camera)),
        "camera_position_m_json": json.dumps([float(x) for x in position]),
        "sun_zenith_rad": float(sun_zenith_rad),
        "sun_azimuth_rad": float(sun_azimuth_rad),
        "ground": ground,
        "water_roughness": float(roughness),
        "include_sun_disc": bool(include_sun_disc),
        "sun_integrated_over_pixels": bool(integrated),
        "scattering_orders": int(tables.orders),
        "single_scattering_only": bool(tables.orders == 1 or tables.single_scattering_only),
        "table_sizes_json": json.dumps(tables.sizes.to_dict()),
        "wavelengths_nm_json": json.dumps(list(p.wavelengths_nm)),
        "color": "linear sRGB (Rec.709 primaries), XYZ from spectral radiance in W m^-2 sr^-1 nm^-1 "
        f"without the 683 lm/W factor; spectrum->XYZ method {conversion_method(p.wavelengths_nm)}",
    }


# ----------------------------------------------------------------------------- rendering
def render_image(
    tables: AtmosphereTables,
    camera: Camera,
    *,
    sun_zenith_rad: float,
    sun_azimuth_rad: float,
    camera_altitude_m: float = 0.0,
    camera_position_m=None,
    include_sun_disc: bool = True,
    ground: str = "albedo",
    water_roughness: float = DEFAULT_WATER_ROUGHNESS,
    sun_integrated_over_pixels: bool = True,
) -> RenderResult:
    """What `camera` sees of the atmosphere of `tables`; see the module notes for frames and units.

    The sun's disc is drawn (`include_sun_disc`) with its radiance integrated over each pixel's
    solid angle (`sun_weight_per_pixel`), or where pixel centres fall inside it
    (`sun_integrated_over_pixels` False); either way `RenderResult.sun` describes it for a
    directional light. For an image with single scattering only, pass tables computed with
    orders=1.
    """
    if ground not in GROUND_MODELS:
        raise OptionError(f"ground {ground!r} is not known: valid values are {', '.join(GROUND_MODELS)}")
    if not (math.isfinite(float(sun_zenith_rad)) and math.isfinite(float(sun_azimuth_rad))):
        raise OptionError(f"sun angles ({sun_zenith_rad!r}, {sun_azimuth_rad!r}) must be finite numbers of radians")
    roughness = float(water_roughness)
    if not (0.0 < roughness <= 1.0):
        raise OptionError(f"water_roughness {water_roughness!r} is out of range: valid 0 < water_roughness <= 1")
    position = camera_position_from_options(camera_altitude_m, camera_position_m)
    p = tables.parameters
    planet_centre = np.array([0.0, 0.0, -p.bottom_radius_m])
    camera_from_centre = position - planet_centre
    if np.linalg.norm(camera_from_centre) < p.bottom_radius_m:
        raise OptionError(f"camera position {position.tolist()} m is below the ground (the planet's radius is {p.bottom_radius_m:g} m)")
    seconds: dict[str, float] = {}

    start = time.perf_counter()
    directions, valid = camera.pixel_directions()
    sun_direction = direction_from_zenith_azimuth(float(sun_zenith_rad), float(sun_azimuth_rad))
    n = camera.width * camera.height
    # The disc's weights go to the kernel where the pixels resolve it (each pixel sees it through the
    # transmittance along its own view), or are spread here (`spread_weights`) times the sun's
    # irradiance at the camera, E_sun T(camera -> sun): a pixel of a small map spans up to 3 deg, and
    # the transmittance towards its centre is not the sun's. That irradiance is the sun term of one
    # more ray, towards the sun's centre with the weight 1 sr^-1, through the same code as the pixels.
    kernel_weights, spread_weights = np.zeros(n), np.zeros(n)
    if include_sun_disc:
        solid_angles = camera.solid_angle_per_pixel()
        weights = sun_weight_per_pixel(
            camera, sun_direction, p.sun_angular_radius_rad, sun_integrated_over_pixels, camera_from_centre, p.bottom_radius_m,
            directions, solid_angles,
        )
        resolved = sun_drawn_by_pixel_centres(camera, sun_direction, p.sun_angular_radius_rad, sun_integrated_over_pixels, solid_angles)
        kernel_weights, spread_weights = (weights, spread_weights) if resolved else (kernel_weights, weights)
    view_directions_and_sun = np.concatenate([directions.reshape(n, 3), sun_direction[None, :]])
    weights_and_sun = np.concatenate([kernel_weights, [1.0]])
    seconds["directions"] = time.perf_counter() - start

    start = time.perf_counter()
    upload = _uploaded(tables)
    lookups = upload.lookups
    seconds["upload"] = time.perf_counter() - start

    start = time.perf_counter()
    scene = image_kernels.Scene()
    scene.camera = wp.vec3d(*camera_from_centre)
    scene.sun_direction = wp.vec3d(*sun_direction)
    scene.bottom_radius = wp.float64(p.bottom_radius_m)
    scene.top_radius = wp.float64(p.top_radius_m)
    scene.ground_model = GROUND_MODELS[ground]
    scene.water_roughness = float(roughness)
    view_directions = wp.array(np.ascontiguousarray(view_directions_and_sun), dtype=wp.vec3d, device="cpu")
    sun_weights = wp.array(np.ascontiguousarray(weights_and_sun, dtype=np.float64), dtype=wp.float64, device="cpu")
    per_group, sun_per_group = [], []
    for group in lookups.groups:
        radiance = wp.zeros(n + 1, dtype=wp.vec3, device="cpu")
        sun = wp.zeros(n + 1, dtype=wp.vec3, device="cpu")
        wp.launch(
            image_kernels.render_pixels,
            dim=n + 1,
            inputs=[
                scene,
                lookups.atmosphere,
                group.spectral,
                lookups.scalars,
                group.arrays["transmittance"],
                group.arrays["scattering"],
                group.arrays["single_mie"],
                group.arrays["irradiance"],
                view_directions,
                sun_weights,
                radiance,
                sun,
            ],
            device="cpu",
        )
        per_group.append(radiance)
        sun_per_group.append(sun)
    seconds["kernel"] = time.perf_counter() - start

    start = time.perf_counter()
    radiance = _gather_channels(lookups, per_group, slice(0, n))
    sun_irradiance = _gather_channels(lookups, sun_per_group, slice(n, n + 1))[0].astype(np.float64)
    if np.any(kernel_weights):
        radiance += _gather_channels(lookups, sun_per_group, slice(0, n))
    disc = np.flatnonzero(spread_weights)
    radiance[disc] += (spread_weights[disc, None] * sun_irradiance[None, :]).astype(np.float32)
    radiance = radiance.reshape(camera.height, camera.width, p.n_wavelengths)
    radiance[~valid] = 0.0
    to_srgb = spectral_radiance_to_linear_srgb_matrix(p.wavelengths_nm)
    rgb = radiance @ to_srgb.astype(np.float32).T
    seconds["color"] = time.perf_counter() - start

    sun_light = SunLight(
        direction_enu=tuple(float(x) for x in sun_direction),
        zenith_rad=float(sun_zenith_rad),
        azimuth_rad=float(sun_azimuth_rad) % (2.0 * math.pi),
        angular_radius_rad=float(p.sun_angular_radius_rad),
        spectral_irradiance_w_m2_nm=tuple(float(x) for x in sun_irradiance),
        irradiance_linear_srgb_w_m2=tuple(float(x) for x in to_srgb @ sun_irradiance),
    )
    metadata = _metadata(tables, camera, position, sun_zenith_rad, sun_azimuth_rad, ground, include_sun_disc, sun_integrated_over_pixels, roughness)
    return RenderResult(
        radiance=radiance,
        rgb=np.ascontiguousarray(rgb, dtype=np.float32),
        metadata=metadata,
        wavelengths_nm=tuple(p.wavelengths_nm),
        seconds=seconds,
        camera=camera,
        sun=sun_light,
    )


def _gather_channels(lookups: AtmospherePrecomputation, per_group: list, rows=slice(None)) -> np.ndarray:
    """(n, C) float32 from the per-group (n, 3) outputs (their `rows`), padding slots dropped."""
    n_channels = lookups.parameters.n_wavelengths
    first = per_group[0].numpy()[rows]
    out = np.empty((first.shape[0], n_channels), dtype=np.float32)
    for group, values in zip(lookups.groups, per_group):
        values = values.numpy()[rows]
        for slot, channel in enumerate(group.channels):
            if not group.padded[slot]:
                out[:, channel] = values[:, slot]
    return out


def render_single_vs_multiple(single_tables: AtmosphereTables, multiple_tables: AtmosphereTables, camera: Camera, **options) -> SingleVsMultiple:
    """The same view rendered with single scattering only (left) and all orders (right).

    `single_tables` must come from precompute_tables(params, sizes, orders=1): its combined
    table then holds single Rayleigh only, and its irradiance table (orders 1..N-1 of sky light)
    is zero, so the ground is lit by the sun alone. Both images share one scale, so one exposure
    shows how much light the higher orders add (the blue of the shadowed twilight sky, most of
    the light on the ground opposite the sun).
    """
    if not (single_tables.orders == 1 or single_tables.single_scattering_only):
        raise OptionError(f"single_tables has {single_tables.orders} scattering orders: compute it with orders=1")
    if single_tables.parameters != multiple_tables.parameters:
        raise OptionError("single_tables and multiple_tables must be computed from the same parameters")
    single = render_image(single_tables, camera, **options)
    multiple = render_image(multiple_tables, camera, **options)
    metadata = dict(multiple.metadata)
    metadata["layout"] = f"left: single scattering (orders 1), right: multiple scattering (orders {multiple_tables.orders})"
    metadata["scattering_orders"] = int(multiple_tables.orders)
    metadata["single_scattering_only"] = False
    side_by_side = RenderResult(
        radiance=np.concatenate([single.radiance, multiple.radiance], axis=1),
        rgb=np.concatenate([single.rgb, multiple.rgb], axis=1),
        metadata=metadata,
        wavelengths_nm=multiple.wavelengths_nm,
        sun=multiple.sun,
    )
    return SingleVsMultiple(single=single, multiple=multiple, side_by_side=side_by_side)


def sun_light_path(path_exr: str | Path) -> Path:
    """Where `write_render(..., sun_light=True)` writes the sun's JSON: beside the EXR, `.sun.json`."""
    path = Path(path_exr).expanduser()
    return path.with_name(path.stem + ".sun.json")


def sun_light_description(sun: SunLight, wavelengths_nm, frame: PanoramaFrame | None = None) -> dict:
    """The sun as a directional light, in the axes of `frame`'s client (ENU without one); JSON-ready.

    Generic keys: `direction_to_sun` (unit vector, the frame's axes), `irradiance_w_m2` (Y of
    the irradiance on a surface facing the sun, W m^-2, on the image's scale: a pixel value 1 is
    Y = 1 W m^-2 sr^-1), `illuminance_lux` (683 lm/W x that), `irradiance_linear_srgb_w_m2`
    (R, G, B), `spectral_irradiance_w_m2_nm` per `wavelengths_nm`, `angular_radius_rad`,
    `angular_diameter_deg`. Then the light as the frame's client takes it:

    * Blender Sun (frame blender): the object's rotation_euler (XYZ, rad) that points its -Z
      along the light, i.e. R_z(b) R_x(a) (0, 0, -1) = -d: a = acos(d_z), b = atan2(d_x, -d_y);
      `strength_w_m2` and `color` (linear, largest component 1) so that color x strength is
      the R, G, B irradiance; `angle_rad` = the sun's angular diameter.
    * Mitsuba 3 `directional` (mitsuba-y-up, mitsuba-z-up): `direction` = the light's
      direction of travel, -d; `irradiance` as an RGB spectrum in W m^-2.
    * Unreal Directional Light (unreal): forward (cos p cos y, cos p sin y, sin p) = -d, so
      pitch = asin(-d_z), yaw = atan2(-d_y, -d_x) (deg); `intensity_lux`; `light_color`
      (linear, largest 1); `source_angle_deg` (the angular diameter).
    """
    from atmos_warp.cameras import PANORAMA_FRAMES

    frame = frame or PANORAMA_FRAMES["compass"]
    to_sun = frame.client_direction(sun.direction_enu)
    rgb = np.asarray(sun.irradiance_linear_srgb_w_m2, dtype=np.float64)
    brightest = float(max(rgb.max(), 0.0))
    colour = (rgb / brightest if brightest > 0 else np.ones(3)).tolist()
    diameter_rad = 2.0 * sun.angular_radius_rad
    description = {
        "frame": frame.name,
        "axes": frame.axes,
        "direction_to_sun": to_sun.tolist(),
        "sun_zenith_deg": math.degrees(sun.zenith_rad),
        "sun_azimuth_deg": math.degrees(sun.azimuth_rad),
        "irradiance_w_m2": sun.irradiance_w_m2,
        "illuminance_lux": sun.illuminance_lux,
        "irradiance_linear_srgb_w_m2": rgb.tolist(),
        "spectral_irradiance_w_m2_nm": list(sun.spectral_irradiance_w_m2_nm),
        "wavelengths_nm": [float(x) for x in wavelengths_nm],
        "angular_radius_rad": sun.angular_radius_rad,
        "angular_diameter_deg": math.degrees(diameter_rad),
    }
    if frame.name == "blender":
        description["blender_sun"] = {
            "rotation_euler_xyz_rad": [math.acos(max(-1.0, min(1.0, to_sun[2]))), 0.0, math.atan2(to_sun[0], -to_sun[1])],
            "strength_w_m2": brightest,
            "color": colour,
            "angle_rad": diameter_rad,
        }
    elif frame.name.startswith("mitsuba"):
        description["mitsuba_directional"] = {
            "type": "directional",
            "direction": (-to_sun).tolist(),
            "irradiance": {"type": "rgb", "value": rgb.tolist()},
        }
    elif frame.name == "unreal":
        description["unreal_directional_light"] = {
            "rotation_pitch_deg": math.degrees(math.asin(max(-1.0, min(1.0, -to_sun[2])))),
            "rotation_yaw_deg": math.degrees(math.atan2(-to_sun[1], -to_sun[0])),
            "rotation_roll_deg": 0.0,
            "intensity_lux": sun.illuminance_lux,
            "light_color": colour,
            "source_angle_deg": math.degrees(diameter_rad),
        }
    return description


def write_render(
    path_exr: str | Path,
    result: RenderResult,
    exposure: float | None = None,
    *,
    pixel_type: str = "float",
    frame: PanoramaFrame | None = None,
    sun_light: bool = False,
) -> tuple[Path, float]:
    """EXR of the linear sRGB image (metadata in its header) and a PNG preview beside it.

    The EXR carries the standard attributes of an absolute linear sRGB image: chromaticities
    (Rec.709, D65) and whiteLuminance = 683 lm/W x Y(1, 1, 1) cd m^-2 (pixel values are XYZ
    without the 683 factor, so a value 1 is 683 cd m^-2); `envmap` latlong for an equirect
    camera, and the panorama's `frame` when one is given. `pixel_type` "half" clamps at 65504
    and says so in the header (image_io.write_exr). `sun_light` adds the sun as a directional
    light (`sun_light_description`) to the header and writes it beside the EXR as JSON
    (`sun_light_path`); render with include_sun_disc=False so the sun is not counted twice.
    Returns (PNG path, exposure used); the exposure is `image_io.auto_exposure` unless given,
    and is recorded in the EXR header.
    """
    if pixel_type not in PIXEL_TYPES:
        raise OptionError(f"--pixel-type {pixel_type!r} is not known: valid types are {', '.join(PIXEL_TYPES)}")
    metadata = dict(result.metadata)
    if frame is not None:
        metadata.update(panorama_frame=frame.name, panorama_client=frame.client, panorama_axes=frame.axes, panorama_to_world=frame.to_world or "none")
    description = None
    if sun_light:
        if result.sun is None:
            raise OptionError("this render has no sun to write as a directional light")
        description = sun_light_description(result.sun, result.wavelengths_nm, frame)
        metadata.update(
            sun_direction_to_sun_json=json.dumps(description["direction_to_sun"]),
            sun_irradiance_w_m2=description["irradiance_w_m2"],
            sun_illuminance_lux=description["illuminance_lux"],
            sun_irradiance_linear_srgb_w_m2_json=json.dumps(description["irradiance_linear_srgb_w_m2"]),
            sun_angular_radius_rad=description["angular_radius_rad"],
            sun_light_json=json.dumps(description),
        )
    white_luminance = MAX_LUMINOUS_EFFICACY_LM_W * float(linear_srgb_to_luminance(np.ones(3)))
    latlong = result.camera is not None and result.camera.model == "equirect"
    written = write_hdr_and_preview(
        path_exr, result.rgb, metadata, exposure, pixel_type=pixel_type, white_luminance_cd_m2=white_luminance, latlong_envmap=latlong
    )
    if description is not None:
        write_text_atomic(sun_light_path(path_exr), json.dumps(description, indent=2) + "\n")
    return written
