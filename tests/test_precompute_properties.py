"""Property tests over physically sensible parameter ranges: the tables stay physical.

No NaN or Inf anywhere, radiance and irradiance >= 0, transmittance in [0, 1], for random
atmospheres (scale heights, coefficients, g, ozone, albedo) at the 'tiny' size.
"""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from atmos_warp.lookups import TableLookup
from atmos_warp.parameters import earth
from atmos_warp.precompute import precompute_tables

atmospheres = st.fixed_dictionaries(
    {
        "rayleigh_scale_height_m": st.floats(4000, 12000),
        "mie_scale_height_m": st.floats(500, 5000),
        "rayleigh_scattering_per_m": st.lists(st.floats(1e-7, 1e-4), min_size=3, max_size=3),
        "mie_scattering_per_m": st.floats(0, 5e-5),
        "mie_albedo": st.floats(0.5, 1.0),
        "mie_phase_g": st.floats(-0.9, 0.95),
        "ozone_absorption_per_m": st.floats(0, 1e-5),
        "ground_albedo": st.floats(0, 1),
    }
)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(atmospheres)
def test_tables_are_physical_for_random_atmospheres(values):
    mie_albedo = values.pop("mie_albedo")
    values["mie_extinction_per_m"] = values["mie_scattering_per_m"] / mie_albedo
    tables = precompute_tables(earth().replace(**values), "tiny", orders=3)
    for name in ("transmittance", "scattering", "single_mie_scattering", "irradiance"):
        array = getattr(tables, name)
        assert np.all(np.isfinite(array)), name
        assert np.all(array >= 0), name
    assert np.all(tables.transmittance <= 1.0)
    rng = np.random.default_rng(0)
    n = 200
    radiance, transmittance = TableLookup(tables).sky_radiance(
        rng.uniform(0, 100_000, n), rng.uniform(0, np.pi, n), rng.uniform(0, np.pi, n), rng.uniform(0, 2 * np.pi, n)
    )
    assert np.all(np.isfinite(radiance)) and np.all(radiance >= 0)
    assert np.all((transmittance >= 0) & (transmittance <= 1))
