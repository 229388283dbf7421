"""From a photograph to sky samples: the sun, the masks, the sampling, on a real HDR photo and synthetic skies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from atmos_warp.errors import InputFileError, OptionError
from fit.photo import (
    REASONS,
    clipped_pixels,
    find_sun_in_image,
    horizon_zenith_deg,
    photo_to_samples,
    save_mask_png,
    zenith_azimuth_deg_of_directions,
)
from atmos_warp.cameras import Camera
from atmos_warp.image_reading import LoadedImage, read_image

VENICE = Path("/work/shared/data/photos/venice_sunset_1k.exr")
needs_venice = pytest.mark.skipif(not VENICE.exists(), reason="the Venice HDR photo is not available")


def angle_between_deg(zenith_a, azimuth_a, zenith_b, azimuth_b) -> float:
    """The angle between two directions given in degrees."""
    za, aa, zb, ab = np.radians([zenith_a, azimuth_a, zenith_b, azimuth_b])
    cosine = np.cos(za) * np.cos(zb) + np.sin(za) * np.sin(zb) * np.cos(aa - ab)
    return float(np.degrees(np.arccos(np.clip(cosine, -1, 1))))


def synthetic_sky(camera: Camera, sun_zenith=60.0, sun_azimuth=90.0, sun_disc=False, seed=1) -> np.ndarray:
    """A smooth clear-sky-like HDR image for a camera: bluish, brighter towards the horizon and the sun.

    Below the horizon a textured, dark 'ground'. With `sun_disc`, a bright disc 1.5 degrees across (wider than a pixel).
    """
    directions, _ = camera.pixel_directions()
    zenith, azimuth = zenith_azimuth_deg_of_directions(directions)
    sun = np.array([
        np.sin(np.radians(sun_azimuth)) * np.sin(np.radians(sun_zenith)),
        np.cos(np.radians(sun_azimuth)) * np.sin(np.radians(sun_zenith)),
        np.cos(np.radians(sun_zenith)),
    ])
    gamma = np.degrees(np.arccos(np.clip(directions @ sun, -1, 1)))
    brightness = (1.0 + 1.5 * np.exp(-gamma / 25.0)) * (1.0 + 0.8 * np.clip(zenith / 90.0, 0, 1) ** 3)
    rgb = brightness[..., None] * np.array([0.35, 0.55, 1.0])
    rng = np.random.default_rng(seed)
    ground = zenith > 90.0
    rgb[ground] = 0.05 * rng.uniform(0.3, 1.0, (int(ground.sum()), 1)) * np.array([1.0, 0.9, 0.8])
    if sun_disc:
        rgb[gamma < 1.5] = 5000.0 * np.array([1.0, 0.9, 0.7])
    return rgb.astype(np.float32)


def loaded(rgb, source_format="exr") -> LoadedImage:
    """Wrap an array as the image reader would return it."""
    rgb = np.asarray(rgb, dtype=np.float32)
    return LoadedImage(rgb=rgb, source_format=source_format, nonfinite_pixels=int((~np.isfinite(rgb).all(-1)).sum()), header={})


# ----------------------------------------------------------------------------------------------
# The real photo


@pytest.fixture(scope="module")
def venice():
    """The Venice sunset panorama, its camera, and its samples (the sun found automatically)."""
    image = read_image(VENICE)
    camera = Camera("equirect", image.rgb.shape[1], image.rgb.shape[0])
    return image, camera, photo_to_samples(image, camera, photo_name=VENICE.name)


@needs_venice
def test_the_sun_is_found_where_the_readme_says(venice):
    image, camera, result = venice
    assert result.sun_source == "found"
    col, row = result.sun_pixel
    column_azimuth = col / camera.width * 360.0
    assert column_azimuth == pytest.approx(216.0, abs=1.0)
    assert result.sun_zenith_deg == pytest.approx(86.7, abs=1.0)
    assert result.sun_azimuth_deg == pytest.approx(216.0, abs=1.0)
    assert find_sun_in_image(image.rgb, camera) == pytest.approx(result.sun_pixel)
    assert np.all(result.samples.sun_zenith_deg == result.sun_zenith_deg)


@needs_venice
def test_the_lower_half_is_masked_and_most_of_the_upper_sky_is_kept(venice):
    image, camera, result = venice
    height = camera.height
    assert not result.sky_mask[height // 2:].any()
    directions, _ = camera.pixel_directions()
    zenith, _ = zenith_azimuth_deg_of_directions(directions)
    assert result.sky_mask[zenith < 80].mean() > 0.6
    assert result.reasons["below_horizon"] == camera.width * height // 2
    assert set(result.reasons) == set(REASONS)
    assert sum(result.reasons.values()) + int(result.sky_mask.sum()) == camera.width * height


@needs_venice
@pytest.mark.parametrize(
    "col, row, what",
    [
        (30, 200, "tree on the left"),
        (15, 230, "arcade on the left"),
        (130, 225, "left building's facade"),
        (160, 240, "left building's facade, lower"),
        (240, 245, "trees left of the sea"),
        (797, 240, "lamp post"),
        (880, 235, "trees on the right"),
        (950, 200, "right building's upper floor"),
        (975, 230, "right building's wall"),
    ],
)
def test_buildings_trees_and_lamp_posts_above_the_horizon_are_not_sky(venice, col, row, what):
    image, camera, result = venice
    assert not result.sky_mask[row, col], what
    assert REASONS[result.masked_by[row, col] - 1] == "non_sky", what


@needs_venice
@pytest.mark.parametrize("col, row", [(400, 150), (700, 120), (100, 100), (614, 215), (512, 10)])
def test_open_sky_pixels_are_kept(venice, col, row):
    assert venice[2].sky_mask[row, col]


@needs_venice
def test_the_samples_are_positive_finite_rgb_spread_over_the_sky(venice, tmp_path):
    image, camera, result = venice
    samples = result.samples
    assert len(samples) == 500 and samples.is_rgb
    assert np.all(np.isfinite(samples.values)) and np.all(samples.values > 0)
    assert np.all(samples.view_zenith_deg < 90) and samples.view_zenith_deg.min() < 20
    assert samples.view_zenith_deg.max() > 80
    assert np.all(samples.weight > 0)
    assert samples.weight.sum() == pytest.approx(
        float((camera.solid_angle_per_pixel() * result.sky_mask).sum()), rel=0.05
    )
    # Azimuths relative to the sun cover both sides of it.
    assert samples.azimuth_deg.min() < -150 and samples.azimuth_deg.max() > 150
    cols, rows = result.sample_pixels.T
    assert np.all(result.sky_mask[rows, cols])
    # The samples carry the pixels' colours: the sample next to the sun is brighter than the zenith's.
    near_sun = np.argmin(np.abs(samples.azimuth_deg) + np.abs(samples.view_zenith_deg - 80))
    assert samples.values[near_sun].sum() > samples.values[np.argmin(samples.view_zenith_deg)].sum()
    save_mask_png(tmp_path / "mask.png", result, image.rgb)
    with Image.open(tmp_path / "mask.png") as picture:
        assert picture.size == (camera.width, camera.height)


# ----------------------------------------------------------------------------------------------
# Synthetic skies

SMALL = Camera("equirect", 256, 128)


def test_a_dark_rectangular_building_in_a_smooth_sky_is_masked():
    rgb = synthetic_sky(SMALL)
    building = (slice(44, 64), slice(100, 140))  # zenith 62..90 deg, 40 columns wide
    rgb[building] = 0.03
    result = photo_to_samples(loaded(rgb), SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0, n_samples=200)
    assert not result.sky_mask[building].any()
    assert result.reasons["non_sky"] >= 20 * 40
    # The open sky away from it (azimuth 141..197 deg) and from the sun is kept.
    directions, _ = SMALL.pixel_directions()
    zenith, azimuth = zenith_azimuth_deg_of_directions(directions)
    sun = np.array([np.sin(np.radians(60.0)), 0.0, np.cos(np.radians(60.0))])
    from_sun = np.degrees(np.arccos(np.clip(directions @ sun, -1, 1)))
    open_sky = (zenith < 85) & ((azimuth < 125) | (azimuth > 215)) & (from_sun > 5)
    assert result.sky_mask[open_sky].mean() > 0.95
    assert np.all(result.samples.values > 0) and len(result.samples) == 200


def test_a_bright_textured_tree_is_masked_even_where_it_is_not_dark():
    rgb = synthetic_sky(SMALL)
    rng = np.random.default_rng(5)
    tree = (slice(50, 64), slice(20, 50))
    rgb[tree] *= rng.uniform(0.6, 1.4, rgb[tree].shape[:2])[..., None]
    result = photo_to_samples(loaded(rgb), SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0)
    assert not result.sky_mask[tree].any()


def test_a_nan_pixel_is_masked_and_counted():
    rgb = synthetic_sky(SMALL)
    rgb[20, 200] = np.nan
    rgb[30, 10, 1] = np.inf
    result = photo_to_samples(loaded(rgb), SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0)
    assert result.reasons["nonfinite"] == 2
    assert not result.sky_mask[20, 200] and not result.sky_mask[30, 10]
    assert np.all(np.isfinite(result.samples.values))


def test_a_photo_without_sky_raises_the_clear_error():
    rng = np.random.default_rng(2)
    rgb = rng.uniform(0.01, 1.0, (128, 256, 3)).astype(np.float32)  # texture everywhere
    with pytest.raises(InputFileError, match=r"no usable sky pixels in street.jpg \(32768 masked: .*non_sky"):
        photo_to_samples(loaded(rgb), SMALL, sun_zenith_deg=40.0, sun_azimuth_deg=0.0, photo_name="street.jpg")


def test_the_sun_disc_is_found_masked_and_used(tmp_path):
    rgb = synthetic_sky(SMALL, sun_zenith=50.0, sun_azimuth=100.0, sun_disc=True)
    result = photo_to_samples(loaded(rgb), SMALL, n_samples=100)
    assert result.sun_source == "found"
    assert angle_between_deg(result.sun_zenith_deg, result.sun_azimuth_deg, 50.0, 100.0) < 1.0
    assert result.reasons["sun_disc"] > 0
    assert np.all(result.samples.values < 100)  # no sample sees the disc
    gamma = [angle_between_deg(z, a, result.sun_zenith_deg, 0.0)
             for z, a in zip(result.samples.view_zenith_deg, result.samples.azimuth_deg)]
    assert min(gamma) > 3.0


def test_a_clipped_8bit_sun_is_found_but_a_broad_saturated_glow_is_not():
    rgb = np.clip(synthetic_sky(SMALL, sun_zenith=50.0, sun_azimuth=100.0, sun_disc=True) / 4.0, 0.0, 1.0)
    assert np.median(rgb[:64]) > 0.1  # far less than 20 times darker than the clipped sun
    col, row = find_sun_in_image(rgb, SMALL)
    assert col / SMALL.width * 360.0 == pytest.approx(100.0, abs=1.5)
    assert row / SMALL.height * 180.0 == pytest.approx(50.0, abs=1.5)
    glow = np.clip(synthetic_sky(SMALL, sun_zenith=50.0, sun_azimuth=100.0) / 0.6, 0.0, 1.0)
    assert (glow == 1.0).all(axis=-1).sum() > 200  # a wide saturated area: no compact sun in it
    assert find_sun_in_image(glow, SMALL) is None


def test_the_sun_is_found_across_the_panorama_seam():
    rgb = synthetic_sky(SMALL, sun_zenith=45.0, sun_azimuth=0.0, sun_disc=True)
    col, row = find_sun_in_image(rgb, SMALL)
    azimuth = (col / SMALL.width * 360.0 + 180.0) % 360.0 - 180.0
    assert abs(azimuth) < 1.0 and row / SMALL.height * 180.0 == pytest.approx(45.0, abs=1.0)


def test_the_sun_is_found_in_an_all_sky_fisheye_and_the_corners_are_outside():
    camera = Camera("fisheye-equidistant", 200, 200, fov_deg=180.0, pitch_deg=90.0)
    rgb = synthetic_sky(camera, sun_zenith=40.0, sun_azimuth=135.0, sun_disc=True)
    result = photo_to_samples(loaded(rgb), camera, n_samples=150)
    assert angle_between_deg(result.sun_zenith_deg, result.sun_azimuth_deg, 40.0, 135.0) < 1.0
    assert result.reasons["outside_camera"] > 0.15 * 200 * 200
    assert result.sky_mask.mean() > 0.5
    assert len(result.samples) == 150


def test_no_sun_anywhere_asks_for_a_sun_option():
    with pytest.raises(OptionError, match="no sun option given and no sun found in the image"):
        photo_to_samples(loaded(synthetic_sky(SMALL)), SMALL)


def test_several_sun_options_are_refused():
    with pytest.raises(OptionError, match="one way only"):
        photo_to_samples(loaded(synthetic_sky(SMALL)), SMALL, sun_pixel=(10, 10), sun_zenith_deg=30, sun_azimuth_deg=0)
    with pytest.raises(OptionError, match="give both sun_zenith_deg and sun_azimuth_deg"):
        photo_to_samples(loaded(synthetic_sky(SMALL)), SMALL, sun_zenith_deg=30)


def test_a_sun_pixel_below_the_horizon_is_refused():
    with pytest.raises(OptionError, match="below the horizon"):
        photo_to_samples(loaded(synthetic_sky(SMALL)), SMALL, sun_pixel=(50.0, 100.0))


def test_a_sun_found_below_the_horizon_is_refused():
    rgb = synthetic_sky(SMALL)
    rgb[100:102, 60:62] = 5000.0  # a glint on the ground
    with pytest.raises(OptionError, match="sun found in the image .* is below the horizon"):
        photo_to_samples(loaded(rgb), SMALL)


def test_the_sun_from_time_and_place_follows_the_heading():
    time, lat, lon = "2013-09-24T13:10:00-04:00", 42.443449, -76.481962
    rgb = synthetic_sky(SMALL)
    north = photo_to_samples(loaded(rgb), SMALL, time=time, lat=lat, lon=lon, n_samples=50)
    turned = photo_to_samples(loaded(rgb), SMALL, time=time, lat=lat, lon=lon, heading_deg=30.0, n_samples=50)
    assert north.sun_source == "time_place"
    assert 40 < north.sun_zenith_deg < 50 and 180 < north.sun_azimuth_deg < 220
    assert (north.sun_azimuth_deg - turned.sun_azimuth_deg) % 360 == pytest.approx(30.0)
    with pytest.raises(OptionError, match="missing lon"):
        photo_to_samples(loaded(rgb), SMALL, time=time, lat=lat)


def test_the_user_mask_excludes_black_and_must_match_the_size(tmp_path):
    rgb = synthetic_sky(SMALL)
    keep = np.ones((128, 256), dtype=np.uint8) * 255
    keep[:, :64] = 0
    Image.fromarray(keep).save(tmp_path / "mask.png")
    result = photo_to_samples(loaded(rgb), SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0, user_mask=tmp_path / "mask.png")
    assert not result.sky_mask[:, :64].any() and result.reasons["user_mask"] == 128 * 64
    assert result.sky_mask[:60, 70:].mean() > 0.9
    with pytest.raises(OptionError, match="user mask is 100x50 pixels but the photo is 256x128"):
        photo_to_samples(loaded(rgb), SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0, user_mask=np.ones((50, 100), bool))


def test_an_image_of_another_size_than_the_camera_is_refused():
    with pytest.raises(OptionError, match="256x128 pixels but the camera is 512x256"):
        photo_to_samples(loaded(synthetic_sky(SMALL)), Camera("equirect", 512, 256), sun_zenith_deg=30, sun_azimuth_deg=0)


def test_clipped_pixels_of_8bit_and_clamped_hdr_photos():
    rgb = synthetic_sky(SMALL) / 4.0
    rgb[10:20, 10:20] = 1.0  # saturated in an 8-bit photo
    assert clipped_pixels(rgb, "png")[10:20, 10:20].all()
    assert clipped_pixels(rgb, "png").sum() < 150
    hdr = synthetic_sky(SMALL)
    assert not clipped_pixels(hdr, "exr").any()  # a smooth peak is not a clamp
    hdr[30:40, 30:40] = 32000.0
    assert clipped_pixels(hdr, "exr").sum() == 100
    result = photo_to_samples(loaded(rgb, "png"), SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0)
    assert result.reasons["clipped"] == 100 and not result.sky_mask[10:20, 10:20].any()


def test_the_horizon_drops_below_90_degrees_at_altitude():
    assert horizon_zenith_deg(0.0) == 90.0
    assert horizon_zenith_deg(10_000.0) == pytest.approx(93.2, abs=0.05)
    rgb = synthetic_sky(SMALL)
    high = photo_to_samples(loaded(rgb), SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0, altitude_m=10_000.0)
    assert high.reasons["below_horizon"] < photo_to_samples(
        loaded(rgb), SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0
    ).reasons["below_horizon"]
    assert np.all(high.samples.altitude_m == 10_000.0)


def test_the_same_seed_gives_the_same_samples():
    rgb = loaded(synthetic_sky(SMALL))
    first = photo_to_samples(rgb, SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0, n_samples=80, rng_seed=4, group=2)
    again = photo_to_samples(rgb, SMALL, sun_zenith_deg=60.0, sun_azimuth_deg=90.0, n_samples=80, rng_seed=4, group=2)
    np.testing.assert_array_equal(first.samples.values, again.samples.values)
    assert np.all(first.samples.group == 2)


def test_the_photo_model_wavelengths_give_the_sky_colour_of_47_closer_than_brunetons_three():
    """fit.photo.PHOTO_MODEL_WAVELENGTHS_NM: the sRGB of the sky from a few wavelengths against that of 47.

    The colour error left after the best white balance (a constant gain per channel) is what a
    photo fit cannot absorb; its R part is several times smaller with the five wavelengths."""
    from atmos_warp.lookups import TableLookup
    from atmos_warp.parameters import preset
    from atmos_warp.precompute import precompute_tables
    from atmos_warp.spectrum import spectral_radiance_to_linear_srgb
    from fit.photo import PHOTO_MODEL_WAVELENGTHS_NM

    spectral = preset("earth-spectral")
    wavelengths = np.asarray(spectral.wavelengths_nm)
    view, azimuth, sun = (a.ravel() for a in np.meshgrid(np.radians(np.arange(2.0, 90.0, 8.0)), np.radians(np.arange(0.0, 181.0, 30.0)),
                                                         np.radians([30.0, 60.0, 80.0, 86.7]), indexing="ij"))
    radiance = np.asarray(TableLookup(precompute_tables(spectral, "tiny", 4)).sky_radiance(np.zeros(view.size), view, sun, azimuth)[0])
    truth = spectral_radiance_to_linear_srgb(radiance, wavelengths)

    def error_after_white_balance(chosen):
        picked = [int(np.argmin(np.abs(wavelengths - w))) for w in chosen]
        assert np.allclose(wavelengths[picked], chosen)
        log_ratio = np.log(spectral_radiance_to_linear_srgb(radiance[:, picked], wavelengths[picked]) / truth)
        return np.sqrt(np.mean((log_ratio - log_ratio.mean(axis=0)) ** 2, axis=0))

    three, five = error_after_white_balance((680.0, 550.0, 440.0)), error_after_white_balance(PHOTO_MODEL_WAVELENGTHS_NM)
    assert five[0] < 0.4 * three[0] and five[0] < 0.035, (three, five)
    assert np.all(five < 0.035), five
