"""Image files in and out: HDR OpenEXR, sRGB PNG/JPEG, tone mapping for previews.

Everything inside the project is *linear* RGB (sRGB/Rec.709 primaries, scene-referred, any
scale), float32, shape (H, W, 3), row 0 at the top (docs/conventions.md). This file is the only
place that knows about file formats:

* OpenEXR (read and write) through the OpenEXR 3.x Python binding, `OpenEXR.File`. Reading
  opens the file with `separate_channels=True`, so that every channel arrives as its own
  (H, W) numpy array whatever its pixel type (HALF -> float16, FLOAT -> float32,
  UINT -> uint32) and we pick R, G, B (or a lone Y) ourselves. Writing passes a header dict
  and a dict of channel arrays to `OpenEXR.File(header, channels).write(path)`, FLOAT or HALF
  pixels (half clamped at 65504, said in the header), with the standard `chromaticities`,
  `whiteLuminance` and `envmap` attributes where the caller states them.
* PNG and JPEG (read; PNG write) through Pillow. These files hold sRGB-*encoded* values, so
  reading decodes them to linear with the IEC 61966-2-1 curve. Pillow reduces 16-bit RGB PNGs
  to 8 bits, so 16-bit non-interlaced PNGs are decoded here (a small, vectorised PNG
  decoder); interlaced 16-bit PNGs fall back to Pillow's 8-bit precision.

Metadata that we write into an EXR is stored as header *string* attributes whose names are
the caller's keys prefixed with `atmos_warp_` (a key that already has the prefix keeps it), so
that they never collide with the standard attributes and survive any EXR tool. Numbers are
written with `repr`, which round-trips a float exactly; `metadata_from_header` gives them back
as strings without the prefix.

Every write goes through `atomic_output`: an interrupted write never leaves a partial file.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import struct
import sys
import tempfile
import zlib
from dataclasses import dataclass, field
from numbers import Integral, Real
from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image, UnidentifiedImageError

from atmos_warp.atomic_io import atomic_output
from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.spectrum import LINEAR_SRGB_LUMINANCE_WEIGHTS, srgb_decode, srgb_encode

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

#: File extensions we read, and the format each one names.
FORMAT_OF_EXTENSION = {".exr": "exr", ".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}


@dataclass
class LoadedImage:
    """A decoded image: linear float32 RGB (H, W, 3), where it came from, and its header.

    `nonfinite_pixels` counts the pixels with a NaN or an infinity in any channel; they are
    kept as they are, so that the caller decides whether to mask them. `header` is the file's
    own metadata (the OpenEXR header dict for EXR, Pillow's `info` plus `mode` and
    `bit_depth` for PNG/JPEG).
    """

    rgb: np.ndarray
    source_format: str
    nonfinite_pixels: int
    header: dict = field(default_factory=dict)


# --------------------------------------------------------------------- reading
def read_image(path: str | os.PathLike) -> LoadedImage:
    """Read an EXR, PNG or JPEG file into linear float32 RGB.

    The format is chosen by the extension (.exr, .png, .jpg, .jpeg, any case). Any problem —
    a missing file, a file that is not an image, a truncated or corrupt one, channels we cannot
    interpret — raises InputFileError naming the file.
    """
    path = Path(path).expanduser()
    source_format = FORMAT_OF_EXTENSION.get(path.suffix.lower())
    if source_format is None:
        valid = ", ".join(FORMAT_OF_EXTENSION)
        raise InputFileError(f"image file {path} has the unsupported extension '{path.suffix}': valid extensions are {valid}")
    if not path.exists():
        raise InputFileError(f"image file {path} does not exist")
    if not path.is_file():
        raise InputFileError(f"image file {path} is not a regular file")
    try:
        with open(path, "rb") as stream:  # the first bytes tell a 16-bit PNG; and is it readable at all?
            start = stream.read(33)
    except OSError as error:
        raise InputFileError(f"image file {path} cannot be read: {error.strerror}") from None
    if source_format == "exr":
        rgb, header = _read_exr_rgb(path)
    else:
        rgb, header, source_format = _read_srgb_image(path, start)
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    nonfinite_pixels = int(np.count_nonzero(~np.all(np.isfinite(rgb), axis=-1)))
    return LoadedImage(rgb=rgb, source_format=source_format, nonfinite_pixels=nonfinite_pixels, header=header)


def _read_exr_rgb(path: Path) -> tuple[np.ndarray, dict]:
    """The R, G, B channels of the first part of an EXR file, as float32 (H, W, 3).

    OpenEXR.File raises RuntimeError when the file cannot be opened or is not an EXR, but
    when the pixel data is truncated or corrupt it only prints its diagnosis and returns a File
    with *no parts*; so an empty `parts` list is our sign of a damaged file, and the captured
    diagnosis goes into the one-line error (see `_native_output_captured`). A file with a
    single Y channel (luminance) is a grey image: Y is replicated to R, G and B. Alpha and any
    other channels are ignored.
    """
    if not OpenEXR.isOpenExrFile(str(path)):
        raise InputFileError(f"image file {path} is not an OpenEXR file (its first bytes are not the EXR magic number)")
    with _native_output_captured() as library_messages:
        try:
            exr = OpenEXR.File(str(path), separate_channels=True)
            parts = len(exr.parts)
            if parts:
                header = dict(exr.header())
                channels = {name: channel.pixels for name, channel in exr.channels().items()}
        except Exception as error:  # the binding raises RuntimeError/ValueError with a terse text
            failure = _one_line(error)
        else:
            failure = None if parts else "OpenEXR could not read its pixels"
    if failure is not None:
        # The library's own diagnosis (e.g. "EXR_ERR_BAD_CHUNK_LEADER ...") says what is wrong.
        detail = _last_exr_error(library_messages.text) or failure
        raise InputFileError(f"image file {path} is truncated or corrupt: {detail}")
    library_messages.replay()  # a successful read keeps whatever warnings the library printed

    if all(name in channels for name in "RGB"):
        planes = [channels[name] for name in "RGB"]
    elif "Y" in channels and not ({"RY", "BY"} & channels.keys()):
        planes = [channels["Y"]] * 3
    else:
        found = ", ".join(sorted(channels)) or "none"
        raise InputFileError(f"image file {path} has the channels {found}: expected R, G, B (A optional) or a single Y")
    shapes = {plane.shape for plane in planes}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise InputFileError(f"image file {path} has subsampled or mismatched colour channels ({sorted(shapes)}): expected full-resolution R, G, B")
    return np.stack([plane.astype(np.float32, copy=False) for plane in planes], axis=-1), header


def _read_srgb_image(path: Path, start: bytes) -> tuple[np.ndarray, dict, str]:
    """A PNG or JPEG file decoded to linear RGB, with its header and its true format.

    16-bit non-interlaced PNGs go through our own decoder (`_decode_16bit_png`), because Pillow
    keeps only their high bytes; everything else through Pillow, converted to 8-bit RGB
    (palette, grey and CMYK images included; alpha is dropped). The sRGB curve is then undone
    — we assume sRGB whatever gAMA/iCCP chunks say, as every consumer photo is sRGB.
    """
    if _is_16bit_noninterlaced_png(start):
        encoded, header = _decode_16bit_png(path)
        return srgb_decode(encoded.astype(np.float64) / 65535.0), header, "png"
    try:
        with Image.open(path) as image:
            image.load()  # decoding happens here: truncation and corruption surface now
            file_format = (image.format or "").upper()
            header = {**image.info, "mode": image.mode}
            if image.mode.startswith("I;16") or image.mode == "I":
                header["bit_depth"] = 16
                grey = np.asarray(image, dtype=np.float64) / 65535.0
                encoded = np.repeat(grey[..., None], 3, axis=-1)
            else:
                header["bit_depth"] = 8
                encoded = np.asarray(image.convert("RGB"), dtype=np.uint8)
    except UnidentifiedImageError:
        raise InputFileError(f"image file {path} is not a PNG or JPEG image Pillow can identify") from None
    except (OSError, SyntaxError, ValueError, EOFError, zlib.error, Image.DecompressionBombError) as error:
        raise InputFileError(f"image file {path} is truncated or corrupt: {_one_line(error)}") from None
    if file_format not in ("PNG", "JPEG"):
        raise InputFileError(f"image file {path} holds a {file_format or 'unknown'} image: expected PNG or JPEG")
    if encoded.dtype == np.uint8:
        # 8-bit: decode through a 256-entry table, exactly the curve at each code value.
        return _SRGB8_TO_LINEAR[encoded], header, file_format.lower()
    return srgb_decode(encoded), header, file_format.lower()


#: sRGB code value (0..255) -> linear float32.
_SRGB8_TO_LINEAR = srgb_decode(np.arange(256, dtype=np.float64) / 255.0).astype(np.float32)


class _CapturedText:
    """What a native library wrote to file descriptors 1 and 2 while captured; `replay` writes it back."""

    def __init__(self):
        self.stdout = ""
        self.stderr = ""

    @property
    def text(self) -> str:
        return self.stdout + self.stderr

    def replay(self):
        for stream, text in ((sys.stdout, self.stdout), (sys.stderr, self.stderr)):
            if text:
                stream.write(text)
                stream.flush()


def _flush_c_streams():
    """fflush(NULL): push out what C/C++ code left in stdio buffers, before a descriptor is restored."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def _native_output_captured():
    """Redirect file descriptors 1 and 2 to temporary files for the duration, and collect the text.

    The OpenEXR library reports a damaged file by printing several lines before the binding
    gives up: error details from C on descriptor 2, where Python's sys.stderr cannot catch
    them, and a "Warning: ..." line through Python's sys.stdout. So we redirect both levels. The CLI promises a one-line
    error, and its stdout may be data, so we capture those lines: the reader puts the essential
    one into its InputFileError, and replays everything only when the read succeeds. If a
    descriptor cannot be duplicated (no stdout/stderr at all), nothing is captured.
    """
    captured = _CapturedText()
    try:
        saved = {descriptor: os.dup(descriptor) for descriptor in (1, 2)}
    except OSError:
        yield captured
        return
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    _flush_c_streams()
    python_out, python_err = io.StringIO(), io.StringIO()
    with tempfile.TemporaryFile() as out_sink, tempfile.TemporaryFile() as err_sink:
        sinks = {1: out_sink, 2: err_sink}
        for descriptor, sink in sinks.items():
            os.dup2(sink.fileno(), descriptor)
        try:
            with contextlib.redirect_stdout(python_out), contextlib.redirect_stderr(python_err):
                yield captured
        finally:
            _flush_c_streams()
            for descriptor, original in saved.items():
                os.dup2(original, descriptor)
                os.close(original)
            texts = []
            for descriptor in (1, 2):
                sinks[descriptor].seek(0)
                texts.append(sinks[descriptor].read().decode("utf-8", "replace"))
            captured.stdout = python_out.getvalue() + texts[0]
            captured.stderr = python_err.getvalue() + texts[1]


def _last_exr_error(text: str) -> str:
    """The last line of OpenEXR's stderr text that names an EXR_ERR code, without the file name."""
    lines = [line.strip() for line in text.splitlines() if "EXR_ERR" in line]
    if not lines:
        return ""
    last = lines[-1]
    return last[last.index("(EXR_ERR") :] if "(EXR_ERR" in last else last


def _one_line(error: BaseException) -> str:
    """An exception's text on one line (the CLI prints errors on one line)."""
    text = " ".join(str(error).split())
    return text or type(error).__name__


# --------------------------------------------------------------------- 16-bit PNG decoding
#
# A PNG is a signature followed by chunks (length, type, payload, CRC-32). IHDR gives the size,
# bit depth, colour type and interlace method; the IDAT payloads, concatenated, are one zlib
# stream holding, for each row, a filter-type byte and the row's bytes. Filters predict each
# byte from the byte one pixel to the left (a), the byte above (b) and the one above-left (c):
# 0 none, 1 Sub (a), 2 Up (b), 3 Average floor((a+b)/2), 4 Paeth (whichever of a, b, c is
# closest to a+b-c), and store the difference mod 256. Undoing a filter needs the already
# decoded left, upper and upper-left pixels, so the pixels on one anti-diagonal (row + column
# = t) are independent of each other: we sweep t = 0 .. H+W-2 and decode each diagonal in one
# vectorised step. This is H+W numpy steps instead of H*W Python steps.

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS_OF_COLOUR_TYPE = {0: 1, 2: 3, 4: 2, 6: 4}  # grey, RGB, grey+alpha, RGBA


def _is_16bit_noninterlaced_png(start: bytes) -> bool:
    """Whether the first 33 bytes are a PNG signature and an IHDR for a 16-bit, non-interlaced image."""
    if len(start) < 33 or not start.startswith(_PNG_SIGNATURE) or start[12:16] != b"IHDR":
        return False
    bit_depth, colour_type, interlace = start[24], start[25], start[28]
    return bit_depth == 16 and colour_type in _CHANNELS_OF_COLOUR_TYPE and interlace == 0


def _decode_16bit_png(path: Path) -> tuple[np.ndarray, dict]:
    """The encoded RGB values (uint16, (H, W, 3)) of a 16-bit non-interlaced PNG, and a header.

    Every chunk's CRC is checked and the zlib stream must end exactly where the image does, so
    truncation and corruption are caught; grey is replicated and alpha dropped.
    """
    data = path.read_bytes()
    position, idat, header, seen_end = len(_PNG_SIGNATURE), [], {}, False
    width = height = colour_type = None
    while position < len(data):
        if position + 12 > len(data):
            raise InputFileError(f"image file {path} is truncated or corrupt: a PNG chunk is cut off at byte {position}")
        (length,) = struct.unpack(">I", data[position : position + 4])
        kind = data[position + 4 : position + 8]
        payload = data[position + 8 : position + 8 + length]
        crc_bytes = data[position + 8 + length : position + 12 + length]
        if len(payload) != length or len(crc_bytes) != 4:
            raise InputFileError(f"image file {path} is truncated or corrupt: PNG chunk {kind!r} is cut off")
        if zlib.crc32(kind + payload) & 0xFFFFFFFF != struct.unpack(">I", crc_bytes)[0]:
            raise InputFileError(f"image file {path} is truncated or corrupt: PNG chunk {kind!r} fails its CRC check")
        if kind == b"IHDR":
            if length != 13:
                raise InputFileError(f"image file {path} is corrupt: its PNG IHDR chunk has {length} bytes, expected 13")
            width, height, bit_depth, colour_type, _, _, _ = struct.unpack(">IIBBBBB", payload)
        elif kind == b"IDAT":
            idat.append(payload)
        elif kind == b"IEND":
            seen_end = True
            break
        elif kind in (b"tEXt", b"iTXt") and b"\0" in payload:
            key, _, value = payload.partition(b"\0")
            header[key.decode("latin-1")] = value.decode("latin-1")
        position += 12 + length
    if not seen_end:
        raise InputFileError(f"image file {path} is truncated or corrupt: the PNG has no IEND chunk")
    if width is None:
        raise InputFileError(f"image file {path} is corrupt: the PNG has no IHDR chunk")
    if width == 0 or height == 0:
        raise InputFileError(f"image file {path} is corrupt: the PNG is {width} x {height} pixels")

    channels = _CHANNELS_OF_COLOUR_TYPE[colour_type]
    bytes_per_pixel = 2 * channels
    expected = height * (1 + width * bytes_per_pixel)
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(b"".join(idat), expected + 1)
    except zlib.error as error:
        raise InputFileError(f"image file {path} is truncated or corrupt: {_one_line(error)}") from None
    if len(raw) != expected or not inflater.eof:
        raise InputFileError(f"image file {path} is truncated or corrupt: its pixel data has {len(raw)} bytes, expected {expected}")

    rows = np.frombuffer(raw, dtype=np.uint8).reshape(height, 1 + width * bytes_per_pixel)
    filter_types = rows[:, 0]
    if np.any(filter_types > 4):
        raise InputFileError(f"image file {path} is corrupt: unknown PNG filter type {int(filter_types.max())}")
    filtered = rows[:, 1:].reshape(height, width, bytes_per_pixel)
    decoded = _undo_png_filters(filtered, filter_types)
    samples = decoded.view(">u2").reshape(height, width, channels).astype(np.uint16)
    colour = samples[..., :3] if channels >= 3 else np.repeat(samples[..., :1], 3, axis=-1)
    header.update(mode=f"png16-colour-type-{colour_type}", bit_depth=16)
    return colour, header


def _undo_png_filters(filtered: np.ndarray, filter_types: np.ndarray) -> np.ndarray:
    """Reconstruct PNG bytes (H, W, bytes_per_pixel) from filtered ones, one anti-diagonal at a time.

    `decoded` has a zero row on top and a zero column on the left: the PNG rule that pixels
    outside the image count as 0 then needs no special case.
    """
    height, width, bytes_per_pixel = filtered.shape
    decoded = np.zeros((height + 1, width + 1, bytes_per_pixel), dtype=np.int16)
    filtered16 = filtered.astype(np.int16)
    for diagonal in range(height + width - 1):
        row = np.arange(max(0, diagonal - width + 1), min(height, diagonal + 1))
        column = diagonal - row
        left = decoded[row + 1, column]
        up = decoded[row, column + 1]
        up_left = decoded[row, column]
        kind = filter_types[row][:, None]
        estimate = left + up - up_left
        distance_left, distance_up, distance_up_left = np.abs(estimate - left), np.abs(estimate - up), np.abs(estimate - up_left)
        paeth = np.where(
            (distance_left <= distance_up) & (distance_left <= distance_up_left),
            left,
            np.where(distance_up <= distance_up_left, up, up_left),
        )
        prediction = np.select(
            [kind == 1, kind == 2, kind == 3, kind == 4],
            [left, up, (left + up) >> 1, paeth],
            default=0,
        )
        decoded[row + 1, column + 1] = (filtered16[row, column] + prediction) & 0xFF
    return np.ascontiguousarray(decoded[1:, 1:].astype(np.uint8))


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
