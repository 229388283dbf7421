"""What a photo's EXIF says about when, where and through what lens it was taken (exifread).

exifread reads EXIF from JPEG, TIFF, PNG (eXIf), HEIC, WebP and the TIFF-based camera RAW
files (DNG, CR2, NEF, ARW, ...); one reader for every format. We take:

* **the capture time**: `DateTimeOriginal` is the camera's *local* clock, with no time zone;
  `OffsetTimeOriginal` (EXIF 2.31) gives its UTC offset. Without the offset the GPS receiver's
  `GPSDateStamp` + `GPSTimeStamp` (always UTC) name the moment. With neither, the time zone is
  unknown: an hour off moves the sun by up to 15 degrees, so no zone is assumed (the caller
  asks for `--time`, see `PhotoExif.capture_time`).
* **the place**: `GPSLatitude`/`GPSLongitude` (degrees, minutes, seconds) with their N/S, E/W
  references; `GPSImgDirection` with reference T (true north) is the compass heading the
  camera pointed (a magnetic one, M, is not used: the declination is unknown).
* **the lens**: `FocalLength` (mm) on a sensor whose size follows from `FocalPlaneXResolution`
  / `FocalPlaneYResolution` (pixels per unit, `FocalPlaneResolutionUnit`) and the recorded
  image size; or, failing that, `FocalLengthIn35mmFilm`, which by CIPA DC-008 is the focal
  length giving the same angle of view across the *diagonal* of a 36 x 24 mm frame.
  `field_of_view_deg` turns either into the angle across the image width for a camera model.

The orientation is the image reader's business (`atmos_warp.image_reading` stands the pixels
up); `field_of_view_deg` takes it to know which sensor side is across.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

from atmos_warp.cameras import fov_deg_of_focal_length

#: The diagonal of a 36 x 24 mm frame, the reference of 35 mm equivalent focal lengths (CIPA DC-008).
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)

#: Millimetres per FocalPlaneResolutionUnit (2 inch, 3 cm; 4 mm and 5 um as some cameras write).
_MM_PER_RESOLUTION_UNIT = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}

_DATE_TIME = re.compile(r"^\s*(\d{4})[:-](\d{2})[:-](\d{2})[ T](\d{2}):(\d{2}):(\d{2})")
_OFFSET = re.compile(r"^\s*([+-])(\d{2}):?(\d{2})\s*$")


@dataclass(frozen=True)
class PhotoExif:
    """The EXIF facts the fit can use, each None when the file does not hold it (module text).

    `local_time`: DateTimeOriginal as 'YYYY-MM-DDTHH:MM:SS' (no zone); `utc_offset`: '+HH:MM';
    `gps_time_utc`: 'YYYY-MM-DDTHH:MM:SSZ'. `sensor_width_mm` / `sensor_height_mm` are in the
    sensor's own orientation (before the EXIF orientation is applied).
    """

    camera: str | None = None
    local_time: str | None = None
    utc_offset: str | None = None
    gps_time_utc: str | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    heading_deg: float | None = None
    focal_length_mm: float | None = None
    focal_length_35mm_mm: float | None = None
    sensor_width_mm: float | None = None
    sensor_height_mm: float | None = None

    def capture_time(self) -> tuple[str, str] | None:
        """(ISO 8601 time with its UTC offset, where it came from), or None if the moment is unknown.

        The local time with OffsetTimeOriginal first (it is the shutter's moment to the
        second); else the GPS time stamp (UTC). A local time alone is not a moment: None
        (`time_zone_unknown` then says so).
        """
        if self.local_time and self.utc_offset:
            return f"{self.local_time}{self.utc_offset}", "DateTimeOriginal + OffsetTimeOriginal"
        if self.gps_time_utc:
            return self.gps_time_utc, "GPSDateStamp + GPSTimeStamp (UTC)"
        return None

    @property
    def time_zone_unknown(self) -> bool:
        """A capture time is recorded but neither its UTC offset nor a GPS time is."""
        return self.local_time is not None and self.capture_time() is None

    @property
    def place(self) -> tuple[float, float] | None:
        """(latitude, longitude) in degrees (north and east positive), or None."""
        if self.lat_deg is None or self.lon_deg is None:
            return None
        return self.lat_deg, self.lon_deg


def field_of_view_deg(exif: PhotoExif, model: str, width: int, height: int, orientation: int = 1) -> tuple[float, str] | None:
    """The field of view across the upright image's width (degrees) for `model`, and how it was found; or None.

    `width`, `height` are the upright image's pixels and `orientation` the EXIF orientation
    applied to it (5-8 turned the sensor by 90 degrees, so the sensor's height is across).
    From the focal length and the sensor size when both are known; else from the 35 mm
    equivalent, whose frame's diagonal 43.27 mm spans the image's diagonal, so that the
    image's width is 43.27 W / hypot(W, H) equivalent millimetres. None for equirect, or when
    EXIF holds no focal length.
    """
    if model == "equirect":
        return None
    turned = orientation in (5, 6, 7, 8)
    across_mm = exif.sensor_height_mm if turned else exif.sensor_width_mm
    if exif.focal_length_mm and across_mm:
        fov = fov_deg_of_focal_length(model, across_mm, exif.focal_length_mm)
        return fov, f"FocalLength {exif.focal_length_mm:g} mm on a sensor {across_mm:.2f} mm across"
    if exif.focal_length_35mm_mm:
        across_mm = FULL_FRAME_DIAGONAL_MM * width / math.hypot(width, height)
        fov = fov_deg_of_focal_length(model, across_mm, exif.focal_length_35mm_mm)
        return fov, f"FocalLengthIn35mmFilm {exif.focal_length_35mm_mm:g} mm"
    return None


def read_exif(path: str | os.PathLike) -> PhotoExif:
    """The EXIF facts of an image file; an empty PhotoExif for a file without EXIF (an EXR, an HDR) or unreadable EXIF.

    EXIF is optional metadata: a file whose EXIF exifread cannot parse still has pixels, so
    this never raises for the EXIF's sake (the image reader reports unreadable files).
    """
    tags = _exif_tags(Path(path))
    return PhotoExif(
        camera=_camera_of(tags),
        local_time=_date_time(tags.get("EXIF DateTimeOriginal")),
        utc_offset=_offset(tags.get("EXIF OffsetTimeOriginal")),
        gps_time_utc=_gps_time(tags),
        lat_deg=_coordinate(tags, "GPS GPSLatitude", "GPS GPSLatitudeRef", "S", 90.0),
        lon_deg=_coordinate(tags, "GPS GPSLongitude", "GPS GPSLongitudeRef", "W", 180.0),
        heading_deg=_true_heading(tags),
        focal_length_mm=_positive(tags.get("EXIF FocalLength")),
        focal_length_35mm_mm=_positive(tags.get("EXIF FocalLengthIn35mmFilm")),
        sensor_width_mm=_sensor_side_mm(tags, "X", "EXIF ExifImageWidth"),
        sensor_height_mm=_sensor_side_mm(tags, "Y", "EXIF ExifImageLength"),
    )


def camera_name(path: str | os.PathLike) -> str | None:
    """'Make Model' from the file's EXIF, or None."""
    return _camera_of(_exif_tags(Path(path)))


# --------------------------------------------------------------------- tag values
def _exif_tags(path: Path) -> dict:
    """exifread's tags with Python values (numbers, lists, strings); {} when there are none or they cannot be read."""
    import logging

    import exifread

    logging.getLogger("exifread").setLevel(logging.CRITICAL)  # it logs every odd tag it meets
    try:
        with open(path, "rb") as stream:
            return dict(exifread.process_file(stream, details=False, extract_thumbnail=False, builtin_types=True))
    except Exception:  # exifread raises many kinds on damaged metadata; EXIF is optional
        return {}


def _camera_of(tags: dict) -> str | None:
    name = " ".join(str(tags[key]).strip() for key in ("Image Make", "Image Model") if str(tags.get(key, "")).strip())
    return name or None


def _number(value) -> float | None:
    """A finite float from a tag value (a number, or a one-element list), else None."""
    if isinstance(value, (list, tuple)):
        value = value[0] if len(value) == 1 else None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _positive(value) -> float | None:
    number = _number(value)
    return number if number is not None and number > 0 else None


def _date_time(value) -> str | None:
    """'YYYY-MM-DDTHH:MM:SS' from EXIF's 'YYYY:MM:DD HH:MM:SS' (or exifread's dashed form), else None."""
    match = _DATE_TIME.match(str(value)) if value is not None else None
    if not match:
        return None
    year, month, day, hour, minute, second = match.groups()
    return f"{year}-{month}-{day}T{hour}:{minute}:{second}"


def _offset(value) -> str | None:
    """'+HH:MM' from EXIF's OffsetTime* ('+02:00'), else None."""
    match = _OFFSET.match(str(value)) if value is not None else None
    if not match:
        return None
    sign, hours, minutes = match.groups()
    return f"{sign}{hours}:{minutes}"


def _gps_time(tags: dict) -> str | None:
    """The GPS time stamp as 'YYYY-MM-DDTHH:MM:SSZ' (UTC), or None."""
    date = tags.get("GPS GPSDate", tags.get("GPS GPSDateStamp"))
    clock = tags.get("GPS GPSTimeStamp")
    day = _DATE_TIME.match(f"{date} 00:00:00") if date is not None else None
    if not day or not isinstance(clock, (list, tuple)) or len(clock) != 3:
        return None
    hours, minutes, seconds = (_number(part) for part in clock)
    if None in (hours, minutes, seconds):
        return None
    whole = int(round(hours * 3600 + minutes * 60 + seconds))
    if not 0 <= whole < 86400:
        return None
    year, month, dayofmonth = day.groups()[:3]
    return f"{year}-{month}-{dayofmonth}T{whole // 3600:02d}:{whole // 60 % 60:02d}:{whole % 60:02d}Z"


def _coordinate(tags: dict, key: str, reference_key: str, negative_reference: str, limit: float) -> float | None:
    """Degrees from EXIF's [degrees, minutes, seconds] and its N/S or E/W reference; None if absent or out of range."""
    parts = tags.get(key)
    if not isinstance(parts, (list, tuple)) or not 1 <= len(parts) <= 3:
        return None
    numbers = [_number(part) for part in parts]
    if None in numbers:
        return None
    degrees = sum(number / 60.0**index for index, number in enumerate(numbers))
    if str(tags.get(reference_key, "")).strip().upper().startswith(negative_reference):
        degrees = -degrees
    return degrees if -limit <= degrees <= limit else None


def _true_heading(tags: dict) -> float | None:
    """GPSImgDirection in degrees when its reference is true north (T), else None."""
    if str(tags.get("GPS GPSImgDirectionRef", "")).strip().upper() != "T":
        return None
    heading = _number(tags.get("GPS GPSImgDirection"))
    return heading % 360.0 if heading is not None else None


def _sensor_side_mm(tags: dict, axis: str, pixels_key: str) -> float | None:
    """A sensor side in mm: the recorded image's pixels along `axis` over FocalPlane{axis}Resolution."""
    resolution = _positive(tags.get(f"EXIF FocalPlane{axis}Resolution"))
    pixels = _positive(tags.get(pixels_key))
    unit = _MM_PER_RESOLUTION_UNIT.get(int(_number(tags.get("EXIF FocalPlaneResolutionUnit")) or 2))
    if resolution is None or pixels is None or unit is None:
        return None
    side = pixels / resolution * unit
    return side if 1.0 <= side <= 100.0 else None  # a phone's 4 mm to medium format's 54 mm, with room
