"""Table sizes (runtime settings with presets) and the precomputed tables with their manifest.

The arrays are float32, channel last, one channel per wavelength; their axes are documented in
docs/conventions.md (Bruneton's layout: `scattering` reshapes to his 3D texture). The manifest
says everything an engine needs to sample them: sizes, parametrization, units, the parameters.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .atomic_io import atomic_output
from .errors import InputFileError, OptionError
from .parameters import AtmosphereParameters

#: Bump when the tables' content changes for the same inputs (it keys the table cache).
TABLES_FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class TableSizes:
    """Texel counts of the tables and sample counts of the integrals."""

    transmittance_r: int = 64
    transmittance_mu: int = 256
    scattering_r: int = 32
    scattering_mu: int = 128
    scattering_mu_s: int = 32
    scattering_nu: int = 8
    irradiance_r: int = 16
    irradiance_mu_s: int = 64
    transmittance_intervals: int = 500
    single_scattering_intervals: int = 50
    multiple_scattering_intervals: int = 50
    density_sphere_samples: int = 16  # theta samples; phi gets twice as many (Bruneton: 16 x 32)
    irradiance_hemisphere_samples: int = 32  # theta gets half, phi twice (Bruneton: 16 x 64)

    def __post_init__(self) -> None:
        limits = {
            "transmittance_r": (2, 4096),
            "transmittance_mu": (2, 8192),
            "scattering_r": (2, 256),
            "scattering_mu": (4, 1024),
            "scattering_mu_s": (2, 512),
            "scattering_nu": (2, 256),
            "irradiance_r": (2, 1024),
            "irradiance_mu_s": (2, 4096),
            "transmittance_intervals": (2, 100000),
            "single_scattering_intervals": (2, 10000),
            "multiple_scattering_intervals": (2, 10000),
            "density_sphere_samples": (2, 256),
            "irradiance_hemisphere_samples": (2, 512),
        }
        for name, (low, high) in limits.items():
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not low <= value <= high:
                raise OptionError(f"table size {name} = {value!r} is out of range; valid range is [{low}, {high}]")
        if self.scattering_mu % 2:
            raise OptionError(f"table size scattering_mu = {self.scattering_mu} must be even (two halves: ground and sky rays)")
        if self.irradiance_hemisphere_samples % 2:
            raise OptionError(f"table size irradiance_hemisphere_samples = {self.irradiance_hemisphere_samples} must be even")

    @property
    def scattering_shape(self) -> tuple[int, int, int, int]:
        return (self.scattering_r, self.scattering_mu, self.scattering_nu, self.scattering_mu_s)

    @property
    def scattering_texels(self) -> int:
        return int(np.prod(self.scattering_shape))

    def to_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


SIZE_PRESETS = {
    # Bruneton 2017's defaults exactly.
    "bruneton": TableSizes(),
    # For fits and the default test run: coarse but with every mechanism of the full size.
    "small": TableSizes(
        transmittance_r=32,
        transmittance_mu=128,
        scattering_r=8,
        scattering_mu=32,
        scattering_mu_s=16,
        scattering_nu=8,
        irradiance_r=8,
        irradiance_mu_s=32,
        transmittance_intervals=250,
        single_scattering_intervals=30,
        multiple_scattering_intervals=30,
        density_sphere_samples=8,
        irradiance_hemisphere_samples=16,
    ),
    # For gradient checks in float64: seconds, not minutes.
    "tiny": TableSizes(
        transmittance_r=16,
        transmittance_mu=64,
        scattering_r=4,
        scattering_mu=16,
        scattering_mu_s=8,
        scattering_nu=4,
        irradiance_r=4,
        irradiance_mu_s=16,
        transmittance_intervals=100,
        single_scattering_intervals=16,
        multiple_scattering_intervals=16,
        density_sphere_samples=6,
        irradiance_hemisphere_samples=8,
    ),
    # Bruneton's size with 4x the mu_s and nu resolution (less horizon banding, as users ask).
    "large": TableSizes(scattering_mu_s=64, scattering_nu=16),
}


def table_sizes(spec: str | TableSizes) -> TableSizes:
    """A preset name, or 'preset,key=value,...' to override single sizes (e.g. 'bruneton,scattering_nu=32')."""
    if isinstance(spec, TableSizes):
        return spec
    name, *overrides = [part.strip() for part in str(spec).split(",")]
    if name not in SIZE_PRESETS:
        raise OptionError(f"--size {spec!r}: unknown preset {name!r}; valid presets are {', '.join(SIZE_PRESETS)}")
    changes: dict[str, int] = {}
    valid = set(TableSizes.__dataclass_fields__)
    for item in overrides:
        key, _, value = item.partition("=")
        if key not in valid:
            raise OptionError(f"--size {spec!r}: unknown size {key!r}; valid sizes are {', '.join(sorted(valid))}")
        try:
            changes[key] = int(value)
        except ValueError:
            raise OptionError(f"--size {spec!r}: {key} = {value!r} is not an integer") from None
    return dataclasses.replace(SIZE_PRESETS[name], **changes)


TABLE_NAMES = ("transmittance", "scattering", "single_mie_scattering", "irradiance")


@dataclasses.dataclass
class AtmosphereTables:
    """The precomputed tables of one atmosphere, as numpy arrays, and what they mean."""

    parameters: AtmosphereParameters
    sizes: TableSizes
    orders: int
    transmittance: np.ndarray  # (R_T, MU_T, C)
    scattering: np.ndarray  # (R, MU, NU, MU_S, C)
    single_mie_scattering: np.ndarray  # (R, MU, NU, MU_S, C)
    irradiance: np.ndarray  # (R_E, MU_S_E, C)
    single_scattering_only: bool = False
    timings_s: dict[str, float] = dataclasses.field(default_factory=dict)

    def manifest(self) -> dict[str, Any]:
        return {
            "format": "atmos-warp tables",
            "format_version": TABLES_FORMAT_VERSION,
            "parameters": self.parameters.to_dict(),
            "sizes": self.sizes.to_dict(),
            "scattering_orders": self.orders,
            "single_scattering_only": self.single_scattering_only,
            "wavelengths_nm": list(self.parameters.wavelengths_nm),
            "arrays": {
                "transmittance": {"axes": ["r", "mu", "wavelength"], "unit": "1"},
                "scattering": {
                    "axes": ["r", "mu", "nu", "mu_s", "wavelength"],
                    "unit": "W m^-2 nm^-1 (times P_R(nu) in sr^-1 gives radiance)",
                    "content": "single Rayleigh + multiple scattering / P_R(nu)",
                },
                "single_mie_scattering": {
                    "axes": ["r", "mu", "nu", "mu_s", "wavelength"],
                    "unit": "W m^-2 nm^-1 (times P_M(g, nu) in sr^-1 gives radiance)",
                },
                "irradiance": {"axes": ["r", "mu_s", "wavelength"], "unit": "W m^-2 nm^-1", "content": "sky only"},
            },
            "parametrization": "Bruneton 2017 (precomputed_atmospheric_scattering d995492), see docs/conventions.md",
            "timings_s": self.timings_s,
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write an .npz with the four arrays and the manifest (as JSON), atomically."""
        arrays = {name: getattr(self, name).astype(np.float32) for name in TABLE_NAMES}
        manifest = json.dumps(self.manifest())
        arrays["manifest_json"] = np.frombuffer(manifest.encode(), dtype=np.uint8)
        arrays["checksum_sha256"] = np.frombuffer(_checksum(arrays).encode(), dtype=np.uint8)
        with atomic_output(path, suffix=".npz") as temporary:
            np.savez(temporary, **arrays)

    @staticmethod
    def load(path: str | os.PathLike) -> "AtmosphereTables":
        path = Path(path)
        if not path.exists():
            raise InputFileError(f"tables file {path} does not exist")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
            raise InputFileError(f"tables file {path} is corrupt or not an atmos-warp .npz: {error}") from None
        missing = [name for name in (*TABLE_NAMES, "manifest_json", "checksum_sha256") if name not in arrays]
        if missing:
            raise InputFileError(f"tables file {path} lacks {', '.join(missing)}; it is not an atmos-warp tables file")
        stored = arrays.pop("checksum_sha256").tobytes().decode()
        if stored != _checksum(arrays):
            raise InputFileError(f"tables file {path} fails its checksum (corrupt or altered)")
        manifest = json.loads(arrays["manifest_json"].tobytes().decode())
        if manifest.get("format_version") != TABLES_FORMAT_VERSION:
            raise InputFileError(
                f"tables file {path} has format version {manifest.get('format_version')}; this atmos-warp reads {TABLES_FORMAT_VERSION}"
            )
        return AtmosphereTables(
            parameters=AtmosphereParameters.from_dict(manifest["parameters"], source=f"{path} manifest"),
            sizes=TableSizes(**manifest["sizes"]),
            orders=int(manifest["scattering_orders"]),
            single_scattering_only=bool(manifest.get("single_scattering_only", False)),
            timings_s=manifest.get("timings_s", {}),
            **{name: arrays[name] for name in TABLE_NAMES},
        )


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for name in sorted(arrays):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(arrays[name]).tobytes())
    return digest.hexdigest()
