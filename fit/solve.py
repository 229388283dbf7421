"""Fitting an atmosphere to sky samples: BFGS on the loss of fit/model.py, with honest reporting.

`fit_atmosphere` minimises `SkyModel.loss` over the free parameters with optimistix's BFGS
(its options: one `FitOptions`, documented there), stepped by hand (`solver.init` /
`solver.step` / `solver.terminate`), so that every step is reported and checked. An accepted
step costs one forward precomputation and one backward (tape) pass, a rejected one a forward
only. Forward-mode AD does not exist through the Warp layer, so no least-squares solver (one
backward pass per residual for its Jacobian) is used.

**Two stages.** A precomputation on 'tiny' tables costs about 1/25 of one on 'small' ones
(forward 0.03 s vs 0.7 s, backward 0.15-0.25 s vs 3.3 s on this machine), but their lookups
are biased by several percent, enough to move the optimum far (H_M 2100 m instead of 1600 m
in the recovery test). So:

1. **Corrected coarse rounds** (`coarse_sizes`, default 'tiny'): BFGS on the coarse tables
   whose radiance is multiplied by the ratio fine / coarse radiance at the round's start
   (one fine forward per round). At the start of a round the corrected model equals the
   fine one, and its bias elsewhere is only the change of that ratio. A round is kept if it
   lowers the fine loss; rounds stop when one gains less than 1 in chi^2 units
   (N delta_loss / loss, N = the residual count) or after 6. Such rounds converge to a point
   near, but not at, the fine optimum (their derivatives are the coarse tables').
2. **Final stage** (`sizes`): BFGS on the requested tables from there, until either
   optimistix's Cauchy criterion holds (step in the preconditioned coordinates below
   `atol + rtol |y|` and loss change below `atol + rtol |f|`, loss normalised to 1 at the
   stage's start), or the loss reduction that Newton's method still predicts is below
   `chi2_tolerance` (0.01) in chi^2 units, i.e. the parameters are within about
   sqrt(2 x 0.01) = 0.14 standard errors of the optimum. That prediction uses the projected
   Gauss-Newton matrix below, a lower bound of the curvature, so it errs on the high side;
   parameters pinned at a bound of their map (an albedo fitted to 0) are left out of it, as
   an active set. Only this stage decides `converged`: the answer is the optimum on the
   requested tables, checked with their exact gradients.

**Preconditioning.** Each stage runs in coordinates z with theta = theta_start + M z, where
M^T H M ~ identity for an estimate H of the loss's Hessian (Gauss-Newton at the start, then
BFGS's own estimate from round to round, Gauss-Newton again for the final stage), with a
floor so that a unit step moves no parameter by more than about 1 (log units, logits). BFGS
then starts with a Newton step instead of a gradient step of arbitrary length.

**Gauss-Newton from a few backward passes.** The information matrix J^T W J (J the Jacobian
of the log-ratio residuals, exposure profiled in) needs one backward pass per residual to be
exact. Batches of residuals (one pass per batch, mean rows) converge slowly: the sensitivity
patterns have sharp structure near the horizon and around the sun. Instead, the residual
space is projected on K = 54 (3 channels) smooth, physics-shaped patterns Q: polynomials of
degree 2 in the view and sun airmass and the cosine of the scattering angle, and the
Cornette-Shanks log phase function and its analytic g-derivative (with airmass products), per
channel. One pass per pattern gives J^T W^1/2 Q, and (J^T W^1/2 Q)(Q^T W^1/2 J) is exactly
J^T W^1/2 P W^1/2 J with P the projector on Q: a lower bound of J^T W J (errors come out
conservative), exact when the sensitivities lie in span Q. On the recovery set of
tests/test_fit.py (2307 residuals), against the exact per-residual matrix, the standard
errors it gives are 1.01 to 1.06 times the exact ones (mean-row batches: 2-5 times with 36
batches, 1.1-1.8 times with 198). The passes run on the coarse tables' tape, with the fine /
coarse radiance ratio applied, by default (`std_error_tables='coarse'`): 54 passes cost about
5 s there instead of 90 s; 'final' uses the requested tables. Passes run on all cores (one
precomputation per core, backward passes in parallel threads).

**Standard errors** (`std_error`): Cov(theta) = sigma^2 (J^T W Psi J)^-1 with the robust loss's
curvature weights Psi = rho''(r)/2 (IRLS; Psi = 1 for residuals well below the soft-L1 scale,
so this is the plain weighted least-squares covariance unless there are outliers), sigma^2 =
sum w Psi r^2 / (N - P - E) with the weights normalised to mean 1 (E = the exposure
unknowns). The final stage's matrix is reused when the stage moved by less than 25 in chi^2
units (5 standard errors), else new passes are made at the optimum. The inverse is taken after Jacobi scaling, so
a parameter whose map saturates (an albedo fitted to ~0) still gets a finite error in its own
units; parameters along an exactly degenerate direction get inf. The errors are carried to
each key's units by the delta method through the transforms (pure JAX, forward mode).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Iterable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from atmos_warp.errors import OptionError
from atmos_warp.parameters import PER_WAVELENGTH_KEYS, AtmosphereParameters

from .identifiability import check_enough_values, undetermined_parameters
from .plausibility import PRIOR_COST
from .model import (
    DEFAULT_FREE,
    DEFAULT_ROBUST_SCALE,
    FitError,
    SkyModel,
    check_identifiable,
    parse_free_parameters,
    prepare_observations,
    soft_l1_curvature,
)

ProgressCallback = Callable[[int, float, float], None]

#: Stop a stage when the line search rejects this many steps in a row.
MAX_CONSECUTIVE_REJECTIONS = 12
#: A stage is stationary when its loss moved by less than this (relative) over the last steps...
STATIONARY_RTOL = 1e-7
#: ... this many accepted steps.
STATIONARY_STEPS = 4
#: The coarse stage stops at these looser tolerances (it only has to get near the optimum).
COARSE_TOLERANCE = 1e-3
COARSE_STATIONARY_RTOL = 1e-5
COARSE_CHI2_TOLERANCE = 0.0  # off: BFGS's inherited Hessian makes the prediction unreliable there
COARSE_MAX_REJECTIONS = 8
#: At most this many rounds of the output-corrected coarse model ...
MAX_CORRECTION_ROUNDS = 6
#: ... stopping when a round improves the fine loss by less than this, in chi^2 units (N dL / L).
CORRECTION_CHI2_GAIN = 1.0
#: The standard errors reuse the final stage's Gauss-Newton matrix within this chi^2 distance.
REUSE_CHI2_DISTANCE = 25.0
#: The final stage's default chi^2 tolerance (see `_BFGSStage.run`).
DEFAULT_CHI2_TOLERANCE = 0.01


@dataclasses.dataclass
class FitResult:
    """What a fit found and how it went.

    The fields the brief names come first: `parameters` (the fitted atmosphere, at the model's
    wavelengths), `loss_initial` / `loss_final` (the loss of module fit.model at the initial /
    fitted parameters, on the final tables), `rel_rms_initial` / `rel_rms_final` (per channel:
    sqrt of the weighted mean of ((model - observed) / observed)^2, exposure applied),
    `steps` (solver steps of the final stage; `coarse_steps` for the coarse one), `wall_s`,
    `free` (the names), `std_error` (per free name, in the key's units: a float, or a list
    per wavelength), `history` (the loss of the last accepted point after every step, both
    stages, in loss units; `history_stage` says which), `converged` and `message`.
    """

    parameters: AtmosphereParameters
    loss_initial: float
    loss_final: float
    rel_rms_initial: dict[str, float]
    rel_rms_final: dict[str, float]
    steps: int
    wall_s: float
    free: tuple[str, ...]
    std_error: dict[str, Any]
    history: list[float]
    converged: bool
    message: str
    # ---- more about the fit
    initial_parameters: AtmosphereParameters | None = None
    fitted_values: dict[str, Any] = dataclasses.field(default_factory=dict)
    initial_values: dict[str, Any] = dataclasses.field(default_factory=dict)
    relative: bool = False
    white_balance: bool = False
    sizes: str = "small"
    coarse_sizes: str | None = None
    orders: int = 4
    coarse_steps: int = 0
    correction_round_losses: list[float] = dataclasses.field(default_factory=list)
    history_stage: list[str] = dataclasses.field(default_factory=list)
    conversion_method: str = ""
    exposure_initial: list[Any] = dataclasses.field(default_factory=list)
    exposure_final: list[Any] = dataclasses.field(default_factory=list)
    group_ids: list[int] = dataclasses.field(default_factory=list)
    model_values_initial: np.ndarray | None = None
    model_values_final: np.ndarray | None = None
    n_samples: int = 0
    n_unusable_values: int = 0
    loss_definition: str = ""
    std_error_method: str = ""
    residual_sigma: float = float("nan")
    timings_s: dict[str, float] = dataclasses.field(default_factory=dict)
    evaluations: dict[str, int] = dataclasses.field(default_factory=dict)
    prior: str = "none"
    #: Free parameters (solver coordinates) the data do not determine (fit/identifiability.py):
    #: when there are any, the fit stops before its final stage and `converged` is False.
    undetermined: tuple[str, ...] = ()


@dataclasses.dataclass
class _StageResult:
    theta: np.ndarray
    loss: float
    steps: int
    converged: bool
    message: str
    history: list[float]
    #: BFGS's estimate of the loss's Hessian in theta at the end (None if unusable).
    hessian: np.ndarray | None = None


# ----------------------------------------------------------------------------------------------
# Gauss-Newton information from a few backward passes


def _cornette_shanks_log_phase_and_g_derivative(cos_gamma: np.ndarray, g: float) -> tuple[np.ndarray, np.ndarray]:
    """log P_CS(gamma; g) up to a constant, and its analytic derivative with respect to g."""
    denominator = 1.0 + g * g - 2.0 * g * cos_gamma
    log_phase = np.log1p(-g * g) - np.log(2.0 + g * g) + np.log1p(cos_gamma**2) - 1.5 * np.log(denominator)
    derivative = -2.0 * g / (1.0 - g * g) - 2.0 * g / (2.0 + g * g) - 1.5 * (2.0 * g - 2.0 * cos_gamma) / denominator
    return log_phase, derivative


def _standardised(values: np.ndarray) -> np.ndarray:
    spread = values.std()
    return (values - values.mean()) / spread if spread > 0 else np.zeros_like(values)


def probe_basis(model: SkyModel, theta: np.ndarray, weights: np.ndarray | None = None, lean: bool = False) -> np.ndarray:
    """An orthonormal basis Q (N_used, K) of smooth sensitivity patterns over the usable residuals (module text).

    Per sample: degree-2 polynomials in the view airmass x_v = 0.15 / (max(mu, 0) + 0.15), the
    cosine of the scattering angle and the sun's airmass x_s; plus the Cornette-Shanks log phase
    and its g-derivative at the current g (alone, times x_v and x_s, squared), where aerosol
    sensitivity concentrates. Times a channel basis: one-hot for up to 6 channels or when a
    per-wavelength key is fitted per wavelength, else Legendre polynomials in wavelength of
    degree <= 3. The columns are weighted by sqrt(w) and orthonormalised (dependent ones dropped).
    `lean=True` keeps only 1, x_v, cos gamma, x_s, the log phase and its g-derivative (6 per
    channel): enough for a first preconditioner.
    """
    obs = model.observations
    _, mu, mu_s, nu = model.geometry
    view_airmass = 0.15 / (np.maximum(mu, 0.0) + 0.15)
    sun_airmass = 0.15 / (np.maximum(mu_s, 0.0) + 0.15)
    features = [view_airmass, nu, sun_airmass]
    columns = [np.ones(obs.n_samples)]
    columns += features
    g = float(np.asarray(model.values(jnp.asarray(theta)).get("mie_phase_g", model.initial.mie_phase_g)))
    log_phase, derivative = _cornette_shanks_log_phase_and_g_derivative(nu, g)
    log_phase, derivative = _standardised(log_phase), _standardised(derivative)
    columns += [log_phase, derivative]
    if not lean:
        columns += [features[i] * features[j] for i in range(3) for j in range(i, 3)]
        columns += [log_phase * view_airmass, derivative * view_airmass, log_phase * sun_airmass,
                    derivative * sun_airmass, log_phase**2, derivative**2]
    sample_basis = np.stack(columns, axis=1)  # (n, m)
    channels = obs.n_channels
    per_wavelength = any(p.per_wavelength_values for p in model.free)
    if channels <= 6 or per_wavelength or obs.wavelengths_nm is None:
        channel_basis = np.eye(channels)
    else:
        wavelengths = obs.wavelengths_nm
        x = 2.0 * (wavelengths - wavelengths.min()) / max(np.ptp(wavelengths), 1e-9) - 1.0
        channel_basis = np.stack([np.polynomial.legendre.Legendre.basis(d)(x) for d in range(min(4, channels))], axis=1)
    basis = np.einsum("nm,ck->ncmk", sample_basis, channel_basis).reshape(obs.n_samples * channels, -1)
    used = obs.usable.reshape(-1)
    weights = obs.weights if weights is None else weights
    weighted = basis[used] * np.sqrt(weights.reshape(-1)[used])[:, None]
    # Orthonormalise through the small Gram matrix (K x K) rather than an SVD of the tall basis.
    eigenvalues, vectors = np.linalg.eigh(weighted.T @ weighted)
    keep = eigenvalues > 1e-12 * max(eigenvalues.max(), 1e-300)
    return weighted @ (vectors[:, keep] / np.sqrt(eigenvalues[keep]))


def projected_information(model: SkyModel, theta: np.ndarray, jacobian_model: SkyModel | None = None,
                          threads: int | None = None, curvature: bool = False, lean: bool = False) -> tuple[np.ndarray, int, float]:
    """J^T W^1/2 Q Q^T W^1/2 J at theta: one backward pass per column of Q = `probe_basis` (module text).

    `curvature=True` weighs each residual by w rho''(r)/2 instead of w (IRLS): the robust loss's
    own Gauss-Newton curvature, for preconditioning and convergence tests; plain w for errors.

    J is the Jacobian of `model`'s residuals. With `jacobian_model` (the same model on coarse
    tables), the tables' derivatives come from its (cheaper) tape: its radiance, corrected by
    the fine/coarse ratio at theta, equals `model`'s, so the residual part of the chain is the
    fine one and only the table derivatives are the coarse ones. Returns (matrix, probes, seconds).
    """
    start = time.perf_counter()
    source = jacobian_model or model
    obs = model.observations
    theta_j = jnp.asarray(theta, dtype=jnp.float64)
    values, values_vjp = jax.vjp(source.values_tuple, theta_j)
    values_np = [np.asarray(v) for v in values]
    source_radiance = source.warp.forward_numpy(*values_np)
    if jacobian_model is not None:
        fine_radiance = model.warp.forward_numpy(*values_np)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(source_radiance > 0, fine_radiance / source_radiance, 1.0)
        scale = np.where(np.isfinite(scale), scale, 1.0)
    else:
        fine_radiance, scale = source_radiance, np.ones_like(source_radiance)
    residuals, residual_vjp = jax.vjp(lambda r: model.residuals_of_radiance(r)[0], jnp.asarray(fine_radiance))
    weights = obs.weights * (soft_l1_curvature(np.asarray(residuals), model.robust_scale) if curvature else 1.0)
    q = probe_basis(model, theta, weights, lean)
    used = obs.usable.reshape(-1)
    root_weights = np.sqrt(weights.reshape(-1)[used])
    cotangents = np.zeros((q.shape[1], obs.n_samples * obs.n_channels))
    cotangents[:, used] = (q * root_weights[:, None]).T
    cotangents = cotangents.reshape(q.shape[1], obs.n_samples, obs.n_channels)
    radiance_cotangents = np.asarray(jax.vmap(lambda c: residual_vjp(c)[0])(jnp.asarray(cotangents))) * scale[None]
    physical = source.warp.many_vjps(values_np, list(radiance_cotangents), threads)
    rows = np.stack([np.asarray(values_vjp(tuple(jnp.asarray(p) for p in grads))[0]) for grads in physical])
    matrix = rows.T @ rows
    return 0.5 * (matrix + matrix.T), q.shape[1], time.perf_counter() - start


def _preconditioner(hessian: np.ndarray, loss_start: float) -> np.ndarray:
    """M with theta = theta_start + M z making the normalised loss's Hessian ~ identity in z."""
    size = hessian.shape[0]
    scaled = hessian / loss_start if np.all(np.isfinite(hessian)) else np.zeros_like(hessian)
    # A unit step in z moves no parameter by more than about 1 (log units, logits).
    scaled = scaled + np.eye(size)
    eigenvalues, vectors = np.linalg.eigh(0.5 * (scaled + scaled.T))
    eigenvalues = np.maximum(eigenvalues, 1.0)
    return vectors @ np.diag(eigenvalues**-0.5) @ vectors.T


# ----------------------------------------------------------------------------------------------
# One BFGS stage


def _stationary(accepted_losses: list[float], rtol: float) -> bool:
    """True when the last STATIONARY_STEPS accepted steps changed the loss by less than `rtol` of it.

    On float32 tables the loss is exact to about 1e-7 of itself; BFGS can then wander along a
    direction the data do not constrain without ever meeting the step criterion. Such a point
    is an optimum to the precision of the model, and the standard errors show the weak direction.
    """
    if len(accepted_losses) <= STATIONARY_STEPS:
        return False
    recent = np.asarray(accepted_losses[-STATIONARY_STEPS - 1 :])
    return float(recent.max() - recent.min()) <= rtol * abs(float(recent[-1]))


class _BFGSStage:
    """optimistix BFGS on `loss_function(theta, extra)`, in preconditioned coordinates, one step at a time.

    The coordinates are z with theta = start + mapping @ z, and the objective is the loss
    divided by its value at the start (so the tolerances are relative). start, mapping, the
    scale and `extra` travel as solver arguments, so the step is compiled once per stage kind
    and reused (the corrected coarse stage runs several times with new corrections).
    """

    def __init__(self, loss_function: Callable[[jax.Array, Any], jax.Array], rtol: float, atol: float, name: str,
                 stationary_rtol: float, explain_failure: Callable[[], str], residual_count: int,
                 chi2_tolerance: float, max_rejections: int, certify_with_preconditioner: bool = False,
                 pinned: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> None:
        self.name = name
        self.residual_count = residual_count
        self.chi2_tolerance = chi2_tolerance
        self.max_rejections = max_rejections
        self.certify_with_preconditioner = certify_with_preconditioner
        self.pinned = pinned
        self.rtol, self.atol = rtol, atol
        self.stationary_rtol = stationary_rtol
        self.explain_failure = explain_failure
        self.solver = optx.BFGS(rtol=rtol, atol=atol)

        def objective(z, args):
            start, mapping, scale, extra = args
            return loss_function(start + mapping @ z, extra) / scale, None

        self.objective = objective
        self.loss = jax.jit(loss_function)
        solver = self.solver
        self._step = eqx.filter_jit(lambda z, state, args: solver.step(objective, z, args, {}, state, frozenset()))
        self._terminate = eqx.filter_jit(lambda z, state, args: solver.terminate(objective, z, args, {}, state, frozenset()))

    def run(self, theta_start: np.ndarray, extra: Any, loss_hessian: np.ndarray, max_steps: int,
            on_step: Callable[[float], None] | None, certificate_hessian: np.ndarray | None = None) -> _StageResult:
        """Minimise from theta_start; `loss_hessian` (the loss's Hessian in theta, estimated) preconditions.

        `certificate_hessian` (default `loss_hessian`) is the one the chi^2 convergence test uses
        when `certify_with_preconditioner`.
        """
        certificate_hessian = loss_hessian if certificate_hessian is None else certificate_hessian
        stage = self.name
        theta_start = np.asarray(theta_start, dtype=np.float64)
        loss_start = float(self.loss(jnp.asarray(theta_start), extra))
        if not math.isfinite(loss_start):
            raise FitError(f"the loss is not finite at the start of the {stage} stage ({loss_start}); {self.explain_failure()}")
        if loss_start <= 0:
            return _StageResult(theta_start, loss_start, 0, True, f"{stage} stage: the loss is already 0", [loss_start], loss_hessian)
        mapping_np = _preconditioner(loss_hessian, loss_start)
        args = (jnp.asarray(theta_start), jnp.asarray(mapping_np), jnp.asarray(loss_start), extra)

        def theta_of(z) -> np.ndarray:
            return theta_start + mapping_np @ np.asarray(z)

        def finish(state) -> np.ndarray | None:
            """BFGS's inverse Hessian of the objective in z, turned into the loss's Hessian in theta."""
            try:
                inverse = np.asarray(state.f_info.hessian_inv.as_matrix(), dtype=np.float64)
                hessian_z = np.linalg.inv(0.5 * (inverse + inverse.T))
                inverse_mapping = np.linalg.inv(mapping_np)
                hessian = loss_start * inverse_mapping.T @ hessian_z @ inverse_mapping
            except (AttributeError, np.linalg.LinAlgError):
                return None
            return 0.5 * (hessian + hessian.T) if np.all(np.isfinite(hessian)) else None

        def result(z, state, loss, steps, converged, message, history) -> _StageResult:
            return _StageResult(theta_of(z), loss, steps, converged, message, history, finish(state))

        certificate = None
        if self.certify_with_preconditioner:
            # g_theta = L_start M^-T g_z; the drop 1/2 g^T H^-1 g uses the (unregularised) Hessian given.
            inverse_mapping = np.linalg.inv(mapping_np)
            certificate = (loss_start * inverse_mapping, None)

        def predicted_chi2_drop(state, loss, z) -> float:
            """N (g^T H^-1 g / 2) / L: the loss reduction a quadratic model still expects, in chi^2 units.

            H is the given Hessian when `certify_with_preconditioner` (a Gauss-Newton lower bound of
            the information, so the prediction errs high), else BFGS's running estimate. Entries
            pinned at a bound of their map (`pinned`) are left out (an active set).
            """
            try:
                gradient = np.asarray(state.f_info.grad, dtype=np.float64)
                if certificate is not None:
                    to_theta, _ = certificate
                    gradient_theta = to_theta.T @ gradient
                    free = np.ones(gradient_theta.size, dtype=bool)
                    if self.pinned is not None:
                        free = ~self.pinned(theta_of(z), gradient_theta)
                    if not free.any():
                        return 0.0
                    sub_hessian = certificate_hessian[np.ix_(free, free)]
                    g_free = gradient_theta[free]
                    drop = 0.5 * float(g_free @ np.linalg.pinv(sub_hessian, rcond=1e-12, hermitian=True) @ g_free)
                else:
                    drop = 0.5 * float(gradient @ np.asarray(state.f_info.hessian_inv.mv(jnp.asarray(gradient)))) * loss_start
            except AttributeError:
                return math.inf
            return self.residual_count * abs(drop) / max(loss, 1e-300)

        z = jnp.zeros(theta_start.size)
        state = self.solver.init(self.objective, z, args, {}, jax.ShapeDtypeStruct((), jnp.float64), None, frozenset())
        history: list[float] = []
        accepted_losses: list[float] = []
        rejections, previous_accepted = 0, -1
        for index in range(max_steps):
            z, state, _ = self._step(z, state, args)
            done, solver_result = self._terminate(z, state, args)
            loss = float(state.f_info.f) * loss_start
            history.append(loss)
            if on_step is not None:
                on_step(loss)
            accepted = int(state.num_accepted_steps)
            if accepted != previous_accepted:
                rejections = 0
                accepted_losses.append(loss)
            else:
                rejections += 1
            previous_accepted = accepted
            steps = index + 1
            if not math.isfinite(loss) or not np.all(np.isfinite(np.asarray(state.f_info.grad))):
                return result(z, state, loss, steps, False,
                              f"{stage} stage: the loss or its gradient became NaN at step {steps} ({self.explain_failure()})", history)
            if bool(done):
                if solver_result != optx.RESULTS.successful:
                    return result(z, state, loss, steps, False, f"{stage} stage: optimistix stopped with '{solver_result}' at step {steps}", history)
                return result(z, state, loss, steps, True, f"{stage} stage converged after {steps} steps (optimistix: "
                              f"step and loss change below atol + rtol)", history)
            drop = predicted_chi2_drop(state, loss, z) if rejections == 0 else math.inf
            if drop < self.chi2_tolerance:
                return result(z, state, loss, steps, True,
                              f"{stage} stage converged after {steps} steps (the remaining loss reduction predicted by "
                              f"{'Gauss-Newton' if certificate is not None else 'BFGS'} is {drop:.2g} in chi^2 units, below "
                              f"{self.chi2_tolerance:g}: the parameters are within about sqrt(2 x that) standard errors of "
                              f"the optimum)", history)
            if _stationary(accepted_losses, self.stationary_rtol):
                return result(
                    z, state, loss, steps, True,
                    f"{stage} stage converged after {steps} steps (the loss changed by less than {self.stationary_rtol:g} "
                    f"of itself over the last {STATIONARY_STEPS} accepted steps: stationary to the precision of the tables)",
                    history,
                )
            if rejections >= self.max_rejections:
                drop = predicted_chi2_drop(state, loss, z)
                if drop < 1.0:
                    return result(z, state, loss, steps, True,
                                  f"{stage} stage converged after {steps} steps (the line search cannot reduce the loss "
                                  f"further: it is at the precision of the tables, and the quadratic model predicts only {drop:.2g} "
                                  f"in chi^2 units more)", history)
                return result(
                    z, state, loss, steps, False,
                    f"{stage} stage: the line search rejected {rejections} steps in a row at step {steps} while the model "
                    f"still predicts a reduction of {drop:.3g} in chi^2 units (no descent found; {self.explain_failure()})",
                    history,
                )
        return result(
            z, state, history[-1] if history else loss_start, max_steps, False,
            f"{stage} stage stopped at max_steps={max_steps} before converging (rtol={self.rtol:g}, atol={self.atol:g})",
            history,
        )


def _explainer(model: SkyModel) -> Callable[[], str]:
    return lambda: model.warp.last_error or "the model gives NaN or infinite radiance, or the tape a NaN gradient"


def _log_radiance_ratio(fine: SkyModel, coarse: SkyModel, theta: np.ndarray) -> np.ndarray:
    """log(fine radiance / coarse radiance) at theta, (n, C): the coarse model's output correction."""
    values = [np.asarray(v) for v in fine.values_tuple(jnp.asarray(theta))]
    fine_radiance = fine.warp.forward_numpy(*values)
    coarse_radiance = coarse.warp.forward_numpy(*values)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.log(np.maximum(fine_radiance, 1e-300)) - np.log(np.maximum(coarse_radiance, 1e-300))
    return np.where(np.isfinite(ratio), ratio, 0.0)


# ----------------------------------------------------------------------------------------------
# Standard errors


def _standard_errors(model: SkyModel, theta: np.ndarray, jacobian_model: SkyModel | None,
                     threads: int | None, known: tuple[np.ndarray, int, str] | None = None) -> tuple[dict[str, Any], float, float, str]:
    """Per free name, in its key's units (module text); with the residual sigma and the seconds taken.

    `known`: (information, probes, where) computed already near theta, reused instead of new passes.
    """
    obs = model.observations
    summary = model.summary(theta)
    used = obs.weights > 0
    count = int(used.sum())
    normalised_weights = obs.weights * count / obs.weights.sum()
    exposure_unknowns = summary.exposure.size if model.relative else 0
    dof = count - model.theta_size - exposure_unknowns
    names = [p.name for p in model.free]
    if dof <= 0:
        return ({name: None for name in names}, float("nan"), 0.0,
                f"not computed: {count} residuals leave no degrees of freedom for {model.theta_size} parameters")
    # Robust (IRLS) weights w rho''(r)/2: 1 for residuals well below the soft-L1 scale, so this
    # is the plain weighted least-squares covariance unless some samples are outliers.
    curvature = soft_l1_curvature(summary.residuals, model.robust_scale)
    sigma2 = float(np.sum(normalised_weights * curvature * summary.residuals**2) / dof)
    where = "at the optimum"
    if known is not None:
        matrix, probes, where = known
        seconds = 0.0
    else:
        matrix, probes, seconds = projected_information(model, theta, jacobian_model, threads, curvature=True)
    information = matrix * count / obs.weights.sum()
    prior_note = ""
    if model.prior != "none":
        # count x loss = sum w_n r^2 + count x prior: the prior's curvature joins the information.
        prior_hessian = np.asarray(jax.hessian(lambda t: model.prior_of_values(model.values(t)))(jnp.asarray(theta)))
        information = information + 0.5 * count * prior_hessian
        prior_note = f"; with the curvature of the '{model.prior}' prior where it is active"
    if not np.all(np.isfinite(information)) or np.linalg.eigvalsh(information).max() <= 0:
        return {name: None for name in names}, math.sqrt(sigma2), seconds, "not computed: the Jacobian is zero or not finite"
    # Invert after Jacobi scaling: a logistic parameter near 0 or 1 (an albedo fitted to ~0)
    # has tiny information in theta but a finite error in its own units.
    diagonal = np.diag(information).copy()
    zero = diagonal <= 0
    scale = 1.0 / np.sqrt(np.where(zero, 1.0, diagonal))
    scaled = information * scale[:, None] * scale[None, :]
    eigenvalues, vectors = np.linalg.eigh(scaled)
    degenerate = eigenvalues <= 1e-10 * max(eigenvalues.max(), 1e-300)
    inverse_eigenvalues = np.where(degenerate, 0.0, 1.0 / np.where(degenerate, 1.0, eigenvalues))
    covariance = sigma2 * scale[:, None] * ((vectors * inverse_eigenvalues) @ vectors.T) * scale[None, :]

    def flat_values(t):
        values = model.values(t)
        return jnp.concatenate([jnp.atleast_1d(values[p.key]) for p in model.free])

    jacobian = np.asarray(jax.jacfwd(flat_values)(jnp.asarray(theta)))
    variances = np.einsum("ij,jk,ik->i", jacobian, covariance, jacobian)
    # A value that moves along a direction the data do not constrain has no finite error.
    null_directions = scale[:, None] * vectors[:, degenerate]
    unconstrained = zero.copy()
    if degenerate.any():
        unconstrained |= (np.abs(vectors[:, degenerate]) > 1e-3).any(axis=1)
    unbounded = (np.abs(jacobian[:, unconstrained]) > 0).any(axis=1) if unconstrained.any() else np.zeros(len(variances), bool)
    del null_directions
    errors: dict[str, Any] = {}
    offset = 0
    for parameter in model.free:
        size = model.initial.n_wavelengths if parameter.key in PER_WAVELENGTH_KEYS else 1
        std = np.sqrt(np.maximum(variances[offset : offset + size], 0.0))
        std = np.where(unbounded[offset : offset + size], np.inf, std)
        errors[parameter.name] = [float(v) for v in std] if parameter.key in PER_WAVELENGTH_KEYS else float(std[0])
        offset += size
    tables = f"the derivatives of the coarse ({jacobian_model.sizes}) tables, output-corrected to the final ones" if jacobian_model else "the final tables' derivatives"
    note = ("; some free parameters are degenerate on these samples: their errors are unbounded (inf)"
            if unconstrained.any() else "")
    method = (
        f"Gauss-Newton: sigma^2 (J^T W Psi J)^-1 (Psi = rho''(r)/2 robust weights), J^T W Psi J projected on {probes} smooth sensitivity patterns (one backward "
        f"pass each: J^T W^1/2 Q Q^T W^1/2 J, a lower bound of the information, so errors are conservative; within 6 % "
        f"of the exact per-residual errors in tests/test_fit.py's recovery set), from {tables}, {where}; "
        f"sigma = {math.sqrt(sigma2):.4g} (log-ratio residuals, {dof} degrees of freedom); delta method to each key's units{prior_note}{note}"
    )
    return errors, math.sqrt(sigma2), seconds, method


# ----------------------------------------------------------------------------------------------
# The fit


def _size_name(sizes) -> str:
    return sizes if isinstance(sizes, str) else "custom"


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How the BFGS fit (`fit_atmosphere`) runs: every option of the engine, in one documented object.

    Like an optimistix solver's fields: built once (validated on construction, OptionError in
    one line), passed whole, copied with `dataclasses.replace`. The samples, the initial
    atmosphere, the free parameters and the progress callback are the fit's arguments, not
    options.

    The model (fit/model.py's `SkyModel`):

    * `relative`: an unknown exposure per group, solved in closed form (photos);
      `white_balance` adds a gain per channel and group (needs `relative`);
    * `sizes`, `orders`, `precision`: the tables of the answer; `model_wavelengths_nm` the
      wavelengths an RGB fit models (default: the initial parameters');
    * `robust_scale`: the soft-L1 scale of the log-ratio residuals (None: least squares);
    * `prior`: None / 'none', or 'earth': a penalty, zero inside the ranges clear Earth skies
      show and growing outside them, on the free scale heights, g and albedo
      (fit/plausibility.py); the standard errors include its curvature where it is active.

    The solver (module text):

    * `max_steps`: BFGS steps of the final stage; `rtol`, `atol`: optimistix's Cauchy
      criterion; `chi2_tolerance`: the Newton-decrement criterion; either one ends the final
      stage as converged;
    * `coarse_sizes` (None: no coarse rounds): the tables of the cheap output-corrected rounds
      before; `coarse_max_steps`: BFGS steps per round;
    * `std_error`, `std_error_tables` ('coarse' or 'final'): the standard errors (module text);
      `threads`: cores for the backward passes (default: all this process may use).
    """

    relative: bool = False
    white_balance: bool = False
    sizes: Any = "small"
    orders: int = 4
    precision: str = "float32"
    model_wavelengths_nm: Sequence[float] | None = None
    robust_scale: float | None = DEFAULT_ROBUST_SCALE
    prior: str | None = None
    max_steps: int = 100
    rtol: float = 1e-4
    atol: float = 1e-4
    chi2_tolerance: float = DEFAULT_CHI2_TOLERANCE
    coarse_sizes: Any = "tiny"
    coarse_max_steps: int = 200
    std_error: bool = True
    std_error_tables: str = "coarse"
    threads: int | None = None

    def __post_init__(self) -> None:
        for name in ("max_steps", "coarse_max_steps"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise OptionError(f"{name} = {value!r} must be a whole number >= 1")
        for name in ("rtol", "atol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise OptionError(f"{name} = {value!r} must be a finite number >= 0")
        if self.std_error_tables not in ("coarse", "final"):
            raise OptionError(f"std_error_tables = {self.std_error_tables!r}; valid values are 'coarse' and 'final'")
        if not (isinstance(self.chi2_tolerance, (int, float)) and self.chi2_tolerance >= 0):
            raise OptionError(f"chi2_tolerance = {self.chi2_tolerance!r} must be a number >= 0")

    def sky_model(self, samples, initial: AtmosphereParameters, free, observations=None) -> SkyModel:
        """The fit's model of `samples` (or of prepared `observations`) from `initial`, with these options."""
        return SkyModel(
            samples, initial, free, self.relative, white_balance=self.white_balance, sizes=self.sizes,
            orders=self.orders, precision=self.precision, robust_scale=self.robust_scale,
            model_wavelengths_nm=self.model_wavelengths_nm, observations=observations, prior=self.prior,
        )


def fit_atmosphere(
    samples,
    initial: AtmosphereParameters,
    free: Iterable[str] = DEFAULT_FREE,
    options: FitOptions | None = None,
    progress: ProgressCallback | None = None,
    **option_values: Any,
) -> FitResult:
    """Fit the free parameters of `initial` to `samples` (module text); never raises for a fit that fails.

    * `free`: parameters-JSON keys, ``key[*]`` for one value per wavelength (fit/model.py);
    * `options`: a `FitOptions` (default: its defaults); keyword arguments named as its fields
      change those fields (``fit_atmosphere(samples, p, relative=True, sizes="tiny")``);
    * `progress(step, loss, seconds since the start)`: after every solver step of every stage
      (coarse steps report the corrected coarse loss, final steps the loss on `sizes`).

    A fit that does not converge, or meets a NaN, returns `converged=False` with the reason in
    `message` and the last good parameters; bad inputs (no usable samples, non-finite values, a
    non-finite loss at the start, unidentifiable or unknown free parameters, bad options) raise
    FitError / OptionError with a one-line message.
    """
    wall_start = time.perf_counter()
    if options is not None and not isinstance(options, FitOptions):
        raise TypeError(f"fit_atmosphere: options must be a FitOptions, not {options!r} (give relative=... by name)")
    options = dataclasses.replace(options or FitOptions(), **option_values)
    observations = prepare_observations(samples)
    parsed = parse_free_parameters(free)
    check_identifiable(parsed, options.relative, options.white_balance)
    model = options.sky_model(None, initial, parsed, observations)
    check_enough_values(samples, model.theta_size, model.relative, model.white_balance, [p.name for p in parsed])
    use_coarse = options.coarse_sizes is not None and _size_name(options.coarse_sizes) != _size_name(options.sizes)
    coarse = model.at_sizes(options.coarse_sizes) if use_coarse else None
    timings: dict[str, float] = {}
    history: list[float] = []
    history_stage: list[str] = []
    step_counter = [0]

    def reporter(stage: str) -> Callable[[float], None]:
        def on_step(loss: float) -> None:
            step_counter[0] += 1
            history.append(loss)
            history_stage.append(stage)
            if progress is not None:
                progress(step_counter[0], loss, time.perf_counter() - wall_start)

        return on_step

    theta0 = model.initial_theta()
    tic = time.perf_counter()
    initial_summary = model.summary(theta0)
    timings["initial_evaluation_s"] = time.perf_counter() - tic
    if not math.isfinite(initial_summary.loss):
        raise FitError(
            f"the loss at the initial parameters is not finite ({initial_summary.loss}); "
            f"{model.warp.last_error or 'the model gives NaN or infinite radiance there'}"
        )

    # The first stage starts from a Gauss-Newton Hessian (projected, module text): the loss is
    # sum w rho / S, so its Hessian is about J^T diag(w rho''/2) J 2 / S.
    hessian = np.zeros((model.theta_size, model.theta_size))
    if coarse is not None:  # (without rounds, the final stage's own matrix, at theta0 too, serves)
        tic = time.perf_counter()
        matrix, _, _ = projected_information(model, theta0, coarse, options.threads, curvature=True, lean=True)
        hessian = 2.0 * matrix / model.loss_normalisation
        timings["preconditioner_s"] = time.perf_counter() - tic
    theta_start = theta0
    coarse_steps = 0
    corrections = 0
    messages = []
    fine_loss = jax.jit(model.loss)
    residual_count = int(observations.usable.sum())
    correction_losses: list[float] = []
    # Parameters without effect on the data stop the fit here: no solver step can mean anything.
    undetermined = _undetermined(model, theta0, hessian, initial_summary.loss, residual_count) if coarse is not None else []
    if coarse is not None and not undetermined:
        # Stage 1: rounds of BFGS on the coarse tables corrected by the fine/coarse radiance
        # ratio at the current point (module text), while the fine loss falls.
        tic = time.perf_counter()
        best_loss = initial_summary.loss

        def corrected_loss(theta, log_ratio):
            values = coarse.values(theta)
            radiance = coarse.radiance_of_values(values) * jnp.exp(log_ratio)
            return coarse.loss_of_radiance(radiance) + coarse.prior_of_values(values)

        corrected_stage = _BFGSStage(
            corrected_loss, max(options.rtol, COARSE_TOLERANCE), max(options.atol, COARSE_TOLERANCE),
            f"corrected coarse ({_size_name(options.coarse_sizes)})", COARSE_STATIONARY_RTOL, _explainer(coarse),
            residual_count, COARSE_CHI2_TOLERANCE, COARSE_MAX_REJECTIONS,
        )
        on_coarse_step = reporter("coarse")
        for _ in range(MAX_CORRECTION_ROUNDS):
            log_ratio = jnp.asarray(_log_radiance_ratio(model, coarse, theta_start))
            round_result = corrected_stage.run(theta_start, log_ratio, hessian, options.coarse_max_steps, on_coarse_step)
            coarse_steps += round_result.steps
            if not np.all(np.isfinite(round_result.theta)):
                break
            candidate_loss = float(fine_loss(jnp.asarray(round_result.theta)))
            if not (math.isfinite(candidate_loss) and candidate_loss < best_loss):
                break  # the round did not help on the final tables: keep the last point
            corrections += 1
            chi2_gain = residual_count * (best_loss - candidate_loss) / max(candidate_loss, 1e-300)
            theta_start, best_loss = round_result.theta, candidate_loss
            hessian = round_result.hessian if round_result.hessian is not None else hessian
            correction_losses.append(candidate_loss)
            if chi2_gain < CORRECTION_CHI2_GAIN:
                break
        messages.append(
            f"{corrections} rounds of BFGS on the output-corrected coarse ({_size_name(options.coarse_sizes)}) tables "
            f"({coarse_steps} steps) took the loss to {best_loss:.6g}"
        )
        timings["coarse_stage_s"] = time.perf_counter() - tic

    # Stage 2: the requested tables, until converged (optimistix's criterion or the chi^2 one),
    # preconditioned and certified by the projected Gauss-Newton matrix at its start.
    if undetermined:  # (known at the start: no final matrix to compute)
        curvature_information, probe_count = hessian * model.loss_normalisation / 2.0, 0
    else:
        tic = time.perf_counter()
        curvature_information, probe_count, _ = projected_information(model, theta_start, coarse, options.threads, curvature=True)
        timings["final_preconditioner_s"] = time.perf_counter() - tic
    # (Preconditioning with BFGS's Hessian from the rounds instead was tried: no fewer steps.)
    certificate = hessian = 2.0 * curvature_information / model.loss_normalisation
    if not undetermined:
        undetermined = _undetermined(model, theta_start, hessian, float(fine_loss(jnp.asarray(theta_start))), residual_count)
    tic = time.perf_counter()
    # With a prior, the Gauss-Newton matrix of the data lacks the prior's curvature where the
    # prior holds a parameter at its range (measured: it then predicts a drop the line search
    # cannot find); BFGS's running estimate of the loss's Hessian contains it.
    final_stage = _BFGSStage(lambda theta, extra: model.loss(theta), options.rtol, options.atol, f"final ({_size_name(options.sizes)})",
                             STATIONARY_RTOL, _explainer(model), residual_count, options.chi2_tolerance, MAX_CONSECUTIVE_REJECTIONS,
                             certify_with_preconditioner=model.prior == "none", pinned=model.transform.pinned_at_bounds)
    if undetermined:
        final = _StageResult(theta_start, float("nan"), 0, False,
                             f"not determined: {', '.join(undetermined)} have no effect on the data (the Gauss-Newton matrix "
                             "and the gradient are zero for them); the fit stopped before its final stage", [])
    else:
        final = final_stage.run(theta_start, None, hessian, options.max_steps, reporter("final"), certificate)
    timings["final_stage_s"] = time.perf_counter() - tic
    messages.append(final.message)
    theta = final.theta if np.all(np.isfinite(final.theta)) else theta_start
    try:
        parameters = model.parameters(theta)
    except Exception as error:  # a non-physical end point: report, keep the start
        messages.append(f"the final parameters are not valid ({error}); the stage's start is reported")
        theta = theta_start
        parameters = model.parameters(theta)
    final_summary = model.summary(theta)

    errors: dict[str, Any] = {p.name: None for p in parsed}
    sigma, method = float("nan"), "not computed (std_error=False)"
    if options.std_error and final.converged:
        jacobian_model = coarse if options.std_error_tables == "coarse" else None
        # The final stage's Gauss-Newton matrix serves if the stage moved by less than about 5
        # standard errors (chi^2 distance < 25), over which J changes by far less than the
        # projection's own approximation; else new passes at the optimum.
        step = np.asarray(theta) - np.asarray(theta_start)
        moved_chi2 = residual_count * 0.5 * float(step @ certificate @ step) / max(final_summary.loss, 1e-300)
        known = None
        if jacobian_model is coarse and moved_chi2 < REUSE_CHI2_DISTANCE:
            known = (curvature_information, probe_count, f"at the start of the final stage (chi^2 distance {moved_chi2:.2g} from the optimum)")
        errors, sigma, seconds, method = _standard_errors(model, theta, jacobian_model, options.threads, known)
        timings["std_error_s"] = seconds
    elif options.std_error:
        method = "not computed: the fit did not converge"

    forward = model.warp.forward_seconds
    backward = model.warp.backward_seconds
    if forward:
        timings["forward_s_mean"] = float(np.mean(forward))
    if backward:
        timings["gradient_s_mean"] = float(np.mean(backward))
    evaluations = {"forward": len(forward), "backward": len(backward)}
    if coarse is not None:
        evaluations.update(coarse_forward=len(coarse.warp.forward_seconds), coarse_backward=len(coarse.warp.backward_seconds))
        if coarse.warp.forward_seconds:
            timings["coarse_forward_s_mean"] = float(np.mean(coarse.warp.forward_seconds))
        if coarse.warp.backward_seconds:
            timings["coarse_gradient_s_mean"] = float(np.mean(coarse.warp.backward_seconds))

    converged = final.converged and math.isfinite(final_summary.loss)
    return FitResult(
        parameters=parameters,
        loss_initial=initial_summary.loss,
        loss_final=final_summary.loss,
        rel_rms_initial=initial_summary.rel_rms,
        rel_rms_final=final_summary.rel_rms,
        steps=final.steps,
        wall_s=time.perf_counter() - wall_start,
        free=tuple(p.name for p in parsed),
        std_error=errors,
        history=history,
        converged=converged,
        message="; ".join(messages),
        initial_parameters=model.initial,
        fitted_values=model.transform.free_values(parameters),
        initial_values=model.transform.free_values(model.initial),
        relative=model.relative,
        white_balance=model.white_balance,
        sizes=_size_name(options.sizes),
        coarse_sizes=_size_name(options.coarse_sizes) if coarse is not None else None,
        orders=options.orders,
        coarse_steps=coarse_steps,
        correction_round_losses=correction_losses,
        history_stage=history_stage,
        conversion_method=model.conversion_method,
        exposure_initial=_exposure_list(initial_summary.exposure, model),
        exposure_final=_exposure_list(final_summary.exposure, model),
        group_ids=[int(g) for g in observations.group_ids],
        model_values_initial=initial_summary.model_values,
        model_values_final=final_summary.model_values,
        n_samples=observations.n_samples,
        n_unusable_values=observations.unusable,
        loss_definition=loss_definition(model),
        std_error_method=method,
        residual_sigma=sigma,
        timings_s=timings,
        evaluations=evaluations,
        prior=model.prior,
        undetermined=tuple(undetermined),
    )


def coordinate_names(model: SkyModel) -> list[str]:
    """The name of each solver coordinate: the free name, with [i] per wavelength for key[*] parameters."""
    names = []
    for slot in model.transform.slots:
        names += [slot.parameter.name] if slot.size == 1 else [f"{slot.parameter.key}[{i}]" for i in range(slot.size)]
    return names


def _undetermined(model: SkyModel, theta: np.ndarray, hessian: np.ndarray, loss: float, residual_count: int) -> list[str]:
    """The free parameters the data do not determine at theta (fit/identifiability.py); a gradient only when needed."""
    names = coordinate_names(model)
    flagged = undetermined_parameters(hessian, None, loss, residual_count, names)
    if flagged:  # the projected matrix is a lower bound: ask the gradient (one backward pass)
        gradient = np.asarray(jax.grad(model.loss)(jnp.asarray(theta)), dtype=np.float64)
        flagged = undetermined_parameters(hessian, gradient, loss, residual_count, names)
    return flagged


def _exposure_list(exposure: np.ndarray, model: SkyModel) -> list[Any]:
    """Exposure per group as JSON numbers: a float, or a list per channel with white balance; 1 if absolute."""
    if model.white_balance:
        return [[float(v) for v in row] for row in exposure]
    return [float(row[0]) for row in exposure]


def loss_definition(model: SkyModel) -> str:
    """One line saying what the loss is, for reports."""
    residual = "r = log(s_g * model / observed)" if model.relative else "r = log(model / observed)"
    rho = "r^2" if model.robust_scale is None else f"soft-L1 2 d^2 (sqrt(1 + (r/d)^2) - 1), d = {model.robust_scale:g}"
    exposure = ""
    if model.relative:
        exposure = "; s_g = exp(-weighted mean of the group's log ratios" + (", per channel" if model.white_balance else "") + ")"
    prior = ""
    if model.prior != "none":
        prior = (f"; plus the '{model.prior}' prior: {PRIOR_COST:g} x (distance outside the Earth range / scale)^2 per free "
                 "scale height, g and albedo value (fit/plausibility.py)")
    return f"weighted mean over samples and channels of {rho}; {residual}{exposure}{prior}"


# ----------------------------------------------------------------------------------------------
# Evaluating without fitting


def _model_for_evaluation(samples, parameters, free, relative, sizes, orders, precision, white_balance, robust_scale, model_wavelengths_nm, prior=None) -> SkyModel:
    options = FitOptions(relative=relative, white_balance=white_balance, sizes=sizes, orders=orders, precision=precision,
                         robust_scale=robust_scale, model_wavelengths_nm=model_wavelengths_nm, prior=prior)
    return options.sky_model(samples, parameters, parse_free_parameters(free))


def evaluate_loss_and_gradient(
    samples,
    params: AtmosphereParameters,
    free: Iterable[str] = DEFAULT_FREE,
    relative: bool = False,
    sizes="small",
    orders: int = 4,
    precision: str = "float32",
    *,
    white_balance: bool = False,
    robust_scale: float | None = DEFAULT_ROBUST_SCALE,
    model_wavelengths_nm: Sequence[float] | None = None,
    prior: str | None = None,
) -> tuple[float, dict[str, float | list[float]]]:
    """The loss at `params` and its derivative with respect to each free parameter, in the key's own units.

    One forward and one backward pass. For ``key`` (scalar): dloss/dvalue (per unit of the
    key, e.g. per metre). For ``key[*]``: the list of dloss/dvalue_i per wavelength. For a
    per-wavelength key without [*] (one multiplier m on the whole list, value = m * value0):
    dloss/dm at m = 1, i.e. sum_i value0_i dloss/dvalue_i. The derivatives are partial ones
    with the other keys held (Mie scattering and extinction separately), not through the
    fit's transforms. Everything is plain floats and lists, ready for `json.dumps`. The
    parameters are first taken to the model's wavelengths (the samples' for spectral samples).
    """
    model = _model_for_evaluation(samples, params, free, relative, sizes, orders, precision, white_balance, robust_scale, model_wavelengths_nm, prior)
    base = model.initial
    values = {key: jnp.asarray(base.array(key) if key in PER_WAVELENGTH_KEYS else float(getattr(base, key))) for key in model.transform.touched_keys}
    loss, gradients = jax.value_and_grad(model.loss_of_values)(values)
    out: dict[str, float | list[float]] = {}
    for parameter in model.free:
        gradient = np.asarray(gradients[parameter.key], dtype=np.float64)
        if parameter.per_wavelength_values:
            out[parameter.name] = [float(v) for v in gradient]
        elif parameter.key in PER_WAVELENGTH_KEYS:
            out[parameter.name] = float(np.sum(base.array(parameter.key) * gradient))
        else:
            out[parameter.name] = float(gradient)
    return float(loss), out


def evaluate_loss(
    samples,
    params: AtmosphereParameters,
    relative: bool = False,
    sizes="small",
    orders: int = 4,
    precision: str = "float32",
    *,
    white_balance: bool = False,
    robust_scale: float | None = DEFAULT_ROBUST_SCALE,
    model_wavelengths_nm: Sequence[float] | None = None,
    free: Iterable[str] = ("mie_phase_g",),
    prior: str | None = None,
) -> float:
    """The loss at `params` (one forward pass, no gradient): the quantity `evaluate_loss_and_gradient`
    differentiates. `free` matters only with a `prior`, which acts on the free keys."""
    model = _model_for_evaluation(samples, params, free, relative, sizes, orders, precision, white_balance, robust_scale, model_wavelengths_nm, prior)
    return model.summary(model.initial_theta()).loss


def evaluate_summary(
    samples,
    params: AtmosphereParameters,
    relative: bool = False,
    sizes="small",
    orders: int = 4,
    precision: str = "float32",
    **options,
):
    """Loss, relative RMS per channel, exposures and model values at `params` (a `fit.model.ModelSummary`)."""
    model = _model_for_evaluation(samples, params, ("mie_phase_g",), relative, sizes, orders, precision,
                                  options.get("white_balance", False), options.get("robust_scale", DEFAULT_ROBUST_SCALE),
                                  options.get("model_wavelengths_nm"))
    return model.summary(model.initial_theta())
