"""The sun's energy in an equirect map: the map's sun irradiance over the physical one.

    .venv/bin/python benchmarks/sun_energy_benchmark.py [--positions 12] [--size small]

For random sun positions (zenith 20-80 deg, any azimuth) and three map sizes, the map's sun
irradiance, sum over pixels of (L with the disc - L without) x the pixel's solid angle, at
550 nm, over E_sun T(ground -> sun) read from the transmittance table. Prints the smallest and
largest ratio per size (1 is right). BENCHMARKS.md has the figures before issue 11 (this
script at commit cee8ceb, where the disc was widened to a pixel) and after.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPOSITORY))
os.environ.setdefault("WARP_CACHE_PATH", str(REPOSITORY / ".warp_cache"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--positions", type=int, default=12)
    parser.add_argument("--size", default="small", help="table size (default small)")
    args = parser.parse_args()

    import numpy as np

    from atmos_warp.cameras import Camera
    from atmos_warp.lookups import TableLookup
    from atmos_warp.parameters import earth
    from atmos_warp.precompute import precompute_tables
    from render.image import render_image

    tables = precompute_tables(earth(), args.size, 4)
    lookup = TableLookup(tables)
    green = list(tables.parameters.wavelengths_nm).index(550.0)
    rng = np.random.default_rng(5)
    print(f"{'map':>12}  map sun / physical sun, {args.positions} random positions")
    for width, height in ((256, 128), (1024, 512), (2048, 1024)):
        camera = Camera("equirect", width, height)
        solid_angles = camera.solid_angle_per_pixel()
        ratios = []
        for _ in range(args.positions):
            zenith, azimuth = rng.uniform(math.radians(20), math.radians(80)), rng.uniform(0, 2 * math.pi)
            with_sun = render_image(tables, camera, sun_zenith_rad=zenith, sun_azimuth_rad=azimuth)
            without = render_image(tables, camera, sun_zenith_rad=zenith, sun_azimuth_rad=azimuth, include_sun_disc=False)
            in_the_map = np.einsum("hwc,hw->c", (with_sun.radiance - without.radiance).astype(np.float64), solid_angles)[green]
            transmittance = lookup.transmittance(np.array([tables.parameters.bottom_radius_m]), np.array([math.cos(zenith)]))[0][green]
            ratios.append(in_the_map / (tables.parameters.solar_irradiance_w_m2_nm[green] * transmittance))
        print(f"{width:>5} x {height:<5}  {min(ratios):.4f} .. {max(ratios):.4f}")


if __name__ == "__main__":
    main()
