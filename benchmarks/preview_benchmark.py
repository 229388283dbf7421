"""Benchmark of the real-time OpenGL preview (render/preview.py): offscreen frames per second.

    .venv/bin/python benchmarks/preview_benchmark.py [--size bruneton|small] [--frames 30]
        [--width 800] [--height 600] [--json out.json]

Two views at 800x600, offscreen (EGL; on a machine without a GPU, Mesa's llvmpipe on the CPU),
each against a target of 30 frames per second:

* `ground`: from 10 m above the ground, looking level towards the Sun's azimuth with a 90 deg
  horizontal field of view, so half the pixels are sky (GetSkyRadiance) and half ground (the
  irradiance and two scattering lookups of GetSkyRadianceToPoint), the Sun 70 deg from the
  zenith;
* `space`: the whole planet from 2.5 planet radii from its centre (the viewer's default view),
  50 deg field of view: day side, night side, the limb, and empty space.

Prints one table (stage, size, seconds, ratio). Per view: `setup` is the first frame (EGL
context, table upload, shader compilation; ratio n/a), `frame` the mean seconds per frame over
--frames frames with the Sun turning in azimuth from frame to frame (so nothing is cached
between frames), its ratio fps / 30 (>= 1 meets the target). The frame time includes pyrender's
draw and reading the frame back to numpy, as `render_preview_frame` times it.

Tables: Bruneton's sizes (--size bruneton, the default) from the table cache
(atmos_warp.cache.cached_tables, computed once if absent), or --size small.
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

TARGET_FPS = 30.0
SUN_ZENITH_DEG = 70.0


def views(radius_m: float) -> list[tuple[str, dict]]:
    import numpy as np

    centre = np.array([0.0, 0.0, -radius_m])
    azimuth = math.radians(135.0)
    ground_camera = np.array([0.0, 0.0, 10.0])
    level = np.array([math.sin(azimuth), math.cos(azimuth), 0.0])
    return [
        ("ground", dict(camera_position_m=ground_camera, look_at_m=ground_camera + 1e5 * level, fov_deg=90.0)),
        ("space", dict(camera_position_m=centre + 2.5 * radius_m * np.array([0.0, -0.94, 0.34]), look_at_m=centre,
                       fov_deg=50.0)),
    ]


def measure(params, tables: dict, view: dict, width: int, height: int, n_frames: int) -> dict:
    from render import preview

    def sun(i: int):
        return preview.sun_direction_from_angles(SUN_ZENITH_DEG, 135.0 + 360.0 * i / n_frames)

    start = time.perf_counter()
    with preview.PreviewRenderer(params, tables, width=width, height=height) as renderer:
        first = renderer.render(sun_direction=sun(0), **view)
        setup = time.perf_counter() - start
        info = renderer.gl_info()
        start = time.perf_counter()
        for i in range(n_frames):
            frame = renderer.render(sun_direction=sun(i), **view)
        seconds = (time.perf_counter() - start) / n_frames
    assert first.shape == frame.shape == (height, width, 3)
    return {"setup_s": setup, "frame_s": seconds, "fps": 1.0 / seconds, "mean_level": float(frame.mean()),
            "gl_renderer": info["RENDERER"], "gl_version": info["VERSION"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", default="bruneton", help="table sizes (bruneton, small, ...)")
    parser.add_argument("--frames", type=int, default=30, help="timed frames per view (after one untimed)")
    parser.add_argument("--width", type=int, default=800)
    parser.add_argument("--height", type=int, default=600)
    parser.add_argument("--json", type=Path, help="also write the results as JSON")
    args = parser.parse_args()
    if args.frames < 1:
        parser.error(f"--frames {args.frames} must be >= 1")

    from atmos_warp.cache import cached_tables
    from atmos_warp.parameters import earth
    from render import preview

    available, info = preview.gl_context_available()
    if not available:
        sys.exit(f"no offscreen OpenGL context can be created here: {info}")
    parameters = earth()
    start = time.perf_counter()
    tables = cached_tables(parameters, args.size, 4)
    tables_s = time.perf_counter() - start
    mapping = {key: getattr(tables, key) for key in preview.TABLE_KEYS}
    sizes = tables.sizes
    shape = (f"{sizes.scattering_r}x{sizes.scattering_mu}x{sizes.scattering_nu}x{sizes.scattering_mu_s}")
    print(f"GL: {info}; tables {args.size} (scattering {shape}, {tables_s:.1f} s to load or compute)")

    image = f"{args.width}x{args.height} {args.size}"
    rows = [("stage", "size", "seconds", "ratio")]
    results = {}
    for name, view in views(parameters.bottom_radius_m):
        timings = measure(parameters, mapping, view, args.width, args.height, args.frames)
        results[name] = timings
        rows.append((f"{name} setup", image, f"{timings['setup_s']:.3f}", "n/a (first frame: context, upload, compile)"))
        rows.append((f"{name} frame", image, f"{timings['frame_s']:.4f}",
                     f"{timings['fps'] / TARGET_FPS:.2f} ({timings['fps']:.1f} fps of {TARGET_FPS:g})"))
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    for row in rows:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip())
    if args.json:
        args.json.write_text(json.dumps({"size": args.size, "width": args.width, "height": args.height,
                                         "target_fps": TARGET_FPS, "frames": args.frames, "results": results},
                                        indent=2))


if __name__ == "__main__":
    main()
