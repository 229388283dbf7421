"""Reading photographs and HDR images: every format a photographer brings, decoded to linear RGB.

Everything inside the project is *linear* RGB (sRGB/Rec.709 primaries, scene-referred, any
scale), float32, shape (H, W, 3), row 0 at the top of the picture as it is meant to be seen
(docs/conventions.md). This module is the only place that knows how image files are read;
`atmos_warp.image_io` writes them.

* **OpenImageIO** (`OpenImageIO.ImageInput`) reads OpenEXR, Radiance HDR (RGBE), TIFF (8, 16
  and 32 bits), PNG (8 and 16 bits) and JPEG. One reader for all of them: libpng, libjpeg,
  libtiff and OpenEXR themselves decode, at the file's full precision (a 16-bit PNG keeps its
  16 bits). Integer-coded files (8 and 16 bits) hold display-encoded values: they are decoded
  with the sRGB curve (IEC 61966-2-1) unless the file declares a linear colour space; float
  files (EXR, HDR, 32-bit TIFF) are linear. The EXIF orientation is applied, so that the
  pixels stand as a viewer shows them (and `--sun-pixel` means what the user sees).
* **rawpy** (LibRaw) reads camera RAW files (`RAW_EXTENSIONS`). The development is the
  plainest one that keeps radiometry: bilinear demosaic, no automatic brightening (nor
  LibRaw's lowering of the white level to a bright frame's maximum), a linear
  output curve (gamma 1, 1), the camera's own colour matrix to linear Rec.709 (sRGB primaries),
  and daylight white balance (the multipliers LibRaw derives from that colour matrix, so that
  a D65-neutral surface comes out grey; the photographer's as-shot balance would tint the sky).
  Highlights are not clipped to white inside LibRaw (`HighlightMode.Ignore`): the sensor's
  saturation level is known, so every pixel whose demosaic used a saturated raw sample, or
  whose colour conversion overflowed, is flagged in `LoadedImage.saturated`, and the photo's
  clipped-pixel mask takes them out.

A file's problems (missing, unreadable, not an image, truncated, a palette TIFF, a RAW file
from a camera LibRaw has no colour matrix for) raise one `InputFileError` naming the file.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from atmos_warp.errors import InputFileError
from atmos_warp.spectrum import srgb_decode

#: The formats OpenImageIO reads for us: extension -> our name of the format.
FORMAT_OF_EXTENSION = {
    ".exr": "exr",
    ".hdr": "hdr",
    ".rgbe": "hdr",
    ".tif": "tiff",
    ".tiff": "tiff",
    ".png": "png",
    ".jpg": "jpeg",
    ".jpeg": "jpeg",
}
#: OpenImageIO's format names -> ours (a file's true format, whatever its extension says).
_FORMAT_OF_OIIO_NAME = {"openexr": "exr", "hdr": "hdr", "tiff": "tiff", "png": "png", "jpeg": "jpeg"}

#: Camera RAW extensions read through LibRaw (rawpy). DNG is Adobe's open RAW format.
RAW_EXTENSIONS = (
    ".dng", ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2", ".orf", ".rw2",
    ".raf", ".pef", ".srw", ".x3f", ".3fr", ".erf", ".kdc", ".dcr", ".mrw", ".rwl", ".iiq",
)

#: Formats that always store integers (8 or 16 bits); TIFF may store either.
INTEGER_FORMATS = ("png", "jpeg")

#: A raw sample within this fraction of the sensor's white level (above black) counts as saturated.
RAW_SATURATION_FRACTION = 0.98


@dataclass
class LoadedImage:
    """A decoded image: linear float32 RGB (H, W, 3), where it came from, and its header.

    `source_format`: 'exr', 'hdr', 'tiff', 'png', 'jpeg' or 'raw'. `nonfinite_pixels` counts
    the pixels with a NaN or an infinity in any channel; they are kept as they are, so that
    the caller decides whether to mask them. `header`: the file's own metadata (OpenImageIO's
    attributes by name, e.g. an EXR's string attributes, plus `bit_depth` and `transfer`,
    'sRGB' or 'linear': how the stored values were decoded). `integer_coded`: the file stores
    integers (8 or 16 bits), so a channel at its ceiling is clipped, not bright. `saturated`
    (H, W) bool or None: pixels the file itself knows are clipped (RAW: a saturated sensor
    sample). `orientation`: the EXIF orientation (1-8) that was applied to stand the pixels
    up; 5-8 swap the sensor's width and height.
    """

    rgb: np.ndarray
    source_format: str
    nonfinite_pixels: int
    header: dict = field(default_factory=dict)
    integer_coded: bool | None = None
    saturated: np.ndarray | None = None
    orientation: int = 1

    def __post_init__(self):
        if self.integer_coded is None:  # not said: as the format always is
            self.integer_coded = self.source_format in INTEGER_FORMATS


def supported_extensions() -> str:
    """The extensions `read_image` accepts, for messages: '.exr, .hdr, ..., .dng, ...'."""
    return ", ".join([*FORMAT_OF_EXTENSION, *RAW_EXTENSIONS])


def read_image(path: str | os.PathLike) -> LoadedImage:
    """Read an image file into linear float32 RGB, standing as a viewer shows it (module text).

    The reader is chosen by the extension (any case): OpenImageIO for `FORMAT_OF_EXTENSION`,
    LibRaw for `RAW_EXTENSIONS`. Any problem raises InputFileError naming the file.
    """
    path = Path(path).expanduser()
    suffix = path.suffix.lower()
    if suffix not in FORMAT_OF_EXTENSION and suffix not in RAW_EXTENSIONS:
        raise InputFileError(
            f"image file {path} has the unsupported extension '{path.suffix}': valid extensions are {supported_extensions()}"
        )
    if not path.exists():
        raise InputFileError(f"image file {path} does not exist")
    if not path.is_file():
        raise InputFileError(f"image file {path} is not a regular file")
    try:
        with open(path, "rb") as stream:
            stream.read(1)
    except OSError as error:
        raise InputFileError(f"image file {path} cannot be read: {error.strerror}") from None
    image = _read_camera_raw(path) if suffix in RAW_EXTENSIONS else _read_with_openimageio(path)
    image.rgb = np.ascontiguousarray(image.rgb, dtype=np.float32)
    image.nonfinite_pixels = int(np.count_nonzero(~np.all(np.isfinite(image.rgb), axis=-1)))
    return image


# --------------------------------------------------------------------- orientation
def upright(array: np.ndarray, orientation: int) -> np.ndarray:
    """Pixels stored under EXIF `orientation` (1-8), turned so that row 0 is the top as displayed.

    EXIF/TIFF orientation says where the stored row 0 and column 0 belong: 1 as stored, 2
    mirrored left-right, 3 turned 180 deg, 4 mirrored top-bottom, 5 transposed, 6 turned 90
    deg clockwise to display, 7 transversed, 8 turned 90 deg counter-clockwise. Works on
    (H, W) and (H, W, C) arrays.
    """
    if orientation == 2:
        return array[:, ::-1]
    if orientation == 3:
        return array[::-1, ::-1]
    if orientation == 4:
        return array[::-1]
    if orientation == 5:
        return array.swapaxes(0, 1)
    if orientation == 6:
        return array.swapaxes(0, 1)[:, ::-1]
    if orientation == 7:
        return array.swapaxes(0, 1)[::-1, ::-1]
    if orientation == 8:
        return array.swapaxes(0, 1)[::-1]
    return array


# --------------------------------------------------------------------- OpenImageIO
def _one_line(text: str) -> str:
    """A library's message on one line (the CLI prints errors on one line)."""
    return " ".join(str(text).split()) or "no detail given"


def _read_with_openimageio(path: Path) -> LoadedImage:
    """An EXR, HDR, TIFF, PNG or JPEG file through OpenImageIO: the first subimage, RGB, decoded to linear.

    libpng prints its diagnosis of a damaged file on the C stderr besides OpenImageIO's error:
    it is captured, and replayed only when the read succeeds.
    """
    with _standard_error_captured() as messages:
        image = _read_with_openimageio_quietly(path)
    messages.replay()
    return image


def _read_with_openimageio_quietly(path: Path) -> LoadedImage:
    import OpenImageIO as oiio

    # PNG and TIFF store colour and alpha separately; OpenImageIO would premultiply the colour
    # by alpha unless asked not to, and we drop alpha, so we want the colour as stored.
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    reader = oiio.ImageInput.open(str(path), config)
    if reader is None:
        detail = _one_line(oiio.geterror())
        raise InputFileError(f"image file {path} is not an image OpenImageIO can read ({detail})")
    try:
        source_format = _FORMAT_OF_OIIO_NAME.get(reader.format_name())
        if source_format is None:
            raise InputFileError(
                f"image file {path} holds a {reader.format_name()} image: expected EXR, HDR, TIFF, PNG or JPEG"
            )
        spec = reader.spec()
        header = {attribute.name: attribute.value for attribute in spec.extra_attribs}
        if source_format == "tiff" and (
            header.get("tiff:PhotometricInterpretation") == 3 or header.get("tiff:ColorSpace") == "palette"
        ):
            raise InputFileError(
                f"image file {path} is a palette (indexed-colour) TIFF: its at most "
                f"{2 ** int(header.get('oiio:BitsPerSample', 8))} colours are not a photo's radiances; save it as RGB"
            )
        channels = _colour_channels(path, list(spec.channelnames))
        integer_coded = spec.format.basetype in (oiio.UINT8, oiio.UINT16)
        # 8/16-bit codes are read as stored (decoded exactly below); an EXR's 32-bit UINT
        # channels are counts, which OpenImageIO would scale to [0, 1] on the way to float.
        counts = spec.format.basetype in (oiio.UINT32, oiio.INT32)
        stored_type = spec.format if integer_coded or counts else oiio.FLOAT
        pixels = reader.read_image(0, 0, min(channels), max(channels) + 1, stored_type)
        if pixels is None:
            raise InputFileError(f"image file {path} is truncated or corrupt: {_one_line(reader.geterror())}")
        problem = reader.geterror()  # a reader may recover from damage but say so
        if problem:
            raise InputFileError(f"image file {path} is truncated or corrupt: {_one_line(problem)}")
    finally:
        reader.close()
    pixels = np.asarray(pixels).reshape(spec.height, spec.width, -1)
    planes = pixels[..., [index - min(channels) for index in channels]]
    transfer = "sRGB" if _is_srgb_encoded(header.get("oiio:ColorSpace", ""), integer_coded) else "linear"
    if integer_coded and transfer == "sRGB":
        rgb = _linear_of_srgb_code(planes.dtype)[planes]
    elif integer_coded:
        rgb = planes.astype(np.float64) / float(np.iinfo(planes.dtype).max)
    else:
        rgb = planes.astype(np.float32)
    header.update(bit_depth=int(header.get("oiio:BitsPerSample", spec.format.size() * 8)), transfer=transfer)
    orientation = int(header.get("Orientation", 1) or 1)
    return LoadedImage(
        rgb=upright(rgb, orientation), source_format=source_format, nonfinite_pixels=0, header=header,
        integer_coded=integer_coded, orientation=orientation if 1 <= orientation <= 8 else 1,
    )


def _colour_channels(path: Path, names: list[str]) -> list[int]:
    """The indices of the R, G, B channels (a lone grey channel three times); alpha and others are ignored."""
    if all(name in names for name in "RGB"):
        return [names.index(name) for name in "RGB"]
    grey = [name for name in names if name in ("Y", "y")]
    if grey and not ({"RY", "BY"} & set(names)):
        return [names.index(grey[0])] * 3
    if len(names) in (1, 2) and not names[0].upper().startswith(("A", "Z")):
        return [0, 0, 0]  # grey, or grey and alpha
    found = ", ".join(sorted(names)) or "none"
    raise InputFileError(f"image file {path} has the channels {found}: expected R, G, B (A optional) or a single Y")


def _is_srgb_encoded(colour_space: str, integer_coded: bool) -> bool:
    """Whether stored values are sRGB-encoded: a declared colour space decides, else integers are, floats are not.

    OpenImageIO names PNG and JPEG 'srgb_rec709_scene', Radiance HDR 'lin_rec709_scene'; an
    integer file that declares a gamma of its own (a PNG gAMA chunk) is still read with the
    sRGB curve, as every consumer photo is sRGB.
    """
    name = colour_space.lower()
    if name.startswith("lin") or name in ("scene_linear", "raw"):
        return False
    if "srgb" in name or name.startswith("g2"):
        return True
    return integer_coded


@functools.cache
def _linear_of_srgb_code(code_type) -> np.ndarray:
    """The linear float32 value of every 8- or 16-bit sRGB code: the curve evaluated once per code.

    A look-up is exactly the curve at each code and 25 times faster than evaluating it per
    pixel (a 2048 x 1024 16-bit photo: 0.15 s against 3.7 s).
    """
    top = np.iinfo(code_type).max
    return srgb_decode(np.arange(top + 1, dtype=np.float64) / top).astype(np.float32)


# --------------------------------------------------------------------- camera RAW
#: LibRaw's flip code -> the EXIF orientation it stands for (LibRaw: 3 = 180 deg, 5 = 90 deg CCW, 6 = 90 deg CW).
_ORIENTATION_OF_LIBRAW_FLIP = {0: 1, 3: 3, 5: 8, 6: 6}


def _read_camera_raw(path: Path) -> LoadedImage:
    """A camera RAW file developed linearly by LibRaw (module text), with its saturated pixels flagged.

    The development runs in the sensor's orientation (`user_flip=0`) so that the raw samples
    and the developed pixels line up for the saturation mask; both are then stood up by the
    same `upright`. Bilinear demosaic reads the 3 x 3 raw samples around a pixel, so a pixel
    is saturated when any of those is; a pixel whose colour conversion reached the 16-bit
    ceiling is too.
    """
    import rawpy

    failure = None
    with _standard_error_captured() as messages:
        try:
            developed, samples, black, white, flip = _develop(path, rawpy)
        except rawpy.LibRawFileUnsupportedError:
            failure = "unsupported"
        except (rawpy.LibRawError, OSError) as error:
            failure = _one_line(error)
    if failure == "unsupported":
        raise InputFileError(
            f"image file {path} is not a camera RAW file LibRaw {'.'.join(map(str, rawpy.libraw_version))} can read "
            f"(an unsupported camera or format)"
        )
    if failure is not None:
        said = messages.text.strip().splitlines()
        raise InputFileError(f"image file {path} is truncated or corrupt: {_one_line(said[-1]) if said else failure}")
    messages.replay()
    sensor_saturated = samples >= black + RAW_SATURATION_FRACTION * (white - black)
    saturated = np.any(developed >= np.iinfo(np.uint16).max, axis=-1)
    if sensor_saturated.shape == saturated.shape:
        saturated |= _grown_by_one_pixel(sensor_saturated)
    orientation = _ORIENTATION_OF_LIBRAW_FLIP.get(flip, 1)
    rgb = developed.astype(np.float64) / np.iinfo(np.uint16).max
    header = {"bit_depth": 16, "transfer": "linear", "white_level": white, "libraw_flip": flip}
    return LoadedImage(
        rgb=upright(rgb, orientation), source_format="raw", nonfinite_pixels=0, header=header,
        integer_coded=False, saturated=np.ascontiguousarray(upright(saturated, orientation)), orientation=orientation,
    )


def _develop(path: Path, rawpy) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int]:
    """LibRaw's linear development (uint16 RGB), the raw samples, their black levels, the white level and LibRaw's flip."""
    with rawpy.imread(str(path)) as raw:
        # LibRaw's matrix from its camera table (rgb_xyz_matrix) or the file's own (a DNG's
        # ColorMatrix, in color_matrix): with neither, its colours would be the sensor's own.
        if not (np.any(np.asarray(raw.rgb_xyz_matrix)) or np.any(np.asarray(raw.color_matrix))):
            raise InputFileError(
                f"image file {path} comes from a camera LibRaw has no colour matrix for ({_camera_name(path)}): "
                f"its colours cannot be converted to linear Rec.709; convert it to DNG with a colour profile"
            )
        flip = int(raw.sizes.flip)  # before postprocess, whose user_flip=0 overwrites it
        developed = raw.postprocess(
            demosaic_algorithm=rawpy.DemosaicAlgorithm.LINEAR,
            output_color=rawpy.ColorSpace.sRGB,
            gamma=(1.0, 1.0),
            no_auto_bright=True,
            output_bps=16,
            use_camera_wb=False,
            use_auto_wb=False,
            highlight_mode=rawpy.HighlightMode.Ignore,
            adjust_maximum_thr=0.0,  # else LibRaw takes a bright frame's maximum for the white level
            user_flip=0,
        )
        samples = np.array(raw.raw_image_visible)  # a copy: the view dies with LibRaw's buffer
        black = np.asarray(raw.black_level_per_channel, dtype=np.float64)[np.array(raw.raw_colors_visible)]
        return developed, samples, black, float(raw.white_level), flip


class _CapturedText:
    """What a native library wrote to file descriptor 2 while captured; `replay` writes it out."""

    text = ""

    def replay(self):
        if self.text:
            sys.stderr.write(self.text)
            sys.stderr.flush()


@contextlib.contextmanager
def _standard_error_captured():
    """Send file descriptor 2 to a temporary file for the duration, and collect what was written.

    LibRaw reports a damaged file by printing to the C stderr ("...: Unexpected end of file")
    before rawpy raises; the CLI promises one line, so the reader folds that text into its
    error instead, and replays it only when the read succeeds (a warning stays a warning).
    """
    captured = _CapturedText()
    try:
        saved = os.dup(2)
    except OSError:
        yield captured
        return
    sys.stderr.flush()
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            captured.text = sink.read().decode("utf-8", "replace")


def _grown_by_one_pixel(mask: np.ndarray) -> np.ndarray:
    """A boolean image with every True pixel's 8 neighbours made True (the bilinear demosaic's footprint)."""
    padded = np.pad(mask, 1)
    height, width = mask.shape
    grown = np.zeros_like(mask)
    for row in range(3):
        for col in range(3):
            grown |= padded[row : row + height, col : col + width]
    return grown


def _camera_name(path: Path) -> str:
    """'Make Model' from the file's EXIF, or 'camera unknown', for messages."""
    from atmos_warp.exif import camera_name

    return camera_name(path) or "camera unknown"
