"""`atmos-warp validate`: how well a fitted atmosphere predicts sky samples it was not fitted to.

The fitted parameters' reference-size tables (Bruneton's by default, from the table cache) are
looked up at every sample; the error is the relative RMS per channel of model / observed - 1,
as the fit reports it. For relative data (photos, `--relative`) each group gets its closed-form
exposure (and white balance with `--white-balance`), the only thing solved on these samples.
Writes VALIDATION.json and VALIDATION.png (observed against predicted along view zenith).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from atmos_warp.errors import OptionError


def predict(parameters, samples, *, relative: bool, white_balance: bool, sizes="bruneton", orders: int = 4) -> dict[str, Any]:
    """Prediction errors of `parameters` at `samples` (module text); raises OptionError for other wavelengths."""
    import jax.numpy as jnp

    from atmos_warp.cache import cached_tables
    from atmos_warp.lookups import TableLookup

    from .model import SkyModel, prepare_observations, relative_rms_per_channel

    observations = prepare_observations(samples)
    if observations.wavelengths_nm is not None:
        have = np.asarray(parameters.wavelengths_nm, dtype=float)
        missing = [w for w in observations.wavelengths_nm if not np.any(np.abs(have - w) < 1e-6)]
        if missing:
            raise OptionError(
                f"the samples are at {', '.join(f'{w:g}' for w in missing)} nm, which the fitted atmosphere does not have "
                f"(it has {', '.join(f'{w:g}' for w in have)} nm); validate with samples at the fit's wavelengths"
            )
    model = SkyModel(None, parameters, ("mie_phase_g",), relative, white_balance=white_balance, sizes=sizes, orders=orders,
                     observations=observations,
                     model_wavelengths_nm=parameters.wavelengths_nm if observations.is_rgb else None)
    lookup = TableLookup(cached_tables(model.initial, sizes, orders))
    radiance, _ = lookup.sky_radiance_at(*model.geometry)
    residuals, log_scale = model.residuals_of_radiance(jnp.asarray(radiance))
    colours = np.asarray(model.colours_of_radiance(jnp.asarray(radiance))) * np.exp(np.asarray(log_scale))[observations.group_index]
    return {
        "n_samples": observations.n_samples,
        "rel_rms": relative_rms_per_channel(np.asarray(residuals), observations),
        "exposure": np.exp(np.asarray(log_scale)).tolist() if relative else None,
        "sizes": str(sizes),
        "model_values": colours,
    }


def command_validate(args) -> None:
    from atmos_warp.atomic_io import ensure_writable_folder, write_text_atomic
    from atmos_warp.parameters import AtmosphereParameters

    from .cli import photo_samples
    from .report import _channel_colours, _save_figure

    if bool(args.samples) == bool(args.photo):
        raise OptionError("give sky samples (SAMPLES.csv ...) or --photo PHOTO, not both and not neither")
    if args.photo and not args.camera:
        raise OptionError("--photo needs --camera (equirect, fisheye-equidistant, fisheye-equisolid or pinhole)")
    output = Path(args.output)
    if output.suffix.lower() != ".json":
        raise OptionError(f"-o {output}: give a .json path (the plot goes beside it as .png)")
    ensure_writable_folder(output)
    parameters = AtmosphereParameters.load(args.fitted)
    relative = args.relative or bool(args.photo)
    if args.photo:
        samples, _ = photo_samples(args)
    else:
        from .samples import concatenate, read_samples_csv

        samples = concatenate([read_samples_csv(path, group=index) for index, path in enumerate(args.samples)])
    result = predict(parameters, samples, relative=relative, white_balance=args.white_balance, sizes=args.table_size, orders=args.orders)
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4))
    observed = np.asarray(samples.values)
    for index, (channel, colour) in enumerate(zip(samples.channels, _channel_colours(samples.channels))):
        axis.scatter(samples.view_zenith_deg, observed[:, index], s=8, color=colour, alpha=0.5, label=f"{channel} observed")
        axis.scatter(samples.view_zenith_deg, result["model_values"][:, index], s=8, color=colour, marker="x", label=f"{channel} predicted")
    axis.set_yscale("log")
    axis.set_xlabel("view zenith (deg)")
    axis.set_ylabel("radiance" if not relative else "colour (exposure solved)")
    rms = ", ".join(f"{k} {100 * v:.1f} %" for k, v in result["rel_rms"].items())
    axis.set_title(f"{Path(args.fitted).name} on {result['n_samples']} samples: relative RMS {rms}", fontsize=9)
    axis.legend(fontsize=6, ncol=2)
    report = {key: value for key, value in result.items() if key != "model_values"}
    report.update(fitted=str(args.fitted), samples=[str(p) for p in (args.samples or args.photo)], relative=relative)
    write_text_atomic(output, json.dumps(report, indent=2) + "\n")
    _save_figure(figure, output.with_suffix(".png"))
    print(f"validate: {result['n_samples']} samples, relative RMS {rms}", file=sys.stderr)
    print(f"  wrote {output}\n  wrote {output.with_suffix('.png')}", file=sys.stderr)
