"""The two-process forward precompute gives exactly the single-process tables."""

import numpy as np

from atmos_warp.parameters import earth
from atmos_warp.precompute import AtmospherePrecomputation
from atmos_warp.tables import TABLE_NAMES


def test_two_processes_give_bit_identical_tables():
    parameters = earth().replace(mie_scattering_per_m=6e-6, mie_extinction_per_m=7e-6)
    single = AtmospherePrecomputation(parameters, "small", 3, workers=1).run().tables()
    double = AtmospherePrecomputation(parameters, "small", 3, workers=2)
    assert double.workers == 2
    double = double.run().tables()
    for name in TABLE_NAMES:
        np.testing.assert_array_equal(getattr(double, name), getattr(single, name), err_msg=name)


def test_gradients_and_float64_stay_in_one_process():
    assert AtmospherePrecomputation(earth(), "bruneton", 2, requires_grad=True).workers == 1
    assert AtmospherePrecomputation(earth(), "bruneton", 2, precision="float64").workers == 1
