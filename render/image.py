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
caller's: `write_render` writes the EXR (linear sRGB, parameters and camera in the header) and
a PNG preview at an exposure given or chosen from the image.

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

from atmos_warp.errors import OptionError
from atmos_warp.precompute import AtmospherePrecomputation
from atmos_warp.spectrum import conversion_method, spectral_radiance_to_linear_srgb_matrix
from atmos_warp.tables import AtmosphereTables

from . import image_kernels
from atmos_warp.cameras import Camera, direction_from_zenith_azimuth
from atmos_warp.image_io import write_hdr_and_preview

GROUND_MODELS = {"albedo": 0, "water": 1}

#: Default rms slope of the sea's facets (Beckmann m): Cox and Munk's mean square slope is
#: 0.003 + 5.12e-3 W for a wind of W m/s, so 0.1 is a calm sea (~1.4 m/s), 0.2 a breeze (7 m/s).
DEFAULT_WATER_ROUGHNESS = 0.1


@dataclass
class RenderResult:
    """A rendered image: spectral radiance (H, W, C), linear sRGB (H, W, 3), and what made it."""

    radiance: np.ndarray
    rgb: np.ndarray
    metadata: dict[str, str | float | int] = field(default_factory=dict)
    wavelengths_nm: tuple[float, ...] = ()
    seconds: dict[str, float] = field(default_factory=dict)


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


def sun_disc_radii(tables: AtmosphereTables, camera: Camera, widen_sun_to_pixel: bool) -> np.ndarray:
    """Per pixel, the angular radius (rad) within which the sun's disc is drawn.

    The sun's radius alpha_s is 0.27 deg; a pixel of a 1024-wide panorama spans 0.35 deg, so a
    sun drawn only where a pixel centre falls inside it would blink in and out as it moves. A
    disc of radius equal to the pixel spacing sqrt(solid angle of the pixel) always holds a
    pixel centre (none is farther than 0.71 spacings from the nearest); drawn at
    E_sun / (pi radius^2), it keeps the sun's irradiance on average. With `widen_sun_to_pixel`
    False, or where pixels are finer than the sun, the radius is alpha_s.
    """
    alpha = tables.parameters.sun_angular_radius_rad
    if not widen_sun_to_pixel:
        return np.full(camera.width * camera.height, alpha)
    spacing = np.sqrt(np.maximum(camera.solid_angle_per_pixel(), 0.0)).ravel()
    return np.maximum(spacing, alpha)


def _metadata(tables: AtmosphereTables, camera: Camera, position: np.ndarray, sun_zenith_rad, sun_azimuth_rad, ground, include_sun_disc, widen, roughness) -> dict:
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
        "sun_widened_to_pixel": bool(widen),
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
    widen_sun_to_pixel: bool = True,
) -> RenderResult:
    """What `camera` sees of the atmosphere of `tables`; see the module notes for frames and units.

    For an image with single scattering only, pass tables computed with orders=1.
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
    radii = sun_disc_radii(tables, camera, widen_sun_to_pixel) if include_sun_disc else np.zeros(camera.width * camera.height)
    seconds["directions"] = time.perf_counter() - start

    start = time.perf_counter()
    upload = _uploaded(tables)
    lookups = upload.lookups
    seconds["upload"] = time.perf_counter() - start

    start = time.perf_counter()
    scene = image_kernels.Scene()
    scene.camera = wp.vec3d(*camera_from_centre)
    scene.sun_direction = wp.vec3d(*direction_from_zenith_azimuth(float(sun_zenith_rad), float(sun_azimuth_rad)))
    scene.bottom_radius = wp.float64(p.bottom_radius_m)
    scene.top_radius = wp.float64(p.top_radius_m)
    scene.ground_model = GROUND_MODELS[ground]
    scene.include_sun_disc = int(bool(include_sun_disc))
    scene.water_roughness = float(roughness)
    n = camera.width * camera.height
    view_directions = wp.array(np.ascontiguousarray(directions.reshape(n, 3)), dtype=wp.vec3d, device="cpu")
    disc_radii = wp.array(np.ascontiguousarray(radii, dtype=np.float64), dtype=wp.float64, device="cpu")
    per_group = []
    for group in lookups.groups:
        radiance = wp.zeros(n, dtype=wp.vec3, device="cpu")
        wp.launch(
            image_kernels.render_pixels,
            dim=n,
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
                disc_radii,
                radiance,
            ],
            device="cpu",
        )
        per_group.append(radiance)
    seconds["kernel"] = time.perf_counter() - start

    start = time.perf_counter()
    radiance = _gather_channels(lookups, per_group).reshape(camera.height, camera.width, p.n_wavelengths)
    radiance[~valid] = 0.0
    to_srgb = spectral_radiance_to_linear_srgb_matrix(p.wavelengths_nm).astype(np.float32)
    rgb = radiance @ to_srgb.T
    seconds["color"] = time.perf_counter() - start

    metadata = _metadata(tables, camera, position, sun_zenith_rad, sun_azimuth_rad, ground, include_sun_disc, widen_sun_to_pixel, roughness)
    return RenderResult(radiance=radiance, rgb=np.ascontiguousarray(rgb, dtype=np.float32), metadata=metadata, wavelengths_nm=tuple(p.wavelengths_nm), seconds=seconds)


def _gather_channels(lookups: AtmospherePrecomputation, per_group: list) -> np.ndarray:
    """(n, C) float32 from the per-group (n, 3) outputs, padding slots dropped."""
    n_channels = lookups.parameters.n_wavelengths
    out = np.empty((per_group[0].shape[0], n_channels), dtype=np.float32)
    for group, values in zip(lookups.groups, per_group):
        values = values.numpy()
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
    )
    return SingleVsMultiple(single=single, multiple=multiple, side_by_side=side_by_side)


def write_render(path_exr: str | Path, result: RenderResult, exposure: float | None = None) -> tuple[Path, float]:
    """EXR of the linear sRGB image (metadata in its header) and a PNG preview beside it.

    Returns (PNG path, exposure used); the exposure is `image_io.auto_exposure` unless given,
    and is recorded in the EXR header.
    """
    return write_hdr_and_preview(path_exr, result.rgb, result.metadata, exposure)
