"""The atmosphere as Unreal Engine 5 SkyAtmosphere settings (`atmos-warp export --format unreal`).

Unreal's SkyAtmosphere (Hillaire 2020) is the same physical model as ours: Rayleigh and Mie
media with exponential profiles, Mie absorption, an ozone-like absorbing medium with a tent
profile, a Lambertian ground, per colour channel R, G, B (our 680, 550, 440 nm:
render/engine_export.py). USkyAtmosphereComponent's properties, in its units:

* BottomRadius, AtmosphereHeight: km (planet radius, thickness of the atmosphere).
* RayleighScattering (linear colour) x RayleighScatteringScale: scattering at the ground, km^-1;
  RayleighExponentialDistribution: the scale height, km (density exp(-h / H)).
* MieScattering x MieScatteringScale, MieAbsorption x MieAbsorptionScale: km^-1 (extinction =
  their sum); MieAnisotropy: g; MieExponentialDistribution: km.
* OtherAbsorption x OtherAbsorptionScale: absorption at the tent's tip, km^-1;
  OtherTentDistribution: TipAltitude (km), TipValue (1), Width (km from the tip to where the
  density reaches 0, i.e. half our `ozone_width_m`: Unreal's default 25 / 1 / 15 is Bruneton's
  10-40 km tent, which our Earth calls centre 25 km, width 30 km).
* GroundAlbedo: an FColor, 8-bit sRGB-encoded (Unreal decodes it to linear).
* MultiScatteringFactor: 1 = Hillaire's multiple scattering of all orders.

Each colour x scale pair is written as Unreal's defaults are: the scale is the largest channel
and the colour the coefficients divided by it (its largest component 1).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from atmos_warp.parameters import AtmosphereParameters
from atmos_warp.spectrum import linear_srgb_to_luminance, srgb_encode

from .engine_export import SUN_LAMBDA_POWER, engine_rgb_channels, folder_output, luminance_factors

KM = 1000.0
EXPORT_FORMAT_VERSION = 1
FILE_NAME = "sky_atmosphere.json"
#: USkyAtmosphereComponent clamps MieAnisotropy to this range (forward scattering only).
UNREAL_MIE_ANISOTROPY_RANGE = (0.0, 0.999)


def _colour(values) -> dict[str, float]:
    return {"R": float(values[0]), "G": float(values[1]), "B": float(values[2]), "A": 1.0}


def colour_and_scale(coefficients_per_km) -> tuple[dict[str, float], float]:
    """An Unreal colour x scale pair for three coefficients: scale = the largest, colour = values / scale."""
    values = np.asarray(coefficients_per_km, dtype=np.float64)
    scale = float(values.max())
    return _colour(values / scale if scale > 0 else np.ones(3)), scale


def _property(value: Any, unit: str) -> dict[str, Any]:
    return {"value": value, "unit": unit}


def sky_atmosphere_settings(parameters: AtmosphereParameters) -> dict[str, Any]:
    """The export's JSON: the component's properties with units, the sun's light, what does not map."""
    channels = engine_rgb_channels(parameters)

    def rgb(key: str, scale: float = 1.0) -> np.ndarray:
        return np.array([getattr(parameters, key)[i] for i in channels]) * scale

    rayleigh, rayleigh_scale = colour_and_scale(rgb("rayleigh_scattering_per_m", KM))
    mie, mie_scale = colour_and_scale(rgb("mie_scattering_per_m", KM))
    mie_absorption, mie_absorption_scale = colour_and_scale(rgb("mie_extinction_per_m", KM) - rgb("mie_scattering_per_m", KM))
    ozone, ozone_scale = colour_and_scale(rgb("ozone_absorption_per_m", KM))
    albedo = rgb("ground_albedo")
    albedo_8bit = np.round(np.clip(srgb_encode(albedo), 0.0, 1.0) * 255.0).astype(int)
    g = parameters.mie_phase_g
    anisotropy = min(max(g, UNREAL_MIE_ANISOTROPY_RANGE[0]), UNREAL_MIE_ANISOTROPY_RANGE[1])

    properties = {
        "BottomRadius": _property(parameters.bottom_radius_m / KM, "km"),
        "AtmosphereHeight": _property(parameters.atmosphere_thickness_m / KM, "km"),
        "GroundAlbedo": {
            "value": {"R": int(albedo_8bit[0]), "G": int(albedo_8bit[1]), "B": int(albedo_8bit[2]), "A": 255},
            "unit": "FColor, 8-bit sRGB-encoded (Unreal decodes it to linear)",
            "linear": [float(a) for a in albedo],
        },
        "MultiScatteringFactor": _property(1.0, "1 (all orders, Hillaire's approximation)"),
        "RayleighScatteringScale": _property(rayleigh_scale, "km^-1"),
        "RayleighScattering": _property(rayleigh, "linear colour, times RayleighScatteringScale"),
        "RayleighExponentialDistribution": _property(parameters.rayleigh_scale_height_m / KM, "km (scale height)"),
        "MieScatteringScale": _property(mie_scale, "km^-1"),
        "MieScattering": _property(mie, "linear colour, times MieScatteringScale"),
        "MieAbsorptionScale": _property(mie_absorption_scale, "km^-1"),
        "MieAbsorption": _property(mie_absorption, "linear colour, times MieAbsorptionScale"),
        "MieAnisotropy": _property(anisotropy, "1 (phase function g)"),
        "MieExponentialDistribution": _property(parameters.mie_scale_height_m / KM, "km (scale height)"),
        "OtherAbsorptionScale": _property(ozone_scale, "km^-1 (at the tent's tip)"),
        "OtherAbsorption": _property(ozone, "linear colour, times OtherAbsorptionScale"),
        "OtherTentDistribution": _property(
            {
                "TipAltitude": parameters.ozone_center_altitude_m / KM,
                "TipValue": 1.0,
                "Width": 0.5 * parameters.ozone_width_m / KM,
            },
            "TipAltitude km, TipValue 1, Width km (from the tip to zero density: half the tent's base)",
        ),
    }
    return {
        "format": "atmos-warp unreal sky atmosphere",
        "format_version": EXPORT_FORMAT_VERSION,
        "component": "USkyAtmosphereComponent (Unreal Engine 5)",
        "channel_wavelengths_nm": [parameters.wavelengths_nm[i] for i in channels],
        "properties": properties,
        "directional_light": directional_light(parameters),
        "not_mapped": not_mapped(parameters, anisotropy),
        "parameters": parameters.to_dict(),
    }


def directional_light(parameters: AtmosphereParameters) -> dict[str, Any]:
    """The sun, which SkyAtmosphere takes from a Directional Light (Atmosphere Sun Light on).

    Its illuminance at the top of the atmosphere in lux and its colour: Bruneton's sun factors
    (model.cc's SUN_SPECTRAL_RADIANCE_TO_LUMINANCE, lambda^0) turn the solar irradiance of each
    channel into the linear sRGB illuminance of that channel; lux is their luminance.
    """
    channels = engine_rgb_channels(parameters)
    _, sun_factors = luminance_factors(parameters)
    irradiance = np.array([parameters.solar_irradiance_w_m2_nm[i] for i in channels])
    illuminance_rgb = sun_factors * irradiance
    lux = float(linear_srgb_to_luminance(illuminance_rgb))
    peak = float(illuminance_rgb.max())
    return {
        "component": "UDirectionalLightComponent",
        "Intensity": _property(lux, f"lux (at the top of the atmosphere; lambda^{SUN_LAMBDA_POWER:g} sun factors of Bruneton)"),
        "LightColor": _property(_colour(illuminance_rgb / peak if peak > 0 else np.ones(3)), "linear colour"),
        "SourceAngle": _property(math.degrees(2.0 * parameters.sun_angular_radius_rad), "degrees (angular diameter)"),
        "bAtmosphereSunLight": _property(True, "flag"),
    }


def not_mapped(parameters: AtmosphereParameters, anisotropy: float) -> list[str]:
    notes = [
        "Colour channels: Unreal has R, G, B only; they are our "
        + ", ".join(f"{parameters.wavelengths_nm[i]:g}" for i in engine_rgb_channels(parameters))
        + " nm; other wavelengths of the parameters are not used.",
        "Solar irradiance is not a SkyAtmosphere property: it is the Directional Light's Intensity "
        "(lux) and LightColor, estimated in `directional_light`; the sun's disc size is its SourceAngle.",
        "Mie phase function: ours is Cornette-Shanks; Unreal's shader uses Henyey-Greenstein with the same g.",
        "Scattering orders: our tables sum a fixed number of orders; Unreal's MultiScatteringFactor = 1 is "
        "Hillaire's approximation of all orders (isotropic higher orders).",
        f"mu_s_min = {parameters.mu_s_min:.6g} (the lowest sun our tables cover) has no Unreal equivalent.",
        "GroundAlbedo is 8-bit sRGB in Unreal: `linear` gives the exact value.",
    ]
    if anisotropy != parameters.mie_phase_g:
        notes.append(
            f"mie_phase_g = {parameters.mie_phase_g:g} is outside Unreal's MieAnisotropy range "
            f"[{UNREAL_MIE_ANISOTROPY_RANGE[0]:g}, {UNREAL_MIE_ANISOTROPY_RANGE[1]:g}]; written as {anisotropy:g}."
        )
    return notes


def export_unreal(parameters: AtmosphereParameters, folder) -> list[Path]:
    """Write `folder`/sky_atmosphere.json (the folder absent or empty; whole or not at all)."""
    settings = sky_atmosphere_settings(parameters)
    with folder_output(folder) as temporary:
        (temporary / FILE_NAME).write_text(json.dumps(settings, indent=2) + "\n")
    return [Path(folder) / FILE_NAME]
