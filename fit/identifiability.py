"""Whether the data can determine the free parameters of a fit: two checks any engine calls.

1. **Enough independent values, before any work** (`check_enough_values`). A fit of P unknowns
   (the free parameter values, plus one exposure per group for relative colours, one per
   channel and group with a white balance) needs at least P independent data. Repeated rows
   are one datum: 60 identical rows carry the information of one, so the count is of
   *distinct* rows (geometry, group and values) times their usable channels. Fewer values than
   unknowns leave a subspace of the parameters that no data constrain; a solver started there
   stops at once and looks converged. Refused (OptionError, exit 2) with both counts.

2. **No effect on the data** (`undetermined_parameters`). Enough values can still say nothing
   about a parameter: samples all below the horizon, an observer far outside the atmosphere
   (the rays never meet it) — the model's radiance does not change when the parameter does.
   The Gauss-Newton matrix G = J^T W J says so: moving parameter i by one unit of its solver
   coordinate (an e-fold of a scale height, a logit unit of an albedo) changes chi^2 by about
   N G_ii / (2 L) (N residuals, L the loss; the loss is sum w rho / S with rho ~ r^2). A
   parameter whose move of a whole unit changes chi^2 by less than `CHI2_PER_UNIT_FLOOR`
   (1e-6), and whose gradient moves chi^2 by less than that too (N |g_i| / L: the projected G
   is a lower bound, so a clear slope overrules it), is not determined by the data. The engine
   then reports "not determined" with the names (exit 3), never "converged".
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from atmos_warp.errors import OptionError

#: chi^2 change for a unit move of a parameter below which the data do not determine it.
CHI2_PER_UNIT_FLOOR = 1e-6


def independent_value_count(samples) -> int:
    """The number of distinct usable data values: distinct (geometry, group, values) rows times their usable channels."""
    values = np.asarray(samples.values, dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    n = values.shape[0]
    columns = [np.broadcast_to(np.asarray(getattr(samples, name), dtype=np.float64), (n,))
               for name in ("view_zenith_deg", "azimuth_deg", "sun_zenith_deg", "altitude_m")]
    group = np.broadcast_to(np.asarray(getattr(samples, "group", np.zeros(n)), dtype=np.float64), (n,))
    weight = np.broadcast_to(np.asarray(getattr(samples, "weight", np.ones(n)), dtype=np.float64), (n,))
    usable = (values > 0) & np.isfinite(values) & (weight[:, None] > 0)
    rows = np.column_stack([*columns, group, np.where(usable, values, 0.0)])
    distinct, first = np.unique(rows, axis=0, return_index=True)
    return int(usable[first].sum())


def unknown_count(n_parameter_values: int, n_groups: int, n_channels: int, relative: bool, white_balance: bool) -> int:
    """Free parameter values plus the exposure unknowns (one per group, or one per channel and group)."""
    exposures = n_groups * (n_channels if white_balance else 1) if relative else 0
    return int(n_parameter_values) + exposures


def check_enough_values(samples, n_parameter_values: int, relative: bool, white_balance: bool, free_names: Sequence[str]) -> None:
    """Refuse (OptionError) a fit with fewer independent data values than unknowns (module text)."""
    values = np.asarray(samples.values)
    n_channels = 1 if values.ndim == 1 else values.shape[1]
    n_groups = len(np.unique(np.asarray(getattr(samples, "group", [0]))))
    unknowns = unknown_count(n_parameter_values, n_groups, n_channels, relative, white_balance)
    have = independent_value_count(samples)
    if have < unknowns:
        exposures = unknowns - n_parameter_values
        extra = f" and {exposures} exposure unknown(s)" if exposures else ""
        raise OptionError(
            f"the samples hold {have} independent values ({len(values)} row(s), repeated rows counted once) for "
            f"{n_parameter_values} free parameter values ({', '.join(free_names)}){extra}: a fit needs at least as many "
            f"values as unknowns; give more distinct samples or fewer --free parameters"
        )


def undetermined_parameters(information: np.ndarray, gradient: np.ndarray | None, loss: float, residual_count: int,
                            names: Sequence[str]) -> list[str]:
    """The names of the parameters (one per solver coordinate) that the data do not determine (module text).

    `information` is the Gauss-Newton matrix of the loss (2 G / S = its Hessian estimate) in the
    solver's coordinates, `gradient` the loss's gradient there (or None), `loss` its value.
    """
    scale = residual_count / max(float(loss), 1e-300)
    chi2_curvature = scale * 0.5 * np.abs(np.diag(np.asarray(information, dtype=np.float64)))
    # (A NaN is a failure of the model, reported as such by the solver, not a flat direction.)
    flat = chi2_curvature < CHI2_PER_UNIT_FLOOR
    if gradient is not None:
        # The projected matrix is a lower bound of G: a clear slope overrules a flat diagonal.
        chi2_slope = scale * np.abs(np.asarray(gradient, dtype=np.float64))
        flat &= chi2_slope < CHI2_PER_UNIT_FLOOR
    return [name for name, is_flat in zip(names, flat) if is_flat]


class NotDetermined(Exception):
    """The data do not determine these free parameters (`names`): there is no answer to report."""

    def __init__(self, names: Sequence[str]) -> None:
        super().__init__(", ".join(names))
        self.names = list(names)


def undetermined_coordinates(data_jacobian: np.ndarray, names: Sequence[str]) -> list[str]:
    """The names of the solver coordinates that the data residuals do not depend on.

    For a least-squares engine whose residuals F are already in units of their noise (the
    quantities engine's F = r / sigma), chi^2 = |F|^2 and a move s_i of coordinate i changes
    it by about s_i^2 |dF/dz_i|^2: the squared norm of the Jacobian's column over the data rows
    (the prior's rows excluded: a prior determines nothing about the data). The move is the
    coordinate's own scale, `fit.quantities.Quantity.largest_step` (an e-fold of a log quantity,
    a quarter of the range of a linear one: 3 km of H_R, whose coordinate is in metres; a move
    of 1 m would make a well-determined H_R look flat on a photo's small solid-angle weights),
    1 for coordinates that are not quantities (the nuisances). Below `CHI2_PER_UNIT_FLOOR` the
    data do not determine the coordinate. A NaN column is a failure of the model, reported as
    such by the solver, not a flat direction.
    """
    from .quantities import QUANTITIES

    scales = np.array([QUANTITIES[name].largest_step if name in QUANTITIES else 1.0 for name in names])
    chi2_per_move = np.sum(np.square(np.asarray(data_jacobian, dtype=np.float64)), axis=0) * scales**2
    return [name for name, value in zip(names, chi2_per_move) if value < CHI2_PER_UNIT_FLOOR]
