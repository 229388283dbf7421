"""What clear skies on Earth show, and how far a fitted atmosphere strays from it.

`EARTH_PLAUSIBLE_RANGES` gives, per fitted key or derived quantity, the range real clear skies
show. A fit outside these is not wrong as a fit, but its numbers do not describe a real
atmosphere: the samples did not constrain them, or something else (tone mapping, vignetting,
clouds) shaped the sky. Reports judge every fit against them (`plausibility`); a fit run with
`prior="earth"` is pulled back inside them (`prior_penalty`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

if TYPE_CHECKING:
    from atmos_warp.parameters import AtmosphereParameters

#: key or derived quantity -> (low, high, where the range comes from)
EARTH_PLAUSIBLE_RANGES: dict[str, tuple[float, float, str]] = {
    "rayleigh_scale_height_m": (7000.0, 9000.0, "molecular scale height RT/Mg at 220-300 K"),
    "mie_scale_height_m": (300.0, 5000.0, "boundary-layer to lofted aerosol"),
    "mie_phase_g": (0.55, 0.9, "asymmetry of tropospheric aerosols"),
    "ground_albedo": (0.02, 0.9, "water 0.06 to fresh snow 0.9"),
    "aerosol_optical_depth_550nm": (0.01, 1.5, "the cleanest remote skies to very hazy (Bruneton's demo Earth: 0.005)"),
    "mie_single_scattering_albedo": (0.75, 1.0, "soot-rich to purely scattering aerosol"),
    "angstrom_exponent": (-0.5, 2.7, "coarse dust to fine smoke"),
    "rayleigh_optical_depth_550nm": (0.06, 0.11, "sea level to about 3 km (pressure)"),
}

#: The keys a prior acts on, and the distance outside the range that costs PRIOR_COST: a
#: fraction for positive quantities (log distance), an absolute amount for g.
PRIOR_SCALES: dict[str, tuple[str, float]] = {
    "rayleigh_scale_height_m": ("log", 0.1),
    "mie_scale_height_m": ("log", 0.1),
    "ground_albedo": ("log", 0.1),
    "mie_phase_g": ("linear", 0.05),
}
#: What one scale outside a range adds to the loss: the loss of a 10 % misfit of every sample.
PRIOR_COST = 0.01
PRIORS = ("none", "earth")


def prior_penalty(values: Mapping[str, Any]) -> Any:
    """The 'earth' prior: 0 inside EARTH_PLAUSIBLE_RANGES, PRIOR_COST (distance / scale)^2 outside.

    Flat inside, so it never biases a fit that the data keep inside the ranges; `values` holds
    the physical values of the touched keys (JAX arrays; per-wavelength keys count per value).
    """
    import jax.numpy as jnp  # here: the CLI imports this module for its option list

    total = jnp.zeros(())
    for key, (kind, scale) in PRIOR_SCALES.items():
        if key not in values:
            continue
        low, high, _ = EARTH_PLAUSIBLE_RANGES[key]
        value = jnp.asarray(values[key])
        if kind == "log":
            value = jnp.log(jnp.maximum(value, 1e-300))
            low, high = np.log(low), np.log(high)
        outside = jnp.maximum(jnp.maximum(low - value, value - high), 0.0) / scale
        total = total + PRIOR_COST * jnp.sum(outside**2)
    return total


def plausibility(report: dict[str, Any], parameters: "AtmosphereParameters", free=()) -> dict[str, Any]:
    """Each fitted (or derived) quantity beside the range clear Earth skies show, with a verdict."""
    values: dict[str, Any] = {}
    names = {name.split("[", 1)[0] for name in free}
    for key in ("rayleigh_scale_height_m", "mie_scale_height_m", "mie_phase_g", "ground_albedo"):
        if key in names:
            values[key] = getattr(parameters, key)
    if names & {"mie_scattering_per_m", "mie_extinction_per_m", "mie_scale_height_m"}:
        values["aerosol_optical_depth_550nm"] = report.get("aerosol_optical_depth_550nm")
        values["mie_single_scattering_albedo"] = report.get("mie_single_scattering_albedo")
    if names & {"rayleigh_scattering_per_m", "rayleigh_scale_height_m"}:
        values["rayleigh_optical_depth_550nm"] = report.get("rayleigh_optical_depth_550nm")
    if "angstrom_note" in report and str(report["angstrom_note"]).startswith("fitted"):
        values["angstrom_exponent"] = report.get("angstrom_exponent")
    out = {}
    for name, value in values.items():
        if value is None:
            continue
        low, high, why = EARTH_PLAUSIBLE_RANGES[name]
        numbers = [float(v) for v in np.atleast_1d(value) if v is not None]
        inside = bool(numbers) and all(low <= v <= high for v in numbers)  # NaN is never inside
        out[name] = {"value": value, "earth_range": [low, high], "range_source": why, "plausible": bool(inside)}
    return out


def implausible_summary(report: dict[str, Any]) -> str:
    """One line naming the fitted quantities outside Earth's ranges ('' if none)."""
    parts = []
    for name, entry in report.get("plausibility", {}).items():
        if not entry["plausible"]:
            values = ", ".join("n/a" if v is None else f"{float(v):.4g}" for v in np.atleast_1d(entry["value"]))
            parts.append(f"{name} {values} (Earth: {entry['earth_range'][0]:g}-{entry['earth_range'][1]:g})")
    return "; ".join(parts)
