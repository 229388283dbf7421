"""Instrument and camera nuisances: what the fit solves beside the atmosphere and reports apart from it.

A measured sky carries errors of the instrument that the atmosphere must not absorb:

* **Heading offset per scan group** (`heading_offset`): the sun-relative azimuths of a scanning
  radiometer are only as good as its alignment to north. The Kider 2014 data's README gives
  +1.3 +- 4.3 deg between a scan's symmetry axis and the sun's azimuth. One angle delta_g per
  group is added to every sample's `azimuth_deg` of that group, so
  nu = mu mu_s + sin(theta_v) sin(theta_s) cos(phi + delta_g). Bounded to +-15 deg, with a weak
  Gaussian prior (mean 0, sd 5 deg, about the README's scatter) so that a group whose samples
  are symmetric about the sun (where the offset is not identified) stays near 0.
* **Radial vignetting per photo** (`vignetting`): a lens passes a fraction
  V(r) = 1 + k2 r^2 + k4 r^4 of the light at normalised image radius r (0 at the centre, 1 at
  the corners: `fit.samples.IMAGE_RADIUS_COLUMN`), the even polynomial of lensfun's and
  Hugin's vignetting models. The observed colour is exposure x V(r) x model, so log V(r) joins
  the log ratio before the closed-form exposure (whose constant it cannot change). Bounds
  k2 in [-0.7, 0.7], k4 in [-0.25, 0.25] keep V(r) >= 0.05 for every r in [0, 1]; a weak
  prior (sd 0.5 each) keeps them defined where the sky's own radial shape is not told apart.
  The report gives the fall-off at the corners, 1 - V(1) = -(k2 + k4), in percent.

The exposure and white balance of each group stay closed-form (fit/model.py's `SkyModel`);
`gains_report` states what they absorbed. The nuisance coordinates follow the atmosphere's
quantities in the solver's z (fit/accurate_model.py); they never reach the parameters JSON.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from atmos_warp.errors import OptionError

HEADING_OFFSET_LIMIT_DEG = 15.0
HEADING_OFFSET_PRIOR_SD_DEG = 5.0
#: (lower, upper) of the vignetting coefficients: V(r) >= 1 - 0.7 - 0.25 = 0.05 on [0, 1].
VIGNETTING_BOUNDS = {"k2": (-0.7, 0.7), "k4": (-0.25, 0.25)}
VIGNETTING_PRIOR_SD = 0.5


@dataclasses.dataclass(frozen=True)
class NuisanceCoordinate:
    """One solver coordinate of the instrument: its kind, its group and its bounds (in solver units)."""

    kind: str  # "heading_offset" (radians), "vignetting_k2", "vignetting_k4" (1)
    group: int  # the group number of the samples
    position: int  # the group's position in `Observations.group_ids`
    lower: float
    upper: float
    prior_sd: float

    @property
    def name(self) -> str:
        return f"{self.kind}[group {self.group}]"

    @property
    def largest_step(self) -> float:
        """A quarter of the range, as the atmosphere's quantities."""
        return 0.25 * (self.upper - self.lower)


class Nuisances:
    """The nuisance coordinates of one fit, and the terms they add to the model (module text).

    `zn` below is the nuisance part of the solver's z (`size` entries, all 0 at the start).
    """

    def __init__(self, observations, heading_offset: bool = False, vignetting: bool = False) -> None:
        self.observations = observations
        self.heading_offset = bool(heading_offset)
        self.vignetting = bool(vignetting)
        coordinates = []
        groups = [int(g) for g in observations.group_ids]
        if self.heading_offset:
            limit = math.radians(HEADING_OFFSET_LIMIT_DEG)
            coordinates += [NuisanceCoordinate("heading_offset", g, k, -limit, limit, math.radians(HEADING_OFFSET_PRIOR_SD_DEG))
                            for k, g in enumerate(groups)]
        if self.vignetting:
            radius = getattr(observations, "image_radius", None)
            if radius is None:
                raise OptionError("--fit-vignetting needs samples from photos (--photo), or a samples CSV with an image_radius "
                                  "column (0 at the image centre, 1 at its corners)")
            for k, g in enumerate(groups):
                for kind in ("vignetting_k2", "vignetting_k4"):
                    low, high = VIGNETTING_BOUNDS[kind[-2:]]
                    coordinates.append(NuisanceCoordinate(kind, g, k, low, high, VIGNETTING_PRIOR_SD))
        self.coordinates = tuple(coordinates)
        self.size = len(self.coordinates)
        self._group_index = np.asarray(observations.group_index)
        self._radius = None if not self.vignetting else jnp.asarray(np.asarray(observations.image_radius, dtype=np.float64))
        self._heading = np.array([i for i, c in enumerate(self.coordinates) if c.kind == "heading_offset"], dtype=np.int64)
        self._k2 = np.array([i for i, c in enumerate(self.coordinates) if c.kind == "vignetting_k2"], dtype=np.int64)
        self._k4 = np.array([i for i, c in enumerate(self.coordinates) if c.kind == "vignetting_k4"], dtype=np.int64)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.coordinates)

    def limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lower, upper, largest step) of the coordinates."""
        return (np.array([c.lower for c in self.coordinates]), np.array([c.upper for c in self.coordinates]),
                np.array([c.largest_step for c in self.coordinates]))

    def azimuth_offset_rad(self, zn) -> jnp.ndarray:
        """Each sample's heading offset (n,), radians: delta of its group (0 without `heading_offset`)."""
        if not self.heading_offset:
            return jnp.zeros(self._group_index.size)
        return jnp.asarray(zn)[self._heading][self._group_index]

    def log_vignetting(self, zn) -> jnp.ndarray:
        """log V(r) of each sample (n, 1): 0 without `vignetting`."""
        if not self.vignetting:
            return jnp.zeros((self._group_index.size, 1))
        zn = jnp.asarray(zn)
        k2, k4 = zn[self._k2][self._group_index], zn[self._k4][self._group_index]
        r2 = self._radius * self._radius
        return jnp.log(1.0 + k2 * r2 + k4 * r2 * r2)[:, None]

    def for_other_samples(self, zn, observations) -> tuple[np.ndarray, np.ndarray | None]:
        """(heading offset (n,) radians, log V(r) (n, 1) or None) of other samples (held out): the
        nuisances of their group where the fit had that group, none where it did not (numpy)."""
        zn = np.asarray(zn, dtype=np.float64)
        position = {int(g): k for k, g in enumerate(self.observations.group_ids)}
        k = np.array([position.get(int(g), -1) for g in np.asarray(observations.group_ids)[observations.group_index]], dtype=np.int64)
        known, k = k >= 0, np.maximum(k, 0)
        offsets = np.where(known, zn[self._heading][k], 0.0) if self.heading_offset else np.zeros(k.size)
        radius = getattr(observations, "image_radius", None)
        if not self.vignetting or radius is None:
            return offsets, None
        r2 = np.asarray(radius, dtype=np.float64) ** 2
        k2, k4 = np.where(known, zn[self._k2][k], 0.0), np.where(known, zn[self._k4][k], 0.0)
        return offsets, np.log(1.0 + k2 * r2 + k4 * r2 * r2)[:, None]

    def prior_residuals(self, zn) -> jnp.ndarray:
        """The weak priors' z-scores (mean 0)."""
        if not self.size:
            return jnp.zeros((0,))
        return jnp.asarray(zn) / jnp.asarray([c.prior_sd for c in self.coordinates])

    def report(self, zn, covariance) -> dict[str, Any]:
        """What each nuisance absorbed, with standard errors from the posterior `covariance` of zn."""
        zn = np.asarray(zn, dtype=np.float64)
        sd = np.sqrt(np.maximum(np.diag(np.asarray(covariance, dtype=np.float64)), 0.0)) if self.size else np.zeros(0)
        out: dict[str, Any] = {}
        if self.heading_offset:
            out["heading_offset_deg"] = {
                str(self.coordinates[i].group): {"value": math.degrees(zn[i]), "std_error": math.degrees(sd[i]),
                                                 "bounds": [-HEADING_OFFSET_LIMIT_DEG, HEADING_OFFSET_LIMIT_DEG],
                                                 "prior_sd": HEADING_OFFSET_PRIOR_SD_DEG}
                for i in self._heading}
        if self.vignetting:
            entries = {}
            for i2, i4 in zip(self._k2, self._k4):
                variance = covariance[i2, i2] + covariance[i4, i4] + 2.0 * covariance[i2, i4]
                entries[str(self.coordinates[i2].group)] = {
                    "k2": zn[i2], "k2_std_error": sd[i2], "k4": zn[i4], "k4_std_error": sd[i4],
                    "falloff_at_corners_percent": -100.0 * (zn[i2] + zn[i4]),
                    "falloff_std_error_percent": 100.0 * math.sqrt(max(float(variance), 0.0)),
                }
            out["vignetting"] = {"model": "V(r) = 1 + k2 r^2 + k4 r^4, r = distance from the image centre / half its diagonal",
                                 "per_group": entries}
        return out

def summary_lines(report: dict[str, Any]) -> list[str]:
    """The CLI's lines: 'heading offset of group k: x deg +- se', 'vignetting of group k: fall-off at the corners ...'."""
    lines = [f"heading offset of group {g}: {e['value']:+.2f} deg +- {e['std_error']:.2f}"
             for g, e in report.get("heading_offset_deg", {}).items()]
    lines += [f"vignetting of group {g}: fall-off at the corners {e['falloff_at_corners_percent']:.1f} % "
              f"+- {e['falloff_std_error_percent']:.1f} (k2 {e['k2']:+.3f}, k4 {e['k4']:+.3f})"
              for g, e in report.get("vignetting", {}).get("per_group", {}).items()]
    return lines


def gains_report(exposure: np.ndarray, group_ids, channels, relative: bool, white_balance: bool) -> dict[str, Any]:
    """What the closed-form exposure and white balance absorbed, per group ({} for absolute radiance: none solved).

    `exposure` is the (G, 1) or (G, c) scale that multiplies the model's colours. With a white
    balance the exposure is stated as the green (or middle) channel's gain and the others relative to it.
    """
    if not relative:
        return {}
    exposure = np.asarray(exposure, dtype=np.float64).reshape(len(group_ids), -1)
    channels = list(channels)
    reference = channels.index("G") if "G" in channels else len(channels) // 2
    out = {}
    for k, group in enumerate(group_ids):
        row = exposure[k]
        entry: dict[str, Any] = {"exposure": float(row[reference] if white_balance else row[0])}
        if white_balance:
            entry["white_balance_relative_to_" + channels[reference]] = {c: float(row[i] / row[reference]) for i, c in enumerate(channels)}
        out[str(int(group))] = entry
    return out
