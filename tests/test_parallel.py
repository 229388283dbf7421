"""The two-process precompute gives exactly the single-process tables, and the same gradients."""

import gc

import numpy as np
import pytest
import warp as wp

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


def test_float64_stays_in_one_process_and_large_gradients_use_two():
    assert AtmospherePrecomputation(earth(), "bruneton", 2, precision="float64").workers == 1
    assert AtmospherePrecomputation(earth(), "bruneton", 2, requires_grad=True).workers == 2


def taped_gradients(workers: int, hand_written_adjoints: bool = True) -> dict:
    parameters = earth().replace(ground_albedo=0.3)
    with AtmospherePrecomputation(
        parameters, "tiny", 3, requires_grad=True, workers=workers, hand_written_adjoints=hand_written_adjoints
    ) as run:
        run.run()
        mu = np.array([0.9, 0.2, -0.05, 0.5])
        mu_s = np.array([0.7, 0.1, 0.3, -0.1])
        r = np.full(4, parameters.bottom_radius_m + 500.0)
        radiance, _ = run.sky_radiance(r, mu, mu_s, mu * mu_s)
        return run.gradients([(radiance, np.ones((4, 3)))])


def test_two_processes_give_the_same_gradients():
    """The worker's share of every adjoint (Warp's and the hand-written ones) reaches the gradients."""
    single = taped_gradients(1)
    for hand_written in (True, False):
        double = taped_gradients(2, hand_written)
        for key, value in single.items():
            np.testing.assert_allclose(double[key], value, rtol=2e-4, atol=1e-30, err_msg=f"{key} (hand-written {hand_written})")


def test_a_dropped_differentiable_precompute_stops_its_worker():
    run = AtmospherePrecomputation(earth(), "tiny", 2, requires_grad=True, workers=2).run()
    process = run._splitter._process
    assert process.poll() is None  # kept for the backward passes
    del run
    gc.collect()
    assert process.wait(timeout=10) is not None


def test_an_interrupted_backward_refuses_to_go_on(monkeypatch):
    """Ctrl-C during a split launch leaves the worker's reply unread: later launches must not mix results."""
    parameters = earth()
    with AtmospherePrecomputation(parameters, "tiny", 2, requires_grad=True, workers=2) as run:
        run.run()
        radiance, _ = run.sky_radiance([parameters.bottom_radius_m], [0.5], [0.3], [0.2])
        launch = wp.launch

        def interrupted(kernel, *args, **kwargs):
            if kernel.key.endswith("_table_adjoint"):  # the main half of a split, hand-written adjoint
                raise KeyboardInterrupt
            return launch(kernel, *args, **kwargs)

        monkeypatch.setattr(wp, "launch", interrupted)
        with pytest.raises(KeyboardInterrupt):
            run.gradients([(radiance, np.ones((1, 3)))])
        monkeypatch.setattr(wp, "launch", launch)
        with pytest.raises(RuntimeError, match="stopped by an earlier interruption"):
            run.gradients([(radiance, np.ones((1, 3)))])
