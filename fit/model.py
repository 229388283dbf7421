"""The forward model of an atmosphere fit, as a JAX function of the free parameters.

A fit compares the sky that Bruneton's tables predict with measured sky samples
(`fit.samples.SkySamples`). This module turns that comparison into one differentiable scalar,
the loss, in four layers; each is a plain function so that the solver, the gradient check and
the uncertainty estimate can all reach into the layer they need:

1. **Free parameters -> physical values** (`ParameterTransform`, pure JAX). The solver moves
   an unconstrained vector theta; theta = 0 is the initial atmosphere. Each free parameter is
   named by its parameters-JSON key, with one extension:

   * ``"rayleigh_scale_height_m"`` (a scalar key): that value;
   * ``"mie_scattering_per_m"`` (a per-wavelength key): ONE multiplier on its whole list,
     so the spectral shape of the initial value is kept;
   * ``"mie_scattering_per_m[*]"``: one free value per wavelength (e.g. to let the aerosol
     extinction take an Angstrom slope).

   The maps keep every value physical whatever theta is (each key's `fit_transform` in
   atmos_warp/parameter_registry.py says which applies):

   * positive quantities (scale heights, coefficients, solar irradiance, ozone geometry):
     ``value = initial * exp(theta)``;
   * ``mie_phase_g``: ``g = 0.99 tanh(atanh(g0 / 0.99) + theta)``, inside (-0.99, 0.99);
   * ``ground_albedo``: ``a = logistic(logit(a0) + theta)``, inside (0, 1);
   * Mie scattering never exceeds Mie extinction: when ``mie_extinction_per_m`` is free it is
     ``e0 exp(theta_e)``, and a free ``mie_scattering_per_m`` is the single-scattering albedo
     ``omega = logistic(logit(omega0) + theta_s)`` times the extinction, so
     ``scattering = omega * extinction <= extinction`` always. With the extinction free and
     the scattering held, the free quantity is the absorption ``e - s`` (log scale), so that
     ``e >= s`` again; this needs ``e0 > s0`` initially.
     (omega0 is clamped to [1e-6, 1 - 1e-6] so that its logit is finite.)

2. **Physical values -> model radiance** (`WarpSkyRadiance`, a `jax.custom_vjp` around
   `jax.pure_callback`). The forward callback builds the `AtmosphereParameters`, runs
   `AtmospherePrecomputation(requires_grad=True)` and looks the sky radiance up at every sample
   direction; it keeps that object, keyed by the parameter values, so that the backward
   callback (`pc.gradients` with the radiance cotangent, one Warp tape replay) needs no second
   forward. Forward-mode AD does not exist through this layer (Warp records reverse-mode tapes
   only), so every solver must be a scalar-loss, reverse-mode one.

3. **Model radiance -> model colour.** Spectral samples (channels ``L_<nm>``) are compared
   with the model run at exactly the sample wavelengths (the colour matrix is the identity).
   RGB samples (photos, linear sRGB) are compared with ``M @ L`` where ``L`` is the model's
   spectrum (by default at the initial parameters' wavelengths, 680/550/440 nm for `earth()`)
   and ``M = spectral_radiance_to_linear_srgb_matrix(wavelengths)``: the ``sparse-lambda-3``
   reconstruction for fewer than 10 wavelengths, ``cie-integral`` for a spectral model (see
   atmos_warp/spectrum.py); `SkyModel.conversion_method` names the one used.

4. **Model colour -> loss** (pure JAX). The residuals are log ratios,
   ``r = log(s_g * model) - log(observed)``, which is the relative error
   ``(model - observed) / observed`` to first order but symmetric and scale free. With an
   unknown exposure (``relative=True``: photos, or any data without an absolute calibration)
   each group g has a free scale s_g, solved in closed form inside the loss: the weighted
   least-squares optimum of ``log s_g`` is minus the weighted mean of the group's log ratios
   (per channel too when ``white_balance=True``: a free white-balance gain per channel and
   group). Because this happens inside the JAX function, the loss's gradient includes the
   scale's dependence on the parameters exactly (it is the gradient of the profiled loss).
   The loss is the weighted mean of a soft-L1 (pseudo-Huber) function of the residuals,

       rho(r) = 2 delta^2 (sqrt(1 + (r / delta)^2) - 1),      loss = sum_ic w_i rho(r_ic) / (C sum_i w_i)

   which is r^2 for |r| << delta (so the loss is a mean squared relative error) and grows
   only linearly beyond delta (default 0.1, i.e. 10 %), so that a tree in a photo or a bad
   scan sample does not dominate. ``robust_scale=None`` gives plain least squares. The closed-
   form scale is the optimum of the quadratic loss, i.e. exact while residuals are below
   delta and a close approximation of the robust optimum otherwise.

Samples with a weight of 0 or a non-positive observed value in some channel (no log ratio)
are left out of the loss (counted in `Observations.unusable`); non-finite values are refused.

Importing this module turns on JAX's 64-bit mode (`jax_enable_x64`): the loss, the transforms
and the solver's arithmetic run in float64 whatever the precision of the Warp tables.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Iterable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from atmos_warp import parameter_registry  # noqa: E402
from atmos_warp.errors import AtmosWarpError, OptionError, ParameterError  # noqa: E402
from atmos_warp.lookups import sky_coordinates  # noqa: E402
from atmos_warp.parameters import (  # noqa: E402
    DIFFERENTIABLE_KEYS,
    PER_WAVELENGTH_KEYS,
    AtmosphereParameters,
)
from atmos_warp.precompute import AtmospherePrecomputation  # noqa: E402
from atmos_warp.spectrum import conversion_method, spectral_radiance_to_linear_srgb_matrix  # noqa: E402
from fit.plausibility import PRIORS, prior_penalty  # noqa: E402


class FitError(AtmosWarpError):
    """A fit cannot start or cannot go on (unusable samples, a non-finite loss, ...), said in one line."""


#: The free parameters of a fit when none are named.
DEFAULT_FREE = (
    "rayleigh_scale_height_m",
    "mie_scale_height_m",
    "mie_scattering_per_m",
    "mie_extinction_per_m",
    "mie_phase_g",
    "ground_albedo",
)
#: Keys fitted on a log scale (value = initial * exp(theta)), from the registry's fit transforms.
LOG_SCALE_KEYS = parameter_registry.keys_with_fit_transform("log")
#: (Mie scattering, Mie extinction): the key fitted as a fraction of its bound, and the bound.
#: Layer 1 moves them together (module text); it is written for this one pair.
(_FRACTION_KEY,) = parameter_registry.keys_with_fit_transform("fraction_of_bound")
MIE_KEYS = (_FRACTION_KEY, parameter_registry.entry(_FRACTION_KEY).at_most)
#: The transforms layer 1 implements: every one the registry names (checked here, at import).
_IMPLEMENTED_TRANSFORMS = frozenset({"log", "logit", "tanh", "fraction_of_bound"})
if set(parameter_registry.FIT_TRANSFORMS) != _IMPLEMENTED_TRANSFORMS:
    raise RuntimeError(f"fit.model implements the fit transforms {sorted(_IMPLEMENTED_TRANSFORMS)}, "
                       f"the registry names {sorted(parameter_registry.FIT_TRANSFORMS)}")
#: |g| stays below this (the Cornette-Shanks phase function degenerates at |g| = 1).
PHASE_G_LIMIT = 0.99
#: The soft-L1 scale delta of the log-ratio residuals (10 %).
DEFAULT_ROBUST_SCALE = 0.1
#: Clamp of the initial single-scattering albedo and ground albedo, so that logits are finite.
_LOGIT_CLAMP = 1e-6
#: Model colours below this are clamped before the log (a negative sRGB channel, say).
_SMALLEST_MODEL_VALUE = 1e-30

_FREE_NAME = re.compile(r"^([a-z0-9_]+)(\[\*\])?$")


# ----------------------------------------------------------------------------------------------
# Naming the free parameters


@dataclasses.dataclass(frozen=True)
class FreeParameter:
    """One free parameter: a parameters-JSON key, fitted as one value or one value per wavelength.

    `per_wavelength_values` is True for the ``key[*]`` form; a per-wavelength key without it
    is one multiplier (or logit shift, for the albedo; single-scattering-albedo shift, for
    Mie scattering) on its whole list.
    """

    key: str
    per_wavelength_values: bool = False

    @property
    def name(self) -> str:
        """The name as the user writes it: ``key`` or ``key[*]``."""
        return f"{self.key}[*]" if self.per_wavelength_values else self.key

    @property
    def is_per_wavelength_key(self) -> bool:
        return self.key in PER_WAVELENGTH_KEYS


def parse_free_parameters(names: Iterable[str]) -> tuple[FreeParameter, ...]:
    """Check and parse free-parameter names (``key`` or ``key[*]``), raising OptionError for bad ones."""
    if isinstance(names, str):
        names = [part.strip() for part in names.split(",") if part.strip()]
    parsed: list[FreeParameter] = []
    seen: set[str] = set()
    for name in names:
        match = _FREE_NAME.match(str(name).strip())
        key = match.group(1) if match else str(name)
        if not match or key not in DIFFERENTIABLE_KEYS:
            raise OptionError(
                f"free parameter {name!r} is not valid; give a differentiable key ({', '.join(DIFFERENTIABLE_KEYS)}), "
                f"optionally with [*] for a per-wavelength key"
            )
        per_wavelength = match.group(2) is not None
        if per_wavelength and key not in PER_WAVELENGTH_KEYS:
            raise OptionError(f"free parameter {name!r}: [*] needs a per-wavelength key; {key} is a single number")
        if key == "mie_phase_g" and per_wavelength:
            raise OptionError("mie_phase_g is one number; it cannot be fitted per wavelength")
        if key in seen:
            raise OptionError(f"free parameter {key} is named twice (give either {key} or {key}[*])")
        seen.add(key)
        parsed.append(FreeParameter(key, per_wavelength))
    if not parsed:
        raise OptionError("a fit needs at least one free parameter")
    return tuple(parsed)


# ----------------------------------------------------------------------------------------------
# Parameters at other wavelengths


def parameters_at_wavelengths(parameters: AtmosphereParameters, wavelengths_nm: Sequence[float]) -> AtmosphereParameters:
    """The same atmosphere at `wavelengths_nm` (in that order).

    Wavelengths the parameters already have are copied exactly (a reordering is exact). Others
    are interpolated by each key's rule in the registry (`ParameterEntry.across_wavelengths`):
    coefficients that follow power laws (Rayleigh and Mie extinction, the solar irradiance)
    linearly in log-log (extrapolated with the end segment's power law, exact for Rayleigh's
    lambda^-4), the Mie single-scattering albedo (scattering / extinction), the ground albedo
    and the ozone absorption linearly (held constant beyond the ends). For Earth, prefer
    `earth(wavelengths)`, whose tabulated data are better than any interpolation.
    """
    wanted = np.asarray([float(w) for w in wavelengths_nm], dtype=np.float64)
    have = parameters.array("wavelengths_nm")
    if wanted.size == 0:
        raise OptionError("the model needs at least one wavelength")
    index = [int(np.argmin(np.abs(have - w))) for w in wanted]
    if all(abs(have[i] - w) <= 1e-9 * max(1.0, w) for i, w in zip(index, wanted)):
        changes = {key: [parameters.array(key)[i] for i in index] for key in PER_WAVELENGTH_KEYS}
        changes["wavelengths_nm"] = [float(w) for w in wanted]
        return parameters.replace(**changes)
    order = np.argsort(have)
    x = have[order]

    def linear(values: np.ndarray) -> np.ndarray:
        return np.interp(wanted, x, values[order])

    def power_law(values: np.ndarray) -> np.ndarray:
        values = values[order]
        if x.size == 1 or np.any(values <= 0):
            return linear(values[np.argsort(order)])  # falls back to linear for zeros
        log_x, log_v = np.log(x), np.log(values)
        result = np.interp(np.log(wanted), log_x, log_v)
        below, above = wanted < x[0], wanted > x[-1]
        slope_low = (log_v[1] - log_v[0]) / (log_x[1] - log_x[0])
        slope_high = (log_v[-1] - log_v[-2]) / (log_x[-1] - log_x[-2])
        result[below] = log_v[0] + slope_low * (np.log(wanted[below]) - log_x[0])
        result[above] = log_v[-1] + slope_high * (np.log(wanted[above]) - log_x[-1])
        return np.exp(result)

    changes: dict[str, list[float]] = {"wavelengths_nm": [float(w) for w in wanted]}
    spread = [e for e in parameter_registry.REGISTRY if e.across_wavelengths is not None]
    for entry in sorted(spread, key=lambda e: e.at_most is not None):  # bounds before what they bound
        values = parameters.array(entry.key)
        if entry.across_wavelengths == "power_law":
            new_values = power_law(values)
        elif entry.across_wavelengths == "linear":
            new_values = linear(values)
        else:  # linear_fraction_of_bound: the fraction (Mie: the single-scattering albedo), times the new bound
            bound = parameters.array(entry.at_most)
            fraction = np.divide(values, bound, out=np.ones_like(bound), where=bound > 0)
            new_values = np.clip(linear(fraction), 0.0, 1.0) * np.asarray(changes[entry.at_most])
        changes[entry.key] = new_values.tolist()
    return parameters.replace(**changes)


# ----------------------------------------------------------------------------------------------
# Layer 1: theta -> physical values


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), _LOGIT_CLAMP, 1.0 - _LOGIT_CLAMP)
    return np.log(p) - np.log1p(-p)


@dataclasses.dataclass(frozen=True)
class _Slot:
    """Where one free parameter's entries sit in theta."""

    parameter: FreeParameter
    start: int
    size: int


class ParameterTransform:
    """The map theta -> physical values of the touched keys (module text, layer 1).

    `touched_keys` are the keys whose values depend on theta: the free keys, plus both Mie
    keys when either is free (the scattering follows the extinction). `values(theta)` returns
    a dict key -> jnp array (shape (C,) for per-wavelength keys, () for scalars); theta = 0
    gives the initial values (up to the clamping of albedos at 1e-6 from 0 and 1).
    """

    def __init__(self, initial: AtmosphereParameters, free: Sequence[FreeParameter]) -> None:
        self.initial = initial
        self.free = tuple(free)
        self.n_wavelengths = initial.n_wavelengths
        slots, start = [], 0
        for parameter in self.free:
            size = self.n_wavelengths if parameter.per_wavelength_values else 1
            slots.append(_Slot(parameter, start, size))
            start += size
        self.slots = tuple(slots)
        self.size = start
        free_keys = {p.key for p in self.free}
        touched = [p.key for p in self.free if p.key not in MIE_KEYS]
        if free_keys & set(MIE_KEYS):
            touched += list(MIE_KEYS)
        self.touched_keys = tuple(key for key in DIFFERENTIABLE_KEYS if key in touched)
        self._check_initial_values()

    def _check_initial_values(self) -> None:
        p = self.initial
        for parameter in self.free:
            key = parameter.key
            if key in LOG_SCALE_KEYS and key not in MIE_KEYS and np.any(p.array(key) <= 0):  # Mie: below
                raise OptionError(
                    f"free parameter {parameter.name}: its initial value {p.to_dict()[key]} is not positive; "
                    f"a log-scale fit needs a positive start"
                )
        keys = {parameter.key for parameter in self.free}
        if "mie_extinction_per_m" in keys and np.any(p.array("mie_extinction_per_m") <= 0):
            raise OptionError("free parameter mie_extinction_per_m needs a positive initial value (it is fitted on a log scale)")
        if "mie_scattering_per_m" in keys and np.any(p.array("mie_extinction_per_m") <= 0):
            raise OptionError("free parameter mie_scattering_per_m needs a positive initial mie_extinction_per_m")
        if "mie_extinction_per_m" in keys and "mie_scattering_per_m" not in keys:
            absorption = p.array("mie_extinction_per_m") - p.array("mie_scattering_per_m")
            if np.any(absorption <= 0):
                raise OptionError(
                    "free parameter mie_extinction_per_m with mie_scattering_per_m held: the initial extinction must "
                    "exceed the scattering (the free quantity is the absorption); free mie_scattering_per_m as well"
                )

    def slot(self, key: str) -> _Slot | None:
        for slot in self.slots:
            if slot.parameter.key == key:
                return slot
        return None

    def _shift(self, theta, key: str):
        """theta's entries for `key`, broadcast to the wavelengths (per-wavelength keys) or a scalar."""
        slot = self.slot(key)
        if slot is None:
            return None
        entries = theta[slot.start : slot.start + slot.size]
        if key in PER_WAVELENGTH_KEYS:
            return jnp.broadcast_to(entries, (self.n_wavelengths,)) if slot.size == 1 else entries
        return entries[0]

    def values(self, theta) -> dict[str, jax.Array]:
        """The physical values of the touched keys at theta (pure JAX, differentiable)."""
        theta = jnp.asarray(theta)
        p = self.initial
        out: dict[str, jax.Array] = {}
        for key in self.touched_keys:
            if key in MIE_KEYS:
                continue
            shift = self._shift(theta, key)
            initial = p.array(key)
            transform = parameter_registry.entry(key).fit_transform
            if transform == "log":
                out[key] = jnp.asarray(initial) * jnp.exp(shift)
            elif transform == "tanh":
                out[key] = PHASE_G_LIMIT * jnp.tanh(math.atanh(float(np.clip(initial / PHASE_G_LIMIT, -0.999999, 0.999999))) + shift)
            elif transform == "logit":
                out[key] = jax.nn.sigmoid(jnp.asarray(_logit(initial)) + shift)
            else:  # pragma: no cover - the registry's transforms are all handled (checked at import)
                raise AssertionError(key)
        if "mie_extinction_per_m" in self.touched_keys:
            scattering0 = p.array("mie_scattering_per_m")
            extinction0 = p.array("mie_extinction_per_m")
            shift_s = self._shift(theta, "mie_scattering_per_m")
            shift_e = self._shift(theta, "mie_extinction_per_m")
            if shift_s is not None:
                extinction = jnp.asarray(extinction0) * (jnp.exp(shift_e) if shift_e is not None else 1.0)
                albedo0 = _logit(scattering0 / extinction0)
                out["mie_scattering_per_m"] = jax.nn.sigmoid(jnp.asarray(albedo0) + shift_s) * extinction
                out["mie_extinction_per_m"] = extinction
            else:
                out["mie_scattering_per_m"] = jnp.asarray(scattering0)
                out["mie_extinction_per_m"] = jnp.asarray(scattering0) + jnp.asarray(extinction0 - scattering0) * jnp.exp(shift_e)
        return out

    def pinned_at_bounds(self, theta, gradient, margin: float = 1e-3) -> np.ndarray:
        """Which entries of theta sit at a bound of their map with the loss pushing them further out.

        The logistic and tanh maps (albedo, Mie single-scattering albedo, g) never reach their
        bounds, so an optimum on a bound (a ground albedo of 0, say) is approached slowly
        along theta -> -inf. Entries within `margin` of a bound whose gradient points outward
        are that case: an active constraint, to be left out of convergence tests.
        """
        theta = np.asarray(theta, dtype=np.float64)
        gradient = np.asarray(gradient, dtype=np.float64)
        pinned = np.zeros(theta.size, dtype=bool)
        values = {key: np.atleast_1d(np.asarray(v)) for key, v in self.values(jnp.asarray(theta)).items()}
        for slot in self.slots:
            key = slot.parameter.key
            described = parameter_registry.entry(key)
            if described.fit_transform == "logit":
                unit = values[key]
            elif described.fit_transform == "fraction_of_bound":
                unit = values[key] / np.maximum(values[described.at_most], 1e-300)
            elif described.fit_transform == "tanh":
                unit = 0.5 * (values[key] / PHASE_G_LIMIT + 1.0)
            else:  # log: no bound to sit on
                continue
            for index in range(slot.size):
                entry = slot.start + index
                value = unit if slot.size == 1 else unit[index : index + 1]
                low = np.all(value < margin) and gradient[entry] > 0
                high = np.all(value > 1.0 - margin) and gradient[entry] < 0
                pinned[entry] = bool(low or high)
        return pinned

    def parameters(self, theta) -> AtmosphereParameters:
        """The full `AtmosphereParameters` at theta (numpy; validated)."""
        return replace_values(self.initial, {key: np.asarray(value) for key, value in self.values(jnp.asarray(theta)).items()})

    def free_values(self, parameters: AtmosphereParameters) -> dict[str, float | list[float]]:
        """The values of the free keys in `parameters`, as JSON numbers (lists for per-wavelength keys)."""
        return {p.name: _json_value(parameters.to_dict()[p.key]) for p in self.free}


def _json_value(value) -> float | list[float]:
    if isinstance(value, (list, tuple, np.ndarray)):
        return [float(v) for v in value]
    return float(value)


def replace_values(parameters: AtmosphereParameters, values: Mapping[str, Any]) -> AtmosphereParameters:
    """`parameters` with some keys set from arrays (per-wavelength keys: (C,), scalars: ())."""
    changes = {}
    for key, value in values.items():
        array = np.asarray(value, dtype=np.float64)
        changes[key] = [float(v) for v in array.reshape(-1)] if key in PER_WAVELENGTH_KEYS else float(array)
    # Rounding may put omega * e a hair above e; Mie scattering must never exceed extinction.
    if "mie_scattering_per_m" in changes:
        extinction = changes.get("mie_extinction_per_m", list(parameters.mie_extinction_per_m))
        changes["mie_scattering_per_m"] = [min(s, e) for s, e in zip(changes["mie_scattering_per_m"], extinction)]
    return parameters.replace(**changes)


# ----------------------------------------------------------------------------------------------
# Layer 2: physical values -> model radiance (Warp, through a custom VJP)


@dataclasses.dataclass
class _Evaluation:
    """One forward run: the live precomputation (its tape), its radiance arrays, their values."""

    precomputation: AtmospherePrecomputation | None
    radiance_arrays: list | None
    radiance: np.ndarray
    error: str | None = None


class WarpSkyRadiance:
    """Sky radiance at fixed sample directions as a differentiable JAX function of parameter values.

    ``radiance(values)`` takes a tuple of arrays, one per key of `keys` (the full per-
    wavelength list, or a scalar), and returns the (n, C) radiance (W m^-2 sr^-1 nm^-1, C =
    the parameters' wavelengths). Its VJP is one Warp tape replay (`pc.gradients`). The last
    few forward runs are cached by the parameter values (`cache_size`), so a value-and-
    gradient evaluation costs one forward and one backward; backward results are cached by
    (values, cotangent) too. Parameter values out of their valid range (e.g. a huge step of
    the line search) give NaN radiance instead of an exception, which the line search rejects;
    `last_error` keeps the message.
    """

    def __init__(
        self,
        base: AtmosphereParameters,
        keys: Sequence[str],
        geometry: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        sizes="small",
        orders: int = 4,
        precision: str = "float32",
        cache_size: int = 3,
        lookup: str = "sky",
    ) -> None:
        if lookup not in ("sky", "multiple"):
            raise ValueError(f"lookup {lookup!r}: 'sky' (all orders) or 'multiple' (orders >= 2)")
        self.lookup = lookup
        self.base = base
        self.keys = tuple(keys)
        self.geometry = tuple(np.asarray(g, dtype=np.float64) for g in geometry)
        self.n_points = int(self.geometry[0].size)
        self.n_wavelengths = base.n_wavelengths
        self.sizes = sizes
        self.orders = orders
        self.precision = precision
        self.cache_size = cache_size
        self.last_error: str | None = None
        self.forward_seconds: list[float] = []
        self.backward_seconds: list[float] = []
        self._forward_cache: collections.OrderedDict[bytes, _Evaluation] = collections.OrderedDict()
        self._backward_cache: collections.OrderedDict[bytes, tuple[np.ndarray, ...]] = collections.OrderedDict()
        self._lock = threading.Lock()
        self.radiance = self._build_jax_function()

    # ------------------------------------------------------------------ the numpy side
    def _shapes(self) -> list[tuple[int, ...]]:
        return [(self.n_wavelengths,) if key in PER_WAVELENGTH_KEYS else () for key in self.keys]

    @staticmethod
    def _cache_key(values: Sequence[np.ndarray]) -> bytes:
        return b"|".join(np.ascontiguousarray(np.asarray(v, dtype=np.float64)).tobytes() for v in values)

    def parameters_of(self, values: Sequence[np.ndarray]) -> AtmosphereParameters:
        return replace_values(self.base, dict(zip(self.keys, values)))

    def evaluate(self, values: Sequence[np.ndarray]) -> _Evaluation:
        """The forward run at `values` (cached)."""
        key = self._cache_key(values)
        with self._lock:
            if key in self._forward_cache:
                self._forward_cache.move_to_end(key)
                return self._forward_cache[key]
        evaluation = self._run_forward(values)
        with self._lock:
            self._forward_cache[key] = evaluation
            while len(self._forward_cache) > self.cache_size:
                self._forward_cache.popitem(last=False)
        return evaluation

    def _run_forward(self, values: Sequence[np.ndarray]) -> _Evaluation:
        start = time.perf_counter()
        try:
            parameters = self.parameters_of(values)
        except ParameterError as error:
            self.last_error = str(error)
            return _Evaluation(None, None, np.full((self.n_points, self.n_wavelengths), np.nan), str(error))
        # One process: evaluations are cached (and run side by side in many_vjps), and a worker
        # process per cached evaluation would pile up.
        precomputation = AtmospherePrecomputation(
            parameters, sizes=self.sizes, orders=self.orders, precision=self.precision, requires_grad=True, workers=1
        ).run()
        if self.lookup == "sky":
            arrays, _ = precomputation.sky_radiance(*self.geometry)
        else:
            arrays = precomputation.multiple_scattering_radiance(*self.geometry)
        radiance = precomputation.to_channels(arrays)
        self.forward_seconds.append(time.perf_counter() - start)
        return _Evaluation(precomputation, arrays, radiance)

    def forward_numpy(self, *values) -> np.ndarray:
        return np.asarray(self.evaluate(values).radiance, dtype=np.float64)

    def set_geometry(self, geometry) -> None:
        """Look up at other points of the same count (the heading offsets' re-anchoring); forgets the cached runs."""
        geometry = tuple(np.asarray(g, dtype=np.float64) for g in geometry)
        if geometry[0].size != self.n_points:
            raise ValueError(f"set_geometry: {geometry[0].size} points, expected {self.n_points}")
        with self._lock:
            self.geometry = geometry
            self._forward_cache.clear()
            self._backward_cache.clear()

    def vjp_numpy(self, evaluation: _Evaluation, cotangent: np.ndarray) -> tuple[np.ndarray, ...]:
        """d(sum cotangent * radiance)/d(values) for one forward run: one tape replay."""
        shapes = self._shapes()
        cotangent = np.asarray(cotangent, dtype=np.float64)
        if evaluation.precomputation is None or not np.all(np.isfinite(cotangent)):
            return tuple(np.full(shape, np.nan) for shape in shapes)
        start = time.perf_counter()
        gradients = evaluation.precomputation.gradients([(evaluation.radiance_arrays, cotangent)])
        self.backward_seconds.append(time.perf_counter() - start)
        return tuple(np.asarray(gradients[key], dtype=np.float64).reshape(shape) for key, shape in zip(self.keys, shapes))

    def backward_numpy(self, *values_and_cotangent) -> tuple[np.ndarray, ...]:
        *values, cotangent = values_and_cotangent
        key = self._cache_key(values) + b"#" + np.ascontiguousarray(np.asarray(cotangent, dtype=np.float64)).tobytes()
        with self._lock:
            if key in self._backward_cache:
                return self._backward_cache[key]
        result = self.vjp_numpy(self.evaluate(values), cotangent)
        with self._lock:
            self._backward_cache[key] = result
            while len(self._backward_cache) > self.cache_size:
                self._backward_cache.popitem(last=False)
        return result

    def many_vjps(self, values: Sequence[np.ndarray], cotangents: Sequence[np.ndarray], threads: int | None = None) -> list[tuple[np.ndarray, ...]]:
        """VJPs of several cotangents at one point, on several CPU cores.

        One tape can replay only one cotangent at a time, and Warp's CPU kernels run on one
        core each; so `threads` precomputations of the same parameters are run (forwards are
        serial: Warp allows one recording tape at a time) and their backward passes run in
        parallel threads (Warp's CPU launches release the GIL).
        """
        cotangents = list(cotangents)
        if not cotangents:
            return []
        threads = max(1, min(threads or available_cores(), len(cotangents)))
        evaluations = [self.evaluate(values)] + [self._run_forward(values) for _ in range(threads - 1)]
        results: list[tuple[np.ndarray, ...] | None] = [None] * len(cotangents)

        def work(worker: int) -> None:
            for index in range(worker, len(cotangents), threads):
                results[index] = self.vjp_numpy(evaluations[worker], cotangents[index])

        if threads == 1:
            work(0)
        else:
            with ThreadPoolExecutor(max_workers=threads) as pool:
                for future in [pool.submit(work, worker) for worker in range(threads)]:
                    future.result()
        return results  # type: ignore[return-value]

    # ------------------------------------------------------------------ the JAX side
    def _build_jax_function(self):
        output = jax.ShapeDtypeStruct((self.n_points, self.n_wavelengths), jnp.float64)
        value_shapes = [jax.ShapeDtypeStruct(shape, jnp.float64) for shape in self._shapes()]

        @jax.custom_vjp
        def radiance(values):
            return jax.pure_callback(self.forward_numpy, output, *values, vmap_method="sequential")

        def radiance_forward(values):
            return radiance(values), values

        def radiance_backward(values, cotangent):
            gradients = jax.pure_callback(self.backward_numpy, tuple(value_shapes), *values, cotangent, vmap_method="sequential")
            return (tuple(gradients),)

        radiance.defvjp(radiance_forward, radiance_backward)
        return radiance


def available_cores() -> int:
    """The CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# ----------------------------------------------------------------------------------------------
# Layers 3 and 4: observations, colours, residuals, loss


@dataclasses.dataclass(frozen=True)
class Observations:
    """The samples as the loss uses them: log values, weights, group indices.

    `usable` (n, c) marks the entries with a positive weight and a positive observed value;
    the others get weight 0. `group_ids` are the samples' group numbers in order; `group_index`
    (n,) the position of each sample's group in it.
    """

    channels: tuple[str, ...]
    is_rgb: bool
    wavelengths_nm: np.ndarray | None
    view_zenith_deg: np.ndarray
    azimuth_deg: np.ndarray
    sun_zenith_deg: np.ndarray
    altitude_m: np.ndarray
    values: np.ndarray
    weights: np.ndarray  # (n, c): sample weight where usable, else 0
    log_values: np.ndarray  # (n, c): log observed where usable, else 0
    usable: np.ndarray
    group_ids: np.ndarray
    group_index: np.ndarray
    image_radius: np.ndarray | None = None  # (n,): photo samples' radius in the image (fit/nuisances.py's vignetting)
    sun_azimuth_deg: np.ndarray | None = None  # (n,): the sun's compass azimuth (fit/nuisances.py's instrument tilt)

    @property
    def n_samples(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.values.shape[1])

    @property
    def n_groups(self) -> int:
        return int(self.group_ids.size)

    @property
    def unusable(self) -> int:
        return int(np.count_nonzero(~self.usable))


def prepare_observations(samples) -> Observations:
    """Check the samples for a fit and precompute their logs (FitError when nothing is usable).

    Accepts a `SkySamples` or any object with its fields (so that a caller's own tables work);
    non-finite numbers are refused with the field and index named, as `SkySamples` does.
    """
    channels = tuple(str(c) for c in samples.channels)
    values = np.asarray(samples.values, dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    n = values.shape[0]
    if n == 0:
        raise FitError("the fit has no samples")
    if values.shape[1] != len(channels):
        raise FitError(f"sample values have {values.shape[1]} columns but {len(channels)} channels ({', '.join(channels)})")
    geometry = {}
    for name in ("view_zenith_deg", "azimuth_deg", "sun_zenith_deg", "altitude_m", "weight"):
        array = np.broadcast_to(np.asarray(getattr(samples, name), dtype=np.float64), (n,)).copy()
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            raise FitError(f"sample field {name}[{bad[0]}] is {array[bad[0]]}, not a finite number; the fit cannot use it")
        geometry[name] = array
    nonfinite = ~np.isfinite(values)
    if nonfinite.all():
        raise FitError(f"all {values.size} sample values are NaN or infinite; there is nothing to fit")
    if nonfinite.any():
        index = tuple(int(i) for i in np.argwhere(nonfinite)[0])
        raise FitError(
            f"sample values[{index[0]}, {index[1]}] ({channels[index[1]]}) is {values[index]}, not a finite number "
            f"({int(nonfinite.sum())} such values); drop those samples before fitting"
        )
    if np.any(geometry["weight"] < 0):
        raise FitError("sample weights must be >= 0")
    is_rgb = channels == ("R", "G", "B")
    wavelengths = None
    if not is_rgb:
        wavelengths = np.array([_wavelength_of_channel(c) for c in channels], dtype=np.float64)
    usable = (values > 0) & (geometry["weight"][:, None] > 0)
    if not usable.any():
        raise FitError(
            f"no usable sample values: all {values.size} are <= 0 or have weight 0 (the loss compares log ratios, "
            f"so observed values must be positive)"
        )
    weights = np.where(usable, geometry["weight"][:, None], 0.0)
    log_values = np.where(usable, np.log(np.where(usable, values, 1.0)), 0.0)
    group = np.asarray(getattr(samples, "group", np.zeros(n)), dtype=np.int64).reshape(-1)
    group = np.broadcast_to(group, (n,))
    group_ids, group_index = np.unique(group, return_inverse=True)
    return Observations(
        channels=channels,
        is_rgb=is_rgb,
        wavelengths_nm=wavelengths,
        view_zenith_deg=geometry["view_zenith_deg"],
        azimuth_deg=geometry["azimuth_deg"],
        sun_zenith_deg=geometry["sun_zenith_deg"],
        altitude_m=geometry["altitude_m"],
        values=values,
        weights=weights,
        log_values=log_values,
        usable=usable,
        group_ids=group_ids,
        group_index=group_index.reshape(-1),
        image_radius=None if getattr(samples, "image_radius", None) is None else np.asarray(samples.image_radius, dtype=np.float64),
        sun_azimuth_deg=None if getattr(samples, "sun_azimuth_deg", None) is None else np.asarray(samples.sun_azimuth_deg, dtype=np.float64),
    )


def _wavelength_of_channel(name: str) -> float:
    match = re.match(r"^L_(\d+(?:\.\d+)?)$", name)
    if not match:
        raise FitError(f"channel {name!r} is neither L_<nm> nor R, G, B")
    return float(match.group(1))


def check_identifiable(free: Sequence[FreeParameter], relative: bool, white_balance: bool) -> None:
    """Refuse free parameters that an unknown exposure makes unidentifiable (OptionError).

    With relative=True one multiplier on the solar irradiance is exactly the exposure; with a
    white balance too, any solar irradiance is. (`evaluate_loss_and_gradient` does not refuse
    them: their derivatives are well defined, just zero.)
    """
    for parameter in free:
        if parameter.key == "solar_irradiance_w_m2_nm" and relative and (white_balance or not parameter.per_wavelength_values):
            raise OptionError(
                f"free parameter {parameter.name} cannot be fitted with an unknown exposure (relative=True"
                f"{', white_balance' if white_balance else ''}): the exposure absorbs it"
            )


def soft_l1(residuals, scale: float | None):
    """rho(r) = 2 s^2 (sqrt(1 + (r/s)^2) - 1): r^2 for small r, 2 s |r| for large; r^2 if scale is None."""
    if scale is None:
        return residuals**2
    return 2.0 * scale**2 * (jnp.sqrt(1.0 + (residuals / scale) ** 2) - 1.0)


def soft_l1_curvature(residuals, scale: float | None):
    """rho''(r) / 2 of `soft_l1`: 1 for small r, falling as (1 + (r/s)^2)^-3/2 (1 everywhere for least squares)."""
    residuals = np.asarray(residuals, dtype=np.float64)
    if scale is None:
        return np.ones_like(residuals)
    return (1.0 + (residuals / scale) ** 2) ** -1.5


class SkyModel:
    """The whole forward model of one fit: theta -> model colours -> residuals -> loss.

    Built from the samples, the initial parameters, the free parameters and the options
    (module text). `loss(theta)` is the JAX scalar a solver minimises; `residuals(theta)` the
    (n, c) log ratios after the exposure; `at_sizes(sizes)` the same model on other tables
    (the coarse stage of a fit). All array functions are jittable.
    """

    def __init__(
        self,
        samples,
        initial: AtmosphereParameters,
        free: Iterable[str] | Sequence[FreeParameter] = DEFAULT_FREE,
        relative: bool = False,
        *,
        white_balance: bool = False,
        sizes="small",
        orders: int = 4,
        precision: str = "float32",
        robust_scale: float | None = DEFAULT_ROBUST_SCALE,
        model_wavelengths_nm: Sequence[float] | None = None,
        observations: Observations | None = None,
        prior: str | None = None,
    ) -> None:
        self.observations = observations or prepare_observations(samples)
        obs = self.observations
        self.relative = bool(relative)
        self.white_balance = bool(white_balance)
        if self.white_balance and not self.relative:
            raise OptionError("white_balance needs relative=True (a white-balance gain is a per-channel exposure)")
        if robust_scale is not None and not (math.isfinite(robust_scale) and robust_scale > 0):
            raise OptionError(f"robust_scale = {robust_scale!r} must be a positive number (or None for least squares)")
        self.robust_scale = robust_scale
        prior = "none" if prior is None else prior
        if prior not in PRIORS:
            raise OptionError(f"prior {prior!r} is not known; valid values are {', '.join(PRIORS)}")
        self.prior = prior
        self.sizes = sizes
        self.orders = orders
        self.precision = precision
        if isinstance(free, str) or not all(isinstance(f, FreeParameter) for f in free):
            free = parse_free_parameters(free)
        self.free = tuple(free)

        if obs.is_rgb:
            wavelengths = initial.wavelengths_nm if model_wavelengths_nm is None else model_wavelengths_nm
            self.initial = parameters_at_wavelengths(initial, wavelengths)
            self.colour_matrix = np.asarray(spectral_radiance_to_linear_srgb_matrix(self.initial.wavelengths_nm))
            self.conversion_method = conversion_method(self.initial.wavelengths_nm)
        else:
            if model_wavelengths_nm is not None and not np.allclose(sorted(model_wavelengths_nm), sorted(obs.wavelengths_nm)):
                raise OptionError("spectral samples are compared at their own wavelengths; model_wavelengths_nm must be those")
            self.initial = parameters_at_wavelengths(initial, obs.wavelengths_nm)
            self.colour_matrix = np.eye(obs.n_channels)
            self.conversion_method = "none: spectral radiance compared at the sample wavelengths"
        self.transform = ParameterTransform(self.initial, self.free)
        self.geometry = sky_coordinates(
            self.initial,
            obs.altitude_m,
            np.radians(obs.view_zenith_deg),
            np.radians(obs.sun_zenith_deg),
            np.radians(obs.azimuth_deg),
        )
        self.warp = WarpSkyRadiance(self.initial, self.transform.touched_keys, self.geometry, sizes, orders, precision)
        self._weights = jnp.asarray(obs.weights)
        self._log_values = jnp.asarray(obs.log_values)
        self._group_index = jnp.asarray(obs.group_index)
        self._colour_matrix = jnp.asarray(self.colour_matrix)
        self._loss_normalisation = float(obs.weights.sum())

    def at_sizes(self, sizes) -> "SkyModel":
        """The same model (samples, free parameters, options) on tables of another size."""
        return SkyModel(
            None,
            self.initial,
            self.free,
            self.relative,
            white_balance=self.white_balance,
            sizes=sizes,
            orders=self.orders,
            precision=self.precision,
            robust_scale=self.robust_scale,
            model_wavelengths_nm=self.initial.wavelengths_nm if self.observations.is_rgb else None,
            observations=self.observations,
            prior=self.prior,
        )

    # ------------------------------------------------------------------ the layers
    @property
    def loss_normalisation(self) -> float:
        """S in loss = sum w rho / S: the total weight of the usable entries (samples x channels)."""
        return self._loss_normalisation

    @property
    def theta_size(self) -> int:
        return self.transform.size

    def initial_theta(self) -> np.ndarray:
        return np.zeros(self.theta_size)

    def values(self, theta) -> dict[str, jax.Array]:
        return self.transform.values(theta)

    def values_tuple(self, theta) -> tuple[jax.Array, ...]:
        values = self.values(theta)
        return tuple(values[key] for key in self.transform.touched_keys)

    def radiance_of_values(self, values: Mapping[str, Any]) -> jax.Array:
        return self.warp.radiance(tuple(jnp.asarray(values[key], dtype=jnp.float64) for key in self.transform.touched_keys))

    def colours_of_radiance(self, radiance) -> jax.Array:
        """(n, C) radiance -> (n, c) model colours in the samples' channels (before the exposure)."""
        return radiance @ self._colour_matrix.T

    def log_exposure(self, log_ratio) -> jax.Array:
        """The closed-form log exposure per group, (G, 1) or (G, c) with white balance (0 if absolute)."""
        obs = self.observations
        if not self.relative:
            return jnp.zeros((obs.n_groups, 1))
        weighted = self._weights * log_ratio
        if self.white_balance:
            numerator = jax.ops.segment_sum(weighted, self._group_index, obs.n_groups)
            denominator = jax.ops.segment_sum(self._weights, self._group_index, obs.n_groups)
        else:
            numerator = jax.ops.segment_sum(weighted.sum(axis=1), self._group_index, obs.n_groups)[:, None]
            denominator = jax.ops.segment_sum(self._weights.sum(axis=1), self._group_index, obs.n_groups)[:, None]
        return -numerator / jnp.maximum(denominator, 1e-300)

    def residuals_of_radiance(self, radiance, log_gain=None) -> tuple[jax.Array, jax.Array]:
        """(log ratios after the exposure (n, c), log exposure per group) from the model radiance.

        `log_gain` ((n, 1) or (n, c), optional) is the log of a known gain of each sample before
        the exposure (the vignetting of fit/nuisances.py)."""
        colours = self.colours_of_radiance(radiance)
        log_ratio = jnp.log(jnp.maximum(colours, _SMALLEST_MODEL_VALUE)) - self._log_values
        if log_gain is not None:
            log_ratio = log_ratio + log_gain
        log_ratio = jnp.where(self._weights > 0, log_ratio, 0.0)
        log_scale = self.log_exposure(log_ratio)
        residuals = log_ratio + log_scale[self._group_index]
        return jnp.where(self._weights > 0, residuals, 0.0), log_scale

    def loss_of_residuals(self, residuals) -> jax.Array:
        rho = soft_l1(residuals, self.robust_scale)
        return jnp.sum(self._weights * rho) / self._loss_normalisation

    def loss_of_radiance(self, radiance) -> jax.Array:
        return self.loss_of_residuals(self.residuals_of_radiance(radiance)[0])

    def prior_of_values(self, values: Mapping[str, Any]) -> jax.Array:
        """The prior's penalty on the free keys' values (0 without a prior; fit/plausibility.py)."""
        if self.prior == "none":
            return jnp.zeros(())
        free_keys = {parameter.key for parameter in self.free}
        return prior_penalty({key: value for key, value in values.items() if key in free_keys})

    def loss_of_values(self, values: Mapping[str, Any]) -> jax.Array:
        """The loss as a function of the touched keys' physical values (for `evaluate_loss_and_gradient`)."""
        return self.loss_of_radiance(self.radiance_of_values(values)) + self.prior_of_values(values)

    def residuals(self, theta) -> jax.Array:
        return self.residuals_of_radiance(self.radiance_of_values(self.values(theta)))[0]

    def loss(self, theta) -> jax.Array:
        return self.loss_of_values(self.values(theta))

    # ------------------------------------------------------------------ numpy conveniences
    def parameters(self, theta) -> AtmosphereParameters:
        return self.transform.parameters(theta)

    def summary(self, theta) -> "ModelSummary":
        """Loss, relative RMS per channel, exposures and model colours at theta (one forward, no gradient)."""
        values = self.values(jnp.asarray(theta))
        radiance = jnp.asarray(self.warp.forward_numpy(*[np.asarray(values[key]) for key in self.transform.touched_keys]))
        residuals, log_scale = self.residuals_of_radiance(radiance)
        loss = float(self.loss_of_residuals(residuals) + self.prior_of_values(values))
        residuals = np.asarray(residuals)
        colours = np.asarray(self.colours_of_radiance(radiance))
        scale = np.exp(np.asarray(log_scale))
        fitted = colours * scale[self.observations.group_index]
        return ModelSummary(
            loss=loss,
            rel_rms=relative_rms_per_channel(residuals, self.observations),
            exposure=scale,
            model_values=fitted,
            residuals=residuals,
        )


@dataclasses.dataclass
class ModelSummary:
    """What the model says at one point: loss, relative RMS per channel, exposure per group, colours."""

    loss: float
    rel_rms: dict[str, float]
    exposure: np.ndarray  # (G, 1) or (G, c)
    model_values: np.ndarray  # (n, c), exposure applied
    residuals: np.ndarray  # (n, c) log ratios


def relative_rms_per_channel(log_ratio: np.ndarray, observations: Observations) -> dict[str, float]:
    """sqrt(weighted mean of ((model - observed) / observed)^2) per channel, from the log ratios."""
    relative = np.expm1(np.asarray(log_ratio, dtype=np.float64))
    out = {}
    for index, channel in enumerate(observations.channels):
        weights = observations.weights[:, index]
        total = weights.sum()
        out[channel] = float(np.sqrt(np.sum(weights * relative[:, index] ** 2) / total)) if total > 0 else float("nan")
    return out
