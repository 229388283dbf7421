"""Options and helpers every `atmos-warp` command shares: parameters, table sizes, wavelengths, tables.

Part of the application layer (`app`): the one place these options are defined, so every command
spells and checks them alike.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from atmos_warp.errors import OptionError
from atmos_warp.parameters import PRESETS, AtmosphereParameters, earth, preset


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
    from atmos_warp.parameters import RGB_WAVELENGTHS_NM, SPECTRAL_WAVELENGTHS_NM, WAVELENGTH_RANGE_NM

    if text == "rgb":
        return RGB_WAVELENGTHS_NM
    if text == "spectral":
        return SPECTRAL_WAVELENGTHS_NM
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise OptionError(f"--wavelengths {text!r}: expected rgb, spectral or a comma list of numbers in nm") from None
    low, high = WAVELENGTH_RANGE_NM
    if not values or any(not low <= v <= high for v in values):
        raise OptionError(f"--wavelengths {text!r}: every wavelength must be in [{low:g}, {high:g}] nm")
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
    from atmos_warp.precompute import print_progress

    return None if quiet else print_progress


def wavelength_label(wavelength_nm: float) -> str:
    return f"{wavelength_nm:g}"


def tables_for(parameters: AtmosphereParameters, tables_path, sizes, orders: int, no_cache: bool, quiet: bool):
    """Tables from `tables_path` if given (checked against the parameters), else the cache or a precompute."""
    from atmos_warp.cache import cached_tables
    from atmos_warp.tables import AtmosphereTables

    if tables_path:
        tables = AtmosphereTables.load(tables_path)
        if tables.parameters != parameters:
            raise OptionError(f"--tables {tables_path} were computed for other parameters than --params; recompute them")
        if tables.orders != orders:
            raise OptionError(f"--tables {tables_path} have {tables.orders} scattering orders, {orders} were asked for")
        return tables
    if no_cache:
        from atmos_warp.precompute import precompute_tables

        return precompute_tables(parameters, sizes, orders, progress=progress_printer(quiet))
    return cached_tables(parameters, sizes, orders, progress=progress_printer(quiet))
