"""What every engine export shares: the three channels engines call R, G, B, Bruneton's luminance
factors for them, and an output folder that appears whole or not at all.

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

import numpy as np

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import AtmosphereParameters
from atmos_warp.spectrum import bruneton_radiance_to_luminance_factors

#: Bruneton's kLambdaR, kLambdaG, kLambdaB (model.h), nm: the channel wavelengths of RGB engines.
ENGINE_RGB_WAVELENGTHS_NM = (680.0, 550.0, 440.0)
#: model.cc: SKY_SPECTRAL_RADIANCE_TO_LUMINANCE assumes a lambda^-3 sky, the sun's a flat one.
SKY_LAMBDA_POWER = -3.0
SUN_LAMBDA_POWER = 0.0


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


def luminance_factors(parameters: AtmosphereParameters) -> tuple[np.ndarray, np.ndarray]:
    """Bruneton's sky and sun k_r, k_g, k_b (lm nm / W) for this atmosphere's R, G, B channels.

    model.cc's SKY_ and SUN_SPECTRAL_RADIANCE_TO_LUMINANCE, computed as it computes them from the
    solar spectrum it is given: here the parameters' own, over their wavelengths (3 samples for
    the Earth preset; the 47 of `--wavelengths spectral` give his demo's values).
    """
    channels = engine_rgb_channels(parameters)
    rgb_nm = [parameters.wavelengths_nm[i] for i in channels]
    sky, sun = (
        bruneton_radiance_to_luminance_factors(
            parameters.wavelengths_nm, parameters.solar_irradiance_w_m2_nm, power, channel_wavelengths_nm=rgb_nm
        )
        for power in (SKY_LAMBDA_POWER, SUN_LAMBDA_POWER)
    )
    return sky, sun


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
