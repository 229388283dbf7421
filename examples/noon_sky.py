"""A clear noon sky: the all-sky view of a fisheye pointed up, and a landscape view to the south.

    .venv/bin/python examples/noon_sky.py [--size bruneton|small] [--out examples/images] [--exr]

Bruneton's Earth (atmos_warp.parameters.earth), the sun 25 deg from the zenith in the south.
What to look for: a deep blue zenith that pales towards the horizon (the longer path through the
air scatters all wavelengths, and the blue is scattered away first), the bright white aureole of
the aerosols around the sun, and the grey ground (albedo 0.1) hazing into the horizon (aerial
perspective). The tables come from the table cache (computed once, ~75 s at Bruneton's size).
Writes noon_sky_allsky.png and noon_sky_south.png (and their EXRs with --exr) to --out.
"""

from __future__ import annotations

import math

from example_support import example_arguments, save  # noqa: E402  (sets the import path)

from atmos_warp.cache import cached_tables  # noqa: E402
from atmos_warp.parameters import earth  # noqa: E402
from atmos_warp.cameras import Camera  # noqa: E402
from render.image import render_image  # noqa: E402

SUN_ZENITH_DEG = 25.0
SUN_AZIMUTH_DEG = 180.0


def main() -> None:
    args = example_arguments(__doc__)
    tables = cached_tables(earth(), args.size, 4)
    sun = dict(sun_zenith_rad=math.radians(SUN_ZENITH_DEG), sun_azimuth_rad=math.radians(SUN_AZIMUTH_DEG))

    # An all-sky camera: equisolid fisheye, 180 deg across, looking straight up (the top of the
    # image is south, where the sun is; east is to the left, as on a sky chart seen from below).
    all_sky = Camera("fisheye-equisolid", 300, 300, 180.0, yaw_deg=0.0, pitch_deg=90.0)
    save(render_image(tables, all_sky, camera_altitude_m=2.0, **sun), args.out, "noon_sky_allsky", args.exr)

    # Looking south from a hill, 100 m up, 70 deg wide, the sun above the frame.
    south = Camera("pinhole", 400, 225, 70.0, yaw_deg=180.0, pitch_deg=15.0)
    save(render_image(tables, south, camera_altitude_m=100.0, **sun), args.out, "noon_sky_south", args.exr)


if __name__ == "__main__":
    main()
