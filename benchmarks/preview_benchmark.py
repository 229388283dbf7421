"""Benchmark of the real-time OpenGL preview (render/preview/): offscreen frames per second.

    .venv/bin/python benchmarks/preview_benchmark.py [--size bruneton|small] [--frames 30]
        [--width 800] [--height 600] [--render-scales 1 0.75 0.5] [--wavelengths 3] [--json out.json]

Two views at 800x600 output, offscreen (EGL; on a machine without a GPU, Mesa's llvmpipe on the
CPU), each at every render scale given (default 1, 0.75 and 0.5), against a target of 30 frames
per second:

* `ground`: from 10 m above the ground, looking level towards the Sun's azimuth with a 90 deg
  horizontal field of view, so half the pixels are sky (GetSkyRadiance) and half ground (the
  irradiance and two scattering lookups of GetSkyRadianceToPoint), the Sun 70 deg from the
  zenith;
* `space`: the whole planet from 2.5 planet radii from its centre (the viewer's default view),
  50 deg field of view: day side, night side, the limb, and empty space.

`render_scale` s shades round(800 s) x round(600 s) pixels and upscales them bilinearly to the
800x600 output (see render/preview/); 1 shades every output pixel (offscreen frames' default),
0.5 is the interactive viewer's default.

Prints one table (stage, size, scale, seconds, ratio). Per view: `setup` is the first frame (EGL
context, table upload, shader compilation; ratio n/a), then per render scale `frame`, the mean
seconds per frame over --frames frames with the Sun turning in azimuth from frame to frame (so
nothing is cached between frames), its ratio fps / 30 (>= 1 meets the target), and the CPU
seconds the process used per frame (llvmpipe's threads included: on a shared machine the
wall-clock rate depends on the other load, the CPU time much less). The frame time includes
the draw and reading the frame back to numpy, as `render_preview_frame` times it.

Tables: Bruneton's sizes (--size bruneton, the default) from the table cache
(atmos_warp.cache.cached_tables, computed once if absent), or --size small, of Bruneton's Earth
at --wavelengths N: 3 (the default, his 680, 550, 440 nm: one channel group) or N evenly spaced
from 400 to 680 nm (ceil(N / 3) channel groups, each shaded like a 3-wavelength frame).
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
RENDER_SCALES = (1.0, 0.75, 0.5)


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


def measure(params, tables: dict, view: dict, width: int, height: int, n_frames: int,
            render_scales=RENDER_SCALES) -> dict:
    """{'setup_s', 'gl_renderer', 'gl_version', 'scales': {scale: {'frame_s', 'fps', 'cpu_s', ...}}}."""
    from render import preview

    def sun(i: int):
        return preview.sun_direction_from_angles(SUN_ZENITH_DEG, 135.0 + 360.0 * i / n_frames)

    start = time.perf_counter()
    scales = {}
    with preview.PreviewRenderer(params, tables, width=width, height=height) as renderer:
        first = renderer.render(sun_direction=sun(0), **view)
        setup = time.perf_counter() - start
        info = renderer.gl_info()
        for scale in render_scales:
            renderer.render(sun_direction=sun(0), render_scale=scale, **view)  # the framebuffers of this size
            start, cpu_start = time.perf_counter(), time.process_time()
            for i in range(n_frames):
                frame = renderer.render(sun_direction=sun(i), render_scale=scale, **view)
            seconds = (time.perf_counter() - start) / n_frames
            cpu = (time.process_time() - cpu_start) / n_frames
            assert first.shape == frame.shape == (height, width, 3)
            shaded = preview.internal_size(width, height, scale)
            scales[float(scale)] = {"frame_s": seconds, "fps": 1.0 / seconds, "cpu_s": cpu,
                                    "shaded_size": list(shaded), "mean_level": float(frame.mean())}
    return {"setup_s": setup, "gl_renderer": info["RENDERER"], "gl_version": info["VERSION"], "scales": scales}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", default="bruneton", help="table sizes (bruneton, small, ...)")
    parser.add_argument("--frames", type=int, default=30, help="timed frames per view and scale (after one untimed)")
    parser.add_argument("--width", type=int, default=800)
    parser.add_argument("--height", type=int, default=600)
    parser.add_argument("--render-scales", type=float, nargs="+", default=list(RENDER_SCALES),
                        help="render scales to time, each in (0, 1] (default 1 0.75 0.5)")
    parser.add_argument("--wavelengths", type=int, default=3,
                        help="3 (680, 550, 440 nm, the default) or N evenly spaced over 400-680 nm")
    parser.add_argument("--json", type=Path, help="also write the results as JSON")
    args = parser.parse_args()
    if args.frames < 1:
        parser.error(f"--frames {args.frames} must be >= 1")
    if not 1 <= args.wavelengths <= 100:
        parser.error(f"--wavelengths {args.wavelengths} is out of range: valid 1..100")

    from atmos_warp.cache import cached_tables
    from atmos_warp.errors import OptionError
    from atmos_warp.parameters import earth
    from render import preview

    try:
        for scale in args.render_scales:
            preview.checked_render_scale(scale)
    except OptionError as error:
        parser.error(str(error))
    available, info = preview.gl_context_available()
    if not available:
        sys.exit(f"no offscreen OpenGL context can be created here: {info}")
    import numpy as np

    parameters = earth() if args.wavelengths == 3 else earth(tuple(np.linspace(400.0, 680.0, args.wavelengths)))
    start = time.perf_counter()
    tables = cached_tables(parameters, args.size, 4)
    tables_s = time.perf_counter() - start
    mapping = {key: getattr(tables, key) for key in preview.TABLE_KEYS}
    sizes = tables.sizes
    shape = (f"{sizes.scattering_r}x{sizes.scattering_mu}x{sizes.scattering_nu}x{sizes.scattering_mu_s}")
    print(f"GL: {info}; tables {args.size} (scattering {shape}, {parameters.n_wavelengths} wavelengths, "
          f"{tables_s:.1f} s to load or compute); "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} before")

    image = f"{args.width}x{args.height} {args.size}"
    rows = [("stage", "size", "scale", "seconds", "ratio")]
    results = {}
    for name, view in views(parameters.bottom_radius_m):
        timings = measure(parameters, mapping, view, args.width, args.height, args.frames, args.render_scales)
        results[name] = timings
        rows.append((f"{name} setup", image, "", f"{timings['setup_s']:.3f}",
                     "n/a (first frame: context, upload, compile)"))
        for scale, timing in timings["scales"].items():
            shaded = "x".join(str(n) for n in timing["shaded_size"])
            rows.append((f"{name} frame", image, f"{scale:g} ({shaded})", f"{timing['frame_s']:.4f}",
                         f"{timing['fps'] / TARGET_FPS:.2f} ({timing['fps']:.1f} fps of {TARGET_FPS:g}; "
                         f"{1e3 * timing['cpu_s']:.0f} ms CPU)"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip())
    if args.json:
        args.json.write_text(json.dumps({"size": args.size, "wavelengths": args.wavelengths, "width": args.width,
                                         "height": args.height,
                                         "target_fps": TARGET_FPS, "frames": args.frames,
                                         "render_scales": args.render_scales, "results": results}, indent=2))


if __name__ == "__main__":
    main()
