"""Image files out: HDR OpenEXR, sRGB PNG, tone mapping for previews.

Everything inside the project is *linear* RGB (sRGB/Rec.709 primaries, scene-referred, any
scale), float32, shape (H, W, 3), row 0 at the top (docs/conventions.md). This file writes
image files (`atmos_warp.image_reading` reads them, every format through OpenImageIO and
camera RAW through LibRaw):

* OpenEXR through the OpenEXR 3.x Python binding: a header dict and a dict of channel arrays
  to `OpenEXR.File(header, channels).write(path)`, FLOAT or HALF pixels (half clamped at
  65504, said in the header), with the standard `chromaticities`, `whiteLuminance` and
  `envmap` attributes where the caller states them.
* PNG through Pillow, 8-bit sRGB-encoded.

Metadata that we write into an EXR is stored as header *string* attributes whose names are
the caller's keys prefixed with `atmos_warp_` (a key that already has the prefix keeps it), so
that they never collide with the standard attributes and survive any EXR tool. Numbers are
written with `repr`, which round-trips a float exactly; `metadata_from_header` gives them back
as strings without the prefix.

Every write goes through `atomic_output`: an interrupted write never leaves a partial file.
"""

from __future__ import annotations

import os
from numbers import Integral, Real
from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image

from atmos_warp.atomic_io import atomic_output
from atmos_warp.errors import OptionError
from atmos_warp.spectrum import LINEAR_SRGB_LUMINANCE_WEIGHTS, srgb_encode

#: The prefix of the EXR header attributes that carry our metadata.
METADATA_PREFIX = "atmos_warp_"

#: The EXR attribute that records the exposure of the PNG preview written beside an EXR.
PREVIEW_EXPOSURE_KEY = METADATA_PREFIX + "preview_exposure"

#: EXR pixel types we write: 32-bit float, or 16-bit half (Blender's "Half", Nuke's default).
PIXEL_TYPES = ("float", "half")

#: The largest finite half float; a half EXR holds no value above it (write_exr clamps there).
HALF_MAX = float(np.finfo(np.float16).max)

#: The standard EXR `chromaticities` of linear sRGB / Rec.709: red, green, blue and white (D65)
#: as CIE 1931 (x, y), IEC 61966-2-1.
REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)


# --------------------------------------------------------------------- writing EXR
def _as_rgb_image(rgb, what: str) -> np.ndarray:
    """`rgb` as an (H, W, 3) array, or a ValueError naming `what` and the shape found."""
    array = np.asarray(rgb)
    if array.ndim != 3 or array.shape[2] != 3 or array.shape[0] == 0 or array.shape[1] == 0:
        raise ValueError(f"{what}: expected an RGB image of shape (H, W, 3), got shape {array.shape}")
    return array


def _metadata_attributes(metadata: dict | None) -> dict[str, str]:
    """Our metadata as EXR string attributes: prefixed names, values written with repr/str.

    Floats go through `repr`, the shortest text that reads back as the same float; ints and
    strings through `str`. Other value types are refused rather than guessed at.
    """
    attributes = {}
    for key, value in (metadata or {}).items():
        if not isinstance(key, str) or not key or "\0" in key:
            raise ValueError(f"EXR metadata key {key!r} is not valid: expected a non-empty string")
        name = key if key.startswith(METADATA_PREFIX) else METADATA_PREFIX + key
        if isinstance(value, str):
            text = value
        elif isinstance(value, (bool, np.bool_)):
            text = str(bool(value))
        elif isinstance(value, Integral):
            text = str(int(value))
        elif isinstance(value, Real):
            text = repr(float(value))
        else:
            raise ValueError(f"EXR metadata {key!r} has a value of type {type(value).__name__}: expected str, int or float")
        attributes[name] = text
    return attributes


def metadata_from_header(header: dict) -> dict[str, str]:
    """The metadata written by `write_exr`, from an EXR header: prefix removed, values as text."""
    return {
        name[len(METADATA_PREFIX) :]: value
        for name, value in header.items()
        if isinstance(name, str) and name.startswith(METADATA_PREFIX) and isinstance(value, str)
    }


def write_exr(
    path: str | os.PathLike,
    rgb,
    metadata: dict[str, str | float | int] | None = None,
    *,
    pixel_type: str = "float",
    white_luminance_cd_m2: float | None = None,
    latlong_envmap: bool = False,
) -> Path:
    """Write linear RGB as an OpenEXR file, FLOAT or HALF, lossless ZIP compression, atomically.

    Channels R, G, B, full resolution, scanline image. NaN and infinity are refused (they are
    a bug upstream, and most viewers show them as garbage); so are values that overflow
    float32. `metadata` becomes `atmos_warp_<key>` string attributes (see the module notes).

    `pixel_type` "half" stores 16-bit floats, whose largest finite value is HALF_MAX = 65504:
    a larger value (the sun's disc, ~1e6 W m^-2 sr^-1) would become an infinity, which
    Blender's Cycles, for one, silently drops. Such values are clamped to HALF_MAX and the
    header says so: `atmos_warp_half_float_clamp` (the clamp) and
    `atmos_warp_half_float_clamped_pixels` (how many pixels were clamped, 0 when none).

    `white_luminance_cd_m2` given, the file is tagged with the standard attributes of an
    absolute linear sRGB image: `chromaticities` (Rec.709 primaries, D65 white) and
    `whiteLuminance`, the luminance in cd m^-2 of RGB (1, 1, 1). `latlong_envmap` adds the
    standard `envmap` attribute ENVMAP_LATLONG (a lat-long panorama). Returns the path written.
    """
    path = Path(path).expanduser()
    image = _as_rgb_image(rgb, f"EXR {path}")
    if pixel_type not in PIXEL_TYPES:
        raise OptionError(f"EXR pixel type {pixel_type!r} is not known: valid types are {', '.join(PIXEL_TYPES)}")
    with np.errstate(over="ignore", invalid="ignore"):
        pixels = image.astype(np.float32)
    nonfinite = ~np.isfinite(pixels)
    if nonfinite.any():
        row, column, _ = np.argwhere(nonfinite)[0]
        count = int(np.count_nonzero(nonfinite.any(axis=-1)))
        raise ValueError(
            f"EXR {path} not written: {count} pixels are NaN, infinite or beyond float32 "
            f"(first at row {row}, column {column}: {image[row, column].tolist()})"
        )
    attributes = dict(metadata or {})
    if pixel_type == "half":
        beyond = np.abs(pixels) > HALF_MAX
        attributes["half_float_clamp"] = HALF_MAX
        attributes["half_float_clamped_pixels"] = int(np.count_nonzero(beyond.any(axis=-1)))
        pixels = np.clip(pixels, -HALF_MAX, HALF_MAX).astype(np.float16)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **_metadata_attributes(attributes)}
    if white_luminance_cd_m2 is not None:
        header["chromaticities"] = REC709_CHROMATICITIES
        header["whiteLuminance"] = float(white_luminance_cd_m2)
    if latlong_envmap:
        header["envmap"] = OpenEXR.ENVMAP_LATLONG
    # The binding reads each array's buffer as if it were C-contiguous, so a strided view
    # (pixels[..., 0]) would be written scrambled: give it contiguous copies.
    channels = {name: np.ascontiguousarray(pixels[..., index]) for index, name in enumerate("RGB")}
    with atomic_output(path) as temporary:
        OpenEXR.File(header, channels).write(str(temporary))
    return path


# --------------------------------------------------------------------- tone mapping
def _checked_exposure(exposure) -> float:
    """A finite, positive exposure, or an OptionError naming it."""
    try:
        value = float(exposure)
    except (TypeError, ValueError):
        raise OptionError(f"exposure {exposure!r} is not a number: expected a finite number > 0") from None
    if not np.isfinite(value) or value <= 0:
        raise OptionError(f"exposure {exposure!r} is out of range: expected a finite number > 0")
    return value


def tonemap_to_srgb8(rgb, exposure: float) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB for display: scale by `exposure`, clip to [0, 1], encode, round.

    This is the simplest "camera": no curve beyond the sRGB transfer function, so that a
    preview shows the relative radiances faithfully up to the clipping point. NaN (and -inf)
    become black, +inf white, so a preview can always be written.
    """
    exposure = _checked_exposure(exposure)
    image = _as_rgb_image(rgb, "tone mapping")
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = image.astype(np.float64) * exposure
    scaled = np.clip(np.nan_to_num(scaled, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return np.rint(srgb_encode(scaled) * 255.0).astype(np.uint8)


def auto_exposure(rgb, percentile: float = 99.0, target: float = 0.9) -> float:
    """The exposure that maps the `percentile`-th percentile of luminance to `target`.

    Luminance Y = the linear sRGB luminance weights . RGB. Only finite, positive luminances
    count: a planet on a black background, or masked (NaN) pixels, must not drag the
    percentile to zero. `target` is in linear units (before the sRGB curve), so 0.9 leaves the
    brightest 1 % (the sun) to clip while the sky keeps its gradations. An image with no
    positive finite pixel gets exposure 1.
    """
    percentile, target = float(percentile), float(target)
    if not (0.0 < percentile <= 100.0):
        raise OptionError(f"auto-exposure percentile {percentile!r} is out of range: expected 0 < percentile <= 100")
    if not (np.isfinite(target) and target > 0.0):
        raise OptionError(f"auto-exposure target {target!r} is out of range: expected a finite number > 0")
    image = _as_rgb_image(rgb, "auto exposure")
    with np.errstate(over="ignore", invalid="ignore"):
        luminance = image.astype(np.float64) @ LINEAR_SRGB_LUMINANCE_WEIGHTS
    usable = luminance[np.isfinite(luminance) & (luminance > 0.0)]
    if usable.size == 0:
        return 1.0
    reference = float(np.percentile(usable, percentile))
    return target / reference


# --------------------------------------------------------------------- writing PNG
def write_png(path: str | os.PathLike, image) -> Path:
    """Write an 8-bit RGB PNG atomically from uint8 (H, W, 3), or from floats in [0, 1].

    The values are written as they are: a float image must already be display-encoded (sRGB)
    — use `tonemap_to_srgb8` for linear data. Floats are clipped to [0, 1] and rounded; NaN is
    refused. Returns the path written.
    """
    path = Path(path).expanduser()
    array = _as_rgb_image(image, f"PNG {path}")
    if array.dtype != np.uint8:
        if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
            raise ValueError(f"PNG {path}: expected uint8 or float pixels, got {array.dtype}")
        if np.issubdtype(array.dtype, np.integer):
            raise ValueError(f"PNG {path}: integer pixels must be uint8, got {array.dtype}")
        if np.isnan(array).any():
            raise ValueError(f"PNG {path} not written: the image has NaN pixels")
        array = np.rint(np.clip(array.astype(np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)
    with atomic_output(path) as temporary:
        Image.fromarray(np.ascontiguousarray(array), mode="RGB").save(temporary, format="PNG")
    return path


def write_hdr_and_preview(
    exr_path: str | os.PathLike,
    rgb,
    metadata: dict[str, str | float | int] | None = None,
    exposure: float | None = None,
    **exr_options,
) -> tuple[Path, float]:
    """Write the EXR and a tone-mapped PNG beside it (same stem, .png); return (PNG path, exposure).

    The exposure is `auto_exposure(rgb)` unless given, and is recorded in the EXR header as
    `atmos_warp_preview_exposure`, so the preview can be reproduced from the EXR alone. The
    EXR is written first; each file is atomic on its own. `exr_options` go to `write_exr`
    (pixel_type, white_luminance_cd_m2, latlong_envmap).
    """
    exr_path = Path(exr_path).expanduser()
    if exr_path.suffix.lower() != ".exr":
        raise OptionError(f"HDR output {exr_path} must have the extension .exr (the preview is written beside it as .png)")
    image = _as_rgb_image(rgb, f"EXR {exr_path}")
    exposure = auto_exposure(image) if exposure is None else _checked_exposure(exposure)
    write_exr(exr_path, image, {**(metadata or {}), PREVIEW_EXPOSURE_KEY: exposure}, **exr_options)
    preview_path = exr_path.with_suffix(".png")
    write_png(preview_path, tonemap_to_srgb8(image, exposure))
    return preview_path, exposure
