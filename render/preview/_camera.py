"""The preview's pinhole camera (look-at pose, field of view, pixel directions) and Sun direction."""

from __future__ import annotations

import math

import numpy as np

from atmos_warp.cameras import direction_from_zenith_azimuth
from atmos_warp.errors import OptionError

from ._tables import PreviewAtmosphere

#: The farthest camera, from the planet centre, in top-of-atmosphere radii (the viewer keeps its
#: camera within; float32 km positions and the planet's few pixels make farther views useless).
MAX_CAMERA_DISTANCE_IN_TOP_RADII = 50.0


def _unit_vector(name: str, value) -> np.ndarray:
    vector = np.asarray(value, dtype=np.float64).reshape(-1)
    if vector.size != 3 or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0.0:
        raise OptionError(f"{name} {value!r} must be a finite, non-zero 3-vector")
    return vector / np.linalg.norm(vector)


def look_at_pose(camera_position_m, look_at_m, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world 4x4 pose in pyrender's convention (the camera looks along its -z, y up)."""
    position = np.asarray(camera_position_m, dtype=np.float64).reshape(3)
    forward = _unit_vector("look_at_m - camera_position_m", np.asarray(look_at_m, dtype=np.float64) - position)
    up = _unit_vector("up", up)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise OptionError(f"up {tuple(up)} is parallel to the view direction {tuple(forward)}; choose another up")
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, -forward, position
    return pose


def vertical_fov_rad(fov_deg: float, width: int, height: int) -> float:
    """pyrender's yfov for a horizontal field of view `fov_deg` and square pixels."""
    if not 0.0 < float(fov_deg) < 180.0:
        raise OptionError(f"fov_deg {fov_deg!r} is out of range: valid 0 < fov_deg < 180 (horizontal)")
    return 2.0 * math.atan(math.tan(math.radians(fov_deg) / 2.0) * height / width)


def pinhole_view_directions(camera_position_m, look_at_m, up, fov_deg: float, width: int, height: int) -> np.ndarray:
    """Unit world directions (H, W, 3) of the pixel centres, row 0 at the top (conventions.md)."""
    pose = look_at_pose(camera_position_m, look_at_m, up)
    right, true_up, forward = pose[:3, 0], pose[:3, 1], -pose[:3, 2]
    focal = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    x = (np.arange(width) + 0.5 - width / 2.0) / focal
    y = (height / 2.0 - (np.arange(height) + 0.5)) / focal
    directions = forward + x[None, :, None] * right + y[:, None, None] * true_up
    return directions / np.linalg.norm(directions, axis=-1, keepdims=True)


def _checked_size(width, height) -> tuple[int, int]:
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or int(value) != value or not 1 <= int(value) <= 16384:
            raise OptionError(f"{name} {value!r} must be a whole number of pixels in 1..16384")
    return int(width), int(height)


def _check_camera_position(position_m, atmosphere: PreviewAtmosphere) -> None:
    """The camera must be above the ground and not too far away."""
    r = float(np.linalg.norm(np.asarray(position_m) - np.array([0.0, 0.0, -atmosphere.bottom_radius_m])))
    if r < atmosphere.bottom_radius_m:
        raise OptionError(f"camera_position_m {tuple(float(x) for x in position_m)} is "
                          f"{atmosphere.bottom_radius_m - r:.1f} m below the ground (the planet centre is at "
                          f"(0, 0, -{atmosphere.bottom_radius_m:g}) m); valid: altitude >= 0")
    limit = MAX_CAMERA_DISTANCE_IN_TOP_RADII * atmosphere.top_radius_m
    if r > limit:
        raise OptionError(f"camera_position_m is {r:.4g} m from the planet centre; valid: at most {limit:.4g} m")


def sun_direction_from_angles(zenith_deg: float, azimuth_deg: float) -> np.ndarray:
    """ENU unit vector towards the Sun: (sin az sin zen, cos az sin zen, cos zen), as every
    direction of the project (atmos_warp.cameras.direction_from_zenith_azimuth)."""
    return direction_from_zenith_azimuth(math.radians(zenith_deg), math.radians(azimuth_deg))

