"""The Earth from space: the whole planet from 20,000 km, and the limb from a low orbit.

    .venv/bin/python examples/planet_from_orbit.py [--size bruneton|small] [--out examples/images] [--exr]

A camera above the atmosphere sees each ray from where it enters the air; rays that miss it see
black space. Nothing here is a special case of the renderer: the day side (an ocean planet: the
sea mirrors the sky through Fresnel's law, under a blue veil of Rayleigh light that brightens
towards the limb, where the path through the air is longer, and the sun's glint), the terminator
reddening into the night side, which is black but for the twilight the atmosphere still
scatters, and the thin glow of the limb, all come from the same lookups.
Writes to --out:
* planet_from_orbit.png: from 20,000 km, the sun 60 deg from the vertical of the point below
  the camera (a gibbous planet, the glint where the sea mirrors the sun);
* limb_from_low_orbit.png: an orbital sunset, 400 km up, looking east along the horizon
  (19.7 deg below the horizontal there) with the sun 1.7 deg above the planet's limb: the
  sunlight that grazes the limb has crossed the lower atmosphere twice and lights an orange
  band along it, under the blue of the upper air.
"""

from __future__ import annotations

import math

from example_support import example_arguments, save  # noqa: E402  (sets the import path)

from atmos_warp.cache import cached_tables  # noqa: E402
from atmos_warp.parameters import earth  # noqa: E402
from atmos_warp.cameras import Camera  # noqa: E402
from render.image import render_image  # noqa: E402


def main() -> None:
    args = example_arguments(__doc__)
    parameters = earth()
    tables = cached_tables(parameters, args.size, 4)
    radius = parameters.bottom_radius_m

    # 20,000 km from the planet centre, straight above the origin, looking down (image up =
    # north, right = east); the planet's disc spans 2 asin(6360 / 20000) = 37 deg of the 45.
    # The sun in the east, 60 deg from the vertical of the origin; the ground is a sea.
    whole_planet = Camera("pinhole", 400, 400, 45.0, yaw_deg=0.0, pitch_deg=-90.0)
    result = render_image(
        tables,
        whole_planet,
        camera_position_m=(0.0, 0.0, 20_000e3 - radius),
        sun_zenith_rad=math.radians(60.0),
        sun_azimuth_rad=math.radians(90.0),
        ground="water",
    )
    save(result, args.out, "planet_from_orbit", args.exr)

    # 400 km up, looking east at the horizon, which lies acos(R / (R + 400 km)) = 19.7 deg below
    # the horizontal there; the sun in the east, 18 deg below the horizontal (zenith 108 deg),
    # so 1.7 deg above the limb.
    horizon_dip = math.degrees(math.acos(radius / (radius + 400e3)))
    limb = Camera("pinhole", 400, 200, 60.0, yaw_deg=90.0, pitch_deg=-horizon_dip + 6.0)
    result = render_image(
        tables, limb, camera_altitude_m=400e3, sun_zenith_rad=math.radians(108.0), sun_azimuth_rad=math.radians(90.0)
    )
    save(result, args.out, "limb_from_low_orbit", args.exr)


if __name__ == "__main__":
    main()
