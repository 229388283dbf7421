"""The sun's position in the sky from a time and a place (NREL SPA through pvlib).

Used when a photograph or a measurement gives its time and place instead of the sun's angles.
The zenith is the apparent one by default (corrected for refraction, with pvlib's standard
pressure and temperature): it is where a camera sees the sun, and it is what the Kider 2014
README's `sun_zenith_deg` column holds. The azimuth is a compass bearing (clockwise from north).
"""

from __future__ import annotations

import math
from datetime import datetime

from atmos_warp.errors import OptionError

#: A time in the form this module expects.
TIME_FORMAT_EXAMPLE = "2013-09-24T13:10:00-04:00"


def parse_time_with_offset(time_iso8601: str) -> datetime:
    """The moment an ISO 8601 string with a UTC offset (or Z) names; OptionError if it is not one.

    A time without an offset is refused: a photo's local clock time is ambiguous by hours,
    which moves the sun by tens of degrees.
    """
    text = str(time_iso8601).strip()
    if text.endswith(("Z", "z")):
        text = text[:-1] + "+00:00"
    try:
        moment = datetime.fromisoformat(text)
    except ValueError:
        raise OptionError(
            f"time {time_iso8601!r} is not an ISO 8601 date and time; expected e.g. {TIME_FORMAT_EXAMPLE} "
            f"(local time with its UTC offset) or 2013-09-24T17:10:00Z"
        ) from None
    if moment.tzinfo is None or moment.utcoffset() is None:
        raise OptionError(
            f"time {time_iso8601!r} has no UTC offset; expected e.g. {TIME_FORMAT_EXAMPLE} or 2013-09-24T17:10:00Z"
        )
    return moment


def _check_coordinate(name: str, value, limit: float) -> float:
    """A latitude or longitude as a float, or OptionError if it is not a number within +-limit."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise OptionError(f"{name} {value!r} is not a number (degrees, -{limit:g}..{limit:g})") from None
    if not math.isfinite(number) or not -limit <= number <= limit:
        raise OptionError(f"{name} {value!r} is out of range: expected -{limit:g}..{limit:g} degrees")
    return number


def sun_zenith_azimuth_deg(
    time_iso8601: str, lat_deg: float, lon_deg: float, altitude_m: float = 0.0, *, refraction: bool = True
) -> tuple[float, float]:
    """The sun's (zenith, compass azimuth) in degrees at a time and place, by NREL SPA (pvlib spa_python).

    `time_iso8601` must carry its UTC offset (e.g. 2013-09-24T13:10:00-04:00); latitude is
    -90..90 (north positive), longitude -180..180 (east positive). With `refraction` (the
    default) the zenith is the apparent one; without it, the geometric one.
    """
    moment = parse_time_with_offset(time_iso8601)
    latitude = _check_coordinate("latitude", lat_deg, 90.0)
    longitude = _check_coordinate("longitude", lon_deg, 180.0)
    try:
        altitude = float(altitude_m)
    except (TypeError, ValueError):
        raise OptionError(f"altitude {altitude_m!r} is not a number (metres)") from None
    if not math.isfinite(altitude):
        raise OptionError(f"altitude {altitude_m!r} is not a finite number of metres")
    import pandas as pd  # pvlib's own dependency; imported here to keep `import fit` light
    from pvlib.solarposition import spa_python

    times = pd.DatetimeIndex([pd.Timestamp(moment)])
    position = spa_python(times, latitude, longitude, altitude=altitude)
    zenith_column = "apparent_zenith" if refraction else "zenith"
    return float(position[zenith_column].iloc[0]), float(position["azimuth"].iloc[0])
