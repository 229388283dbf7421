"""How well a fitted atmosphere predicts sky samples it was not fitted to.

The fitted parameters' reference-size tables (Bruneton's by default, from the table cache) are
looked up at every sample; the error is the relative RMS per channel of model / observed - 1,
as the fit reports it. For relative data (photos, `--relative`) each group gets its closed-form
exposure (and white balance with `--white-balance`), the only thing solved on these samples.
`atmos-warp validate` (app.fit_command) writes VALIDATION.json and VALIDATION.png from it.
"""

from __future__ import annotations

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
