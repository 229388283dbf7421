"""A sunset: the whole sky as an equirect panorama, and the sun setting over the sea.

    .venv/bin/python examples/sunset_panorama.py [--size bruneton|small] [--out examples/images] [--exr]

The sun 88 deg from the zenith (2 deg above the horizon) in the west. What to look for: the
orange-red horizon under the sun (its light crosses ~40 air masses; the blue is scattered out of
the beam on the way), the pale yellow glow around it, a zenith still blue but darker, the pink
to purple band low in the east (sunlight reddened by the long path, scattered back towards us),
and over the sea the sky mirrored through Fresnel's law, brightest at grazing angles, with the
sun's glitter path (a rough sea: Beckmann slopes of rms 0.1) stretching from the horizon.
Writes sunset_panorama.png and sunset_over_sea.png to --out.
"""

from __future__ import annotations

import math

from example_support import example_arguments, save  # noqa: E402  (sets the import path)

from atmos_warp.cache import cached_tables  # noqa: E402
from atmos_warp.parameters import earth  # noqa: E402
from atmos_warp.cameras import Camera  # noqa: E402
from render.image import render_image  # noqa: E402
from atmos_warp.image_io import auto_exposure  # noqa: E402

SUN_ZENITH_DEG = 88.0
SUN_AZIMUTH_DEG = 270.0


def main() -> None:
    args = example_arguments(__doc__)
    tables = cached_tables(earth(), args.size, 4)
    sun = dict(sun_zenith_rad=math.radians(SUN_ZENITH_DEG), sun_azimuth_rad=math.radians(SUN_AZIMUTH_DEG))

    # The full sphere, north at the left and right edges, the sun (west) at three quarters of
    # the width; the upper half of the picture is the sky, the lower half the ground.
    panorama = render_image(tables, Camera("equirect", 400, 200), camera_altitude_m=10.0, **sun)
    save(panorama, args.out, "sunset_panorama", args.exr)

    # Facing the sun from a beach, 5 m above a calm sea.
    # The glint outshines the sky; the exposure is set on the sky above the horizon (the upper
    # half of the frame), so that the glitter path clips, as in a photograph.
    sea = Camera("pinhole", 400, 225, 60.0, yaw_deg=SUN_AZIMUTH_DEG, pitch_deg=3.0)
    result = render_image(tables, sea, camera_altitude_m=5.0, ground="water", **sun)
    sky_exposure = auto_exposure(result.rgb[: sea.height // 2], percentile=99.9)
    save(result, args.out, "sunset_over_sea", args.exr, exposure=sky_exposure)


if __name__ == "__main__":
    main()
