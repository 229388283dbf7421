"""The hand-written adjoints of the heavy kernels against Warp's own adjoints of the forward kernels.

float64, tiny tables from a real precompute, random output cotangents; every gradient array the
adjoints write is compared. (tests/test_gradients.py checks the whole chain against central
finite differences.)
"""

import numpy as np
import pytest
import warp as wp

from atmos_warp import kernel_variants
from atmos_warp.parameters import earth
from atmos_warp.precompute import AtmospherePrecomputation

k = kernel_variants.load("float64")
vec3d = k.precision.vec3r
vec2d = k.precision.vec2r


@pytest.fixture(scope="module")
def tiny_run():
    # A sun low enough, and albedo non-zero, for the ground and twilight branches to matter.
    return AtmospherePrecomputation(earth(), "tiny", orders=3, precision="float64", workers=1).run()


def differentiable_copy(array: wp.array) -> wp.array:
    return wp.array(array.numpy(), dtype=array.dtype, device="cpu", requires_grad=True)


def random_like(array: wp.array, seed: int) -> wp.array:
    values = np.random.default_rng(seed).uniform(-1.0, 1.0, array.numpy().shape)
    return wp.array(values, dtype=array.dtype, device="cpu")


def assert_close(hand_written: wp.array, warp_adjoint: wp.array, name: str) -> None:
    """Relative to the largest entry for tables; entry by entry for the parameter arrays."""
    a = hand_written.numpy()
    b = warp_adjoint.numpy()
    scale = max(np.abs(b).max(), 1e-300)
    if name in ("spectral", "scalars"):
        scale = np.maximum(np.abs(b), 1e-12 * scale)
    error = (np.abs(a - b) / scale).max()
    assert error < 1e-10, f"{name}: max |hand-written - Warp| / max |Warp| = {error:.3e}"
    assert np.abs(b).max() > 0.0, f"{name}: the gradient is zero, the comparison proves nothing"


def test_ray_integral_adjoint_equals_warp_adjoint(tiny_run):
    run = tiny_run
    a = run.groups[0].arrays
    sizes = run.sizes
    shape = sizes.scattering_shape
    transmittance = differentiable_copy(a["transmittance"])
    density = differentiable_copy(a["single_rayleigh"])  # any positive 4D table will do
    before = differentiable_copy(a["single_mie"])
    delta = wp.zeros(shape, dtype=vec3d, device="cpu", requires_grad=True)
    after = wp.zeros(shape, dtype=vec3d, device="cpu", requires_grad=True)
    tape = wp.Tape()
    with tape:
        wp.launch(
            k.multiple_scattering.compute_multiple_scattering_table,
            dim=shape,
            inputs=[run.atmosphere, transmittance, density, sizes.multiple_scattering_intervals, before, delta, after, 0],
            device="cpu",
        )
    adj_delta = random_like(delta, 1)
    adj_after = random_like(after, 2)
    tape.backward(grads={delta: adj_delta, after: adj_after})

    hand = {name: wp.zeros_like(array) for name, array in (("transmittance", transmittance), ("density", density), ("before", before))}
    wp.launch(
        k.multiple_scattering_adjoint.multiple_scattering_table_adjoint,
        dim=shape,
        inputs=[
            run.atmosphere, transmittance, density, sizes.multiple_scattering_intervals, adj_delta, adj_after,
            hand["transmittance"], hand["density"], hand["before"], 0,
        ],
        device="cpu",
    )
    assert_close(hand["transmittance"], transmittance.grad, "transmittance")
    assert_close(hand["density"], density.grad, "density")
    assert_close(hand["before"], before.grad, "scattering_before")


@pytest.mark.parametrize("order", [2, 3])
def test_scattering_density_adjoint_equals_warp_adjoint(tiny_run, order):
    run = tiny_run
    group = run.groups[0]
    a = group.arrays
    shape = run.sizes.scattering_shape
    spectral = differentiable_copy(group.spectral)
    scalars = differentiable_copy(run.scalars)
    transmittance = differentiable_copy(a["transmittance"])
    single_rayleigh = differentiable_copy(a["single_rayleigh"])
    single_mie = differentiable_copy(a["single_mie"])
    multiple = differentiable_copy(a["scattering"])  # stands for L_{n-1} at order 3
    ground_irradiance = differentiable_copy(a["irradiance"])
    phases = differentiable_copy(run.view_phases)
    directions = [run.density_cos_thetas, run.density_sin_thetas, run.density_cos_phis, run.density_sin_phis]
    density = wp.zeros(shape, dtype=vec3d, device="cpu", requires_grad=True)
    tape = wp.Tape()
    with tape:
        wp.launch(
            k.multiple_scattering.compute_scattering_density_table,
            dim=shape,
            inputs=[
                run.atmosphere, spectral, scalars, transmittance, single_rayleigh, single_mie, multiple,
                ground_irradiance, *directions, phases, order, density, 0,
            ],
            device="cpu",
        )
    adj_density = random_like(density, 3)
    tape.backward(grads={density: adj_density})

    inputs = {
        "spectral": spectral, "scalars": scalars, "transmittance": transmittance, "single_rayleigh": single_rayleigh,
        "single_mie": single_mie, "multiple": multiple, "ground_irradiance": ground_irradiance, "phases": phases,
    }
    hand = {name: wp.zeros_like(array) for name, array in inputs.items()}
    wp.launch(
        k.multiple_scattering_adjoint.scattering_density_table_adjoint,
        dim=shape,
        inputs=[
            run.atmosphere, spectral, scalars, transmittance, single_rayleigh, single_mie, multiple, ground_irradiance,
            *directions, phases, order, adj_density, *hand.values(), 0,
        ],
        device="cpu",
    )
    compared = ["spectral", "scalars", "transmittance", "ground_irradiance", "phases"]
    compared += ["single_rayleigh", "single_mie"] if order == 2 else ["multiple"]
    for name in compared:
        assert_close(hand[name], inputs[name].grad, name)
