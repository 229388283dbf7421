"""Camera models: round trips, the conventions of docs/conventions.md, and solid angles."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atmos_warp.errors import OptionError
from atmos_warp.cameras import (
    PANORAMA_FRAMES,
    CAMERA_MODELS,
    Camera,
    direction_from_zenith_azimuth,
    panorama_frame,
    zenith_azimuth_from_direction,
)

ORIENTATIONS = st.tuples(
    st.floats(-720.0, 720.0),  # yaw
    st.floats(-90.0, 90.0),  # pitch
    st.floats(-180.0, 180.0),  # roll
)


def fov_for(model: str, fraction: float) -> float | None:
    """A field of view inside the model's valid range, from a fraction in [0, 1]."""
    if model == "pinhole":
        return 1.0 + fraction * 177.0
    if model.startswith("fisheye"):
        return 1.0 + fraction * 359.0
    return None


@st.composite
def cameras(draw, models=CAMERA_MODELS):
    model = draw(st.sampled_from(models))
    width = draw(st.integers(2, 4096))
    height = draw(st.integers(2, 4096))
    yaw, pitch, roll = draw(ORIENTATIONS)
    return Camera(model, width, height, fov_for(model, draw(st.floats(0.0, 1.0))), yaw, pitch, roll)


@st.composite
def cameras_and_pixels(draw):
    """A camera and a continuous pixel position on its image, away from degenerate spots.

    Equirect: not at the poles, where the azimuth (and so the column) is undefined. Fisheye:
    inside the circle and away from the direction straight behind (theta = pi for fov 360),
    where the image-plane angle is undefined.
    """
    camera = draw(cameras())
    u, v = draw(st.floats(0.0, 1.0)), draw(st.floats(0.0, 1.0))
    if camera.model == "equirect":
        return camera, u * camera.width, 0.01 + v * (camera.height - 0.02)
    if camera.model == "pinhole":
        return camera, u * camera.width, v * camera.height
    # A fisheye: polar coordinates in the part of the circle that lies on the image.
    half_width = camera.width / 2.0
    max_theta = min(math.radians(camera.fov_deg) / 2.0, math.pi - 0.01)
    max_rho = float(camera._radius_from_angle(np.float64(max_theta)))
    rho = math.sqrt(u) * max_rho
    angle = v * 2.0 * math.pi
    col = half_width + rho * math.cos(angle)
    row = camera.height / 2.0 - rho * math.sin(angle)
    col, row = min(max(col, 0.0), camera.width), min(max(row, 0.0), camera.height)
    return camera, col, row


# --------------------------------------------------------------------- angles and directions
def test_direction_from_zenith_azimuth_follows_the_compass():
    north, east, up = direction_from_zenith_azimuth([math.pi / 2, math.pi / 2, 0.0], [0.0, math.pi / 2, 1.0])
    np.testing.assert_allclose(north, [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(east, [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-15)


@given(st.floats(1e-6, math.pi - 1e-6), st.floats(0.0, 2 * math.pi, exclude_max=True), st.floats(1e-3, 1e3))
def test_zenith_azimuth_round_trip(zenith, azimuth, length):
    back_zenith, back_azimuth = zenith_azimuth_from_direction(length * direction_from_zenith_azimuth(zenith, azimuth))
    assert back_zenith == pytest.approx(zenith, abs=1e-12)
    assert 0.0 <= back_azimuth < 2 * math.pi
    assert math.remainder(back_azimuth - azimuth, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_azimuth_is_never_two_pi():
    _, azimuth = zenith_azimuth_from_direction([-1e-300, 1.0, 0.0])
    assert 0.0 <= azimuth < 2 * math.pi


# --------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "arguments, words",
    [
        (("fisheye", 10, 10), "equirect, fisheye-equidistant"),
        (("equirect", 0, 10), "1..16384"),
        (("equirect", 10, 16385), "1..16384"),
        (("equirect", 10.5, 10), "whole number"),
        (("pinhole", 10, 10), "required"),
        (("pinhole", 10, 10, 180.0), "0 < fov_deg < 180"),
        (("fisheye-equisolid", 10, 10, 360.5), "0 < fov_deg <= 360"),
        (("fisheye-equidistant", 10, 10, 0.0), "0 < fov_deg <= 360"),
        (("equirect", 10, 10, None, 0.0, 91.0), "-90..90"),
        (("equirect", 10, 10, None, math.nan), "finite"),
    ],
)
def test_bad_camera_options_are_explained(arguments, words):
    with pytest.raises(OptionError, match=words.replace(".", r"\.")):
        Camera(*arguments)


def test_fisheye_field_of_view_defaults_to_a_hemisphere_and_equirect_ignores_it():
    assert Camera("fisheye-equidistant", 10, 10).fov_deg == 180.0
    assert Camera("equirect", 10, 5, fov_deg=-3.0).pixel_directions()[1].all()


def test_rotation_columns_are_right_forward_up():
    camera = Camera("pinhole", 10, 10, 60.0, yaw_deg=90.0)
    right, forward, up = camera.rotation().T
    np.testing.assert_allclose(forward, [1, 0, 0], atol=1e-15)  # looking east
    np.testing.assert_allclose(right, [0, -1, 0], atol=1e-15)  # south on the right
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(Camera("equirect", 2, 1).rotation(), np.eye(3))


def test_positive_roll_tilts_the_camera_up_towards_its_right():
    right, forward, up = Camera("pinhole", 10, 10, 60.0, roll_deg=10.0).rotation().T
    assert up[0] > 0 and right[2] < 0  # north-facing: up leans east, the right side goes down
    np.testing.assert_allclose(forward, [0, 1, 0], atol=1e-15)


# --------------------------------------------------------------------- round trips
@settings(max_examples=400, deadline=None)
@given(cameras_and_pixels())
def test_pixel_direction_pixel_round_trip(camera_and_pixel):
    camera, col, row = camera_and_pixel
    directions, valid = camera.pixel_to_direction(col, row)
    assert valid
    assert np.linalg.norm(directions) == pytest.approx(1.0, abs=1e-12)
    back_col, back_row, visible = camera.direction_to_pixel(directions)
    assert visible
    tolerance = 1e-7 * max(camera.width, camera.height)
    if camera.model == "equirect":  # columns are periodic
        assert math.remainder(float(back_col) - col, camera.width) == pytest.approx(0.0, abs=tolerance)
    else:
        assert float(back_col) == pytest.approx(col, abs=tolerance)
    assert float(back_row) == pytest.approx(row, abs=tolerance)


@settings(max_examples=200, deadline=None)
@given(cameras(), st.floats(0.0, math.pi), st.floats(0.0, 2 * math.pi))
def test_direction_pixel_direction_round_trip(camera, zenith, azimuth):
    direction = direction_from_zenith_azimuth(zenith, azimuth)
    col, row, visible = camera.direction_to_pixel(direction)
    if not visible:
        return
    back, valid = camera.pixel_to_direction(col, row)
    assert valid
    # Straight behind a 360 deg fisheye, theta = pi is one point for all image-plane angles,
    # so a ray there comes back only to about sqrt(rounding): the tolerance allows for it.
    np.testing.assert_allclose(back, direction, atol=1e-6)


def test_vectorised_shapes():
    camera = Camera("fisheye-equisolid", 64, 48, 200.0, 10.0, 20.0, 30.0)
    directions, valid = camera.pixel_directions()
    assert directions.shape == (48, 64, 3) and valid.shape == (48, 64)
    col, row, visible = camera.direction_to_pixel(directions)
    assert col.shape == row.shape == visible.shape == (48, 64)
    np.testing.assert_allclose(col[valid], (np.arange(64) + 0.5)[None, :].repeat(48, 0)[valid], atol=1e-9)
    np.testing.assert_allclose(row[valid], (np.arange(48) + 0.5)[:, None].repeat(64, 1)[valid], atol=1e-9)


# --------------------------------------------------------------------- the conventions
def test_equirect_matches_the_photo_readme_formula_exactly():
    # /work/shared/data/photos/README.md: row r covers zenith (r + 0.5)/512 x 180 degrees,
    # column c azimuth (c + 0.5)/1024 x 360 degrees.
    camera = Camera("equirect", 1024, 512)
    directions, valid = camera.pixel_directions()
    assert valid.all()
    rows, cols = np.meshgrid(np.arange(512), np.arange(1024), indexing="ij")
    expected = direction_from_zenith_azimuth(
        np.radians((rows + 0.5) / 512 * 180.0), np.radians((cols + 0.5) / 1024 * 360.0)
    )
    np.testing.assert_array_equal(directions, expected)
    zenith, azimuth = zenith_azimuth_from_direction(directions)
    np.testing.assert_allclose(np.degrees(zenith), (rows + 0.5) / 512 * 180.0, atol=1e-10)
    np.testing.assert_allclose(np.degrees(azimuth), (cols + 0.5) / 1024 * 360.0, atol=1e-10)
    col, row, visible = camera.direction_to_pixel(directions)
    assert visible.all()
    np.testing.assert_allclose(col, cols + 0.5, atol=1e-9)
    np.testing.assert_allclose(row, rows + 0.5, atol=1e-9)


def test_equirect_yaw_adds_to_the_azimuth():
    directions, _ = Camera("equirect", 360, 180, yaw_deg=30.0).pixel_directions()
    zenith, azimuth = zenith_azimuth_from_direction(directions)
    expected = np.mod((np.arange(360) + 0.5) + 30.0, 360.0)
    np.testing.assert_allclose(np.degrees(azimuth[45]), expected, atol=1e-9)
    np.testing.assert_allclose(np.degrees(zenith[:, 7]), np.arange(180) + 0.5, atol=1e-9)


def test_equirect_pitch_tilts_the_horizon_of_the_panorama():
    # Pitch 20: the panorama's forward (column 0 edge, azimuth 0) points 20 deg up.
    camera = Camera("equirect", 720, 360, pitch_deg=20.0)
    direction, _ = camera.pixel_to_direction(0.0, 180.0)
    zenith, azimuth = zenith_azimuth_from_direction(direction)
    assert math.degrees(float(zenith)) == pytest.approx(70.0) and float(azimuth) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("yaw, pitch, roll", [(0, 0, 0), (37.0, 12.0, 0.0), (200.0, -30.0, 45.0), (-90.0, 89.0, -170.0)])
def test_pinhole_centre_pixel_looks_along_yaw_and_pitch(yaw, pitch, roll):
    camera = Camera("pinhole", 641, 481, 70.0, yaw, pitch, roll)
    expected = direction_from_zenith_azimuth(math.radians(90.0 - pitch), math.radians(yaw))
    centre, valid = camera.pixel_to_direction(camera.width / 2, camera.height / 2)
    np.testing.assert_allclose(centre, expected, atol=1e-12)
    directions, _ = camera.pixel_directions()
    np.testing.assert_allclose(directions[240, 320], expected, atol=1e-12)


def test_pinhole_field_of_view_spans_the_width_and_behind_is_not_visible():
    camera = Camera("pinhole", 200, 100, 90.0)
    left_edge, _ = camera.pixel_to_direction(0.0, 50.0)
    zenith, azimuth = zenith_azimuth_from_direction(left_edge)
    assert math.degrees(float(azimuth)) == pytest.approx(315.0) and math.degrees(float(zenith)) == pytest.approx(90.0)
    col, row, visible = camera.direction_to_pixel([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.2, 0.0]])
    assert visible.tolist() == [False, True, False]  # behind; centre; in front but off the image
    assert np.isnan(col[0]) and col[1] == 100.0 and row[1] == 50.0


@pytest.mark.parametrize("model", ["fisheye-equidistant", "fisheye-equisolid"])
def test_fisheye_pointing_up_sees_the_zenith_at_the_centre_and_the_horizon_on_the_circle(model):
    camera = Camera(model, 512, 512, 180.0, yaw_deg=0.0, pitch_deg=90.0)
    centre, valid = camera.pixel_to_direction(256.0, 256.0)
    assert valid
    np.testing.assert_allclose(centre, [0, 0, 1], atol=1e-12)
    azimuths = np.linspace(0.0, 2 * np.pi, 73)
    col, row, visible = camera.direction_to_pixel(direction_from_zenith_azimuth(np.pi / 2, azimuths))
    assert visible.all()
    np.testing.assert_allclose(np.hypot(col - 256.0, row - 256.0), 256.0, atol=1e-9)  # diameter = width
    # Below the horizon is outside the circle.
    _, _, below = camera.direction_to_pixel(direction_from_zenith_azimuth(np.pi / 2 + 0.01, azimuths))
    assert not below.any()
    # Pixel centres outside the circle are not valid: the corners of a square image.
    _, valid = camera.pixel_directions()
    assert not valid[0, 0] and not valid[-1, -1] and valid[256, 256]


@pytest.mark.parametrize("model", ["fisheye-equidistant", "fisheye-equisolid"])
def test_fisheye_radial_laws(model):
    camera = Camera(model, 400, 300, 180.0)
    # 45 deg from the axis, towards the right of the image.
    direction = [math.sin(math.radians(45)), math.cos(math.radians(45)), 0.0]
    col, row, visible = camera.direction_to_pixel(direction)
    f = camera.focal_length_px
    expected_rho = f * math.pi / 4 if model == "fisheye-equidistant" else 2 * f * math.sin(math.pi / 8)
    assert visible and float(row) == pytest.approx(150.0) and float(col) == pytest.approx(200.0 + expected_rho)


# --------------------------------------------------------------------- solid angles
def test_equirect_solid_angles_sum_to_four_pi():
    for width, height in [(1024, 512), (37, 11)]:
        solid_angles = Camera("equirect", width, height, None, 12.0, 34.0, 56.0).solid_angle_per_pixel()
        assert solid_angles.shape == (height, width) and (solid_angles > 0).all()
        assert solid_angles.sum() == pytest.approx(4 * np.pi, rel=1e-12)


@pytest.mark.parametrize("model", ["fisheye-equidistant", "fisheye-equisolid"])
@pytest.mark.parametrize("size", [64, 511, 1024])
def test_fisheye_180_solid_angles_sum_to_two_pi(model, size):
    solid_angles = Camera(model, size, size, 180.0, pitch_deg=90.0).solid_angle_per_pixel()
    assert solid_angles.sum() == pytest.approx(2 * np.pi, rel=0.01)


def test_fisheye_solid_angle_follows_the_jacobian():
    # Equisolid is equal-area: every pixel well inside the circle has the same solid angle.
    solid_angles = Camera("fisheye-equisolid", 256, 256, 180.0).solid_angle_per_pixel()
    _, valid = Camera("fisheye-equisolid", 256, 256, 180.0).pixel_directions()
    interior = solid_angles[100:156, 100:156]
    np.testing.assert_allclose(interior, interior[0, 0], rtol=1e-12)
    assert (solid_angles[~valid] <= interior[0, 0]).all()
    # Equidistant: near the rim (theta = 90 deg) a pixel sees 2/pi of what it sees at the centre.
    equidistant = Camera("fisheye-equidistant", 1000, 1000, 180.0).solid_angle_per_pixel()
    assert equidistant[500, 998] / equidistant[500, 500] == pytest.approx(2 / np.pi, rel=1e-2)


def test_pinhole_solid_angles_sum_to_the_pyramid():
    camera = Camera("pinhole", 320, 200, 100.0, 10.0, 20.0, 30.0)
    half_horizontal = math.radians(50.0)
    half_vertical = math.atan(math.tan(half_horizontal) * 200 / 320)
    expected = 4 * math.asin(math.sin(half_horizontal) * math.sin(half_vertical))
    solid_angles = camera.solid_angle_per_pixel()
    assert (solid_angles > 0).all()
    assert solid_angles.sum() == pytest.approx(expected, rel=1e-12)
    # The centre pixel sees about 1/f^2 sr.
    assert solid_angles[100, 160] == pytest.approx(1 / camera.focal_length_px**2, rel=1e-4)


# --------------------------------------------------------------------- panoramas for other programs
def client_u(frame_name, d):
    """The horizontal texture coordinate each client reads for a direction of its world, from its source."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    if frame_name in ("compass",):
        return np.arctan2(x, y) / (2 * np.pi)  # compass azimuth / 360
    if frame_name == "blender":  # Cycles, direction_to_equirectangular
        return 0.5 - np.arctan2(y, x) / (2 * np.pi)
    if frame_name == "mitsuba-y-up":  # Mitsuba 3, envmap.cpp
        return np.arctan2(x, -z) / (2 * np.pi)
    if frame_name == "mitsuba-z-up":  # the same in the envmap's local frame: local = to_world^T world
        local = d @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
        return np.arctan2(local[..., 0], -local[..., 2]) / (2 * np.pi)
    if frame_name == "unreal":  # TextureCompressorModule, DirectionToLongLat
        return (1 + np.arctan2(x, -y) / np.pi) / 2
    raise AssertionError(frame_name)


def client_zenith(frame_name, d):
    up = {"mitsuba-y-up": 1}.get(frame_name, 2)
    return np.arccos(np.clip(d[..., up], -1, 1))


@pytest.mark.parametrize("name", list(PANORAMA_FRAMES))
def test_each_frame_puts_every_direction_where_its_client_reads_it(name):
    frame = PANORAMA_FRAMES[name]
    camera = frame.camera(72, 36)
    directions, _ = camera.pixel_directions()
    client = frame.client_direction(directions)
    col = np.arange(72) + 0.5
    u = np.mod(client_u(name, client), 1.0)
    np.testing.assert_allclose(np.mod(u - col[None, :] / 72 + 0.5, 1.0) - 0.5, 0.0, atol=1e-12)
    row = np.arange(36) + 0.5
    np.testing.assert_allclose(client_zenith(name, client), np.broadcast_to((row / 36 * np.pi)[:, None], (36, 72)), atol=1e-9)


@pytest.mark.parametrize("name", list(PANORAMA_FRAMES))
def test_the_sun_lands_at_the_column_of_its_azimuth_in_every_frame(name):
    frame = PANORAMA_FRAMES[name]
    camera = frame.camera(360, 180)
    for azimuth_deg in (0.0, 90.0, 180.0, 250.0):
        col, row, _ = camera.direction_to_pixel(direction_from_zenith_azimuth(math.radians(30.0), math.radians(azimuth_deg)))
        assert col == pytest.approx((azimuth_deg - frame.yaw_deg) % 360.0, abs=1e-9)
        assert row == pytest.approx(30.0)
    # the axes are right-handed except Unreal's, which is left-handed
    assert np.linalg.det(frame.enu_to_client) == (-1.0 if name == "unreal" else 1.0)


def test_an_unknown_frame_is_refused_naming_the_valid_ones():
    with pytest.raises(OptionError, match="valid frames are compass, blender"):
        panorama_frame("maya")
