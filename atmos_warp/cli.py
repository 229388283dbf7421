"""The `atmos-warp` command: the application layer over atmos_warp, fit and render.

This module and `atmos_warp.demo` are the only places that import all three packages (lazily,
so that `atmos-warp params` does not load JAX or OpenGL). User mistakes raise AtmosWarpError
subclasses; they are printed on one line and exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .errors import AtmosWarpError, OptionError
from .parameters import PRESETS, AtmosphereParameters, earth, preset

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130


# ------------------------------------------------------------------------------ shared options
def add_parameters_options(parser: argparse.ArgumentParser, required: bool = False) -> None:
    group = parser.add_mutually_exclusive_group(required=required)
    group.add_argument("--params", type=Path, help="atmosphere parameters JSON (see `atmos-warp params`)")
    group.add_argument("--preset", choices=sorted(PRESETS), help="a built-in atmosphere instead of --params")


def add_table_options(
    parser: argparse.ArgumentParser, default_size: str = "small", size_option: str = "--size", with_source: bool = False
) -> None:
    """Table sizes and orders (dest `table_size`, `orders`); with_source adds --tables and --no-cache.

    `size_option` lets a command whose --size means something else (an image) name it --table-size.
    """
    parser.add_argument(
        size_option,
        dest="table_size",
        default=default_size,
        help="table sizes: bruneton | small | tiny | large, optionally with overrides, e.g. 'bruneton,scattering_nu=32'",
    )
    parser.add_argument("--orders", type=int, default=4, help="scattering orders (default 4; hazy skies need more)")
    if with_source:
        parser.add_argument("--tables", type=Path, help="precomputed tables (.npz) instead of computing or using the cache")
        parser.add_argument("--no-cache", action="store_true", help="neither read nor write the table cache")


def add_wavelengths_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--wavelengths",
        help="rgb (680,550,440 nm), spectral (360..820 nm every 10 nm) or a comma list in nm; only with a preset",
    )


def parse_wavelengths(text: str) -> tuple[float, ...]:
    from .parameters import RGB_WAVELENGTHS_NM, SPECTRAL_WAVELENGTHS_NM

    if text == "rgb":
        return RGB_WAVELENGTHS_NM
    if text == "spectral":
        return SPECTRAL_WAVELENGTHS_NM
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise OptionError(f"--wavelengths {text!r}: expected rgb, spectral or a comma list of numbers in nm") from None
    if not values or any(not 300 <= v <= 1000 for v in values):
        raise OptionError(f"--wavelengths {text!r}: every wavelength must be in [300, 1000] nm")
    return values


def load_parameters(args: argparse.Namespace) -> AtmosphereParameters:
    wavelengths = getattr(args, "wavelengths", None)
    if getattr(args, "params", None) is not None:
        if wavelengths:
            raise OptionError("--wavelengths applies to presets; a parameters file defines its own wavelengths_nm")
        return AtmosphereParameters.load(args.params)
    name = getattr(args, "preset", None) or "earth"
    if wavelengths:
        if name != "earth":
            raise OptionError(f"--wavelengths works with the earth preset, not {name!r}")
        return earth(parse_wavelengths(wavelengths))
    return preset(name)


def progress_printer(quiet: bool):
    from .precompute import print_progress

    return None if quiet else print_progress


def wavelength_label(wavelength_nm: float) -> str:
    return f"{wavelength_nm:g}"


# ------------------------------------------------------------------------------ commands
def command_params(args: argparse.Namespace) -> None:
    parameters = load_parameters(args)
    if args.output:
        parameters.save(args.output)
        print(f"parameters written to {args.output}", file=sys.stderr)
    else:
        print(parameters.to_json())


def command_precompute(args: argparse.Namespace) -> None:
    from .precompute import AtmospherePrecomputation

    parameters = load_parameters(args)
    from .atomic_io import ensure_writable_folder

    ensure_writable_folder(args.output)
    precomputation = AtmospherePrecomputation(parameters, args.table_size, args.orders, progress=progress_printer(args.quiet))
    tables = precomputation.run().tables()
    tables.save(args.output)
    total = sum(tables.timings_s.values())
    print(f"tables written to {args.output} ({total:.1f} s)", file=sys.stderr)
    if args.export_exr:
        from render.table_export import export_tables_as_exr

        written = export_tables_as_exr(tables, args.export_exr)
        print(f"tables exported to {args.export_exr} ({len(written)} files: EXR, PNG previews, manifest.json)", file=sys.stderr)


QUERY_COLUMNS = ("altitude_m", "view_zenith_deg", "sun_zenith_deg", "azimuth_deg")


def command_radiance(args: argparse.Namespace) -> None:
    from .atomic_io import ensure_writable_folder
    from .csv_table import read_numeric_csv, write_numeric_csv
    from .lookups import TableLookup

    parameters = load_parameters(args)
    queries = read_numeric_csv(args.input, "radiance queries", QUERY_COLUMNS)
    for name, low, high in (("altitude_m", -500.0, 1e9), ("view_zenith_deg", 0.0, 180.0), ("sun_zenith_deg", 0.0, 180.0)):
        bad = np.flatnonzero((queries[name] < low) | (queries[name] > high))
        if bad.size:
            raise OptionError(
                f"{args.input} line {bad[0] + 2}, column {name}: {queries[name][bad[0]]!r} is out of range [{low:g}, {high:g}]"
            )
    ensure_writable_folder(args.output)
    tables = tables_for(parameters, args.tables, args.table_size, args.orders, args.no_cache, args.quiet)
    radiance, transmittance = TableLookup(tables).sky_radiance(
        np.maximum(queries["altitude_m"], 0.0),
        np.radians(queries["view_zenith_deg"]),
        np.radians(queries["sun_zenith_deg"]),
        np.radians(queries["azimuth_deg"]),
    )
    columns = {name: queries[name] for name in QUERY_COLUMNS}
    for index, wavelength in enumerate(parameters.wavelengths_nm):
        columns[f"L_{wavelength_label(wavelength)}"] = radiance[:, index]
    for index, wavelength in enumerate(parameters.wavelengths_nm):
        columns[f"T_{wavelength_label(wavelength)}"] = transmittance[:, index]
    write_numeric_csv(args.output, columns)
    print(f"{len(radiance)} radiances written to {args.output}", file=sys.stderr)


def tables_for(parameters: AtmosphereParameters, tables_path, sizes, orders: int, no_cache: bool, quiet: bool):
    """Tables from `tables_path` if given (checked against the parameters), else the cache or a precompute."""
    from .cache import cached_tables
    from .tables import AtmosphereTables

    if tables_path:
        tables = AtmosphereTables.load(tables_path)
        if tables.parameters != parameters:
            raise OptionError(f"--tables {tables_path} were computed for other parameters than --params; recompute them")
        if tables.orders != orders:
            raise OptionError(f"--tables {tables_path} have {tables.orders} scattering orders, {orders} were asked for")
        return tables
    if no_cache:
        from .precompute import precompute_tables

        return precompute_tables(parameters, sizes, orders, progress=progress_printer(quiet))
    return cached_tables(parameters, sizes, orders, progress=progress_printer(quiet))


# ------------------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="atmos-warp",
        description="Differentiable precomputed atmospheric scattering (Bruneton & Neyret) in NVIDIA Warp.",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress messages")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = commands.add_parser("params", help="print (or write) atmosphere parameters as JSON")
    add_parameters_options(p)
    add_wavelengths_option(p)
    p.add_argument("-o", "--output", type=Path, help="write to this file instead of printing")
    p.set_defaults(handler=command_params)

    p = commands.add_parser("precompute", help="precompute the tables (.npz with a manifest)")
    add_parameters_options(p)
    add_wavelengths_option(p)
    add_table_options(p, default_size="bruneton")
    p.add_argument("-o", "--output", type=Path, required=True, help="output .npz")
    p.add_argument("--export-exr", type=Path, metavar="FOLDER", help="also write every table as EXR images (for engines)")
    p.set_defaults(handler=command_precompute)

    p = commands.add_parser("radiance", help="sky radiance and transmittance for a CSV of view/sun directions")
    add_parameters_options(p)
    add_wavelengths_option(p)
    add_table_options(p, default_size="bruneton", with_source=True)
    p.add_argument("--in", dest="input", type=Path, required=True, help=f"CSV with columns {', '.join(QUERY_COLUMNS)}")
    p.add_argument("-o", "--output", type=Path, required=True, help="output CSV (adds L_<nm> and T_<nm>)")
    p.set_defaults(handler=command_radiance)

    for module_name in ("fit.cli", "render.cli", "atmos_warp.demo"):
        _register_optional(commands, module_name)
    return parser


def _register_optional(commands, module_name: str) -> None:
    """Subcommands of the fit and render packages (their `add_subcommands(commands)`)."""
    import importlib

    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name != module_name:
            raise
        return
    module.add_subcommands(commands)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.handler(args)
    except AtmosWarpError as error:
        print(f"atmos-warp {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"atmos-warp {args.command}: interrupted; no partial output was left", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


if __name__ == "__main__":
    sys.exit(main())
