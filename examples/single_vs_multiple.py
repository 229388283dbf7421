"""Single scattering only (left) against all orders (right), at one exposure.

    .venv/bin/python examples/single_vs_multiple.py [--size bruneton|small] [--out examples/images] [--exr]

Two table sets from the same parameters: orders = 1 (single Rayleigh and Mie scattering; the
irradiance table, which holds sky light only, is zero, so the ground is lit by the sun alone)
and orders = 4. Both halves share one exposure. What to look for: multiple scattering brightens
the whole sky by some tens of percent, most in the blue of the sky far from the sun and in the
twilight, and it adds the sky's light to the sun's on the ground (bluer and brighter in the
lower part of the view, the sun being low). At twilight, single scattering leaves the Earth's
shadow rising opposite the sun black; multiple scattering fills it with a blue-grey glow under
the pink of the sunlit upper air (the "belt of Venus"). Writes single_vs_multiple.png (two
200x200 equisolid fisheyes, 180 deg, pointed 20 deg above the horizon opposite the sun, the sun
20 deg above the horizon behind the camera) and single_vs_multiple_twilight.png (the same with
the sun 4 deg below the horizon) to --out.
"""

from __future__ import annotations

import math

from example_support import example_arguments, save  # noqa: E402  (sets the import path)

from atmos_warp.cache import cached_tables  # noqa: E402
from atmos_warp.parameters import earth  # noqa: E402
from atmos_warp.cameras import Camera  # noqa: E402
from render.image import render_single_vs_multiple  # noqa: E402


def main() -> None:
    args = example_arguments(__doc__)
    parameters = earth()
    single = cached_tables(parameters, args.size, 1)
    multiple = cached_tables(parameters, args.size, 4)
    camera = Camera("fisheye-equisolid", 200, 200, 180.0, yaw_deg=90.0, pitch_deg=20.0)
    for name, sun_zenith_deg in (("single_vs_multiple", 70.0), ("single_vs_multiple_twilight", 94.0)):
        comparison = render_single_vs_multiple(
            single,
            multiple,
            camera,
            camera_altitude_m=10.0,
            sun_zenith_rad=math.radians(sun_zenith_deg),
            sun_azimuth_rad=math.radians(270.0),
        )
        save(comparison.side_by_side, args.out, name, args.exr)
        gain = comparison.multiple.rgb.sum() / max(comparison.single.rgb.sum(), 1e-30)
        print(f"  sun zenith {sun_zenith_deg:g} deg: all orders / single scattering = {gain:.2f} (sum of the image)")


if __name__ == "__main__":
    main()
