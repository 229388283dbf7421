"""`atmos-warp fit`: atmosphere parameters from sky samples (CSV) or photographs.

Heavy imports (JAX, optimistix, Warp) happen inside the handler, so the parser stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from atmos_warp.errors import OptionError

from .plausibility import PRIORS

DEFAULT_FREE = "rayleigh_scale_height_m,mie_scale_height_m,mie_scattering_per_m,mie_extinction_per_m,mie_phase_g,ground_albedo"


def _parse_pixel(text: str) -> tuple[float, float]:
    try:
        col, row = (float(part) for part in text.split(","))
    except ValueError:
        raise OptionError(f"--sun-pixel {text!r}: expected COL,ROW (pixels from the top-left corner)") from None
    return col, row


def _per_photo(values: list | None, name: str, n_photos: int) -> list:
    """An option given once per photo (or never)."""
    values = values or []
    if values and len(values) != n_photos:
        raise OptionError(f"{name} was given {len(values)} times for {n_photos} photo(s); give it once per photo")
    return values or [None] * n_photos


def photo_samples(args: argparse.Namespace) -> tuple[list, list]:
    """Sky samples of every --photo (one group each), and the PhotoSamples for the residual images."""
    from render.cameras import Camera
    from render.image_io import read_image

    from .photo import photo_to_samples, save_mask_png
    from .samples import concatenate

    n = len(args.photo)
    pixels = _per_photo(args.sun_pixel, "--sun-pixel", n)
    zeniths = _per_photo(args.sun_zenith, "--sun-zenith", n)
    azimuths = _per_photo(args.sun_azimuth, "--sun-azimuth", n)
    times = _per_photo(args.time, "--time", n)
    masks = _per_photo(args.mask, "--mask", n)
    results = []
    for index, path in enumerate(args.photo):
        image = read_image(path)
        height, width = image.rgb.shape[:2]
        camera = Camera(args.camera, width, height, fov_deg=args.fov, yaw_deg=args.yaw, pitch_deg=args.pitch, roll_deg=args.roll)
        result = photo_to_samples(
            image,
            camera,
            sun_pixel=_parse_pixel(pixels[index]) if pixels[index] else None,
            sun_zenith_deg=zeniths[index],
            sun_azimuth_deg=azimuths[index],
            time=times[index],
            lat=args.lat,
            lon=args.lon,
            heading_deg=args.heading,
            user_mask=masks[index],
            n_samples=args.samples_per_photo,
            altitude_m=args.altitude_m,
            group=index,
            photo_name=str(path),
        )
        print(
            f"[atmos-warp] {path}: sun at zenith {result.sun_zenith_deg:.2f} deg ({result.sun_source}); "
            f"{int(result.sky_mask.sum())} sky pixels, {len(result.samples)} samples; masked: "
            + ", ".join(f"{reason} {count}" for reason, count in result.reasons.items() if count),
            file=sys.stderr,
        )
        mask_png = args.output.with_name(f"{args.output.stem}.mask{index if n > 1 else ''}.png")
        save_mask_png(mask_png, result, image.rgb)
        results.append((result, image, camera))
    return concatenate([r[0].samples for r in results]), results


def _check_sun_within_tables(samples, parameters) -> None:
    """The tables cover sun zenith angles up to acos(mu_s_min); a fit cannot use samples beyond."""
    import math

    import numpy as np

    limit = math.degrees(math.acos(parameters.mu_s_min))
    beyond = np.flatnonzero(np.asarray(samples.sun_zenith_deg) > limit)
    if beyond.size:
        raise OptionError(
            f"sample {beyond[0]}: sun_zenith_deg = {samples.sun_zenith_deg[beyond[0]]:g} is below mu_s_min; "
            f"valid range is [0, {limit:.2f}] (acos(mu_s_min) of the parameters)"
        )


def command_fit(args: argparse.Namespace) -> None:
    from atmos_warp.atomic_io import ensure_writable_folder
    from atmos_warp.cli import load_parameters
    from atmos_warp.parameters import AtmosphereParameters

    if bool(args.samples) == bool(args.photo):
        raise OptionError("give sky samples (SAMPLES.csv ...) or --photo PHOTO, not both and not neither")
    if args.photo and not args.camera:
        raise OptionError("--photo needs --camera (equirect, fisheye-equidistant, fisheye-equisolid or pinhole)")
    if not args.evaluate and args.output is None:
        raise OptionError("-o FITTED.json is required (or --evaluate to print the loss and gradient)")
    if args.output is not None:
        ensure_writable_folder(args.output)
    free = [name.strip() for name in args.free.split(",") if name.strip()]
    relative = args.relative or bool(args.photo)
    if args.photo:
        if args.output is None:
            args.output = Path("fit.json")
        samples, photos = photo_samples(args)
    else:
        from .samples import concatenate, read_samples_csv

        samples = concatenate([read_samples_csv(path, group=index) for index, path in enumerate(args.samples)])
        photos = []
    if args.params is None and args.preset is None and samples.wavelengths_nm is not None:
        from atmos_warp.parameters import earth

        # Spectral samples: start from the Earth at exactly their wavelengths.
        initial: AtmosphereParameters = earth(samples.wavelengths_nm)
    else:
        initial = load_parameters(args)
    _check_sun_within_tables(samples, initial)
    from .solve import evaluate_loss_and_gradient, fit_atmosphere

    if args.evaluate:
        loss, gradient = evaluate_loss_and_gradient(
            samples, initial, free, relative, sizes=args.table_size, orders=args.orders,
            white_balance=args.white_balance, prior=args.prior,
        )
        print(json.dumps({"loss": loss, "gradient": gradient}, indent=2))
        return
    from .report import write_fit_outputs

    def progress(step: int, loss: float, seconds: float) -> None:
        if not args.quiet:
            print(f"[atmos-warp] fit step {step}: loss {loss:.6g} ({seconds:.1f} s)", file=sys.stderr, flush=True)

    result = fit_atmosphere(
        samples,
        initial,
        free,
        relative,
        sizes=args.table_size,
        orders=args.orders,
        max_steps=args.max_steps,
        progress=progress,
        white_balance=args.white_balance,
        prior=args.prior,
    )
    written = write_fit_outputs(args.output, result, samples, photo=photos or None)
    print(
        f"fit {'converged' if result.converged else 'did NOT converge'} in {result.steps} steps ({result.wall_s:.1f} s): "
        f"loss {result.loss_initial:.4g} -> {result.loss_final:.4g}; {result.message}",
        file=sys.stderr,
    )
    paths = written.values() if isinstance(written, dict) else written
    for path in paths:
        print(f"  wrote {path}", file=sys.stderr)
    from .plausibility import implausible_summary

    implausible = implausible_summary(json.loads(written["report"].read_text()))
    if implausible:
        print(f"  note: outside the ranges of clear Earth skies: {implausible} (see 'plausibility' in the report)", file=sys.stderr)
    if not result.converged:
        raise SystemExit(3)


def add_subcommands(commands) -> None:
    from atmos_warp.cli import add_parameters_options

    p = commands.add_parser("fit", help="fit atmosphere parameters to sky samples (CSV) or photos")
    p.add_argument("samples", nargs="*", type=Path, help="sky samples CSV file(s), each one group (one sun, one exposure)")
    add_parameters_options(p)
    p.add_argument("--free", default=DEFAULT_FREE, help=f"parameters to fit, by JSON key (default {DEFAULT_FREE})")
    p.add_argument("--relative", action="store_true", help="the colours have an unknown scale (photos: always)")
    p.add_argument("--white-balance", action="store_true", help="also fit a gain per colour channel (photos)")
    p.add_argument(
        "--prior", choices=PRIORS, default="none",
        help="'earth': keep the free scale heights, g and albedo inside the ranges clear Earth skies show "
        "(no pull inside them; see fit/plausibility.py). Default none",
    )
    p.add_argument("--photo", action="append", type=Path, help="a photo (EXR linear, PNG/JPEG sRGB); repeat for several")
    p.add_argument("--camera", choices=("equirect", "fisheye-equidistant", "fisheye-equisolid", "pinhole"))
    p.add_argument("--fov", type=float, help="field of view in degrees (pinhole: horizontal; fisheye: across the image)")
    p.add_argument("--yaw", type=float, default=0.0, help="camera heading (compass, degrees)")
    p.add_argument("--pitch", type=float, default=0.0, help="camera elevation (degrees)")
    p.add_argument("--roll", type=float, default=0.0, help="camera roll (degrees)")
    p.add_argument("--sun-pixel", action="append", help="COL,ROW of the sun's centre (per photo)")
    p.add_argument("--sun-zenith", action="append", type=float, help="sun zenith in degrees (per photo)")
    p.add_argument("--sun-azimuth", action="append", type=float, help="sun azimuth in the camera's world frame, degrees (per photo)")
    p.add_argument("--time", action="append", help="ISO 8601 time with UTC offset (per photo), with --lat, --lon, --heading")
    p.add_argument("--lat", type=float, help="latitude in degrees")
    p.add_argument("--lon", type=float, help="longitude in degrees (east positive)")
    p.add_argument("--heading", type=float, help="compass heading of the camera's zero azimuth / forward axis")
    p.add_argument("--mask", action="append", help="user mask image (white = sky), per photo")
    p.add_argument("--altitude-m", type=float, default=0.0, help="observer altitude in m (photos)")
    p.add_argument("--samples-per-photo", type=int, default=500, help="sky samples drawn from each photo (default 500)")
    p.add_argument("--table-size", default="small", help="table sizes of the model during the fit (default small)")
    p.add_argument("--orders", type=int, default=4, help="scattering orders (default 4)")
    p.add_argument("--max-steps", type=int, default=100, help="optimizer steps at most (default 100)")
    p.add_argument("--evaluate", action="store_true", help="print the loss and its gradient at the start, as JSON; no fit")
    p.add_argument("-o", "--output", type=Path, help="FITTED.json (report and plots beside it)")
    p.set_defaults(handler=command_fit)
