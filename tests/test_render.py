"""The image renderer (render/image.py) against the table lookups it is built from, and its physics.

The renderer must add no error of its own: a sky pixel is exactly TableLookup.sky_radiance for
its direction, and a ground pixel the textbook sum albedo / pi (E_sun + E_sky) T + S(x -> p)
assembled from TableLookup's own lookups. Then sanity checks that a real sky must pass (blue
noon zenith, red sunset horizon, the bright aureole around the sun, a glowing limb and a dark
night side seen from space, a sea that mirrors the sky and the sun) and the EXR/PNG output.
"""

import json
import math

import numpy as np
import pytest

from atmos_warp.errors import OptionError
from atmos_warp.lookups import TableLookup
from atmos_warp.parameters import earth
from atmos_warp.precompute import precompute_tables
from atmos_warp.spectrum import LINEAR_SRGB_LUMINANCE_WEIGHTS
from atmos_warp.cameras import Camera, direction_from_zenith_azimuth, zenith_azimuth_from_direction
from render.image import render_image, render_single_vs_multiple, sun_weight_per_pixel, write_render
from atmos_warp.image_io import metadata_from_header
from atmos_warp.image_reading import read_image

R = 6_360_000.0


@pytest.fixture(scope="module")
def tables():
    return precompute_tables(earth(), "small", 4)


@pytest.fixture(scope="module")
def lookup(tables):
    return TableLookup(tables)


def luminance(rgb):
    return np.asarray(rgb, dtype=np.float64) @ LINEAR_SRGB_LUMINANCE_WEIGHTS


# ----------------------------------------------------------------------------- (1) the sky adds no error
@pytest.mark.parametrize("altitude_m", [0.0, 2000.0])
def test_sky_pixels_equal_the_table_lookup_for_their_directions(tables, lookup, altitude_m):
    camera = Camera("fisheye-equisolid", 96, 96, 180.0, yaw_deg=30.0, pitch_deg=90.0)
    sun_zenith, sun_azimuth = math.radians(55.0), math.radians(130.0)
    result = render_image(
        tables, camera, camera_altitude_m=altitude_m, sun_zenith_rad=sun_zenith, sun_azimuth_rad=sun_azimuth, include_sun_disc=False
    )
    directions, valid = camera.pixel_directions()
    zenith, azimuth = zenith_azimuth_from_direction(directions)
    sky = valid & (zenith < math.radians(89.0))
    assert sky.sum() > 5000
    expected, _ = lookup.sky_radiance(altitude_m, zenith[sky], sun_zenith, azimuth[sky] - sun_azimuth)
    relative = np.abs(result.radiance[sky] - expected) / np.abs(expected)
    assert relative.max() < 1e-5
    assert result.radiance.shape == (96, 96, 3) and result.radiance.dtype == np.float32
    assert np.all(result.radiance[~valid] == 0.0)


def test_more_wavelengths_than_three_render_in_groups_with_the_padding_dropped():
    # 4 wavelengths: two groups of three, the second padded with copies of its last wavelength.
    tables = precompute_tables(earth((440.0, 500.0, 550.0, 680.0)), "tiny", 2)
    camera = Camera("fisheye-equidistant", 24, 24, 170.0, pitch_deg=90.0)
    sun_zenith, sun_azimuth = math.radians(40.0), math.radians(10.0)
    result = render_image(tables, camera, sun_zenith_rad=sun_zenith, sun_azimuth_rad=sun_azimuth, include_sun_disc=False)
    assert result.radiance.shape == (24, 24, 4) and result.rgb.shape == (24, 24, 3)
    directions, valid = camera.pixel_directions()
    zenith, azimuth = zenith_azimuth_from_direction(directions)
    expected, _ = TableLookup(tables).sky_radiance(0.0, zenith[valid], sun_zenith, azimuth[valid] - sun_azimuth)
    np.testing.assert_allclose(result.radiance[valid], expected, rtol=1e-5)


def test_rgb_is_the_spectral_radiance_through_the_srgb_matrix(tables):
    from atmos_warp.spectrum import spectral_radiance_to_linear_srgb_matrix

    result = render_image(tables, Camera("equirect", 32, 16), sun_zenith_rad=0.7, sun_azimuth_rad=0.0)
    matrix = spectral_radiance_to_linear_srgb_matrix(tables.parameters.wavelengths_nm)
    np.testing.assert_allclose(result.rgb, result.radiance.astype(np.float64) @ matrix.T, rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- (2) the ground
def ground_irradiance(lookup, sun_zenith_at_ground):
    sun, sky = lookup.sun_and_sky_irradiance(0.0, sun_zenith_at_ground)
    return sun + sky


def test_ground_one_metre_below_the_camera_is_albedo_over_pi_times_sun_and_sky(tables, lookup):
    camera = Camera("pinhole", 9, 9, 20.0, pitch_deg=-90.0)
    sun_zenith = math.radians(40.0)
    result = render_image(tables, camera, camera_altitude_m=1.0, sun_zenith_rad=sun_zenith, sun_azimuth_rad=1.0)
    albedo = np.asarray(tables.parameters.ground_albedo)
    expected = albedo / math.pi * ground_irradiance(lookup, sun_zenith)[0]
    # 1 m of air has a transmittance of 1 - 3e-5, but the tables' aerial perspective S(x) at 1 m
    # is not ~0: the r axis is interpolated between its texels at 0 and 1.2 km (small tables;
    # 100 m at Bruneton's size) and brings in 3 % of the light scattered over a 1.2 km path,
    # 0.5 % of the ground's light (0.1 % at Bruneton's size). That is the table, not the
    # renderer: what is left once the lookup's own S(x) is taken off is the ground term.
    in_scattered, _ = lookup.sky_radiance(1.0, math.pi, sun_zenith, 0.0)
    assert np.all(in_scattered[0] < 0.01 * expected)
    np.testing.assert_allclose(result.radiance[4, 4] - in_scattered[0], expected, rtol=1e-3)
    np.testing.assert_allclose(result.radiance.reshape(-1, 3) - in_scattered[0], np.broadcast_to(expected, (81, 3)), rtol=1e-3)


def test_ground_from_one_kilometre_is_the_ground_light_through_the_path_plus_aerial_perspective(tables, lookup):
    camera = Camera("pinhole", 24, 24, 60.0, yaw_deg=10.0, pitch_deg=-60.0)
    altitude, sun_zenith, sun_azimuth = 1000.0, math.radians(35.0), math.radians(200.0)
    result = render_image(tables, camera, camera_altitude_m=altitude, sun_zenith_rad=sun_zenith, sun_azimuth_rad=sun_azimuth)
    directions, _ = camera.pixel_directions()
    v = directions.reshape(-1, 3)
    # The ground point of each pixel, in float64, from the planet centre.
    x = np.array([0.0, 0.0, R + altitude])
    r_mu = v @ x
    d = -r_mu - np.sqrt(r_mu**2 - (R + altitude - R) * (R + altitude + R))
    p = x + d[:, None] * v
    r_p = np.linalg.norm(p, axis=1)
    s = np.array([math.sin(sun_azimuth) * math.sin(sun_zenith), math.cos(sun_azimuth) * math.sin(sun_zenith), math.cos(sun_zenith)])
    sun_zenith_at_p = np.arccos(np.clip(p @ s / r_p, -1, 1))
    mu = v[:, 2]
    mu_p = np.einsum("ij,ij->i", p, v) / r_p
    # T(x, p) along the opposite ray, which reaches the top: T(p, -v) / T(x, -v).
    path = lookup.transmittance(r_p, -mu_p) / lookup.transmittance(np.full_like(mu, R + altitude), -mu)
    ground = np.asarray(tables.parameters.ground_albedo) / math.pi * ground_irradiance(lookup, sun_zenith_at_p)
    # S(p) of a ray from the ground into the ground is a zero-length path: S(x -> p) = S(x).
    zenith, azimuth = zenith_azimuth_from_direction(v)
    in_scattered, _ = lookup.sky_radiance(altitude, zenith, sun_zenith, azimuth - sun_azimuth)
    expected = ground * path + in_scattered
    relative = np.abs(result.radiance.reshape(-1, 3) - expected) / expected
    assert relative.max() < 1e-4
    # The aerial perspective matters at 1 km: a test that ignored it would fail.
    assert np.max(in_scattered / expected) > 0.05


# ----------------------------------------------------------------------------- (3) physics sanity
def panorama(tables, sun_zenith_deg, **options):
    """A 1-degree equirect panorama with the sun at azimuth 180.5 deg (column 180 exactly)."""
    camera = Camera("equirect", 360, 180)
    result = render_image(
        tables, camera, sun_zenith_rad=math.radians(sun_zenith_deg), sun_azimuth_rad=math.radians(180.5), include_sun_disc=False, **options
    )
    return result.rgb  # row k: zenith k + 0.5 deg; column c: azimuth c + 0.5 deg


def test_noon_zenith_is_blue(tables):
    rgb = panorama(tables, 20.0)
    red, green, blue = rgb[0].mean(axis=0)
    assert blue > green > red > 0


def test_sunset_horizon_towards_the_sun_is_redder_than_the_zenith(tables):
    rgb = panorama(tables, 88.0)
    horizon = rgb[89, 180]  # zenith 89.5 deg, the sun's azimuth
    zenith = rgb[0].mean(axis=0)
    assert horizon[0] / horizon[2] > 1.5 * (zenith[0] / zenith[2])
    assert horizon[0] > horizon[2]  # orange, not just less blue


def sky_luminance(tables, sun_zenith_deg, sun_azimuth_deg, view_zenith_deg, view_azimuth_deg):
    """The luminance seen in one direction: a 1-pixel pinhole camera, whose pixel centre is its axis."""
    camera = Camera("pinhole", 1, 1, 1.0, yaw_deg=view_azimuth_deg, pitch_deg=90.0 - view_zenith_deg)
    result = render_image(
        tables, camera, sun_zenith_rad=math.radians(sun_zenith_deg), sun_azimuth_rad=math.radians(sun_azimuth_deg), include_sun_disc=False
    )
    return float(luminance(result.rgb[0, 0]))


@pytest.mark.parametrize("sun_elevation_deg", [5.0, 10.0, 20.0])
def test_sky_twenty_degrees_from_the_sun_outshines_the_sky_twenty_degrees_up_opposite_it(tables, sun_elevation_deg):
    # The near point is on the sun's almucantar (cos 20 = sin^2 e + cos^2 e cos(dazimuth)), so
    # the comparison with the opposite point at 20 deg elevation is of the phase functions
    # (the aureole), not of the path length through the air.
    e = math.radians(sun_elevation_deg)
    azimuth_offset = math.degrees(math.acos((math.cos(math.radians(20.0)) - math.sin(e) ** 2) / math.cos(e) ** 2))
    sun_zenith = 90.0 - sun_elevation_deg
    near_sun = sky_luminance(tables, sun_zenith, 0.0, sun_zenith, azimuth_offset)
    opposite = sky_luminance(tables, sun_zenith, 0.0, 70.0, 180.0)
    assert near_sun > 1.2 * opposite


def space_view(tables, size=256):
    """From 20,000 km above the terminator, looking at the planet centre; the sun in the east."""
    camera = Camera("pinhole", size, size, 45.0, pitch_deg=-90.0)
    position = (0.0, 0.0, 20_000e3 - R)
    sun_zenith, sun_azimuth = math.radians(90.0), math.radians(90.0)
    result = render_image(tables, camera, camera_position_m=position, sun_zenith_rad=sun_zenith, sun_azimuth_rad=sun_azimuth)
    directions, _ = camera.pixel_directions()
    x = np.array([0.0, 0.0, 20_000e3])
    closest_approach = np.sqrt(np.maximum(x @ x - (directions @ x) ** 2, 0.0))
    return result, directions, closest_approach


def test_from_space_the_limb_glows_and_the_night_side_is_dark(tables):
    result, directions, closest = space_view(tables)
    y = luminance(result.rgb)
    east = directions[..., 0]  # image right = east = towards the sun
    limb = (closest > R + 2e3) & (closest < R + 25e3) & (east > 0.05)
    assert limb.sum() >= 10
    assert np.all(y[limb] > 0.0)
    empty_space = closest > 6_500e3
    assert np.all(y[empty_space] == 0.0)
    ground = closest < R - 50e3
    # Where the ground is: the sun direction is east, so a point's mu_s is its x / R.
    x = np.array([0.0, 0.0, 20_000e3])
    r_mu = directions @ x
    d = -r_mu - np.sqrt(np.maximum(r_mu**2 - (x @ x - R * R), 0.0))
    points_east = (x[None, None, :] + d[..., None] * directions)[..., 0] / R
    day = ground & (points_east > 0.3)
    night = ground & (points_east < -0.3)
    assert day.sum() > 1000 and night.sum() > 1000
    assert y[night].mean() < 1e-3 * y[day].mean()
    # The day side of the limb glows blue.
    glow = result.rgb[limb].mean(axis=0)
    assert glow[2] > glow[0]


def test_a_sea_mirrors_the_zenith_sky_with_the_fresnel_reflectance_at_normal_incidence(tables, lookup):
    camera = Camera("pinhole", 5, 5, 2.0, pitch_deg=-90.0)
    sun_zenith = math.radians(60.0)
    result = render_image(tables, camera, camera_altitude_m=1.0, sun_zenith_rad=sun_zenith, sun_azimuth_rad=0.0, ground="water")
    zenith_sky, _ = lookup.sky_radiance(0.0, 0.0, sun_zenith, 0.0)
    f0 = ((1.33 - 1.0) / (1.33 + 1.0)) ** 2
    # Less the tables' aerial perspective at 1 m (see the ground test above); the sun's glint
    # is exp(-tan^2(30 deg) / 0.1^2) ~ 1e-15 of the sun's light there.
    in_scattered, _ = lookup.sky_radiance(1.0, math.pi, sun_zenith, 0.0)
    np.testing.assert_allclose(result.radiance[2, 2] - in_scattered[0], f0 * zenith_sky[0], rtol=2e-3)


def test_the_sun_glint_peaks_at_the_sun_s_mirror_image_and_leans_towards_the_horizon(tables):
    camera = Camera("pinhole", 81, 81, 40.0, yaw_deg=90.0, pitch_deg=-30.0)
    # The sun in the east at 30 deg elevation: its mirror image is 30 deg below the horizon, east,
    # at the centre pixel (40, 40); the horizon is above the image.
    peaks = {}
    for roughness in (0.02, 0.1):
        result = render_image(
            tables,
            camera,
            camera_altitude_m=20.0,
            sun_zenith_rad=math.radians(60.0),
            sun_azimuth_rad=math.radians(90.0),
            ground="water",
            water_roughness=roughness,
        )
        y = luminance(result.rgb)
        peaks[roughness] = np.unravel_index(np.argmax(y), y.shape)
        assert y.max() > 20 * np.median(y)  # the glint far outshines the rest of the sea
    # A nearly flat sea: the glint is the sun's mirror image.
    assert abs(peaks[0.02][0] - 40) <= 1 and peaks[0.02][1] == 40
    # A rougher one: Cox and Munk's glitter, L ~ F D / (4 cos theta_view), has its peak between
    # the mirror point and the horizon, in the sun's vertical.
    assert peaks[0.1][0] < peaks[0.02][0] and peaks[0.1][1] == 40


def test_the_sun_disc_is_drawn_once_and_carries_the_sun_s_irradiance(tables, lookup):
    camera = Camera("pinhole", 101, 101, 10.0, yaw_deg=180.0, pitch_deg=45.0)
    sun_zenith = math.radians(45.0)
    with_sun = render_image(tables, camera, sun_zenith_rad=sun_zenith, sun_azimuth_rad=math.pi)
    without = render_image(tables, camera, sun_zenith_rad=sun_zenith, sun_azimuth_rad=math.pi, include_sun_disc=False)
    disc = (with_sun.radiance - without.radiance)[..., 1]
    assert disc[50, 50] > 0 and disc[0, 0] == 0.0
    # Integrated over the pixels' solid angles, the disc gives E_sun T(view) (within the
    # pixelation of a disc 10 pixels across).
    flux = np.sum(disc * camera.solid_angle_per_pixel())
    _, view_transmittance = lookup.sky_radiance(0.0, sun_zenith, sun_zenith, 0.0)
    expected = tables.parameters.solar_irradiance_w_m2_nm[1] * view_transmittance[0, 1]
    assert flux == pytest.approx(expected, rel=1e-5)


def physical_sun_irradiance(tables, lookup, sun_zenith_rad):
    """E_sun T(ground -> sun) per wavelength, from the transmittance table (independent of the renderer)."""
    r = np.array([tables.parameters.bottom_radius_m])
    transmittance = lookup.transmittance(r, np.array([math.cos(sun_zenith_rad)]))[0]
    return np.asarray(tables.parameters.solar_irradiance_w_m2_nm) * transmittance


@pytest.mark.parametrize("size", [(64, 32), (256, 128), (1024, 512)])
def test_the_sun_s_share_of_the_pixels_adds_up_to_the_whole_sun_at_any_sub_pixel_position(size):
    # 50 random sun positions inside pixels of three map sizes, from a sun 8x smaller than a
    # pixel (64 wide) to one 1.5 pixels across (1024 wide), and a sun 3x larger than ours.
    rng = np.random.default_rng(11)
    width, height = size
    camera = Camera("equirect", width, height, yaw_deg=37.0)
    solid_angles = camera.solid_angle_per_pixel().ravel()
    directions = camera.pixel_directions()[0].reshape(-1, 3)
    for alpha, positions in ((0.004675, 50), (0.014, 10)):
        for _ in range(positions):
            zenith = rng.uniform(0.2, 2.9)
            azimuth = rng.uniform(0.0, 2.0 * math.pi)
            weights = sun_weight_per_pixel(camera, direction_from_zenith_azimuth(zenith, azimuth), alpha)
            assert np.sum(weights * solid_angles) == pytest.approx(1.0, abs=1e-9)
            # the disc lies where the sun is: its weighted centre within a pixel of the sun
            centre = (weights * solid_angles) @ directions
            sun = direction_from_zenith_azimuth(zenith, azimuth)
            assert math.degrees(math.acos(min(1.0, centre @ sun / np.linalg.norm(centre)))) < 360.0 / width


@pytest.mark.parametrize("size", [(64, 32), (256, 128), (512, 256)])
def test_the_map_s_sun_irradiance_is_the_physical_one_within_1_percent(tables, lookup, size):
    rng = np.random.default_rng(size[0])
    width, height = size
    camera = Camera("equirect", width, height)
    solid_angles = camera.solid_angle_per_pixel()
    for _ in range(4):
        # the sun's centre at a random place inside a random pixel between 20 and 80 deg zenith
        column, row = rng.integers(0, width), rng.integers(int(height * 20 / 180), int(height * 80 / 180))
        azimuth = (column + rng.random()) / width * 2.0 * math.pi
        zenith = (row + rng.random()) / height * math.pi
        with_sun = render_image(tables, camera, sun_zenith_rad=zenith, sun_azimuth_rad=azimuth)
        without = render_image(tables, camera, sun_zenith_rad=zenith, sun_azimuth_rad=azimuth, include_sun_disc=False)
        in_the_map = np.einsum("hwc,hw->c", (with_sun.radiance - without.radiance).astype(np.float64), solid_angles)
        expected = physical_sun_irradiance(tables, lookup, zenith)
        np.testing.assert_allclose(in_the_map, expected, rtol=0.01)
        np.testing.assert_allclose(with_sun.sun.spectral_irradiance_w_m2_nm, expected, rtol=1e-5)


def test_the_planet_hides_the_part_of_the_disc_below_the_horizon():
    camera = Camera("equirect", 256, 128)
    on_the_ground = np.array([0.0, 0.0, R])
    # the sun's centre on the horizon: half of the disc is below it
    weights = sun_weight_per_pixel(camera, (0.0, 1.0, 0.0), 0.004675, True, on_the_ground, R)
    assert np.sum(weights * camera.solid_angle_per_pixel().ravel()) == pytest.approx(0.5, abs=1e-3)


def test_separate_sun_leaves_the_disc_out_and_describes_it_for_a_directional_light(tables, lookup, tmp_path):
    from atmos_warp.cameras import PANORAMA_FRAMES
    from atmos_warp.spectrum import MAX_LUMINOUS_EFFICACY_LM_W
    from render.image import sun_light_path

    zenith, azimuth = math.radians(50.0), math.radians(120.0)
    frame = PANORAMA_FRAMES["mitsuba-y-up"]
    result = render_image(tables, frame.camera(64, 32), sun_zenith_rad=zenith, sun_azimuth_rad=azimuth, include_sun_disc=False)
    write_render(tmp_path / "sky.exr", result, frame=frame, sun_light=True)
    described = json.loads(sun_light_path(tmp_path / "sky.exr").read_text())
    header = metadata_from_header(read_image(tmp_path / "sky.exr").header)
    assert json.loads(header["sun_light_json"]) == described
    expected = physical_sun_irradiance(tables, lookup, zenith)
    np.testing.assert_allclose(described["spectral_irradiance_w_m2_nm"], expected, rtol=1e-5)
    assert described["illuminance_lux"] == pytest.approx(MAX_LUMINOUS_EFFICACY_LM_W * described["irradiance_w_m2"])
    assert described["irradiance_w_m2"] == pytest.approx(luminance(described["irradiance_linear_srgb_w_m2"]))
    # Mitsuba's y-up axes: x east, y up, z south; the light travels away from the sun
    east, north, up = direction_from_zenith_azimuth(zenith, azimuth)
    np.testing.assert_allclose(described["direction_to_sun"], [east, up, -north], atol=1e-12)
    np.testing.assert_allclose(described["mitsuba_directional"]["direction"], [-east, -up, north], atol=1e-12)
    assert described["angular_radius_rad"] == tables.parameters.sun_angular_radius_rad
    assert float(header["sun_irradiance_w_m2"]) == pytest.approx(described["irradiance_w_m2"])


def test_single_vs_multiple_shares_one_scale_and_multiple_scattering_adds_light(tables):
    single_tables = precompute_tables(earth(), "small", 1)
    camera = Camera("equirect", 64, 32)
    comparison = render_single_vs_multiple(
        single_tables, tables, camera, sun_zenith_rad=math.radians(70.0), sun_azimuth_rad=0.0, include_sun_disc=False
    )
    assert comparison.side_by_side.rgb.shape == (32, 128, 3)
    np.testing.assert_array_equal(comparison.side_by_side.rgb[:, :64], comparison.single.rgb)
    y_single, y_multiple = luminance(comparison.single.rgb), luminance(comparison.multiple.rgb)
    assert np.all(y_multiple >= y_single * (1 - 1e-4))
    # The ground, lit by the sky only through multiple scattering, gains the most.
    ground_rows = slice(20, 32)
    assert y_multiple[ground_rows].mean() > 1.1 * y_single[ground_rows].mean()
    with pytest.raises(OptionError):
        render_single_vs_multiple(tables, tables, camera, sun_zenith_rad=0.5, sun_azimuth_rad=0.0)


def test_bad_options_are_refused(tables):
    camera = Camera("equirect", 8, 4)
    with pytest.raises(OptionError):
        render_image(tables, camera, sun_zenith_rad=0.5, sun_azimuth_rad=0.0, ground="lava")
    with pytest.raises(OptionError):
        render_image(tables, camera, sun_zenith_rad=0.5, sun_azimuth_rad=0.0, camera_position_m=(0.0, 0.0, -1000.0))
    with pytest.raises(OptionError):
        render_image(tables, camera, sun_zenith_rad=float("nan"), sun_azimuth_rad=0.0)


# ----------------------------------------------------------------------------- (4) files
def test_the_exr_and_png_are_written_and_the_exr_reads_back_equal(tables, tmp_path):
    camera = Camera("fisheye-equidistant", 48, 48, 180.0, pitch_deg=90.0)
    result = render_image(tables, camera, sun_zenith_rad=math.radians(60.0), sun_azimuth_rad=0.3)
    png, exposure = write_render(tmp_path / "sky.exr", result)
    assert png == tmp_path / "sky.png" and png.exists() and (tmp_path / "sky.exr").exists()
    assert exposure > 0
    loaded = read_image(tmp_path / "sky.exr")
    np.testing.assert_array_equal(loaded.rgb, result.rgb)
    metadata = metadata_from_header(loaded.header)
    assert json.loads(metadata["parameters_json"]) == tables.parameters.to_dict()
    assert json.loads(metadata["camera_json"])["model"] == "fisheye-equidistant"
    assert float(metadata["preview_exposure"]) == exposure
    assert read_image(png).rgb.shape == (48, 48, 3)


def read_exr_header_and_pixels(path):
    import OpenEXR

    exr = OpenEXR.File(str(path), separate_channels=True)
    return exr.header(), {name: channel.pixels for name, channel in exr.channels().items()}


@pytest.mark.parametrize("pixel_type,sun", [("half", True), ("half", False), ("float", True)])
def test_half_floats_hold_no_infinity_and_the_header_carries_the_standard_attributes(tables, tmp_path, pixel_type, sun):
    import OpenEXR

    from atmos_warp.image_io import HALF_MAX

    result = render_image(tables, Camera("equirect", 128, 64), sun_zenith_rad=0.6, sun_azimuth_rad=2.0, include_sun_disc=sun)
    assert (result.rgb.max() > HALF_MAX) == sun  # the disc is brighter than half floats go
    write_render(tmp_path / "map.exr", result, pixel_type=pixel_type)
    header, channels = read_exr_header_and_pixels(tmp_path / "map.exr")
    for values in channels.values():
        assert values.dtype == (np.float16 if pixel_type == "half" else np.float32)
        assert np.all(np.isfinite(values))
    ours = {key[len("atmos_warp_"):]: value for key, value in header.items() if key.startswith("atmos_warp_")}
    if pixel_type == "half":
        assert float(ours["half_float_clamp"]) == HALF_MAX
        assert (int(ours["half_float_clamped_pixels"]) > 0) == sun
        assert np.max(channels["R"]) <= HALF_MAX
    np.testing.assert_allclose(header["chromaticities"], (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290), atol=1e-7)
    # RGB (1, 1, 1) has Y = 1 W m^-2 sr^-1 (XYZ without the 683 lm/W), i.e. 683 cd m^-2
    assert header["whiteLuminance"] == pytest.approx(683.0, rel=1e-4)
    assert header["envmap"] == OpenEXR.ENVMAP_LATLONG


def test_only_panoramas_are_tagged_as_latlong_envmaps(tables, tmp_path):
    result = render_image(tables, Camera("pinhole", 16, 8, 60.0), sun_zenith_rad=0.6, sun_azimuth_rad=2.0)
    write_render(tmp_path / "view.exr", result)
    header, _ = read_exr_header_and_pixels(tmp_path / "view.exr")
    assert "envmap" not in header and "chromaticities" in header


# ----------------------------------------------------------------------------- (5) the command line
def test_render_command_writes_a_panorama_in_a_client_frame_with_the_sun_where_its_azimuth_says(tmp_path, capsys):
    from app.cli import main

    from atmos_warp.cameras import PANORAMA_FRAMES

    common = ["render", "--view", "panorama", "--table-size", "tiny", "--size", "72x36", "--sun-zenith", "47", "--sun-azimuth", "103"]
    assert main(common + ["--frame", "blender", "-o", str(tmp_path / "disc.exr")]) == 0
    image = read_image(tmp_path / "disc.exr")
    row, column = np.unravel_index(np.argmax(luminance(image.rgb)), image.rgb.shape[:2])
    # Blender's frame: column 0 starts at azimuth 270, so azimuth 103 is (103 - 270) mod 360 = 193 deg in
    assert (row, column) == (int(47 / 180 * 36), int((103.0 - PANORAMA_FRAMES["blender"].yaw_deg) % 360 / 360 * 72)) == (9, 38)
    assert metadata_from_header(image.header)["panorama_frame"] == "blender"
    assert main(common + ["--frame", "unreal", "--sun", "separate", "--pixel-type", "half", "-o", str(tmp_path / "sky.exr")]) == 0
    described = json.loads((tmp_path / "sky.sun.json").read_text())
    assert described["frame"] == "unreal" and described["unreal_directional_light"]["rotation_pitch_deg"] == pytest.approx(-43.0)
    # the light travels away from the sun: towards azimuth 283, i.e. yaw = 283 with X north, Y east
    assert described["unreal_directional_light"]["rotation_yaw_deg"] % 360 == pytest.approx(283.0)
    assert np.all(np.isfinite(read_image(tmp_path / "sky.exr").rgb))
    assert "sky.sun.json" in capsys.readouterr().err


def test_render_command_offers_the_pixel_types_the_exr_writer_knows():
    from app.cli import build_parser

    from atmos_warp.image_io import PIXEL_TYPES

    render_parser = build_parser()._subparsers._group_actions[0].choices["render"]
    pixel_type = next(action for action in render_parser._actions if action.dest == "pixel_type")
    assert tuple(pixel_type.choices) == PIXEL_TYPES


@pytest.mark.parametrize(
    "options,words",
    [
        (["--view", "panorama", "--frame", "maya"], ["--frame 'maya'", "compass, blender, mitsuba-y-up"]),
        (["--view", "ground", "--frame", "blender"], ["--frame blender", "equirect"]),
        (["--view", "panorama", "--frame", "blender", "--yaw", "30"], ["--frame blender", "--yaw"]),
    ],
)
def test_render_command_refuses_a_frame_it_cannot_honour_with_one_line_and_writes_nothing(tmp_path, capsys, options, words):
    from app.cli import main

    code = main(["render", "--table-size", "tiny", *options, "-o", str(tmp_path / "x.exr")])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert all(word in lines[0] for word in words), lines[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("frame_name", ["blender", "unreal"])
def test_the_directional_light_s_rotation_points_it_away_from_the_sun(tables, frame_name):
    from atmos_warp.cameras import PANORAMA_FRAMES
    from render.image import sun_light_description

    frame = PANORAMA_FRAMES[frame_name]
    for zenith_deg, azimuth_deg in ((30.0, 0.0), (75.0, 120.0), (60.0, 250.0)):
        result = render_image(tables, frame.camera(16, 8), sun_zenith_rad=math.radians(zenith_deg), sun_azimuth_rad=math.radians(azimuth_deg))
        described = sun_light_description(result.sun, result.wavelengths_nm, frame)
        away = -np.asarray(described["direction_to_sun"])
        if frame_name == "blender":  # a Sun lamp shines along its local -Z, rotated by Euler XYZ: R_z R_y R_x
            a, b, c = described["blender_sun"]["rotation_euler_xyz_rad"]
            rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
            ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
            rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
            shines = rz @ ry @ rx @ np.array([0.0, 0.0, -1.0])
            colour_times_strength = np.asarray(described["blender_sun"]["color"]) * described["blender_sun"]["strength_w_m2"]
            np.testing.assert_allclose(colour_times_strength, described["irradiance_linear_srgb_w_m2"], rtol=1e-12)
        else:  # an Unreal light shines along its forward X: (cos p cos y, cos p sin y, sin p)
            light = described["unreal_directional_light"]
            p, y = math.radians(light["rotation_pitch_deg"]), math.radians(light["rotation_yaw_deg"])
            shines = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
            assert light["intensity_lux"] == pytest.approx(described["illuminance_lux"])
        np.testing.assert_allclose(shines, away, atol=1e-12)
