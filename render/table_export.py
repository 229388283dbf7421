"""The tables as EXR images, for engines that load textures rather than .npz files.

Layouts are Bruneton's: transmittance width = mu (256), height = r (64); irradiance width = mu_s,
height = r; scattering and single Mie as his 3D texture (width NU * MU_S, height MU, depth R),
with the R depth slices stacked top to bottom into one 2D atlas of height R * MU. Row 0 of every
image is texel row 0 (v = 0 at the top of the file). Three wavelengths per image, in the order of
`wavelengths_nm` as R, G, B; more wavelengths make one image per group of three (the last padded
by repeating its last wavelength). The EXRs are data: channels are wavelengths, not colours.
For a look, one tone-mapped PNG per table shows its colour (all wavelengths through the one
wavelengths -> linear sRGB conversion of atmos_warp.spectrum, as render and preview use), and
the manifest JSON goes beside them all.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from atmos_warp.atomic_io import write_text_atomic
from atmos_warp.image_io import auto_exposure, tonemap_to_srgb8, write_exr, write_png
from atmos_warp.spectrum import spectral_radiance_to_linear_srgb
from atmos_warp.tables import AtmosphereTables


def _as_images(tables: AtmosphereTables) -> dict[str, np.ndarray]:
    r, mu, nu, mu_s, c = tables.scattering.shape
    atlas = lambda table: table.reshape(r, mu, nu * mu_s, c).reshape(r * mu, nu * mu_s, c)  # noqa: E731
    return {
        "transmittance": tables.transmittance,
        "irradiance": tables.irradiance,
        "scattering": atlas(tables.scattering),
        "single_mie_scattering": atlas(tables.single_mie_scattering),
    }


def export_tables_as_exr(tables: AtmosphereTables, folder: str | Path) -> list[Path]:
    folder = Path(folder)
    written: list[Path] = []
    wavelengths = tables.parameters.wavelengths_nm
    for name, image in _as_images(tables).items():
        channels = image.shape[-1]
        for start in range(0, channels, 3):
            indices = [min(start + k, channels - 1) for k in range(3)]
            suffix = "" if channels == 3 else f"_{'_'.join(f'{wavelengths[i]:g}' for i in indices)}nm"
            path = folder / f"{name}{suffix}.exr"
            metadata = {"table": name, "wavelengths_nm": json.dumps([wavelengths[i] for i in indices])}
            written.append(write_exr(path, np.ascontiguousarray(image[..., indices], dtype=np.float32), metadata))
        colour = np.maximum(spectral_radiance_to_linear_srgb(image, wavelengths), 0.0)
        written.append(write_png(folder / f"{name}.png", tonemap_to_srgb8(colour, auto_exposure(colour))))
    manifest = folder / "manifest.json"
    write_text_atomic(manifest, json.dumps(tables.manifest(), indent=2) + "\n")
    written.append(manifest)
    return written
