"""Fitting an atmosphere: Levenberg-Marquardt on the accurate model, refreshed against reference tables.

The fit minimises Phi(z) = |F(z)|^2 / 2 of fit/accurate_model.py, the negative log posterior of
the free quantities (data residuals over their noise level, plus the prior's z-scores):

* **Levenberg-Marquardt** (Marquardt's diagonal scaling, Nielsen's damping update): the step
  solves (J^T J + lambda diag(J^T J)) dz = -g with g the exact gradient of Phi (JAX for
  single scattering and the prior, the Warp tape's adjoint for the tables' higher orders) and
  J the Gauss-Newton Jacobian of `AccurateSkyModel.jacobian` (exact for single scattering and
  the prior, forward differences of tiny tables for the higher orders: one cheap pass per free
  quantity). A step is kept when Phi falls. It has converged when the Newton decrement
  g^T (J^T J)^-1 g / 2, the fall of Phi that a Gauss-Newton step still promises, is below
  `tolerance` (in chi^2 / 2 units: the parameters are then within about 0.05 standard errors of
  the optimum). optimistix's LevenbergMarquardt builds J by differentiating F itself (one
  backward pass per residual through the Warp tape, or a forward mode Warp does not have),
  which is why the iteration is written here; optimistix stays the fit's BFGS (fit/solve.py).
* **Refreshes** (`fit_sky`): a first solve on the coarse tables alone (C = 1), then solves with
  C refreshed from reference tables at the last answer, until an answer moves by less than
  `MOVE_TOLERANCE` posterior standard deviations; the answer is then evaluated once more on
  the reference tables (the model's agreement with them is reported, and held-out samples are
  predicted there).
* **Noise level**: sigma, the relative error of one sample, is the residual RMS of the last
  solve (at least `SIGMA_FLOOR`): the data's weight against the prior is set by how well the
  model fits, as in empirical Bayes. Standard errors come from (J^T J)^-1 at the answer.
* **Multi-start**: when the first answer has a quantity outside its clear-sky range, the first
  solve is repeated from the `STARTS` atmospheres (clear, hazy, dusty); every optimum is listed,
  the lowest Phi goes on.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from atmos_warp.errors import OptionError
from atmos_warp.parameters import AtmosphereParameters

from .accurate_model import AccurateSkyModel
from .model import FitError, prepare_observations, relative_rms_per_channel
from .quantities import QUANTITIES, NO_PRIOR, Prior

MOVE_TOLERANCE = 0.2
MAX_REFRESHES = 3
SIGMA_FLOOR = 0.003
DEFAULT_TOLERANCE = 1e-3
MAX_REJECTIONS = 10
#: Distinct starting atmospheres for multi-start (values of the aerosol quantities).
STARTS = {
    "clear": {"aerosol_optical_depth_550nm": 0.05, "angstrom_exponent": 1.4, "aerosol_single_scattering_albedo": 0.95,
              "mie_phase_g": 0.7, "mie_scale_height_m": 1200.0},
    "hazy": {"aerosol_optical_depth_550nm": 0.3, "angstrom_exponent": 1.3, "aerosol_single_scattering_albedo": 0.9,
             "mie_phase_g": 0.7, "mie_scale_height_m": 2000.0},
    "dusty": {"aerosol_optical_depth_550nm": 0.4, "angstrom_exponent": 0.3, "aerosol_single_scattering_albedo": 0.92,
              "mie_phase_g": 0.75, "mie_scale_height_m": 2500.0},
}

Progress = Callable[[str], None]


@dataclasses.dataclass
class SolveResult:
    """One Levenberg-Marquardt solve: where it ended, how, and Phi after every step."""

    z: np.ndarray
    objective: float
    steps: int
    converged: bool
    message: str
    history: list[float]
    hessian: np.ndarray


def levenberg_marquardt(model: AccurateSkyModel, z0: np.ndarray, max_steps: int = 30, tolerance: float = DEFAULT_TOLERANCE,
                        progress: Progress | None = None, label: str = "") -> SolveResult:
    """Minimise model.objective from z0 (module text). Never raises for a bad trial point: it is rejected."""
    value_and_grad = jax.value_and_grad(model.objective)

    def evaluate(z):
        phi, g = value_and_grad(jnp.asarray(z))
        return float(phi), np.asarray(g, dtype=np.float64)

    z = np.asarray(z0, dtype=np.float64).copy()
    phi, g = evaluate(z)
    if not (math.isfinite(phi) and np.all(np.isfinite(g))):
        raise FitError(f"the fit's objective is not finite at its start ({phi}); {model.multiple.last_error or 'check the samples'}")
    J = model.jacobian(z)
    H = J.T @ J
    damping, growth = 1e-3, 2.0
    history, rejections = [phi], 0
    message = f"stopped after {max_steps} steps without converging"
    converged = False
    steps = 0
    for steps in range(1, max_steps + 1):
        decrement = 0.5 * float(g @ np.linalg.lstsq(H, g, rcond=1e-12)[0])
        if decrement < tolerance:
            converged, message = True, f"converged: the Newton decrement {decrement:.2g} < {tolerance:g}"
            steps -= 1
            break
        scale = np.maximum(np.diag(H), 1e-12 * max(np.diag(H).max(), 1e-300))
        dz = np.linalg.solve(H + damping * np.diag(scale), -g)
        predicted = -(g @ dz + 0.5 * dz @ H @ dz)
        try:
            trial = float(model.objective(jnp.asarray(z + dz)))
        except Exception:  # an invalid atmosphere (a ParameterError inside the callback): reject
            trial = math.nan
        ratio = (phi - trial) / predicted if predicted > 0 else -1.0
        if math.isfinite(trial) and trial < phi:
            z = z + dz
            phi, g = evaluate(z)
            J = model.jacobian(z)
            H = J.T @ J
            damping *= max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3)
            growth, rejections = 2.0, 0
        else:
            damping *= growth
            growth *= 2.0
            rejections += 1
            if rejections >= MAX_REJECTIONS:
                message = f"stalled: {rejections} steps in a row did not lower the objective"
                break
        history.append(phi)
        if progress:
            progress(f"{label}step {steps}: Phi {phi:.6g} (damping {damping:.2g})")
    return SolveResult(z, phi, steps, converged, message, history, H)


@dataclasses.dataclass
class FitOutcome:
    """What `fit_sky` found (see the report's keys in fit/fit_report.py)."""

    parameters: AtmosphereParameters
    free: tuple[str, ...]
    quantities: dict[str, float]
    initial_quantities: dict[str, float]
    std_errors: dict[str, float]
    determined_by: dict[str, dict[str, Any]]
    converged: bool
    message: str
    steps: int
    objective_initial: float
    objective_final: float
    rel_rms_initial: dict[str, float]
    rel_rms_final: dict[str, float]
    sigma: float
    agreement: dict[str, float]
    stages: list[dict[str, Any]]
    starts: list[dict[str, Any]]
    history: list[float]
    exposure: list[Any]
    model_values_final: np.ndarray
    wall_s: float
    timings_s: dict[str, float]
    prior: dict[str, Any]
    settings: dict[str, Any]
    heldout: dict[str, Any] | None = None


def _rms(model: AccurateSkyModel, z) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    radiance = model.radiance(jnp.asarray(z))
    residuals, log_scale = model.sky.residuals_of_radiance(radiance)
    colours = np.asarray(model.sky.colours_of_radiance(radiance)) * np.exp(np.asarray(log_scale))[model.observations.group_index]
    return relative_rms_per_channel(np.asarray(residuals), model.observations), colours, np.exp(np.asarray(log_scale))


def _noise_level(model: AccurateSkyModel, z) -> float:
    data = np.asarray(model.data_residuals_of_radiance(model.radiance(jnp.asarray(z))))
    dof = max(data.size - len(model.free), 1)
    mean_weight = float(model.observations.weights[model.observations.usable].mean())
    return max(math.sqrt(float(data @ data) / dof / mean_weight), SIGMA_FLOOR)


def _posterior(model: AccurateSkyModel, z) -> tuple[np.ndarray, np.ndarray]:
    J = model.jacobian(z)
    covariance = np.linalg.pinv(J.T @ J, rcond=1e-12)
    return covariance, np.sqrt(np.maximum(np.diag(covariance), 0.0))


def _move(z_from, z_to, sd_z) -> float:
    return float(np.max(np.abs(np.asarray(z_to) - np.asarray(z_from)) / np.maximum(sd_z, 1e-12)))


def _with_start(model: AccurateSkyModel, start: dict[str, float]) -> np.ndarray:
    z = model.z0.copy()
    for i, name in enumerate(model.free):
        if name in start:
            z[i] = QUANTITIES[name].coordinate_of(start[name])
    return z


def _implausible(model: AccurateSkyModel, z) -> list[str]:
    values = model.free_values(jnp.asarray(z))
    out = []
    for name in model.free:
        low, high = QUANTITIES[name].clear_sky_range
        if not low <= float(values[name]) <= high:
            out.append(name)
    return out


def fit_sky(samples, initial: AtmosphereParameters, free: Sequence[str], *, relative: bool = False, white_balance: bool = False,
            prior: Prior = NO_PRIOR, coarse_sizes="small", jacobian_sizes="tiny", reference_sizes="bruneton", orders: int = 4,
            max_steps: int = 30, tolerance: float = DEFAULT_TOLERANCE, multi_start: bool = True,
            heldout=None, progress: Progress | None = None) -> FitOutcome:
    """Fit the free quantities to the samples (module text); `heldout` samples are predicted, never fitted."""
    wall = time.perf_counter()
    say = progress or (lambda message: None)
    observations = prepare_observations(samples)
    usable = int(observations.usable.sum())
    if usable < len(free):
        raise OptionError(f"the samples give {usable} usable values for {len(free)} free quantities; "
                          f"free fewer quantities (--free) or give more samples")
    model = AccurateSkyModel(None, initial, free, relative=relative, white_balance=white_balance, prior=prior,
                             coarse_sizes=coarse_sizes, jacobian_sizes=jacobian_sizes, reference_sizes=reference_sizes,
                             orders=orders, observations=observations)
    timings: dict[str, float] = {}
    stages: list[dict[str, Any]] = []
    history: list[float] = []
    steps_total = 0

    tic = time.perf_counter()
    model.refresh_jacobian_correction(model.z0)
    rms_initial, _, _ = _rms(model, model.z0)
    objective_initial = float(model.objective(jnp.asarray(model.z0)))
    # Stage 1: the coarse tables alone, from the initial atmosphere (and other starts if implausible).
    first = levenberg_marquardt(model, model.z0, max_steps, tolerance, say, "coarse tables: ")
    starts = [{"start": "initial", "objective": first.objective, "converged": first.converged,
               "quantities": {k: float(v) for k, v in model.free_values(jnp.asarray(first.z)).items()}}]
    if multi_start and _implausible(model, first.z):
        say(f"outside the clear-sky ranges ({', '.join(_implausible(model, first.z))}): trying other starts")
        for name, start in STARTS.items():
            if not any(key in model.free for key in start):
                continue
            z_start = _with_start(model, start)
            model.refresh_jacobian_correction(z_start)
            result = levenberg_marquardt(model, z_start, max_steps, tolerance, say, f"start {name}: ")
            starts.append({"start": name, "objective": result.objective, "converged": result.converged,
                           "quantities": {k: float(v) for k, v in model.free_values(jnp.asarray(result.z)).items()}})
            steps_total += result.steps
            if result.objective < first.objective:
                first = result
    steps_total += first.steps
    history += first.history
    stages.append({"correction": "none (coarse tables)", "steps": first.steps, "objective": first.objective, "converged": first.converged})
    timings["coarse_stage_s"] = time.perf_counter() - tic

    z = first.z
    last = first
    reference = None
    converged = False
    for refresh in range(1, MAX_REFRESHES + 1):
        tic = time.perf_counter()
        say(f"refresh {refresh}: {model.reference_sizes} tables at the current answer")
        reference = model.reference_evaluation(z)
        model.refresh_correction(z, reference)
        model.sigma = _noise_level(model, z)
        last = levenberg_marquardt(model, z, max_steps, tolerance, say, f"refresh {refresh}: ")
        _, sd_z = _posterior(model, last.z)
        move = _move(z, last.z, sd_z)
        stages.append({"correction": f"{model.reference_sizes} tables at refresh {refresh}", "sigma": model.sigma, "steps": last.steps,
                       "objective": last.objective, "converged": last.converged, "move_sd": move,
                       "seconds": time.perf_counter() - tic})
        steps_total += last.steps
        history += last.history
        z = last.z
        if move < MOVE_TOLERANCE and last.converged:
            converged = True
            break
    # The answer on the reference tables: the agreement, and the held-out prediction.
    tic = time.perf_counter()
    heldout_geometry = None
    heldout_obs = None
    if heldout is not None:
        heldout_obs = prepare_observations(heldout)
        from atmos_warp.lookups import sky_coordinates

        heldout_geometry = sky_coordinates(model.initial, heldout_obs.altitude_m, np.radians(heldout_obs.view_zenith_deg),
                                           np.radians(heldout_obs.sun_zenith_deg), np.radians(heldout_obs.azimuth_deg))
    reference = model.reference_evaluation(z, heldout_geometry)
    model.refresh_correction(z, reference)
    agreement = model.agreement_with_reference_tables(z, reference)
    timings["final_reference_s"] = time.perf_counter() - tic
    covariance, sd_z = _posterior(model, z)
    rms_final, colours, exposure = _rms(model, z)
    outcome_quantities = {k: float(v) for k, v in model.free_values(jnp.asarray(z)).items()}
    std_errors, determined = _uncertainties(model, z, covariance)
    message = last.message if converged else (
        f"not converged: {'the last solve ' + last.message if not last.converged else 'the answer still moved by more than ' + str(MOVE_TOLERANCE) + ' sd after ' + str(MAX_REFRESHES) + ' refreshes'}")
    heldout_report = None
    if heldout is not None:
        heldout_report = _heldout_errors(model, heldout_obs, reference["extra_total"], exposure)
    return FitOutcome(
        parameters=model.parameters(z), free=model.free, quantities=outcome_quantities,
        initial_quantities={name: model.quantities.initial[name] for name in model.free},
        std_errors=std_errors, determined_by=determined, converged=converged, message=message, steps=steps_total,
        objective_initial=objective_initial, objective_final=float(model.objective(jnp.asarray(z))),
        rel_rms_initial=rms_initial, rel_rms_final=rms_final, sigma=model.sigma, agreement=agreement, stages=stages,
        starts=starts, history=history, exposure=np.asarray(exposure).tolist(), model_values_final=colours,
        wall_s=time.perf_counter() - wall, timings_s={**timings, "reference_precompute_s": model.reference_seconds},
        prior=prior.describe(), settings={"coarse_sizes": str(coarse_sizes), "jacobian_sizes": str(jacobian_sizes),
                                          "reference_sizes": str(reference_sizes), "orders": orders, "relative": relative,
                                          "white_balance": white_balance, "tolerance": tolerance},
        heldout=heldout_report,
    )


def _uncertainties(model: AccurateSkyModel, z, covariance) -> tuple[dict[str, float], dict[str, dict[str, Any]]]:
    """Standard errors in each quantity's unit, and for each quantity whether the data or the prior determined it."""
    zj = jnp.asarray(z)
    derivative = np.array([float(jax.grad(lambda t, i=i, name=name: QUANTITIES[name].value_of(t[i]))(zj)[i])
                           for i, name in enumerate(model.free)])
    std_errors = {name: float(abs(derivative[i]) * math.sqrt(max(covariance[i, i], 0.0))) for i, name in enumerate(model.free)}
    determined: dict[str, dict[str, Any]] = {}
    for i, name in enumerate(model.free):
        spec = model.prior.mean_and_sd(name)
        if spec is None:
            determined[name] = {"by": "data", "posterior_over_prior_sd": None}
            continue
        q = QUANTITIES[name]
        space_derivative = float(jax.grad(lambda t: q._space(q.value_of(t)))(zj[i]))
        ratio = abs(space_derivative) * math.sqrt(max(covariance[i, i], 0.0)) / spec[1]
        by = "data" if ratio < 0.5 else ("prior" if ratio > 0.9 else "data and prior")
        determined[name] = {"by": by, "posterior_over_prior_sd": ratio}
    return std_errors, determined


def _heldout_errors(model: AccurateSkyModel, observations, radiance: np.ndarray, exposure: np.ndarray) -> dict[str, Any]:
    """Relative RMS per channel of the fitted atmosphere on held-out samples (reference tables).

    For relative data the held-out samples get their own closed-form exposure per group (and white
    balance), the one thing solved on them; absolute data are predicted as they are.
    """
    from .model import SkyModel

    held = SkyModel(None, model.initial, ("mie_phase_g",), model.sky.relative, white_balance=model.sky.white_balance,
                    sizes=model.coarse_sizes, orders=model.orders, robust_scale=model.sky.robust_scale,
                    model_wavelengths_nm=model.initial.wavelengths_nm if observations.is_rgb else None, observations=observations)
    residuals, _ = held.residuals_of_radiance(jnp.asarray(radiance))
    return {"n_samples": observations.n_samples, "rel_rms": relative_rms_per_channel(np.asarray(residuals), observations)}
