"""The quantities a fit solves for, in the units of atmospheric science, and their map onto the kernel keys.

The tables take per-wavelength coefficients (`atmos_warp.parameters`); people measure aerosol
optical depth, Angstrom exponents and Dobson units. A fit moves the quantities of `QUANTITIES`
(one registry: name, unit, hard bounds, the clear-sky range that is also the default prior,
its source) and `kernel_values` maps them exactly onto the parameters JSON every command reads.
With Z = top - bottom radius and the column factor c(H) = H (1 - exp(-Z / H)) (the vertical
integral of exp(-h / H) through the atmosphere):

* aerosols: tau_M(lambda) = AOD_550 (lambda / 550 nm)^-alpha,
  mie_extinction_per_m = tau_M / c(H_M), mie_scattering_per_m = omega * mie_extinction_per_m;
* air: rayleigh_scattering_per_m = beta_R,Earth(lambda) c(8000 m) (p / 101325 Pa) / c(H_R), the
  Rayleigh optical depth proportional to the surface pressure (Bruneton's Earth is 101325 Pa);
* ozone: ozone_absorption_per_m = sigma_O3(lambda) N / (w / 2), N = DU x 2.687e20 m^-2 and w the
  tent's base width (its integral is w / 2); sigma_O3 from Bruneton's Earth, whose layer holds
  300 DU;
* mie_phase_g, ground_albedo (one grey value), scale heights: as they are.

A quantity held fixed keeps the value the initial parameters imply (`quantities_of`, which
projects them onto these forms: the aerosol spectrum onto a power law through its 550 nm
value). The solver works in coordinates u (`Quantity.value_of` / `Quantity.coordinate_of`):
the log of positive quantities, the value of the others, and projects every step onto the hard
bounds, so it cannot leave them (a saturating map such as a logistic would trap a quantity that
comes near a bound: its derivative vanishes there).

The priors (`Prior`): each range is a 95 % interval (mean +- 2 sd) of a Gaussian in the
prior's space (the log of positive quantities, the logit of albedos); a prior file
(`load_prior_file`) gives ranges of its own, by the same names.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.json_input import parse_json_text
from atmos_warp.parameters import AtmosphereParameters, earth


def _jax():
    """JAX, imported on first use (the CLI's parser reads this registry without it), in 64-bit mode."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    return jax, jnp

STANDARD_PRESSURE_PA = 101325.0
MOLECULES_PER_M2_PER_DU = 2.687e20
BRUNETON_OZONE_COLUMN_DU = 300.0
BRUNETON_RAYLEIGH_SCALE_HEIGHT_M = 8000.0
REFERENCE_WAVELENGTH_NM = 550.0


@dataclasses.dataclass(frozen=True)
class Quantity:
    """One fitted quantity: its name and unit, hard bounds, transform, clear-sky range (the prior) and source."""

    name: str
    unit: str
    bounds: tuple[float, float]
    space: str  # "linear", "log" or "logit": the prior's space (and the solver's for "log")
    clear_sky_range: tuple[float, float]
    source: str
    description: str

    def _space(self, value):
        _, jnp = _jax()
        if self.space == "log":
            return jnp.log(value)
        if self.space == "logit":
            return jnp.log(value) - jnp.log1p(-value)
        return value

    @property
    def solver_space(self) -> str:
        """The solver's coordinate: the log of a 'log' quantity, the value itself otherwise."""
        return "log" if self.space == "log" else "linear"

    def value_of(self, u):
        """The value at the solver coordinate u (`solver_space`)."""
        _, jnp = _jax()
        return jnp.exp(u) if self.solver_space == "log" else u

    def coordinate_of(self, value: float) -> float:
        return math.log(value) if self.solver_space == "log" else float(value)

    def value_derivative(self, u) -> float:
        """d value / d u at the solver coordinate u."""
        return math.exp(float(u)) if self.solver_space == "log" else 1.0

    def is_clear_sky(self, value: float) -> bool:
        """Inside the clear-sky range, up to rounding: the Earth defaults' grey aerosol projects to an
        Angstrom exponent of about -1e-14 (a power-law fit of equal depths), which is the range's end 0."""
        low, high = self.clear_sky_range
        tolerance = 1e-9 * (high - low)
        return low - tolerance <= float(value) <= high + tolerance

    @property
    def largest_step(self) -> float:
        """The most one solver step moves this coordinate: a factor e for log quantities, a quarter of the range otherwise."""
        return 1.0 if self.solver_space == "log" else 0.25 * (self.bounds[1] - self.bounds[0])

    @property
    def coordinate_bounds(self) -> tuple[float, float]:
        """The hard bounds in the solver's coordinate; the solver projects its steps onto them."""
        low, high = self.bounds
        return (math.log(low), math.log(high)) if self.solver_space == "log" else (low, high)

    def prior_mean_and_sd(self, value_range: tuple[float, float] | None = None) -> tuple[float, float]:
        """Mean and standard deviation, in the prior's space, of the Gaussian whose 95 % interval is the range."""
        low, high = value_range or self.clear_sky_range
        a, b = float(self._space(low)), float(self._space(high))
        return 0.5 * (a + b), 0.25 * (b - a)

    def prior_residual(self, value, mean: float, sd: float):
        return (self._space(value) - mean) / sd


#: The registry: every fitted quantity, described once.
QUANTITIES: dict[str, Quantity] = {q.name: q for q in (
    Quantity("aerosol_optical_depth_550nm", "1", (1e-4, 3.0), "log", (0.02, 0.5),
       "AERONET clear-sky climatology (Holben et al. 2001): remote 0.02-0.05, continental 0.1-0.3, hazy 0.5",
       "vertical optical depth of the aerosols at 550 nm"),
    Quantity("angstrom_exponent", "1", (-1.0, 4.0), "linear", (0.0, 2.2),
       "AERONET (Eck et al. 1999): dust and sea salt 0-0.5, continental 1-1.5, smoke and urban up to 2.2",
       "alpha of tau_M(lambda) = AOD_550 (lambda / 550 nm)^-alpha"),
    Quantity("aerosol_single_scattering_albedo", "1", (0.05, 1.0), "linear", (0.8, 0.99),
       "AERONET retrievals at 550 nm (Dubovik et al. 2002): 0.85-0.98; soot-rich smoke down to 0.8",
       "scattering / extinction of the aerosols"),
    Quantity("mie_phase_g", "1", (-0.99, 0.99), "linear", (0.6, 0.8),
       "AERONET asymmetry parameter at 550 nm (Dubovik et al. 2002): 0.6-0.75",
       "Cornette-Shanks asymmetry g"),
    Quantity("mie_scale_height_m", "m", (100.0, 20000.0), "log", (500.0, 3000.0),
       "boundary-layer aerosol, lidar profiles and OPAC (Hess et al. 1998): 0.5-3 km",
       "scale height H_M of exp(-h / H_M)"),
    Quantity("rayleigh_scale_height_m", "m", (4000.0, 16000.0), "linear", (7300.0, 8700.0),
       "pressure scale height RT / Mg for mean tropospheric temperatures of 250-297 K",
       "scale height H_R of exp(-h / H_R)"),
    Quantity("surface_pressure_pa", "Pa", (2e4, 1.5e5), "log", (97000.0, 104500.0),
       "sea-level pressure of weather systems (WMO records 87-108 kPa)",
       "pressure at the ground: the Rayleigh optical depth is proportional to it"),
    Quantity("ozone_column_du", "DU", (20.0, 1500.0), "log", (220.0, 460.0),
       "total ozone, TOMS/OMI climatology: 220-460 DU outside the ozone hole",
       "total ozone column (1 DU = 2.687e20 molecules m^-2)"),
    Quantity("ground_albedo", "1", (1e-4, 0.9999), "logit", (0.04, 0.5),
       "MODIS white-sky albedo: ocean 0.06, forest 0.1-0.15, crops and desert 0.15-0.4 (snow, up to 0.9, needs --prior)",
       "Lambertian albedo of the ground (grey)"),
)}

#: The default free set: what sky colours and brightness determine (with the priors).
DEFAULT_FREE = (
    "aerosol_optical_depth_550nm",
    "angstrom_exponent",
    "aerosol_single_scattering_albedo",
    "mie_phase_g",
    "mie_scale_height_m",
    "rayleigh_scale_height_m",
    "ground_albedo",
)
AEROSOL = ("aerosol_optical_depth_550nm", "angstrom_exponent", "aerosol_single_scattering_albedo", "mie_scale_height_m")
AIR = ("surface_pressure_pa", "rayleigh_scale_height_m")
#: quantity -> the kernel keys it changes
KEYS_OF_QUANTITY = {
    **{name: ("mie_scattering_per_m", "mie_extinction_per_m") for name in AEROSOL},
    "mie_scale_height_m": ("mie_scattering_per_m", "mie_extinction_per_m", "mie_scale_height_m"),
    "surface_pressure_pa": ("rayleigh_scattering_per_m",),
    "rayleigh_scale_height_m": ("rayleigh_scattering_per_m", "rayleigh_scale_height_m"),
    "ozone_column_du": ("ozone_absorption_per_m",),
    "mie_phase_g": ("mie_phase_g",),
    "ground_albedo": ("ground_albedo",),
}



def _quantity_map_errors() -> list[str]:
    """Where the quantities fail to map onto the parameter registry (empty when they map).

    Every quantity changes only kernel keys the fit can move (differentiable keys of
    atmos_warp.parameter_registry), and a quantity named as a key has that key's unit.
    """
    from atmos_warp import parameter_registry

    errors = [f"{name} has no kernel keys" for name in QUANTITIES if name not in KEYS_OF_QUANTITY]
    for name, keys in KEYS_OF_QUANTITY.items():
        errors += [f"{name} maps onto {key}, not a differentiable key" for key in keys
                   if key not in parameter_registry.DIFFERENTIABLE_KEYS]
        if name in parameter_registry.ENTRY_OF_KEY and QUANTITIES[name].unit != parameter_registry.entry(name).unit:
            errors.append(f"{name} is in {QUANTITIES[name].unit}, the key in {parameter_registry.entry(name).unit}")
    return errors


if _quantity_map_errors():  # checked at import: a quantity onto a key the kernels lack fails here, not mid-fit
    raise RuntimeError("fit.quantities: " + "; ".join(_quantity_map_errors()))


def parse_free(names: str | Sequence[str]) -> tuple[str, ...]:
    """Check free-quantity names (a comma list or a sequence); OptionError naming a bad one."""
    if isinstance(names, str):
        names = [part.strip() for part in names.split(",") if part.strip()]
    out: list[str] = []
    for name in names:
        if name not in QUANTITIES:
            raise OptionError(f"--free: {name!r} is not a fit quantity; valid names are {', '.join(QUANTITIES)}")
        if name in out:
            raise OptionError(f"--free: {name} is named twice")
        out.append(name)
    if not out:
        raise OptionError("--free: a fit needs at least one free quantity")
    return tuple(out)


def _column_factor(scale_height, thickness: float):
    _, jnp = _jax()
    return scale_height * (1.0 - jnp.exp(-thickness / scale_height))


class QuantityMap:
    """The exact map quantities -> kernel keys for one initial atmosphere (module text).

    `touched_keys` are the kernel keys that depend on the free quantities; `kernel_values(q)`
    gives them (JAX) from a mapping name -> value of the free quantities, the fixed ones
    taken from `initial`. `parameters(q)` is the full validated parameter set.
    """

    def __init__(self, base: AtmosphereParameters, free: Sequence[str]) -> None:
        self.base = base
        self.free = tuple(free)
        self.wavelengths = np.asarray(base.wavelengths_nm, dtype=np.float64)
        self.thickness = base.top_radius_m - base.bottom_radius_m
        reference = earth(self.wavelengths)
        # Rayleigh optical depth of Bruneton's Earth (101325 Pa) and ozone cross-sections (his 300 DU layer).
        self.rayleigh_depth_standard = np.asarray(reference.rayleigh_scattering_per_m) * float(
            _column_factor(BRUNETON_RAYLEIGH_SCALE_HEIGHT_M, reference.top_radius_m - reference.bottom_radius_m))
        self.ozone_cross_section_m2 = np.asarray(reference.ozone_absorption_per_m) * (0.5 * reference.ozone_width_m) / (
            BRUNETON_OZONE_COLUMN_DU * MOLECULES_PER_M2_PER_DU)
        self.initial = self._quantities_of(base)
        keys = set()
        for name in self.free:
            keys.update(KEYS_OF_QUANTITY[name])
        from atmos_warp.parameters import DIFFERENTIABLE_KEYS
        self.touched_keys = tuple(key for key in DIFFERENTIABLE_KEYS if key in keys)

    def kernel_values(self, free_values: Mapping[str, Any]) -> dict[str, Any]:
        _, jnp = _jax()
        q = {name: jnp.asarray(free_values[name]) if name in free_values else jnp.asarray(value)
             for name, value in self.initial.items()}
        out: dict[str, Any] = {}
        touched = set(self.touched_keys)
        if "mie_extinction_per_m" in touched:
            depth = q["aerosol_optical_depth_550nm"] * (self.wavelengths / REFERENCE_WAVELENGTH_NM) ** (-q["angstrom_exponent"])
            extinction = depth / _column_factor(q["mie_scale_height_m"], self.thickness)
            out["mie_extinction_per_m"] = extinction
            out["mie_scattering_per_m"] = q["aerosol_single_scattering_albedo"] * extinction
        if "mie_scale_height_m" in touched:
            out["mie_scale_height_m"] = q["mie_scale_height_m"]
        if "rayleigh_scattering_per_m" in touched:
            out["rayleigh_scattering_per_m"] = self.rayleigh_depth_standard * (q["surface_pressure_pa"] / STANDARD_PRESSURE_PA) / _column_factor(
                q["rayleigh_scale_height_m"], self.thickness)
        if "rayleigh_scale_height_m" in touched:
            out["rayleigh_scale_height_m"] = q["rayleigh_scale_height_m"]
        if "ozone_absorption_per_m" in touched:
            out["ozone_absorption_per_m"] = self.ozone_cross_section_m2 * q["ozone_column_du"] * MOLECULES_PER_M2_PER_DU / (0.5 * self.base.ozone_width_m)
        if "mie_phase_g" in touched:
            out["mie_phase_g"] = q["mie_phase_g"]
        if "ground_albedo" in touched:
            out["ground_albedo"] = jnp.broadcast_to(q["ground_albedo"], self.wavelengths.shape)
        return out

    def parameters(self, free_values: Mapping[str, Any]) -> AtmosphereParameters:
        """The full parameter set (validated) at these free values."""
        from atmos_warp.parameters import PER_WAVELENGTH_KEYS

        changes = {}
        for key, value in self.kernel_values(free_values).items():
            array = np.asarray(value, dtype=np.float64)
            changes[key] = [float(v) for v in array.reshape(-1)] if key in PER_WAVELENGTH_KEYS else float(array)
        if "mie_scattering_per_m" in changes:
            changes["mie_scattering_per_m"] = [min(s, e) for s, e in zip(changes["mie_scattering_per_m"], changes["mie_extinction_per_m"])]
        return self.base.replace(**changes)


def quantities_of(parameters: AtmosphereParameters) -> dict[str, float]:
    """Every quantity of `QUANTITIES` as the parameters imply it (the aerosol spectrum fitted by a power law)."""
    return QuantityMap(parameters, ()).initial


def _project(self: QuantityMap, parameters: AtmosphereParameters) -> dict[str, float]:
    p = parameters
    thickness = p.top_radius_m - p.bottom_radius_m
    wavelengths = np.asarray(p.wavelengths_nm, dtype=np.float64)
    extinction = np.asarray(p.mie_extinction_per_m)
    depth = extinction * float(_column_factor(p.mie_scale_height_m, thickness))
    positive = depth > 0
    if positive.sum() >= 2 and np.ptp(np.log(wavelengths[positive])) > 0:
        slope, intercept = np.polyfit(np.log(wavelengths[positive] / REFERENCE_WAVELENGTH_NM), np.log(depth[positive]), 1)
        alpha, aod = -float(slope), float(np.exp(intercept))
    else:
        alpha, aod = 0.0, float(depth.mean())
    albedo = np.divide(p.mie_scattering_per_m, extinction, out=np.ones_like(extinction), where=extinction > 0)
    rayleigh_depth = np.asarray(p.rayleigh_scattering_per_m) * float(_column_factor(p.rayleigh_scale_height_m, thickness))
    ozone_column = np.asarray(p.ozone_absorption_per_m) * 0.5 * p.ozone_width_m / (self.ozone_cross_section_m2 * MOLECULES_PER_M2_PER_DU)
    values = {
        "aerosol_optical_depth_550nm": aod,
        "angstrom_exponent": alpha,
        "aerosol_single_scattering_albedo": float(np.mean(albedo)),
        "mie_phase_g": float(p.mie_phase_g),
        "mie_scale_height_m": float(p.mie_scale_height_m),
        "rayleigh_scale_height_m": float(p.rayleigh_scale_height_m),
        "surface_pressure_pa": float(STANDARD_PRESSURE_PA * np.mean(rayleigh_depth / self.rayleigh_depth_standard)),
        "ozone_column_du": float(np.mean(ozone_column)),
        "ground_albedo": float(np.mean(p.ground_albedo)),
    }
    for name, value in values.items():  # a start on a bound has no logit
        low, high = QUANTITIES[name].bounds
        values[name] = float(min(max(value, low + 1e-6 * (high - low)), high - 1e-6 * (high - low)))
    return values


QuantityMap._quantities_of = _project


# ----------------------------------------------------------------------------------------------
# Priors


@dataclasses.dataclass(frozen=True)
class Prior:
    """Gaussian priors on some quantities: name -> (mean, sd) in the quantity's prior space, and where each came from."""

    name: str
    ranges: dict[str, tuple[float, float]]

    def mean_and_sd(self, quantity: str) -> tuple[float, float] | None:
        if quantity not in self.ranges:
            return None
        return QUANTITIES[quantity].prior_mean_and_sd(self.ranges[quantity])

    def describe(self) -> dict[str, Any]:
        return {name: {"range_95pct": list(r), "space": QUANTITIES[name].space,
                       "source": QUANTITIES[name].source if self.name == "earth" else self.name}
                for name, r in self.ranges.items()}


EARTH_PRIOR = Prior("earth", {name: q.clear_sky_range for name, q in QUANTITIES.items()})
NO_PRIOR = Prior("none", {})


def load_prior(spec: str | None) -> Prior:
    """'earth' (the clear-sky ranges), 'none', or a JSON file {quantity: [low, high], ...} (95 % ranges)."""
    if spec in (None, "earth"):
        return EARTH_PRIOR
    if spec == "none":
        return NO_PRIOR
    return load_prior_file(Path(spec))


def load_prior_file(path: Path) -> Prior:
    try:
        data = parse_json_text(path.read_text(encoding="utf-8-sig"), f"--prior {path}")
    except FileNotFoundError:
        raise InputFileError(f"--prior {path}: no such file (give earth, none or a JSON file of ranges)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputFileError(f"--prior {path}: not a readable JSON file ({error})") from None
    if not isinstance(data, dict):
        raise InputFileError(f"--prior {path}: expected an object {{quantity: [low, high]}}")
    ranges = {}
    for name, value in data.items():
        if name not in QUANTITIES:
            raise InputFileError(f"--prior {path}: unknown quantity {name!r}; valid names are {', '.join(QUANTITIES)}")
        q = QUANTITIES[name]
        if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise InputFileError(f"--prior {path}: {name} must be [low, high] (numbers, in {q.unit})")
        low, high = float(value[0]), float(value[1])
        if not (math.isfinite(low) and math.isfinite(high)) or low >= high:
            raise InputFileError(f"--prior {path}: {name} range [{low:g}, {high:g}] is inverted or empty; give [low, high] with low < high")
        if low <= q.bounds[0] or high >= q.bounds[1]:
            raise InputFileError(f"--prior {path}: {name} range [{low:g}, {high:g}] must lie inside the bounds ({q.bounds[0]:g}, {q.bounds[1]:g}) {q.unit}")
        ranges[name] = (low, high)
    return Prior(str(path), ranges)


def priors_table_markdown() -> str:
    """The registry as a Markdown table (README, docs)."""
    lines = ["| quantity | unit | bounds | clear-sky range (prior, 95 %) | space | source |", "|---|---|---|---|---|---|"]
    for q in QUANTITIES.values():
        lines.append(f"| `{q.name}` | {q.unit} | {q.bounds[0]:g} .. {q.bounds[1]:g} | {q.clear_sky_range[0]:g} .. {q.clear_sky_range[1]:g} | {q.space} | {q.source} |")
    return "\n".join(lines)
