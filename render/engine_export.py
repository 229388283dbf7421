"""What every engine export shares: the three channels engines call R, G, B, and an output folder
that appears whole or not at all.

Engines that take one value per colour channel (Bruneton's GLSL model in radiance mode, Unreal's
SkyAtmosphere) mean the channels R, G, B at 680, 550 and 440 nm: Bruneton's `model.h` names
them kLambdaR, kLambdaG, kLambdaB and `model.cc` writes every vec3 of his header in that order
(r = 680 nm), and Unreal's default coefficients are his values at those wavelengths
(RayleighScattering 0.0331 x (0.175287, 0.409607, 1) /km = 5.802, 13.558, 33.1 per 10^6 m).
So R is the *longest* wavelength, whatever order `wavelengths_nm` lists them in.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import AtmosphereParameters

#: Bruneton's kLambdaR, kLambdaG, kLambdaB (model.h), nm: the channel wavelengths of RGB engines.
ENGINE_RGB_WAVELENGTHS_NM = (680.0, 550.0, 440.0)


def engine_rgb_channels(parameters: AtmosphereParameters) -> tuple[int, int, int]:
    """The indices into `wavelengths_nm` of the channels an RGB engine calls R, G and B.

    Three wavelengths: longest, middle, shortest (R = 680 nm comes first in Bruneton's and
    Unreal's order, which is also our default JSON's). More wavelengths: the ones at exactly
    680, 550 and 440 nm, which an engine's R, G, B stand for; otherwise there is no honest choice.
    """
    wavelengths = list(parameters.wavelengths_nm)
    if len(wavelengths) == 3:
        order = sorted(range(3), key=lambda i: -wavelengths[i])
        return order[0], order[1], order[2]
    missing = [w for w in ENGINE_RGB_WAVELENGTHS_NM if w not in wavelengths]
    if missing:
        raise OptionError(
            f"wavelengths_nm has {len(wavelengths)} wavelengths without {', '.join(f'{w:g}' for w in missing)} nm; "
            "an RGB engine export needs 3 wavelengths, or 680, 550 and 440 nm among them "
            "(e.g. --preset earth, or --preset earth --wavelengths spectral)"
        )
    return tuple(wavelengths.index(w) for w in ENGINE_RGB_WAVELENGTHS_NM)  # type: ignore[return-value]


def check_output_folder(folder: str | os.PathLike) -> Path:
    """`folder` as a Path, if it is absent or an empty folder (an export never mixes with other files)."""
    path = Path(folder).expanduser()
    if path.exists() and not path.is_dir():
        raise InputFileError(f"-o {path}: is an existing file; give a new or empty folder for the export")
    if path.is_dir() and any(path.iterdir()):
        raise InputFileError(f"-o {path}: folder is not empty; give a new or empty folder for the export")
    return path


@contextlib.contextmanager
def folder_output(folder: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder beside `folder`; on success it becomes `folder` (absent or empty).

    On any exception (KeyboardInterrupt included) the temporary folder is removed and nothing is
    left behind: an export is written whole or not at all.
    """
    target = check_output_folder(folder).resolve()
    parent = target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        temporary = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=parent))
    except OSError as error:
        raise InputFileError(f"-o {target}: its folder {parent} cannot be written: {error.strerror}") from None
    try:
        yield temporary
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o777 & ~umask)  # mkdtemp makes it private
        if target.is_dir():
            target.rmdir()  # empty (checked above); os.replace needs it gone or empty
        os.replace(temporary, target)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
