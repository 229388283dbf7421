"""Benchmark of the image renderer (render/image.py): seconds per image and per stage.

    .venv/bin/python benchmarks/render_benchmark.py [--size bruneton|small] [--repeats 3] [--json out.json]

Two images, each against a target of 1 s on this machine (Warp's CPU backend):

* `panorama`: a 1024x512 equirect panorama from 10 m above the ground, the sun 60 deg from the
  zenith (half sky, half ground: both pixel kinds);
* `planet`: a 1024x1024 pinhole view of the whole planet from 20,000 km (ground, limb, space).

Prints one table (stage, size, seconds, ratio): per image the total and its stages
(`directions`: the camera's pixel directions and the sun's share of each pixel in numpy; `upload`: the
tables to Warp arrays, once per table set; `kernel`: the Warp launch; `color`: spectral to linear
sRGB); the ratio of a total is to the target, of a stage its share of the total. Times are the
best of --repeats runs after one warm-up run (kernel compilation and the upload excluded).
The tables come from the table cache (atmos_warp.cache), computed once if absent.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPOSITORY))
os.environ.setdefault("WARP_CACHE_PATH", str(REPOSITORY / ".warp_cache"))

TARGET_S = 1.0


def scenes(radius_m: float) -> list[tuple[str, object, dict]]:
    from atmos_warp.cameras import Camera

    return [
        (
            "panorama",
            Camera("equirect", 1024, 512),
            dict(camera_altitude_m=10.0, sun_zenith_rad=math.radians(60.0), sun_azimuth_rad=math.radians(135.0)),
        ),
        (
            "planet",
            Camera("pinhole", 1024, 1024, 45.0, pitch_deg=-90.0),
            dict(camera_position_m=(0.0, 0.0, 20_000e3 - radius_m), sun_zenith_rad=math.radians(60.0), sun_azimuth_rad=math.radians(90.0)),
        ),
    ]


def measure(tables, camera, options: dict, repeats: int) -> dict:
    from render.image import render_image

    render_image(tables, camera, **options)  # compile or load the kernel, upload the tables
    best = None
    for _ in range(repeats):
        start = time.perf_counter()
        result = render_image(tables, camera, **options)
        total = time.perf_counter() - start
        if best is None or total < best["total"]:
            best = {"total": total, **result.seconds}
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", default="bruneton", help="table sizes (bruneton, small, ...)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="also write the results as JSON")
    args = parser.parse_args()

    from atmos_warp.cache import cached_tables
    from atmos_warp.parameters import earth

    parameters = earth()
    tables = cached_tables(parameters, args.size, 4)
    rows = [("stage", "size", "seconds", "ratio")]
    results = {}
    for name, camera, options in scenes(parameters.bottom_radius_m):
        timings = measure(tables, camera, options, args.repeats)
        results[name] = timings
        image = f"{camera.width}x{camera.height}"
        rows.append((f"{name} total", f"{image} {args.size}", f"{timings['total']:.3f}", f"{timings['total'] / TARGET_S:.2f} of {TARGET_S:g} s"))
        for stage in ("directions", "upload", "kernel", "color"):
            rows.append((f"  {stage}", "", f"{timings[stage]:.3f}", f"{timings[stage] / timings['total']:.2f}"))
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    for row in rows:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths)))
    if args.json:
        args.json.write_text(json.dumps({"size": args.size, "target_s": TARGET_S, "results": results}, indent=2))


if __name__ == "__main__":
    main()
