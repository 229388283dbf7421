"""Turning a photograph of the sky into sky samples for a fit.

The photograph is assumed to be linear sRGB (an HDR EXR or HDR, a float TIFF, an 8/16-bit
PNG/JPEG/TIFF or a camera RAW file that `atmos_warp.image_reading.read_image` has decoded to
linear), with an unknown exposure; the camera
model says which direction each pixel sees. `photo_to_samples` does four things:

1. **The sun.** From exactly one of: a pixel (`sun_pixel`), angles (`sun_zenith_deg` +
   `sun_azimuth_deg`), a time and place (`time` + `lat` + `lon`, through NREL SPA), or, when
   none is given, found in the image (`find_sun_in_image`). Azimuths given as compass bearings
   are turned into the camera's world frame with `heading_deg`, the true compass heading of
   the camera's forward direction, when the camera's own yaw is not it. `options_from_exif`
   fills the time, place, heading and field of view a user left out from the photo's EXIF.

2. **Masks.** Each masked pixel is counted once, under the first rule (in this order) that
   removes it:

   * `nonfinite`: a NaN or infinite channel;
   * `outside_camera`: off the recorded image (outside a fisheye's circle);
   * `user_mask`: black (False) in the user's mask;
   * `below_horizon`: view zenith beyond the horizon (90 deg at the ground; the geometric
     horizon 90 + acos(R / (R + h)) at altitude h);
   * `sun_disc`: within the sun's radius plus `sun_mask_deg` (default 3 deg) of the sun,
     where lens flare and the unresolved disc dominate;
   * `clipped`: a channel at the sensor's ceiling (8/16-bit: within 2 % of the image's maximum;
     RAW: a saturated sensor sample; EXR/HDR: a clamp plateau; or `clip_value`), or at or
     below zero (clipped at black);
   * `non_sky`: buildings, trees, people, lamp posts, the sea (the heuristic below).

3. **The sky heuristic.** A clear sky is smooth and bright and it is connected to the zenith:
   * *texture*: the local RMS, at a scale of `texture_sigma_px` pixels, of log luminance
     minus its Gaussian-smoothed self. A clear sky's log luminance is smooth at the scale of
     a few pixels even near the sun (below 0.005 in the Venice HDR), while every edge,
     leaf, window or wave leaves a residual of 0.05 or more. Pixels above
     max(`texture_limit`, 4 x the median texture of the candidates, i.e. the image's noise)
     are not sky; the noise allowance stops at 4 x `texture_limit`, since a photo that is
     all texture has no sky. The smoothing is a normalised convolution over usable pixels
     only, so the horizon, the sun's mask or a NaN do not create texture of their own;
   * *darkness*: a pixel more than `darkness_factor` (default 4) times darker than the
     median of the remaining candidates at the same view zenith (1 deg bands) is a
     silhouette, not sky (a clear sky varies much less than that in azimuth at one
     elevation outside the sun's mask);
   * *connection*: of the connected regions left, keep those that reach the highest part
     of the sky in view (within a few degrees of the smallest zenith the camera sees; for an
     equirect panorama, the top rows), or the largest region if none does: a smooth wall or
     a patch of sea enclosed by textured edges is dropped;
   * *margin*: the non-sky mask is grown by `edge_margin_px` pixels (default 2) so that the
     samples stay away from edges, whose pixels mix sky and object.

4. **Samples.** The sky pixels are block-averaged (solid-angle weighted) into patches of
   `patch_px` x `patch_px` pixels (default: about 1 degree), which reduces noise and
   compression artefacts; then `n_samples` patches are drawn spread over the sky: the sky is
   cut into cells of equal solid angle (bands of zenith, each cut in azimuth relative to the
   sun), the cell size is chosen so that about `n_samples` cells hold sky, and one patch is
   drawn at random (`rng_seed`) from each. A sample's weight is the solid angle (sr) of the
   sky in its cell, so a fit weighs the sky by solid angle whatever the pixel density.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from atmos_warp.cameras import direction_of_zenith_azimuth_deg, zenith_azimuth_deg_of_directions
from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.image_reading import INTEGER_FORMATS

from .samples import RGB_CHANNELS, SkySamples, wrap_azimuth_deg
from atmos_warp.sun_position import sun_zenith_azimuth_deg

#: The wavelengths (nm) at which a fit models the sky of an RGB photo (`photo_model_parameters`).
#: A model's sRGB colour comes from its few wavelengths through the lambda^-3 reconstruction of
#: atmos_warp/spectrum.py. Measured against the colour of 47 wavelengths (Bruneton's spectral
#: Earth, 360-820 nm, `small` tables; 385 ground directions x suns at 30, 60, 80, 86.7 and 89 deg
#: zenith): Bruneton's 680, 550, 440 nm give an R 15 % too high in the median and, after the best
#: white balance, still 8.1 / 1.3 / 1.1 % RMS off in R / G / B across the sky, an error that
#: changes with the sun and the view, so that neither the white balance nor the atmosphere can
#: absorb it honestly (the bundled photo's fitted R gain was 0.63). Adding 610 and 500 nm (the
#: orange the ozone's Chappuis band absorbs at sunset, the blue-green): 1.9 / 0.3 / 0.8 % for
#: 5/3 of the cost; 11 wavelengths, 400-700 nm: 1.3 / 0.4 / 0.2 % for 11/3
#: (tests/test_photo.py checks the ordering on `tiny` tables).
PHOTO_MODEL_WAVELENGTHS_NM = (680.0, 610.0, 550.0, 500.0, 440.0)
#: The mask rules, in the order in which they claim a pixel (see the module text).
REASONS = ("nonfinite", "outside_camera", "user_mask", "below_horizon", "sun_disc", "clipped", "non_sky")
#: The sun's apparent angular radius, degrees.
SUN_ANGULAR_RADIUS_DEG = 0.2667
#: The planet radius used for the geometric horizon at altitude (Bruneton's Earth).
EARTH_RADIUS_M = 6_360_000.0
#: Luminance of linear sRGB (Rec. 709 weights).
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])
#: The sun's blob may not reach further than this from its centroid (degrees).
MAX_SUN_BLOB_RADIUS_DEG = 8.0
#: The colours used by `save_mask_png` for each mask rule.
REASON_TINTS = {
    "nonfinite": (0.0, 1.0, 1.0),
    "outside_camera": (0.0, 0.0, 0.0),
    "user_mask": (1.0, 0.5, 0.0),
    "below_horizon": (0.15, 0.2, 0.6),
    "sun_disc": (1.0, 1.0, 0.0),
    "clipped": (1.0, 0.0, 1.0),
    "non_sky": (0.9, 0.05, 0.05),
}


@dataclass
class PhotoSamples:
    """What `photo_to_samples` found in a photograph.

    `samples`: the sky samples (channels R, G, B). `sky_mask` (H, W): the pixels used as sky.
    `reasons`: how many pixels each rule masked (every key of REASONS, each pixel counted
    once). `masked_by` (H, W) uint8: 0 for sky, else 1 + the index in REASONS of the rule
    that masked the pixel. `sun_pixel`: the sun's continuous (col, row) if it falls on the
    image, else None. `sun_zenith_deg`, `sun_azimuth_deg`: the sun in the camera's world
    frame (compass azimuth if the camera's yaw is the true heading). `sample_pixels` (n, 2)
    int: the (col, row) at the centre of each sample's patch, for residual images.
    `sun_source`: 'sun_pixel', 'zenith_azimuth', 'time_place' or 'found'.
    `sun_found_apart_deg`: when the sun was placed by angles or by time and place (EXIF's
    included) and the image also shows one, the angle between the two (a wrong heading, yaw
    or clock shows here); else None.
    """

    samples: SkySamples
    sky_mask: np.ndarray
    reasons: dict[str, int]
    sun_pixel: tuple[float, float] | None
    sun_zenith_deg: float
    sun_azimuth_deg: float
    sample_pixels: np.ndarray
    masked_by: np.ndarray = field(default=None, repr=False)
    sun_source: str = ""
    sun_found_apart_deg: float | None = None


# ----------------------------------------------------------------------------------------------
# Geometry helpers


def angle_from_direction_deg(directions: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """The angle in degrees between each of `directions` (..., 3) and one unit `direction`."""
    cosine = np.clip(np.asarray(directions, dtype=np.float64) @ np.asarray(direction, dtype=np.float64), -1.0, 1.0)
    return np.degrees(np.arccos(cosine))


def horizon_zenith_deg(altitude_m: float, bottom_radius_m: float = EARTH_RADIUS_M) -> float:
    """The zenith angle of the geometric horizon seen from `altitude_m` above a sphere (90 at the ground)."""
    if altitude_m <= 0:
        return 90.0
    return 90.0 + math.degrees(math.acos(bottom_radius_m / (bottom_radius_m + altitude_m)))


def luminance_of(rgb: np.ndarray) -> np.ndarray:
    """Linear-sRGB luminance (H, W) of an (H, W, 3) image, in float64; NaN stays NaN."""
    with np.errstate(invalid="ignore", over="ignore"):
        return np.asarray(rgb, dtype=np.float64) @ LUMINANCE_WEIGHTS


def _filter_modes(camera) -> tuple[str, str]:
    """Edge handling of image filters: columns wrap around in an equirect panorama."""
    return ("nearest", "wrap") if camera.model == "equirect" else ("nearest", "nearest")


def connected_regions(mask: np.ndarray, wrap_columns: bool) -> tuple[np.ndarray, int]:
    """8-connected regions of a boolean image (labels 1..n, 0 outside), joined across the column seam if it wraps.

    An equirect panorama's first and last columns are neighbours; a region crossing that seam
    is one region, not two.
    """
    labels, count = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    if not wrap_columns or count < 2:
        return labels, count
    parent = np.arange(count + 1)

    def root(label: int) -> int:
        """The representative of a label's set (union-find with path halving)."""
        while parent[label] != label:
            parent[label] = parent[parent[label]]
            label = parent[label]
        return label

    first, last = labels[:, 0], labels[:, -1]
    for shift in (-1, 0, 1):  # 8-connectivity: diagonal neighbours across the seam too
        other = np.roll(last, shift)
        if shift == -1:
            other[-1] = 0
        elif shift == 1:
            other[0] = 0
        for a, b in set(zip(first[(first > 0) & (other > 0)].tolist(), other[(first > 0) & (other > 0)].tolist())):
            root_a, root_b = root(a), root(b)
            if root_a != root_b:
                parent[max(root_a, root_b)] = min(root_a, root_b)
    roots = np.array([root(label) for label in range(count + 1)])
    distinct, renumbered = np.unique(roots, return_inverse=True)
    return renumbered[labels], len(distinct) - 1


def _check_image_matches_camera(rgb: np.ndarray, camera, what: str = "the photo") -> None:
    """OptionError unless the image is (H, W, 3) with the camera's width and height."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise OptionError(f"{what} must be an RGB image (H, W, 3); got shape {rgb.shape}")
    height, width = rgb.shape[:2]
    if (width, height) != (camera.width, camera.height):
        raise OptionError(
            f"{what} is {width}x{height} pixels but the camera is {camera.width}x{camera.height}: "
            f"give the camera the photo's size"
        )


# ----------------------------------------------------------------------------------------------
# The sun


def find_sun_in_image(
    rgb,
    camera,
    *,
    min_contrast: float = 20.0,
    min_contrast_clipped: float = 3.0,
    max_radius_deg: float = MAX_SUN_BLOB_RADIUS_DEG,
    clipped: np.ndarray | None = None,
) -> tuple[float, float] | None:
    """The sun's continuous (col, row): the intensity-weighted centroid of the brightest compact blob, or None.

    The blob is the connected set of pixels brighter than a fraction of the peak luminance
    (0.5, then 0.8, then 0.95 of it, until the blob is compact: within `max_radius_deg` of its
    centroid, which the saturated sky around an overexposed sun may not be at 0.5). The
    centroid is taken over the pixels' directions (so it is right across an equirect seam or
    in a fisheye) and mapped back to a pixel. None if nothing stands out: a peak less than
    `min_contrast` times the median luminance of the sky (the pixels above the horizon), or,
    when the peak is a clipped plateau (at least 4 pixels at exactly the peak: an 8-bit sun
    cannot be brighter than white; or at least 4 of the `clipped` pixels (H, W), when given,
    above half the peak: a JPEG's or a RAW file's clipped sun is not one value, as the DCT or
    the demosaic mixes its edge), less than `min_contrast_clipped` times it; or if no blob
    among the brightest is compact (a saturated wall, cloud or glow).
    """
    rgb = np.asarray(rgb)
    _check_image_matches_camera(rgb, camera, "the image")
    luminance = luminance_of(rgb)
    directions, valid = camera.pixel_directions()
    usable = valid & np.isfinite(luminance)
    if not usable.any():
        return None
    zenith, _ = zenith_azimuth_deg_of_directions(directions)
    sky_like = usable & (zenith < 90.0)
    reference_pixels = luminance[sky_like] if sky_like.sum() >= 0.01 * usable.sum() else luminance[usable]
    reference = float(np.median(reference_pixels))
    peak = float(luminance[usable].max())
    clipped_peak = np.count_nonzero(usable & (luminance == peak)) >= 4
    if clipped is not None:
        clipped_peak |= np.count_nonzero(usable & np.asarray(clipped, bool) & (luminance >= 0.5 * peak)) >= 4
    if not peak > 0 or peak < (min_contrast_clipped if clipped_peak else min_contrast) * reference:
        return None
    for fraction in (0.5, 0.8, 0.95):
        core = usable & (luminance >= fraction * peak)
        labels, count = connected_regions(core, camera.model == "equirect")
        best = None
        for label in range(1, count + 1):
            pixels = labels == label
            if luminance[pixels].max() < 0.98 * peak:
                continue  # not among the brightest blobs
            weights = luminance[pixels]
            centroid = (directions[pixels] * weights[:, None]).sum(axis=0)
            length = np.linalg.norm(centroid)
            if length == 0:
                continue
            centroid /= length
            if angle_from_direction_deg(directions[pixels], centroid).max() > max_radius_deg:
                continue  # not compact: a saturated wall, cloud or sky
            flux = float(weights.sum())
            if best is None or flux > best[0]:
                best = (flux, centroid)
        if best is not None:
            col, row, visible = camera.direction_to_pixel(best[1])
            if bool(visible):
                return float(col), float(row)
    return None


@dataclass
class _SunPlacement:
    """Where the sun is: zenith and world azimuth (deg), its pixel if on the image, and how we know."""

    zenith_deg: float
    azimuth_deg: float
    pixel: tuple[float, float] | None
    source: str


def _finite_number(name: str, value, low: float = -math.inf, high: float = math.inf) -> float:
    """A finite float within [low, high], or OptionError naming the option."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise OptionError(f"{name} {value!r} is not a number") from None
    if not math.isfinite(number) or not low <= number <= high:
        limits = f" (valid {low:g}..{high:g})" if math.isfinite(low) or math.isfinite(high) else ""
        raise OptionError(f"{name} {value!r} is not a finite number in range{limits}")
    return number


def _sun_on_the_image(camera, zenith_deg: float, azimuth_deg: float) -> tuple[float, float] | None:
    """The continuous pixel where a sun direction falls, or None if the camera does not see it."""
    col, row, visible = camera.direction_to_pixel(direction_of_zenith_azimuth_deg(zenith_deg, azimuth_deg))
    if not bool(visible) or not (np.isfinite(col) and np.isfinite(row)):
        return None
    return float(col), float(row)


def _place_the_sun(
    rgb, camera, *, sun_pixel, sun_zenith_deg, sun_azimuth_deg, time, lat, lon, heading_deg,
    altitude_m, horizon_deg, clipped=None,
) -> _SunPlacement:
    """The sun from exactly one option (or found in the image), refusing a 'visible' sun below the horizon."""
    given = {
        "sun_pixel": sun_pixel is not None,
        "sun_zenith_deg/sun_azimuth_deg": sun_zenith_deg is not None or sun_azimuth_deg is not None,
        "time/lat/lon": time is not None or lat is not None or lon is not None,
    }
    chosen = [name for name, present in given.items() if present]
    if len(chosen) > 1:
        raise OptionError(f"give the sun in one way only, not {' and '.join(chosen)}")
    if heading_deg is not None and not (given["sun_zenith_deg/sun_azimuth_deg"] or given["time/lat/lon"]):
        raise OptionError("heading_deg only applies with sun_azimuth_deg or time/lat/lon (compass azimuths)")
    yaw = float(getattr(camera, "yaw_deg", 0.0))
    heading = None if heading_deg is None else _finite_number("heading_deg", heading_deg)

    def to_camera_world(compass_azimuth: float) -> float:
        """A compass azimuth in the camera's world frame: the camera's yaw stands for `heading_deg`."""
        return (compass_azimuth if heading is None else compass_azimuth - heading + yaw) % 360.0

    if given["sun_zenith_deg/sun_azimuth_deg"]:
        if sun_zenith_deg is None or sun_azimuth_deg is None:
            raise OptionError("give both sun_zenith_deg and sun_azimuth_deg (degrees), or neither")
        zenith = _finite_number("sun_zenith_deg", sun_zenith_deg, 0.0, 180.0)
        azimuth = to_camera_world(_finite_number("sun_azimuth_deg", sun_azimuth_deg))
        return _SunPlacement(zenith, azimuth, _sun_on_the_image(camera, zenith, azimuth), "zenith_azimuth")
    if given["time/lat/lon"]:
        missing = [name for name, value in (("time", time), ("lat", lat), ("lon", lon)) if value is None]
        if missing:
            raise OptionError(f"the sun from a time and place needs time, lat and lon; missing {', '.join(missing)}")
        zenith, compass = sun_zenith_azimuth_deg(time, lat, lon, altitude_m=max(float(altitude_m), 0.0))
        azimuth = to_camera_world(compass)
        return _SunPlacement(zenith, azimuth, _sun_on_the_image(camera, zenith, azimuth), "time_place")

    if sun_pixel is not None:
        try:
            col, row = (float(value) for value in sun_pixel)
        except (TypeError, ValueError):
            raise OptionError(f"sun_pixel {sun_pixel!r} is not a (column, row) pair of numbers") from None
        direction, valid = camera.pixel_to_direction(col, row)
        if not (math.isfinite(col) and math.isfinite(row)) or not bool(valid):
            raise OptionError(
                f"sun_pixel ({col:g}, {row:g}) is not on the {camera.width}x{camera.height} image "
                f"(or outside the camera's field of view)"
            )
        source, what = "sun_pixel", f"the given sun_pixel ({col:g}, {row:g})"
    else:
        found = find_sun_in_image(rgb, camera, clipped=clipped)
        if found is None:
            raise OptionError(
                "no sun option given and no sun found in the image: give sun_pixel, "
                "sun_zenith_deg and sun_azimuth_deg, or time, lat and lon"
            )
        col, row = found
        direction, _ = camera.pixel_to_direction(col, row)
        source, what = "found", f"the sun found in the image at ({col:.1f}, {row:.1f})"
    zenith, azimuth = zenith_azimuth_deg_of_directions(direction)
    zenith, azimuth = float(zenith), float(azimuth)
    if zenith > horizon_deg + SUN_ANGULAR_RADIUS_DEG:
        raise OptionError(
            f"{what} is below the horizon (view zenith {zenith:.2f} deg > {horizon_deg:.2f}), so it cannot be "
            f"the visible sun (a reflection?): give sun_pixel, sun_zenith_deg/sun_azimuth_deg or time/lat/lon"
        )
    return _SunPlacement(zenith, azimuth, (col, row), source)


def _apart_from_the_sun_found(rgb, camera, sun: _SunPlacement, clipped) -> float | None:
    """The angle (deg) between a sun placed by angles or time and place and the sun found in the image, if one is."""
    if sun.source not in ("zenith_azimuth", "time_place"):
        return None
    found = find_sun_in_image(rgb, camera, clipped=clipped)
    if found is None:
        return None
    direction, _ = camera.pixel_to_direction(*found)
    return float(angle_from_direction_deg(direction, direction_of_zenith_azimuth_deg(sun.zenith_deg, sun.azimuth_deg)))


# ----------------------------------------------------------------------------------------------
# What EXIF fills in


@dataclass
class PhotoOptions:
    """A photo's time, place, heading and field of view after EXIF filled those not given; `from_exif` says which.

    Each entry of `from_exif` reads 'time 2013-09-24T13:10:00-04:00 (DateTimeOriginal +
    OffsetTimeOriginal)', so that a command can print where every value came from.
    """

    time: str | None
    lat: float | None
    lon: float | None
    heading_deg: float | None
    fov_deg: float | None
    from_exif: list[str] = field(default_factory=list)


def options_from_exif(
    exif, photo_name: str, *, camera_model: str, width: int, height: int, orientation: int = 1,
    time=None, lat=None, lon=None, heading_deg=None, fov_deg=None, sun_given: bool = False,
) -> PhotoOptions:
    """Fill the options the user left out (None) from a photo's EXIF (`atmos_warp.exif.PhotoExif`).

    * The field of view, for a lens camera, from the focal length (`atmos_warp.exif.field_of_view_deg`).
    * The sun's time and place, only when the sun is not given otherwise (`sun_given`: a sun
      pixel or angles) and only as a whole: time, latitude and longitude must all be known,
      from the options or EXIF, or EXIF fills none of them (a GPS position without a capture
      time is no sun). The compass heading (GPSImgDirection, true north) comes with them,
      for a lens camera: a panorama's heading is the yaw of its first column, which EXIF
      does not record.
    * A capture time without a time zone (no OffsetTimeOriginal, no GPS time) is refused
      when it would place the sun: an hour off is up to 15 degrees of sun, and no zone is
      assumed. InputFileError naming the photo, which asks for the time with its offset.
    """
    from atmos_warp.exif import field_of_view_deg

    filled = PhotoOptions(time=time, lat=lat, lon=lon, heading_deg=heading_deg, fov_deg=fov_deg)
    notes = filled.from_exif
    if fov_deg is None:
        found = field_of_view_deg(exif, camera_model, width, height, orientation)
        if found is not None:
            filled.fov_deg = found[0]
            notes.append(f"fov {found[0]:.2f} deg ({found[1]})")
    if sun_given:
        return filled
    place_lat = lat if lat is not None else exif.lat_deg
    place_lon = lon if lon is not None else exif.lon_deg
    if place_lat is None or place_lon is None:
        return filled
    moment = None
    if time is None:
        moment = exif.capture_time()
        if moment is None and exif.time_zone_unknown:
            raise InputFileError(
                f"photo {photo_name}: its EXIF capture time {exif.local_time} has no time zone (no OffsetTimeOriginal, "
                f"no GPS time stamp), so the sun placed from it could be off by 15 degrees an hour: give the time "
                f"with its UTC offset (--time {exif.local_time}+HH:MM), or the sun otherwise (--sun-pixel, --no-exif)"
            )
        if moment is None:
            return filled  # EXIF's GPS position alone does not place the sun
        filled.time = moment[0]
        notes.append(f"time {moment[0]} ({moment[1]})")
    if lat is None:
        filled.lat = place_lat
        notes.append(f"lat {place_lat:.6f} (GPSLatitude)")
    if lon is None:
        filled.lon = place_lon
        notes.append(f"lon {place_lon:.6f} (GPSLongitude)")
    if heading_deg is None and exif.heading_deg is not None and camera_model != "equirect":
        filled.heading_deg = exif.heading_deg
        notes.append(f"heading {exif.heading_deg:.1f} deg (GPSImgDirection, true north)")
    return filled


# ----------------------------------------------------------------------------------------------
# Masks


def clipped_pixels(
    rgb: np.ndarray, source_format: str, clip_value: float | None = None, *,
    integer_coded: bool | None = None, saturated: np.ndarray | None = None,
) -> np.ndarray:
    """Pixels with a channel at the sensor's ceiling, or at or below zero: their values are not radiances.

    `saturated` (H, W), when the file knows it (a camera RAW file: a sensor sample at its white
    level), is clipped as it stands. The ceiling is `clip_value` if given. For an
    integer-coded photo (8 or 16 bits: PNG, JPEG, TIFF; `integer_coded`, by default true for
    png and jpeg) it is the image's maximum, and a channel within 2 % of it (about two codes
    at the top of the 8-bit sRGB curve) counts as clipped. For a float file (EXR, HDR, float
    TIFF), a channel is clamped only if its maximum forms a plateau: at least 16 pixels
    exactly at the maximum and more than in the 1 % below it (a smooth bright sky or an
    unclipped sun has a peak, not a plateau); those pixels within 0.1 % of the maximum are
    clipped.
    """
    rgb = np.asarray(rgb, dtype=np.float64)
    if integer_coded is None:
        integer_coded = source_format in INTEGER_FORMATS
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(rgb)
        clipped = np.any(finite & (rgb <= 0.0), axis=-1)
        if saturated is not None:
            clipped |= np.asarray(saturated, dtype=bool)
        if clip_value is not None:
            level = _finite_number("clip_value", clip_value, 0.0)
            return clipped | np.any(finite & (rgb >= 0.999 * level), axis=-1)
        if not finite.any():
            return clipped
        if integer_coded:
            level = float(rgb[finite].max())
            if level > 0:
                clipped |= np.any(finite & (rgb >= 0.98 * level), axis=-1)
            return clipped
        for channel in range(3):
            values = rgb[..., channel][finite[..., channel]]
            if values.size == 0:
                continue
            top = float(values.max())
            if top <= 0:
                continue
            at_top = int(np.count_nonzero(values == top))
            just_below = int(np.count_nonzero((values < top) & (values >= 0.99 * top)))
            if at_top >= 16 and at_top > just_below:
                clipped |= finite[..., channel] & (rgb[..., channel] >= 0.999 * top)
    return clipped


def _user_mask_keep(user_mask, height: int, width: int) -> np.ndarray:
    """The user's mask as a boolean 'keep' image: True (white) = may be sky, False (black) = excluded.

    Accepts a path to an image file (white = sky), a boolean array, or a numeric array
    (uint8: > 127 keeps; floats: > 0.5 keeps; RGB is averaged). Any size other than the
    photo's is an OptionError naming both sizes.
    """
    source = "user mask"
    if isinstance(user_mask, (str, os.PathLike)):
        from atmos_warp.image_reading import read_image

        source = f"user mask {user_mask}"
        mask = read_image(user_mask).rgb.mean(axis=-1) > 0.5
    else:
        array = np.asarray(user_mask)
        if array.ndim == 3:
            array = array.mean(axis=-1) if array.dtype != bool else array.all(axis=-1)
        if array.dtype == bool:
            mask = array
        elif array.dtype == np.uint8:
            mask = array > 127
        elif np.issubdtype(array.dtype, np.number):
            mask = np.nan_to_num(array.astype(np.float64), nan=0.0) > 0.5
        else:
            raise OptionError(f"user mask of type {array.dtype} is not an image (bool, uint8 or float array, or a file)")
    if mask.ndim != 2 or mask.shape != (height, width):
        size = f"{mask.shape[1]}x{mask.shape[0]}" if mask.ndim == 2 else f"shape {mask.shape}"
        raise OptionError(f"{source} is {size} pixels but the photo is {width}x{height}: they must match")
    return mask


def _normalised_blur(values: np.ndarray, weights: np.ndarray, sigma: float, modes) -> np.ndarray:
    """Gaussian blur of `values` over the pixels with weight (normalised convolution): masked pixels do not leak in."""
    blurred_weights = ndimage.gaussian_filter(weights, sigma, mode=modes)
    blurred = ndimage.gaussian_filter(values * weights, sigma, mode=modes)
    return np.divide(blurred, blurred_weights, out=np.zeros_like(blurred), where=blurred_weights > 1e-6)


def log_luminance_texture(log_luminance: np.ndarray, usable: np.ndarray, sigma_px: float, modes) -> np.ndarray:
    """The local RMS (scale `sigma_px`) of log luminance minus its smoothed self, over usable pixels.

    Zero for a smooth gradient, large at any edge or texture: the measure of 'not a clear sky'.
    """
    weights = usable.astype(np.float64)
    values = np.where(usable, log_luminance, 0.0)
    residual = values - _normalised_blur(values, weights, sigma_px, modes)
    return np.sqrt(np.maximum(_normalised_blur(residual * residual, weights, sigma_px, modes), 0.0))


def non_sky_pixels(
    log_luminance: np.ndarray,
    candidates: np.ndarray,
    texture_usable: np.ndarray,
    zenith_deg: np.ndarray,
    valid: np.ndarray,
    camera,
    *,
    texture_sigma_px: float = 1.5,
    texture_limit: float = 0.03,
    darkness_factor: float = 4.0,
    edge_margin_px: int = 2,
) -> np.ndarray:
    """The candidate pixels that are not clear sky: textured, dark for their elevation, cut off from the zenith.

    See the module text for the reasoning. `candidates` are the pixels that survived the other
    rules; `texture_usable` those whose values may enter the texture measure. Returns a mask
    (H, W) within `candidates`.
    """
    modes = _filter_modes(camera)
    texture = log_luminance_texture(log_luminance, texture_usable, texture_sigma_px, modes)
    limit = texture_limit
    if candidates.any():
        limit = min(max(texture_limit, 4.0 * float(np.median(texture[candidates]))), 4.0 * texture_limit)
    sky = candidates & (texture <= limit)

    # Darkness against the median of the sky left at the same view zenith (1 degree bands).
    band = np.floor(zenith_deg).astype(np.int64).clip(0, 180)
    in_sky = band[sky]
    if in_sky.size:
        values = log_luminance[sky]
        order = np.lexsort((values, in_sky))
        sorted_bands, sorted_values = in_sky[order], values[order]
        starts = np.searchsorted(sorted_bands, np.arange(182))
        counts = np.diff(starts)
        medians = np.full(181, -np.inf)
        for index in np.flatnonzero(counts >= 8):
            medians[index] = np.median(sorted_values[starts[index]:starts[index + 1]])
        sky &= ~(log_luminance < medians[band] - math.log(darkness_factor))

    # Connection to the highest sky in view.
    labels, count = connected_regions(sky, camera.model == "equirect")
    if count:
        highest = float(zenith_deg[valid].min()) if valid.any() else 0.0
        pixel_scale_deg = float(np.degrees(np.sqrt(np.median(camera.solid_angle_per_pixel()[valid]))))
        top_band = sky & (zenith_deg <= highest + max(2.0, 3.0 * pixel_scale_deg))
        kept_labels = np.unique(labels[top_band])
        kept_labels = kept_labels[kept_labels > 0]
        if kept_labels.size == 0:
            kept_labels = np.array([np.bincount(labels[sky]).argmax()])
        sky &= np.isin(labels, kept_labels)

    not_sky = candidates & ~sky
    if edge_margin_px > 0 and not_sky.any():
        grown = ndimage.maximum_filter(not_sky, size=2 * int(edge_margin_px) + 1, mode=modes)
        not_sky = candidates & grown
    return not_sky


# ----------------------------------------------------------------------------------------------
# Patches and sampling


@dataclass
class _Patches:
    """Block averages of the sky: direction, solid angle (sr), mean RGB and centre pixel of each."""

    zenith_deg: np.ndarray
    azimuth_deg: np.ndarray
    solid_angle: np.ndarray
    rgb: np.ndarray
    pixel: np.ndarray


def sky_patches(rgb, sky: np.ndarray, directions: np.ndarray, solid_angle: np.ndarray, patch_px: int) -> _Patches:
    """Average the sky pixels of each `patch_px` square block (solid-angle weighted).

    A block becomes a patch if at least half of its pixels are sky (or, if no block has that
    many, if it has any): its value is the mean of its sky pixels only.
    """
    height, width = sky.shape
    rows, cols = np.nonzero(sky)
    blocks_across = -(-width // patch_px)
    block = (rows // patch_px) * blocks_across + cols // patch_px
    blocks, inverse, counts = np.unique(block, return_inverse=True, return_counts=True)
    weight = solid_angle[rows, cols].astype(np.float64)

    def total(values: np.ndarray) -> np.ndarray:
        """The sum over each block of `values` (one per sky pixel)."""
        return np.bincount(inverse, weights=values, minlength=len(blocks))

    area = total(weight)
    colours = np.stack([total(weight * rgb[rows, cols, c]) for c in range(3)], axis=1) / area[:, None]
    mean_direction = np.stack([total(weight * directions[rows, cols, k]) for k in range(3)], axis=1)
    mean_direction /= np.linalg.norm(mean_direction, axis=1, keepdims=True)
    # Each patch's pixel: the sky pixel of the block nearest to its (solid-angle weighted) centre.
    centre_col, centre_row = total(weight * (cols + 0.5)) / area, total(weight * (rows + 0.5)) / area
    distance = (cols + 0.5 - centre_col[inverse]) ** 2 + (rows + 0.5 - centre_row[inverse]) ** 2
    nearest = np.lexsort((distance, inverse))
    first_of_block = nearest[np.searchsorted(inverse[nearest], np.arange(len(blocks)))]
    pixel = np.stack([cols[first_of_block], rows[first_of_block]], axis=1).astype(np.int64)
    full = counts >= max(1, (patch_px * patch_px + 1) // 2)
    if not full.any():
        full = counts > 0
    zenith, azimuth = zenith_azimuth_deg_of_directions(mean_direction)
    keep = full & (area > 0) & np.all(np.isfinite(colours) & (colours > 0), axis=1)
    return _Patches(zenith[keep], azimuth[keep], area[keep], colours[keep], pixel[keep])


def _equal_area_cells(zenith_deg: np.ndarray, azimuth_deg: np.ndarray, size_deg: float) -> np.ndarray:
    """A cell number for each direction: zenith bands `size_deg` wide, each cut into ~equal-area azimuth cells."""
    band = np.floor(zenith_deg / size_deg).astype(np.int64)
    centre = np.radians(np.minimum((band + 0.5) * size_deg, 180.0))
    cells_in_band = np.maximum(1, np.round(360.0 * np.sin(centre) / size_deg)).astype(np.int64)
    cell = np.floor((azimuth_deg + 180.0) % 360.0 / 360.0 * cells_in_band).astype(np.int64)
    return band * 1_000_000 + np.minimum(cell, cells_in_band - 1)


def stratified_patch_choice(
    zenith_deg: np.ndarray, azimuth_from_sun_deg: np.ndarray, solid_angle: np.ndarray, count: int, rng
) -> tuple[np.ndarray, np.ndarray]:
    """Pick about `count` patches spread evenly over the sky; return their indices and weights (sr).

    Every patch is used when there are no more than `count`. Otherwise the largest cell size
    whose grid of equal-area cells has at least `count` cells with sky is found by bisection,
    `count` of those cells are kept at random, and each gives one random patch, weighted by
    the solid angle of all the sky in its cell. The weights are scaled to sum to the solid
    angle of all the patches, the sky's, so that the few cells left out are not a hole.
    """
    total = len(zenith_deg)
    if total <= count:
        return np.arange(total), solid_angle.copy()
    low, high = 1e-4, 180.0  # cell sizes (deg) with >= count and < count occupied cells
    if len(np.unique(_equal_area_cells(zenith_deg, azimuth_from_sun_deg, high))) >= count:
        low = high
    else:
        for _ in range(40):
            middle = math.sqrt(low * high)
            if len(np.unique(_equal_area_cells(zenith_deg, azimuth_from_sun_deg, middle))) >= count:
                low = middle
            else:
                high = middle
    cells = _equal_area_cells(zenith_deg, azimuth_from_sun_deg, low)
    distinct, inverse = np.unique(cells, return_inverse=True)
    chosen_cells = np.sort(rng.choice(len(distinct), size=min(count, len(distinct)), replace=False))
    cell_area = np.bincount(inverse, weights=solid_angle, minlength=len(distinct))
    order = np.argsort(inverse, kind="stable")
    starts = np.searchsorted(inverse[order], np.arange(len(distinct) + 1))
    picks = np.array([order[rng.integers(starts[c], starts[c + 1])] for c in chosen_cells], dtype=np.int64)
    weights = cell_area[chosen_cells]
    return picks, weights * (solid_angle.sum() / weights.sum())


# ----------------------------------------------------------------------------------------------
# The whole pipeline


def photo_model_parameters():
    """Bruneton's Earth at `PHOTO_MODEL_WAVELENGTHS_NM`: the start of a photo's fit when no parameters are given."""
    from atmos_warp.parameters import earth

    return earth(PHOTO_MODEL_WAVELENGTHS_NM)


def normalised_image_radius(pixels: np.ndarray, width: int, height: int) -> np.ndarray:
    """Distance of pixel centres (col, row) from the image centre over half the diagonal: 0..1 (the vignetting's radius)."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    radius = np.hypot(pixels[:, 0] + 0.5 - 0.5 * width, pixels[:, 1] + 0.5 - 0.5 * height) / (0.5 * math.hypot(width, height))
    return np.clip(radius, 0.0, 1.0)


def _reason_summary(reasons: dict[str, int]) -> str:
    """'nonfinite 3, below_horizon 1000, ...': the non-zero reason counts, for messages."""
    return ", ".join(f"{name} {count}" for name, count in reasons.items() if count) or "none"


def photo_to_samples(
    image,
    camera,
    *,
    sun_pixel=None,
    sun_zenith_deg=None,
    sun_azimuth_deg=None,
    time=None,
    lat=None,
    lon=None,
    heading_deg=None,
    user_mask=None,
    n_samples: int = 500,
    altitude_m: float = 0.0,
    group: int = 0,
    rng_seed: int = 0,
    sun_mask_deg: float = 3.0,
    clip_value: float | None = None,
    patch_px: int | None = None,
    texture_sigma_px: float = 1.5,
    texture_limit: float = 0.03,
    darkness_factor: float = 4.0,
    edge_margin_px: int = 2,
    bottom_radius_m: float = EARTH_RADIUS_M,
    photo_name: str = "the photo",
) -> PhotoSamples:
    """Find the sun, mask everything that is not clear sky, and draw `n_samples` RGB sky samples (module text).

    `image` is a `atmos_warp.image_reading.LoadedImage` (or an (H, W, 3) linear array, taken as HDR);
    `camera` a `atmos_warp.cameras.Camera` of the photo's size. The sun comes from exactly one of
    `sun_pixel` (continuous (col, row), pixel centres at +0.5), `sun_zenith_deg` +
    `sun_azimuth_deg` (compass, world frame), `time` (ISO 8601 with offset) + `lat` + `lon`,
    or is found in the image; `heading_deg` (with the compass options) is the true heading of
    the camera's forward when its yaw is not. `user_mask`: white/True = may be sky, black/False =
    excluded (an image file or an (H, W) array). At most `n_samples` samples are drawn (fewer
    only if the sky has fewer patches). Raises OptionError for conflicting or
    missing sun options or a 'visible' sun below the horizon, and InputFileError
    "no usable sky pixels in PHOTO (...)" when nothing is left.
    """
    rgb = np.asarray(getattr(image, "rgb", image))
    _check_image_matches_camera(rgb, camera, photo_name)
    height, width = rgb.shape[:2]
    count = int(_finite_number("n_samples", n_samples, 1))
    altitude = _finite_number("altitude_m", altitude_m)
    margin = _finite_number("sun_mask_deg", sun_mask_deg, 0.0, 180.0)
    horizon = horizon_zenith_deg(altitude, bottom_radius_m)
    clipped = clipped_pixels(
        rgb, getattr(image, "source_format", "exr"), clip_value,
        integer_coded=getattr(image, "integer_coded", None), saturated=getattr(image, "saturated", None),
    )
    sun = _place_the_sun(
        rgb, camera, sun_pixel=sun_pixel, sun_zenith_deg=sun_zenith_deg, sun_azimuth_deg=sun_azimuth_deg,
        time=time, lat=lat, lon=lon, heading_deg=heading_deg, altitude_m=altitude, horizon_deg=horizon,
        clipped=clipped,
    )

    directions, valid = camera.pixel_directions()
    zenith, azimuth = zenith_azimuth_deg_of_directions(directions)
    sun_direction = direction_of_zenith_azimuth_deg(sun.zenith_deg, sun.azimuth_deg)
    finite = np.all(np.isfinite(rgb), axis=-1)
    rules = {
        "nonfinite": ~finite,
        "outside_camera": ~valid,
        "user_mask": ~_user_mask_keep(user_mask, height, width) if user_mask is not None else np.zeros_like(valid),
        "below_horizon": zenith > horizon,
        "sun_disc": angle_from_direction_deg(directions, sun_direction) <= SUN_ANGULAR_RADIUS_DEG + margin,
        "clipped": clipped,
    }
    masked_by = np.zeros((height, width), dtype=np.uint8)
    for index, name in enumerate(REASONS[:-1]):
        masked_by[(masked_by == 0) & rules[name]] = index + 1
    candidates = masked_by == 0

    with np.errstate(divide="ignore", invalid="ignore"):
        log_luminance = np.log(np.where(finite, luminance_of(np.where(finite[..., None], rgb, 0.0)), 0.0))
    texture_usable = finite & valid & (zenith <= horizon) & ~rules["sun_disc"] & ~rules["clipped"]
    texture_usable &= np.isfinite(log_luminance)
    not_sky = non_sky_pixels(
        np.where(np.isfinite(log_luminance), log_luminance, 0.0), candidates, texture_usable, zenith, valid, camera,
        texture_sigma_px=texture_sigma_px, texture_limit=texture_limit, darkness_factor=darkness_factor,
        edge_margin_px=edge_margin_px,
    )
    masked_by[not_sky] = REASONS.index("non_sky") + 1
    sky = masked_by == 0
    reasons = {name: int(np.count_nonzero(masked_by == index + 1)) for index, name in enumerate(REASONS)}
    if not sky.any():
        raise InputFileError(
            f"no usable sky pixels in {photo_name} ({height * width} masked: {_reason_summary(reasons)})"
        )

    solid_angle = camera.solid_angle_per_pixel()
    if patch_px is None:
        pixel_scale_deg = float(np.degrees(np.sqrt(np.median(solid_angle[valid]))))
        patch_px = int(np.clip(round(1.0 / max(pixel_scale_deg, 1e-6)), 1, 16))
    patch_px = int(_finite_number("patch_px", patch_px, 1))
    patches = sky_patches(rgb, sky, directions, solid_angle, patch_px)
    if len(patches.zenith_deg) == 0:
        raise InputFileError(
            f"no usable sky pixels in {photo_name}: the {int(sky.sum())} sky pixels left give no patch "
            f"with a positive colour ({_reason_summary(reasons)})"
        )
    azimuth_from_sun = wrap_azimuth_deg(patches.azimuth_deg - sun.azimuth_deg)
    rng = np.random.default_rng(rng_seed)
    picks, weights = stratified_patch_choice(patches.zenith_deg, azimuth_from_sun, patches.solid_angle, count, rng)
    samples = SkySamples(
        view_zenith_deg=np.clip(patches.zenith_deg[picks], 0.0, 180.0),
        azimuth_deg=azimuth_from_sun[picks],
        sun_zenith_deg=np.full(len(picks), sun.zenith_deg),
        altitude_m=np.full(len(picks), altitude),
        weight=weights,
        values=patches.rgb[picks],
        channels=RGB_CHANNELS,
        group=np.full(len(picks), int(group)),
        image_radius=normalised_image_radius(patches.pixel[picks], width, height),
    )
    return PhotoSamples(
        samples=samples,
        sky_mask=sky,
        reasons=reasons,
        sun_pixel=sun.pixel,
        sun_zenith_deg=sun.zenith_deg,
        sun_azimuth_deg=sun.azimuth_deg,
        sample_pixels=patches.pixel[picks],
        masked_by=masked_by,
        sun_source=sun.source,
        sun_found_apart_deg=_apart_from_the_sun_found(rgb, camera, sun, clipped),
    )


# ----------------------------------------------------------------------------------------------
# A picture to check the masks by eye


def save_mask_png(path, photo_samples: PhotoSamples, rgb) -> None:
    """Write a PNG a person can check: the photo tone-mapped, masked pixels darkened and tinted, samples dotted.

    The exposure is set on the sky pixels (their 99th percentile of luminance at 0.9), so the
    sky is readable whatever the sun does. Tints: non_sky red, below_horizon dark blue,
    sun_disc yellow, clipped magenta, nonfinite cyan, user_mask orange, outside_camera black.
    Samples are green dots (3x3 pixels); the sun's pixel, if any, is a white cross.
    """
    from atmos_warp.image_io import auto_exposure, tonemap_to_srgb8, write_png

    rgb = np.asarray(getattr(rgb, "rgb", rgb))
    sky = photo_samples.sky_mask
    if rgb.shape[:2] != sky.shape:
        raise OptionError(f"save_mask_png: the image is {rgb.shape[1]}x{rgb.shape[0]} but the mask is {sky.shape[1]}x{sky.shape[0]}")
    sky_only = np.where(sky[..., None], rgb, np.nan).astype(np.float32)
    picture = tonemap_to_srgb8(rgb, auto_exposure(sky_only)).astype(np.float64) / 255.0
    masked_by = photo_samples.masked_by
    if masked_by is None:
        masked_by = np.where(sky, 0, REASONS.index("non_sky") + 1)
    for index, name in enumerate(REASONS):
        pixels = masked_by == index + 1
        picture[pixels] = 0.45 * picture[pixels] + 0.35 * np.array(REASON_TINTS[name])
    height, width = sky.shape
    for col, row in np.asarray(photo_samples.sample_pixels, dtype=np.int64).reshape(-1, 2):
        picture[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2] = (0.0, 1.0, 0.0)
    if photo_samples.sun_pixel is not None:
        col, row = (int(math.floor(v)) for v in photo_samples.sun_pixel)
        for offset in range(-6, 7):
            if 0 <= row < height and 0 <= col + offset < width:
                picture[row, col + offset] = 1.0
            if 0 <= row + offset < height and 0 <= col < width:
                picture[row + offset, col] = 1.0
    write_png(path, np.clip(picture, 0.0, 1.0))
