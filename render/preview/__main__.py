"""Real-time OpenGL preview of a precomputed atmosphere: offscreen frames, a benchmark, a viewer.

The command line of render.preview (`python -m render.preview view|frame|bench PARAMS ...`).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import AtmosphereParameters

from ._camera import sun_direction_from_angles
from ._offscreen import preview_frame_rate, render_preview_frame
from ._shading import DEFAULT_EXPOSURE
from ._viewer import VIEWER_RENDER_SCALE, run_viewer

def _load_tables_npz(path) -> dict[str, np.ndarray]:
    path = Path(path)
    try:
        with np.load(path) as data:
            return {key: np.asarray(data[key]) for key in data.files}
    except FileNotFoundError:
        raise InputFileError(f"tables file {path} does not exist") from None
    except (OSError, ValueError) as error:
        raise InputFileError(f"tables file {path} cannot be read as .npz: {error}") from None


def _callable_from_name(name: str) -> Callable:
    module_name, _, attribute = name.partition(":")
    if not attribute:
        raise OptionError(f"--reload {name!r} must be module:function")
    return getattr(importlib.import_module(module_name), attribute)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m render.preview", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p):
        p.add_argument("params", help="parameters JSON")
        p.add_argument("--tables", help="tables .npz (docs/conventions.md)")
        p.add_argument("--width", type=int, default=800)
        p.add_argument("--height", type=int, default=600)
        p.add_argument("--exposure", type=float, default=DEFAULT_EXPOSURE)
        p.add_argument("--fov-deg", type=float, default=60.0)
        p.add_argument("--sun-zenith-deg", type=float, default=60.0)
        p.add_argument("--sun-azimuth-deg", type=float, default=135.0)
        p.add_argument("--render-scale", type=float, default=None,
                       help=f"shade at this share of the resolution and upscale (default: 1 offscreen, "
                            f"{VIEWER_RENDER_SCALE:g} in the window)")

    view = sub.add_parser("view", help="interactive window")
    common(view)
    view.add_argument("--reload", help="module:function turning parameters into tables (default: re-read --tables)")
    view.add_argument("--close-after-s", type=float)
    view.add_argument("--screenshot")
    frame = sub.add_parser("frame", help="one offscreen frame to a PNG")
    common(frame)
    frame.add_argument("output", help="PNG path")
    frame.add_argument("--camera-m", type=float, nargs=3, default=(0.0, 0.0, 1000.0))
    frame.add_argument("--look-at-m", type=float, nargs=3, default=(100e3, 0.0, 1000.0))
    bench = sub.add_parser("bench", help="offscreen frames per second")
    common(bench)
    bench.add_argument("--frames", type=int, default=20)
    args = parser.parse_args(argv)

    params = AtmosphereParameters.load(args.params)
    if args.command == "view":
        if args.reload:
            reload_tables = _callable_from_name(args.reload)
        elif args.tables:
            reload_tables = lambda _params: _load_tables_npz(args.tables)  # noqa: E731
        else:
            raise OptionError("view needs --tables or --reload")
        result = run_viewer(args.params, reload_tables, fov_deg=args.fov_deg,
                            sun_zenith_deg=args.sun_zenith_deg, sun_azimuth_deg=args.sun_azimuth_deg,
                            width=args.width, height=args.height, exposure=args.exposure,
                            close_after_s=args.close_after_s, screenshot_path=args.screenshot,
                            render_scale=VIEWER_RENDER_SCALE if args.render_scale is None else args.render_scale)
        print(f"viewer: {result['frames']:.0f} frames, {result['fps']:.1f} fps, {result['render_ms']:.1f} ms/frame")
        return 0
    if not args.tables:
        raise OptionError(f"{args.command} needs --tables")
    tables = _load_tables_npz(args.tables)
    offscreen_scale = 1.0 if args.render_scale is None else args.render_scale
    sun = sun_direction_from_angles(args.sun_zenith_deg, args.sun_azimuth_deg)
    if args.command == "frame":
        image, seconds = render_preview_frame(params, tables, camera_position_m=args.camera_m,
                                              look_at_m=args.look_at_m, fov_deg=args.fov_deg, sun_direction=sun,
                                              width=args.width, height=args.height, exposure=args.exposure,
                                              render_scale=offscreen_scale)
        from PIL import Image

        Image.fromarray(image).save(args.output)
        print(f"{args.output}: {args.width}x{args.height}, {1e3 * seconds:.1f} ms")
        return 0
    fps = preview_frame_rate(params, tables, n_frames=args.frames, sun_zenith_deg=args.sun_zenith_deg,
                             width=args.width, height=args.height, exposure=args.exposure,
                             fov_deg=args.fov_deg, render_scale=offscreen_scale)
    print(f"{fps:.2f} frames per second at {args.width}x{args.height} (render scale {offscreen_scale:g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
