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
* **Refreshes** (`fit_sky`): a first solve whose correction follows `intermediate_sizes` tables
  (`small`) at every accepted step (cheap, no tape), then solves with C fixed from reference
  tables at the last answer, refreshed until an answer moves by less than `MOVE_TOLERANCE`
  posterior standard deviations; the answer is then evaluated once more on the reference
  tables (the model's agreement with them is reported, and held-out samples are predicted there).
* **Noise level**: sigma, the relative error of one sample, is the residual RMS of the last
  solve (at least `SIGMA_FLOOR`): the data's weight against the prior is set by how well the
  model fits, as in empirical Bayes. Standard errors come from (J^T J)^-1 at the answer.
* **Amounts first**: the first stage solves for the amounts (AOD, g, albedo) with the profile and
  spectral-shape quantities held, then for all (`_first_stage`).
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
MAX_REFRESHES = 4
SIGMA_FLOOR = 0.003
DEFAULT_TOLERANCE = 1e-3
MAX_REJECTIONS = 10
#: Held in the first solve of the first stage (see `_first_stage`).
SHAPE_QUANTITIES = ("mie_scale_height_m", "rayleigh_scale_height_m", "aerosol_single_scattering_albedo", "angstrom_exponent",
                    "surface_pressure_pa", "ozone_column_du")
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
                        progress: Progress | None = None, label: str = "",
                        on_accept: Callable[[np.ndarray], None] | None = None, hold: Sequence[str] = ()) -> SolveResult:
    """Minimise model.objective from z0 (module text). Never raises for a bad trial point: it is rejected.

    `on_accept(z)` runs after every accepted step (the first stage refreshes the correction there);
    the objective and its gradient are then evaluated anew. Steps are projected onto the bounds
    (quantities on a bound with the gradient pushing outward are held: the active set), and no
    step moves a coordinate by more than 1 in log units or a quarter of its range.
    """
    evaluate = model.objective_and_gradient

    lower = np.array([QUANTITIES[name].coordinate_bounds[0] for name in model.free])
    upper = np.array([QUANTITIES[name].coordinate_bounds[1] for name in model.free])
    largest_step = np.array([1.0 if QUANTITIES[name].solver_space == "log" else 0.25 * (QUANTITIES[name].bounds[1] - QUANTITIES[name].bounds[0])
                             for name in model.free])
    held = np.array([name in hold for name in model.free])
    z = np.clip(np.asarray(z0, dtype=np.float64), lower, upper)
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
        # Quantities on a bound that the gradient pushes outward are held there (the active set).
        span = upper - lower
        active = ((z <= lower + 1e-9 * span) & (g > 0)) | ((z >= upper - 1e-9 * span) & (g < 0)) | held
        free = ~active
        H_free, g_free = H[np.ix_(free, free)], g[free]
        decrement = 0.5 * float(g_free @ np.linalg.lstsq(H_free, g_free, rcond=1e-12)[0]) if free.any() else 0.0
        if decrement < tolerance:
            converged = True
            bound = [name for name, a, h in zip(model.free, active, held) if a and not h]
            message = f"converged: the Newton decrement {decrement:.2g} < {tolerance:g}" + (f" (on a bound: {', '.join(bound)})" if bound else "")
            steps -= 1
            break
        scale = np.maximum(np.diag(H_free), 1e-12 * max(np.diag(H_free).max(), 1e-300))
        dz = np.zeros_like(z)
        dz[free] = np.linalg.solve(H_free + damping * np.diag(scale), -g_free)
        dz *= min(1.0, float(np.min(largest_step / np.maximum(np.abs(dz), 1e-300))))
        step = np.clip(z + dz, lower, upper) - z
        predicted = -(g @ step + 0.5 * step @ H @ step)
        try:
            trial = float(model.objective(jnp.asarray(z + step)))
        except Exception:  # an invalid atmosphere (a ParameterError inside the callback): reject
            trial = math.nan
        ratio = (phi - trial) / predicted if predicted > 0 else -1.0
        if math.isfinite(trial) and trial < phi:
            z = z + step
            if on_accept is not None:
                on_accept(z)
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
    model_values_initial: np.ndarray
    history_stage: list[str]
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
            prior: Prior = NO_PRIOR, coarse_sizes="tiny", jacobian_sizes="tiny", intermediate_sizes="small",
            reference_sizes="bruneton", orders: int = 4,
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

    # Stage 1: the coarse tables alone, from the initial atmosphere (and other starts if implausible).
    def follow(z):  # the first stage's correction follows the intermediate tables at every accepted step
        if intermediate is not None:
            model.refresh_correction(z, {"multiple": intermediate.forward_numpy(*[np.asarray(v) for v in model._values_tuple(jnp.asarray(z))])})
        else:
            model.refresh_jacobian_correction(z)

    intermediate = None
    from atmos_warp.tables import table_sizes

    if intermediate_sizes is not None and table_sizes(coarse_sizes).scattering_texels < table_sizes(intermediate_sizes).scattering_texels \
            < table_sizes(reference_sizes).scattering_texels:
        from .model import WarpSkyRadiance

        intermediate = WarpSkyRadiance(model.initial, model.quantities.touched_keys, model.sky.geometry, intermediate_sizes,
                                       orders, lookup="multiple")
    follow(model.z0)
    rms_initial, colours_initial, _ = _rms(model, model.z0)
    objective_initial = float(model.objective(jnp.asarray(model.z0)))
    first = _first_stage(model, model.z0, max_steps, tolerance, say, "first stage", follow)
    starts = [{"start": "initial", "objective": first.objective, "converged": first.converged,
               "quantities": {k: float(v) for k, v in model.free_values(jnp.asarray(first.z)).items()}}]
    if multi_start and _implausible(model, first.z):
        say(f"outside the clear-sky ranges ({', '.join(_implausible(model, first.z))}): trying other starts")
        for name, start in STARTS.items():
            if not any(key in model.free for key in start):
                continue
            z_start = _with_start(model, start)
            follow(z_start)
            result = _first_stage(model, z_start, max_steps, tolerance, say, f"start {name}", follow)
            starts.append({"start": name, "objective": result.objective, "converged": result.converged,
                           "quantities": {k: float(v) for k, v in model.free_values(jnp.asarray(result.z)).items()}})
            steps_total += result.steps
            if result.objective < first.objective:
                first = result
    steps_total += first.steps
    history += first.history
    history_stage = ["coarse"] * len(first.history)
    stages.append({"correction": f"{intermediate_sizes} tables at every step", "steps": first.steps, "objective": first.objective, "converged": first.converged})
    timings["coarse_stage_s"] = time.perf_counter() - tic

    z = first.z
    last = first
    reference = None
    previous = None
    converged = False
    for refresh in range(1, MAX_REFRESHES + 1):
        tic = time.perf_counter()
        say(f"refresh {refresh}: {model.reference_sizes} tables at the current answer")
        reference = model.reference_evaluation(z)
        model.refresh_correction(z, reference, previous)
        previous = (np.asarray(z).copy(), model.correction.copy())
        model.sigma = _noise_level(model, z)
        last = levenberg_marquardt(model, z, max_steps, tolerance, say, f"refresh {refresh}: ")
        _, sd_z = _posterior(model, last.z)
        move = _move(z, last.z, sd_z)
        stages.append({"correction": f"{model.reference_sizes} tables at refresh {refresh}", "sigma": model.sigma, "steps": last.steps,
                       "objective": last.objective, "converged": last.converged, "move_sd": move,
                       "seconds": time.perf_counter() - tic})
        steps_total += last.steps
        history += last.history
        history_stage += [f"refresh {refresh}"] * len(last.history)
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
    model.refresh_correction(z, reference, previous)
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
        predicted = model.radiance_elsewhere(z, heldout_geometry, reference["extra_multiple"])
        heldout_report = _heldout_errors(model, heldout_obs, predicted, exposure)
    return FitOutcome(
        parameters=model.parameters(z), free=model.free, quantities=outcome_quantities,
        initial_quantities={name: model.quantities.initial[name] for name in model.free},
        std_errors=std_errors, determined_by=determined, converged=converged, message=message, steps=steps_total,
        objective_initial=objective_initial, objective_final=float(model.objective(jnp.asarray(z))),
        rel_rms_initial=rms_initial, rel_rms_final=rms_final, sigma=model.sigma, agreement=agreement, stages=stages,
        starts=starts, history=history, exposure=np.asarray(exposure).tolist(), model_values_final=colours,
        model_values_initial=colours_initial, history_stage=history_stage,
        wall_s=time.perf_counter() - wall, timings_s={**timings, "reference_precompute_s": model.reference_seconds},
        prior=prior.describe(), settings={"coarse_sizes": str(coarse_sizes), "intermediate_sizes": str(intermediate_sizes), "jacobian_sizes": str(jacobian_sizes),
                                          "reference_sizes": str(reference_sizes), "orders": orders, "relative": relative,
                                          "white_balance": white_balance, "tolerance": tolerance},
        heldout=heldout_report,
    )


def _first_stage(model, z0, max_steps, tolerance, say, label, follow) -> SolveResult:
    """Amounts first (AOD, g, albedo with the profile and spectral-shape quantities held), then everything.

    Measured on noise-free skies of the model itself: from Bruneton's Earth, all 7 default
    quantities at once run to a local optimum on the bounds (H_M 100 m, H_R 16 km, SSA 0.13);
    freeing the shape quantities once the amounts fit recovers the truth to 0.2 %.
    """
    held = tuple(name for name in SHAPE_QUANTITIES if name in model.free)
    if not held or len(held) == len(model.free):
        return levenberg_marquardt(model, z0, max_steps, tolerance, say, f"{label}: ", on_accept=follow)
    amounts = levenberg_marquardt(model, z0, max_steps, tolerance, say, f"{label} (amounts): ", on_accept=follow, hold=held)
    result = levenberg_marquardt(model, amounts.z, max_steps, tolerance, say, f"{label}: ", on_accept=follow)
    result.steps += amounts.steps
    result.history = amounts.history + result.history
    return result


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
    """Relative RMS per channel of the fitted atmosphere on held-out samples (the fit's model: exact single
    scattering and the reference tables' higher orders, `AccurateSkyModel.radiance_elsewhere`).

    For relative data the held-out samples get their own closed-form exposure per group (and white
    balance), the one thing solved on them; absolute data are predicted as they are.
    """
    from .model import SkyModel

    held = SkyModel(None, model.initial, ("mie_phase_g",), model.sky.relative, white_balance=model.sky.white_balance,
                    sizes=model.coarse_sizes, orders=model.orders, robust_scale=model.sky.robust_scale,
                    model_wavelengths_nm=model.initial.wavelengths_nm if observations.is_rgb else None, observations=observations)
    residuals, _ = held.residuals_of_radiance(jnp.asarray(radiance))
    return {"n_samples": observations.n_samples, "rel_rms": relative_rms_per_channel(np.asarray(residuals), observations)}
