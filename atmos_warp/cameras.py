"""Camera models: which direction of the sky each pixel sees, and back.

Frames (docs/conventions.md):

* World: the observer's local ENU frame, x = east, y = north, z = up. A direction with
  compass azimuth `az` (clockwise from north) and zenith angle `zen` is
  (sin az sin zen, cos az sin zen, cos zen).
* Camera: x = right, y = forward, z = up, also right-handed. `Camera.rotation()` is the
  camera-to-world matrix whose columns are the world coordinates of right, forward and up:
  world = rotation() @ camera. With yaw = pitch = roll = 0 the camera looks north, level, and
  the matrix is the identity (right = east, forward = north, up = up).
* Orientation, applied in this order to the camera: roll about forward, then pitch about
  right, then yaw about the world's up axis:

      rotation = R_up(-yaw) @ R_right(pitch) @ R_forward(roll)

  `yaw` is the compass azimuth of forward (clockwise seen from above, hence the minus sign
  of a right-handed rotation about up), `pitch` the elevation of forward above the horizon,
  and `roll` turns the camera clockwise about forward as the photographer sees it (its up
  vector tilts towards its right, the aircraft convention for banking right); the scene then
  appears turned counter-clockwise in the picture. Forward is
  (sin yaw cos pitch, cos yaw cos pitch, sin pitch), whatever the roll.
* Pixels: continuous (column, row) from the top-left corner of the image, pixel centres at
  +0.5; the image-plane offsets from the centre are x = col - W/2 (right) and y = H/2 - row
  (up).

Models (`CAMERA_MODELS`):

* `equirect`: a levelled panorama, column c -> azimuth (c + 0.5)/W x 360 deg, row r -> zenith
  (r + 0.5)/H x 180 deg, both in the camera frame, which yaw, pitch and roll then rotate as a
  whole (so yaw simply adds to the azimuth). The field of view is the whole sphere; `fov_deg`
  is ignored. Columns are periodic: any column is valid.
* `fisheye-equidistant` (rho = f theta) and `fisheye-equisolid` (rho = 2 f sin(theta / 2)):
  theta is the angle from forward, rho the distance of the pixel from the image centre, and
  the image-plane direction of the pixel is the direction of the view around forward. `fov_deg`
  is the full angle across the image width, so the circle rho <= W/2 holds the field of view
  (180 deg: an all-sky camera when pitched up 90 deg). f = (W/2)/(fov/2) for equidistant and
  (W/2)/(2 sin(fov/4)) for equisolid.
* `pinhole`: rectilinear, horizontal field of view `fov_deg`, square pixels: f = (W/2)/tan(fov/2),
  and the pixel at (x, y) sees the direction of (x, f, y) in the camera frame.

`valid` (from a pixel) and `visible` (from a direction) both mean "this falls on the recorded
image": inside the image rectangle [0, W] x [0, H] (any column for equirect), inside the
circle for a fisheye, in front of the lens for a pinhole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from atmos_warp.errors import OptionError

CAMERA_MODELS = ("equirect", "fisheye-equidistant", "fisheye-equisolid", "pinhole")
FISHEYE_MODELS = ("fisheye-equidistant", "fisheye-equisolid")

#: Image sides (pixels) accepted for a camera.
MIN_IMAGE_SIDE, MAX_IMAGE_SIDE = 1, 16384

#: The field of view of a fisheye when none is given: a hemisphere.
DEFAULT_FISHEYE_FOV_DEG = 180.0

#: Slack, in pixels, on the image rectangle and the fisheye circle: a direction computed to
#: lie exactly on the edge must not be lost to the last bit of rounding.
EDGE_TOLERANCE_PX = 1e-9


# --------------------------------------------------------------------- angles <-> directions
def direction_from_zenith_azimuth(zenith_rad, azimuth_rad) -> np.ndarray:
    """Unit ENU directions (..., 3) from zenith angles and compass azimuths (radians, broadcast).

    direction = (sin az sin zen, cos az sin zen, cos zen): azimuth 0 is north (+y), pi/2 east
    (+x), as a compass turns.
    """
    zenith, azimuth = np.broadcast_arrays(np.asarray(zenith_rad, dtype=np.float64), np.asarray(azimuth_rad, dtype=np.float64))
    sin_zenith = np.sin(zenith)
    return np.stack([np.sin(azimuth) * sin_zenith, np.cos(azimuth) * sin_zenith, np.cos(zenith)], axis=-1)


def zenith_azimuth_from_direction(directions) -> tuple[np.ndarray, np.ndarray]:
    """Zenith angle in [0, pi] and compass azimuth in [0, 2 pi) of directions (..., 3), any length.

    atan2 of (horizontal length, z) keeps full precision near the zenith, where arccos(z) does
    not; azimuth = atan2(east, north). The azimuth of a vertical direction is 0 by convention.
    """
    directions = np.asarray(directions, dtype=np.float64)
    east, north, up = directions[..., 0], directions[..., 1], directions[..., 2]
    zenith = np.arctan2(np.hypot(east, north), up)
    azimuth = np.mod(np.arctan2(east, north), 2.0 * np.pi)
    # mod can round a tiny negative angle up to exactly 2 pi, which is outside [0, 2 pi).
    azimuth = np.where(azimuth >= 2.0 * np.pi, 0.0, azimuth)
    return zenith, azimuth


def zenith_azimuth_deg_of_directions(directions) -> tuple[np.ndarray, np.ndarray]:
    """`zenith_azimuth_from_direction` in degrees: view zenith (0..180) and compass azimuth (0..360)."""
    zenith, azimuth = zenith_azimuth_from_direction(directions)
    return np.degrees(zenith), np.degrees(azimuth)


def direction_of_zenith_azimuth_deg(zenith_deg, azimuth_deg) -> np.ndarray:
    """`direction_from_zenith_azimuth` of angles in degrees: the ENU unit vector(s)."""
    return direction_from_zenith_azimuth(np.radians(zenith_deg), np.radians(azimuth_deg))


def _normalized(vectors: np.ndarray) -> np.ndarray:
    """Vectors divided by their length (zero vectors stay zero)."""
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=length > 0)


# --------------------------------------------------------------------- orientation
def _rotation_about_axis(axis: int, angle_rad: float) -> np.ndarray:
    """The right-handed rotation by `angle_rad` about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    cosine, sine = math.cos(angle_rad), math.sin(angle_rad)
    first, second = [(1, 2), (2, 0), (0, 1)][axis]  # the plane turned: x->y for z, y->z for x, z->x for y
    rotation = np.eye(3)
    rotation[first, first] = rotation[second, second] = cosine
    rotation[second, first] = sine
    rotation[first, second] = -sine
    return rotation


def camera_to_world_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """R_up(-yaw) @ R_right(pitch) @ R_forward(roll): columns = right, forward, up in ENU.

    In the camera frame right, forward, up are the axes x, y, z, so R_right is a rotation
    about x (positive pitch raises forward towards up), R_forward about y (positive roll moves
    up towards right: clockwise as the photographer sees it), and R_up about z, with -yaw
    because compass azimuths turn clockwise seen from above.
    """
    return (
        _rotation_about_axis(2, -math.radians(yaw_deg))
        @ _rotation_about_axis(0, math.radians(pitch_deg))
        @ _rotation_about_axis(1, math.radians(roll_deg))
    )


# --------------------------------------------------------------------- option checks
def _checked_side(name: str, value) -> int:
    """An image side as an int in MIN_IMAGE_SIDE..MAX_IMAGE_SIDE, or an OptionError naming it."""
    if isinstance(value, bool) or not isinstance(value, (Integral, Real)) or not float(value).is_integer():
        raise OptionError(f"camera {name} {value!r} is not a whole number of pixels: valid {MIN_IMAGE_SIDE}..{MAX_IMAGE_SIDE}")
    side = int(value)
    if not MIN_IMAGE_SIDE <= side <= MAX_IMAGE_SIDE:
        raise OptionError(f"camera {name} {side} is out of range: valid {MIN_IMAGE_SIDE}..{MAX_IMAGE_SIDE}")
    return side


def _checked_angle(name: str, value, low: float = -math.inf, high: float = math.inf) -> float:
    """A finite angle in degrees within [low, high], or an OptionError naming it."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        raise OptionError(f"camera {name} {value!r} is not a finite number of degrees")
    angle = float(value)
    if not low <= angle <= high:
        raise OptionError(f"camera {name} {angle!r} is out of range: valid {low:g}..{high:g}")
    return angle


@dataclass(frozen=True)
class Camera:
    """A camera model, its image size (pixels) and its orientation (degrees); see the module notes.

    `fov_deg` is required for `pinhole` (0 < fov < 180), defaults to 180 for a fisheye
    (0 < fov <= 360), and is ignored for `equirect`. `pitch_deg` must lie in -90..90.
    """

    model: str
    width: int
    height: int
    fov_deg: float | None = None
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0

    def __post_init__(self):
        if self.model not in CAMERA_MODELS:
            raise OptionError(f"camera model {self.model!r} is not known: valid models are {', '.join(CAMERA_MODELS)}")
        # The dataclass is frozen, so normalised values are stored with object.__setattr__.
        object.__setattr__(self, "width", _checked_side("width", self.width))
        object.__setattr__(self, "height", _checked_side("height", self.height))
        object.__setattr__(self, "yaw_deg", _checked_angle("yaw_deg", self.yaw_deg))
        object.__setattr__(self, "pitch_deg", _checked_angle("pitch_deg", self.pitch_deg, -90.0, 90.0))
        object.__setattr__(self, "roll_deg", _checked_angle("roll_deg", self.roll_deg))
        if self.model == "pinhole":
            if self.fov_deg is None:
                raise OptionError("camera fov_deg is required for the pinhole model: valid 0 < fov_deg < 180")
            fov = _checked_angle("fov_deg", self.fov_deg)
            if not 0.0 < fov < 180.0:
                raise OptionError(f"camera fov_deg {fov!r} is out of range for the pinhole model: valid 0 < fov_deg < 180")
            object.__setattr__(self, "fov_deg", fov)
        elif self.model in FISHEYE_MODELS:
            fov = DEFAULT_FISHEYE_FOV_DEG if self.fov_deg is None else _checked_angle("fov_deg", self.fov_deg)
            if not 0.0 < fov <= 360.0:
                raise OptionError(f"camera fov_deg {fov!r} is out of range for the {self.model} model: valid 0 < fov_deg <= 360")
            object.__setattr__(self, "fov_deg", fov)

    # ----------------------------------------------------------------- geometry of the image
    @property
    def is_fisheye(self) -> bool:
        return self.model in FISHEYE_MODELS

    @property
    def focal_length_px(self) -> float:
        """f in pixels for pinhole and fisheye models (see the module notes); NaN for equirect."""
        half_width, half_fov = self.width / 2.0, math.radians(self.fov_deg or 0.0) / 2.0
        if self.model == "pinhole":
            return half_width / math.tan(half_fov)
        if self.model == "fisheye-equidistant":
            return half_width / half_fov
        if self.model == "fisheye-equisolid":
            return half_width / (2.0 * math.sin(half_fov / 2.0))
        return math.nan

    def rotation(self) -> np.ndarray:
        """The (3, 3) camera-to-world matrix; columns = right, forward, up in ENU."""
        return camera_to_world_rotation(self.yaw_deg, self.pitch_deg, self.roll_deg)

    def _inside_rectangle(self, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        slack = EDGE_TOLERANCE_PX
        return (col >= -slack) & (col <= self.width + slack) & (row >= -slack) & (row <= self.height + slack)

    # ----------------------------------------------------------------- fisheye radial law
    def _angle_from_axis(self, rho: np.ndarray) -> np.ndarray:
        """theta(rho), the inverse of the radial law, clipped to [0, pi] beyond its domain."""
        f = self.focal_length_px
        if self.model == "fisheye-equidistant":
            return np.minimum(rho / f, np.pi)
        return 2.0 * np.arcsin(np.minimum(rho / (2.0 * f), 1.0))

    def _radius_from_angle(self, theta: np.ndarray) -> np.ndarray:
        """rho(theta) = f theta (equidistant) or 2 f sin(theta / 2) (equisolid)."""
        f = self.focal_length_px
        if self.model == "fisheye-equidistant":
            return f * theta
        return 2.0 * f * np.sin(theta / 2.0)

    # ----------------------------------------------------------------- pixels -> directions
    def _camera_direction_of_pixel(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit directions in the camera frame (right, forward, up) seen at pixels, and validity."""
        if self.model == "equirect":
            # In the camera frame "north" is forward and "east" is right, so the ENU formula
            # applies. Written in degrees, in the order of the conventions' formula, so that a
            # levelled panorama reproduces it to the last bit.
            azimuth = np.radians(col / self.width * 360.0)
            zenith = np.radians(row / self.height * 180.0)
            valid = (row >= -EDGE_TOLERANCE_PX) & (row <= self.height + EDGE_TOLERANCE_PX)
            return direction_from_zenith_azimuth(zenith, azimuth), valid
        x, y = col - self.width / 2.0, self.height / 2.0 - row
        inside = self._inside_rectangle(col, row)
        if self.model == "pinhole":
            f = np.full_like(x, self.focal_length_px)
            return _normalized(np.stack([x, f, y], axis=-1)), inside
        rho = np.hypot(x, y)
        theta = self._angle_from_axis(rho)
        # The unit vector towards the pixel in the image plane; at the centre any will do.
        toward_x = np.divide(x, rho, out=np.zeros_like(x), where=rho > 0)
        toward_y = np.divide(y, rho, out=np.zeros_like(y), where=rho > 0)
        sin_theta = np.sin(theta)
        directions = np.stack([sin_theta * toward_x, np.cos(theta), sin_theta * toward_y], axis=-1)
        inside_circle = rho <= self.width / 2.0 + EDGE_TOLERANCE_PX
        return directions, inside & inside_circle

    def pixel_to_direction(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        """World (ENU) unit directions (..., 3) seen at continuous pixel coordinates, and `valid` (...).

        `col` and `row` broadcast; pixel centres are at +0.5. `valid` is False off the image
        (outside the rectangle, or outside the fisheye circle); the direction returned there
        is still finite (the model's law continued, the angle from the axis clipped to pi).
        """
        col, row = np.broadcast_arrays(np.asarray(col, dtype=np.float64), np.asarray(row, dtype=np.float64))
        camera_directions, valid = self._camera_direction_of_pixel(col, row)
        return camera_directions @ self.rotation().T, valid

    def pixel_directions(self) -> tuple[np.ndarray, np.ndarray]:
        """World directions (H, W, 3) and validity (H, W) of every pixel centre."""
        col = np.arange(self.width, dtype=np.float64) + 0.5
        row = np.arange(self.height, dtype=np.float64) + 0.5
        return self.pixel_to_direction(col[None, :], row[:, None])

    # ----------------------------------------------------------------- directions -> pixels
    def direction_to_pixel(self, directions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous pixel coordinates (col, row) of world directions (..., 3), and `visible`.

        The directions need not be unit length. `visible` is False where the direction does
        not fall on the image: behind a pinhole (col, row are NaN there), outside the fisheye
        circle or the image rectangle (col, row are the model's law continued), or for a zero
        vector. Equirect columns lie in [0, W).
        """
        directions = np.asarray(directions, dtype=np.float64)
        if directions.shape[-1:] != (3,):
            raise ValueError(f"directions must have a last axis of 3, got shape {directions.shape}")
        # world -> camera is the transpose of camera -> world: d_camera = R^T d = d @ R.
        camera = _normalized(directions @ self.rotation())
        nonzero = np.any(camera != 0.0, axis=-1)
        right, forward, up = camera[..., 0], camera[..., 1], camera[..., 2]
        if self.model == "equirect":
            zenith, azimuth = zenith_azimuth_from_direction(camera)
            col = np.degrees(azimuth) / 360.0 * self.width
            row = np.degrees(zenith) / 180.0 * self.height
            col = np.where(col >= self.width, 0.0, col)  # an azimuth a hair below 2 pi can round up to W
            return col, row, nonzero
        if self.model == "pinhole":
            in_front = forward > 0.0
            f = self.focal_length_px
            safe_forward = np.where(in_front, forward, 1.0)
            with np.errstate(over="ignore"):  # grazing rays project to +-inf: off the image, not an error
                col = np.where(in_front, self.width / 2.0 + f * right / safe_forward, np.nan)
                row = np.where(in_front, self.height / 2.0 - f * up / safe_forward, np.nan)
            return col, row, in_front & self._inside_rectangle(col, row)
        sideways = np.hypot(right, up)
        theta = np.arctan2(sideways, forward)
        rho = self._radius_from_angle(theta)
        toward_right = np.divide(right, sideways, out=np.zeros_like(right), where=sideways > 0)
        toward_up = np.divide(up, sideways, out=np.zeros_like(up), where=sideways > 0)
        col = self.width / 2.0 + rho * toward_right
        row = self.height / 2.0 - rho * toward_up
        within_fov = rho <= self.width / 2.0 + EDGE_TOLERANCE_PX
        return col, row, nonzero & within_fov & self._inside_rectangle(col, row)

    # ----------------------------------------------------------------- solid angles
    def solid_angle_per_pixel(self) -> np.ndarray:
        """The solid angle (sr) that each pixel sees, (H, W), for weighting samples.

        Rotations do not change solid angles, so only the model matters:

        * equirect: exact, the band between zeniths z0 and z1 over 2 pi / W of azimuth:
          (cos z0 - cos z1) 2 pi / W. The image sums to 4 pi.
        * pinhole: exact, the solid angle of the pixel's rectangle on the plane at distance f,
          from the corner function F(x, y) = atan(x y / (f sqrt(x^2 + y^2 + f^2))):
          F(x1, y1) - F(x0, y1) - F(x1, y0) + F(x0, y0).
        * fisheye: the Jacobian at the pixel centre times the pixel's share of the circle.
          With dOmega = sin theta dtheta dphi and dA = rho drho dphi, dOmega/dA =
          sin theta / (rho drho/dtheta) = sin theta / (f^2 theta) for equidistant (1/f^2 at
          the centre) and 1/f^2 for equisolid (an equal-area projection). The share of a pixel
          that the circle's edge crosses is approximated as clip(0.5 + (W/2 - rho), 0, 1),
          so a pixel whose centre lies just outside the circle (valid False) can carry a
          small weight; the image sums to the field of view's solid angle to well under 1 %.
        """
        width, height = self.width, self.height
        if self.model == "equirect":
            zenith_edges = np.arange(height + 1, dtype=np.float64) / height * np.pi
            band = (np.cos(zenith_edges[:-1]) - np.cos(zenith_edges[1:])) * (2.0 * np.pi / width)
            return np.repeat(band[:, None], width, axis=1)
        if self.model == "pinhole":
            f = self.focal_length_px
            x_edges = np.arange(width + 1, dtype=np.float64) - width / 2.0
            y_edges = height / 2.0 - np.arange(height + 1, dtype=np.float64)
            corner = np.arctan(
                x_edges[None, :] * y_edges[:, None] / (f * np.sqrt(x_edges[None, :] ** 2 + y_edges[:, None] ** 2 + f**2))
            )
            # Rows run downwards (y decreasing), so the alternating sum comes out negative.
            return -(corner[1:, 1:] - corner[1:, :-1] - corner[:-1, 1:] + corner[:-1, :-1])
        f = self.focal_length_px
        col = np.arange(width, dtype=np.float64) + 0.5
        row = np.arange(height, dtype=np.float64) + 0.5
        rho = np.hypot(col[None, :] - width / 2.0, height / 2.0 - row[:, None])
        share_inside_circle = np.clip(0.5 + (width / 2.0 - rho), 0.0, 1.0)
        if self.model == "fisheye-equisolid":
            jacobian = np.full_like(rho, 1.0 / f**2)
        else:
            theta = np.minimum(rho, width / 2.0) / f  # the edge's Jacobian for pixels just outside
            jacobian = np.divide(np.sin(theta), f**2 * theta, out=np.full_like(theta, 1.0 / f**2), where=theta > 0)
        return jacobian * share_inside_circle


def fov_deg_of_focal_length(model: str, image_width: float, focal_length: float) -> float:
    """The field of view across the image width (degrees) of a lens of `focal_length` (same unit as the width).

    The inverse of `Camera.focal_length_px`: pinhole w/2 = f tan(fov/2), equidistant fisheye
    w/2 = f fov/2, equisolid fisheye w/2 = 2 f sin(fov/4). Works in millimetres on the sensor
    as well as in pixels. NaN for equirect (no lens).
    """
    half_width = float(image_width) / 2.0
    if model == "pinhole":
        return math.degrees(2.0 * math.atan(half_width / focal_length))
    if model == "fisheye-equidistant":
        return math.degrees(2.0 * half_width / focal_length)
    if model == "fisheye-equisolid":
        return math.degrees(4.0 * math.asin(min(1.0, half_width / (2.0 * focal_length))))
    return math.nan


# --------------------------------------------------------------------- panoramas for other programs
@dataclass(frozen=True)
class PanoramaFrame:
    """How a client program lays out a lat-long environment map, and the axes of its world.

    Every client maps a direction to the map the same way up to a turn about the vertical: the
    rows run from the zenith (top) to the nadir, and the column grows with the azimuth in one
    sense or the other. The clients below all turn it the compass's way (clockwise seen from
    above when their up axis points at the viewer's zenith), so one number places a map: the
    compass azimuth at the left edge of column 0, which is the yaw of our `equirect` camera
    (column c -> azimuth yaw + (c + 0.5)/W x 360 deg). `enu_to_client` takes an ENU vector to
    the client's world axes (for the sun's direction); `to_world` is the transform the client's
    scene must give the map ("" where none is needed). Each frame is checked against the
    client itself where it can run here (tests/test_clients.py: Mitsuba 3, Blender's bpy).
    """

    name: str
    client: str
    yaw_deg: float
    enu_to_client: tuple[tuple[float, float, float], ...]
    axes: str
    to_world: str = ""

    def client_direction(self, enu_direction) -> np.ndarray:
        """A direction (..., 3) of the ENU frame in the client's world axes."""
        return np.asarray(enu_direction, dtype=np.float64) @ np.asarray(self.enu_to_client, dtype=np.float64).T

    def camera(self, width: int, height: int) -> "Camera":
        """The levelled `equirect` camera that writes a map in this frame."""
        return Camera("equirect", width, height, yaw_deg=self.yaw_deg)


_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

#: The frames `atmos-warp render --frame` knows (docs/conventions.md, "Panoramas for other programs").
#: Derivations, u = (column + 0.5) / W, az the compass azimuth:
#: * compass: u = az / 360, north at the left edge, south in the middle (our equirect with yaw 0).
#: * blender: Cycles' equirectangular lookup, u = 0.5 - atan2(y, x) / 2 pi (x = east, y = north as
#:   Blender's Sky Texture), is u = 0.25 + az / 360, so yaw = -90.
#: * mitsuba-y-up: Mitsuba 3's envmap, u = atan2(x, -z) / 2 pi in its local frame with +y the pole;
#:   with x = east, y = up, z = south it is u = az / 360, yaw 0.
#: * mitsuba-z-up: the same map in a scene with z up, given the envmap to_world rotate(x, 90 deg),
#:   which takes the local (x, y, z) to (x, -z, y): x = east, y = north, z = up.
#: * unreal: Unreal's lat-long import (TextureCompressorModule, DirectionToLongLat) reads
#:   u = (1 + atan2(X, -Y) / pi) / 2 in its world (left-handed, Z up); with X = north, Y = east
#:   it is u = 0.75 + az / 360, yaw 90. Unreal does not run here: this one is not client-tested.
PANORAMA_FRAMES = {
    frame.name: frame
    for frame in (
        PanoramaFrame("compass", "any lat-long viewer", 0.0, _IDENTITY, "x east, y north, z up (ENU)"),
        PanoramaFrame("blender", "Blender (World > Environment Texture, no Mapping node)", 270.0, _IDENTITY, "x east, y north, z up"),
        PanoramaFrame(
            "mitsuba-y-up",
            "Mitsuba 3 (envmap, y up)",
            0.0,
            ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)),
            "x east, y up, z south",
        ),
        PanoramaFrame(
            "mitsuba-z-up",
            "Mitsuba 3 (envmap, z up)",
            0.0,
            _IDENTITY,
            "x east, y north, z up",
            to_world="envmap to_world = rotate(axis=[1, 0, 0], angle=90): matrix [[1, 0, 0], [0, 0, -1], [0, 1, 0]]",
        ),
        PanoramaFrame(
            "unreal",
            "Unreal Engine (HDRI Backdrop / Sky Light cubemap from a lat-long EXR)",
            90.0,
            ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
            "X north, Y east, Z up (Unreal's left-handed world)",
        ),
    )
}


def panorama_frame(name: str) -> PanoramaFrame:
    """The PanoramaFrame called `name`, or an OptionError listing the valid names."""
    try:
        return PANORAMA_FRAMES[name]
    except KeyError:
        raise OptionError(f"--frame {name!r} is not known: valid frames are {', '.join(PANORAMA_FRAMES)}") from None
