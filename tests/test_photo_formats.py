"""Photos as they come: one sky in every format a photographer brings, EXIF time, place and lens, bad files.

One synthetic HDR sky (tests/test_photo.py's, with the sun's disc and a saturated glint) is
written as EXR, Radiance HDR, TIFF 8/16/32, PNG 8/16, JPEG and a DNG mosaic made here; read
back, each gives the sky's linear colours within what its encoding keeps, its clipped pixels
masked, and the sun found where it was drawn.
"""

from __future__ import annotations

import math

import numpy as np
import OpenImageIO as oiio
import piexif
import pytest
from PIL import Image

from app.cli import build_parser, main
from app.fit_command import photo_samples
from atmos_warp.cameras import Camera
from atmos_warp.errors import InputFileError
from atmos_warp.exif import PhotoExif, field_of_view_deg, read_exif
from atmos_warp.image_io import write_exr
from atmos_warp.image_reading import read_image, upright
from atmos_warp.spectrum import srgb_encode
from atmos_warp.sun_position import sun_zenith_azimuth_deg
from fit.photo import (
    REASONS,
    angle_from_direction_deg,
    direction_of_zenith_azimuth_deg,
    options_from_exif,
    photo_to_samples,
    zenith_azimuth_deg_of_directions,
)
from test_bad_input import assert_user_error, run_cli
from test_image_io import encode_png_16bit
from test_photo import SMALL, angle_between_deg, synthetic_sky

SUN_ZENITH, SUN_AZIMUTH = 50.0, 100.0
SUN_DRAWN_RADIUS_DEG = 2.5  # a sun (with its glare) of some 20 pixels, inside the 3.27 degrees photo_to_samples masks
GLINT = (slice(20, 22), slice(200, 203))  # a saturated patch of sky, far from the sun and smaller than it

#: XYZ -> linear sRGB (IEC 61966-2-1, D65): as a DNG ColorMatrix it makes the camera's own colours linear sRGB.
XYZ_TO_LINEAR_SRGB = np.array([
    [3.2404542, -1.5371385, -0.4985314],
    [-0.9692660, 1.8760108, 0.0415560],
    [0.0556434, -0.2040259, 1.0572252],
])


@pytest.fixture(scope="module")
def scene() -> np.ndarray:
    """The sky in linear RGB: below 0.8 everywhere but the sun (800) and the glint (3, beyond any integer file's 1)."""
    rgb = synthetic_sky(SMALL, sun_zenith=SUN_ZENITH, sun_azimuth=SUN_AZIMUTH).astype(np.float64) / 6.0
    rgb[angle_from_sun_deg() < SUN_DRAWN_RADIUS_DEG] = 800.0 * np.array([1.0, 0.9, 0.7])
    rgb[GLINT] = 3.0
    return rgb


def angle_from_sun_deg() -> np.ndarray:
    directions, _ = SMALL.pixel_directions()
    return angle_from_direction_deg(directions, direction_of_zenith_azimuth_deg(SUN_ZENITH, SUN_AZIMUTH))


# ------------------------------------------------------------------------------ writers
def srgb_codes(rgb: np.ndarray, bits: int) -> np.ndarray:
    """Linear values clipped to [0, 1], sRGB-encoded and rounded to `bits`-bit codes, as a camera's file holds them."""
    top = 2**bits - 1
    return np.rint(srgb_encode(np.clip(rgb, 0.0, 1.0)) * top).astype(np.uint8 if bits == 8 else np.uint16)


def write_with_openimageio(path, pixels: np.ndarray, pixel_type: str) -> None:
    height, width, channels = pixels.shape
    output = oiio.ImageOutput.create(str(path))
    assert output.open(str(path), oiio.ImageSpec(width, height, channels, pixel_type)), oiio.geterror()
    assert output.write_image(np.ascontiguousarray(pixels)), output.geterror()
    output.close()


def srational(values, denominator: int = 1_000_000) -> list[list[int]]:
    return [[int(round(value * denominator)), denominator] for value in np.ravel(values)]


def write_dng(path, rgb: np.ndarray, *, colour_matrix: bool = True, black: int = 256, white: int = 16383,
              make: str = "Acme", model: str = "Sky Camera", orientation: int = 1,
              camera_of_srgb: np.ndarray = np.eye(3)) -> None:
    """A 16-bit RGGB mosaic of linear `rgb` (1.0 = the white level) as a DNG of a camera with primaries `camera_of_srgb`.

    The sensor records camera = `camera_of_srgb` @ linear sRGB, and the file's ColorMatrix1
    (XYZ -> camera) says so; the identity makes the camera's own colours linear sRGB. With
    `colour_matrix` False the file has no ColorMatrix1: a camera whose colours nobody knows.
    """
    from pidng.core import RAW2DNG, DNGTags, Tag
    from pidng.defs import CalibrationIlluminant, CFAPattern, DNGVersion, PhotometricInterpretation

    height, width, _ = rgb.shape
    colour_of_site = np.array([[0, 1], [1, 2]])[np.arange(height)[:, None] % 2, np.arange(width)[None, :] % 2]
    values = np.take_along_axis(rgb @ np.asarray(camera_of_srgb).T, colour_of_site[..., None], axis=-1)[..., 0]
    mosaic = np.clip(np.rint(black + values * (white - black)), 0, white).astype(np.uint16)
    tags = DNGTags()
    for tag, value in [
        (Tag.ImageWidth, width), (Tag.ImageLength, height), (Tag.TileWidth, width), (Tag.TileLength, height),
        (Tag.Orientation, orientation), (Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array),
        (Tag.SamplesPerPixel, 1), (Tag.BitsPerSample, 16), (Tag.CFARepeatPatternDim, [2, 2]),
        (Tag.CFAPattern, CFAPattern.RGGB), (Tag.BlackLevel, black), (Tag.WhiteLevel, white),
        (Tag.AsShotNeutral, srational([1, 1, 1])), (Tag.Make, make), (Tag.Model, model),
        (Tag.UniqueCameraModel, f"{make} {model}"), (Tag.DNGVersion, DNGVersion.V1_4), (Tag.DNGBackwardVersion, DNGVersion.V1_0),
    ]:
        tags.set(tag, value)
    if colour_matrix:
        tags.set(Tag.ColorMatrix1, srational(np.asarray(camera_of_srgb) @ XYZ_TO_LINEAR_SRGB))
        tags.set(Tag.CalibrationIlluminant1, CalibrationIlluminant.D65)
    converter = RAW2DNG()
    converter.options(tags, path="", compress=False)
    with open(path, "wb") as stream:
        stream.write(converter.convert(mosaic))


WRITERS = {
    "sky.exr": lambda path, rgb: write_exr(path, rgb),
    "sky.hdr": lambda path, rgb: write_with_openimageio(path, rgb.astype(np.float32), "float"),
    "sky32.tif": lambda path, rgb: write_with_openimageio(path, rgb.astype(np.float32), "float"),
    "sky16.tif": lambda path, rgb: write_with_openimageio(path, srgb_codes(rgb, 16), "uint16"),
    "sky8.tif": lambda path, rgb: write_with_openimageio(path, srgb_codes(rgb, 8), "uint8"),
    "sky16.png": lambda path, rgb: path.write_bytes(encode_png_16bit(srgb_codes(rgb, 16), 2, [0, 1, 2, 3, 4])),
    "sky8.png": lambda path, rgb: Image.fromarray(srgb_codes(rgb, 8)).save(path),
    "sky.jpg": lambda path, rgb: Image.fromarray(srgb_codes(rgb, 8)).save(path, quality=95, subsampling=0),
    "sky.dng": lambda path, rgb: write_dng(path, rgb),
}

#: Relative error of the sky's linear colours: (median, largest) allowed, from what each encoding keeps.
#: Float files keep float32 (6e-8 of the float64 scene). RGBE shares an 8-bit mantissa between the
#: channels and truncates: a step of up to 1/128 of the largest channel, 2.2 % of a red 0.35 times
#: the blue. 16-bit codes: 1.5e-5 of the encoded value. 8-bit codes: half a code, 0.2 % of the encoded
#: value, 0.5-1.4 % of the linear one in this sky. JPEG at quality 95 adds its DCT quantisation, a few
#: codes: up to 7 % of the dark red channel. The DNG: 14 bits, and the bilinear demosaic's error on the
#: sky's curvature (0.14 % at most, near the sun).
TOLERANCE = {
    "sky.exr": (1e-7, 1e-7), "sky32.tif": (1e-7, 1e-7), "sky.hdr": (6e-3, 2.5e-2),
    "sky16.tif": (5e-5, 1e-4), "sky16.png": (5e-5, 1e-4), "sky8.tif": (6e-3, 1.5e-2), "sky8.png": (6e-3, 1.5e-2),
    "sky.jpg": (1e-2, 8e-2), "sky.dng": (5e-4, 2e-3),
}
#: The files whose encoding ends at 1.0: the glint (3.0) is clipped there and must be masked as such.
CLIPPING = ("sky16.tif", "sky8.tif", "sky16.png", "sky8.png", "sky.jpg", "sky.dng")


def compared_sky() -> np.ndarray:
    """The pixels whose colours every format must keep: open sky clear of what ends a smooth sky.

    That is 12 degrees (7 pixels beyond the drawn sun) from the sun's centre and 8 pixels from the glint, beyond the 8 x 8
    blocks where JPEG rings around a clipped patch; 5 degrees above the horizon, beyond the
    demosaic's reach into the dark ground; 2 pixels from the image's edges, where LibRaw's
    border interpolation has fewer neighbours.
    """
    directions, _ = SMALL.pixel_directions()
    zenith, _ = zenith_azimuth_deg_of_directions(directions)
    from_sun = angle_from_sun_deg()
    clear = np.zeros(zenith.shape, bool)
    clear[2:-2, 2:-2] = True
    clear[GLINT[0].start - 8:GLINT[0].stop + 8, GLINT[1].start - 8:GLINT[1].stop + 8] = False
    return clear & (zenith < 85.0) & (from_sun > 12.0)


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_every_format_gives_the_same_linear_sky(tmp_path, scene, name):
    path = tmp_path / name
    WRITERS[name](path, scene)
    image = read_image(path)
    assert image.rgb.shape == scene.shape and image.rgb.dtype == np.float32 and image.nonfinite_pixels == 0
    sky = compared_sky()
    error = np.abs(image.rgb[sky] - scene[sky]) / scene[sky]
    median, largest = TOLERANCE[name]
    assert np.median(error) <= median and error.max() <= largest, (np.median(error), error.max())


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_every_format_finds_the_sun_and_masks_what_it_clipped(tmp_path, scene, name):
    path = tmp_path / name
    WRITERS[name](path, scene)
    image = read_image(path)
    result = photo_to_samples(image, SMALL, n_samples=100)
    assert result.sun_source == "found"
    assert angle_between_deg(result.sun_zenith_deg, result.sun_azimuth_deg, SUN_ZENITH, SUN_AZIMUTH) < 1.0
    glint = result.masked_by[GLINT]
    assert np.all(glint > 0)  # never sky
    if name in CLIPPING:
        assert np.all(glint == REASONS.index("clipped") + 1), name
    assert np.all(result.samples.values < 1.0)  # no sample holds the sun or the glint


def test_a_raw_file_flags_the_saturated_sensor_samples_and_their_demosaic_neighbours(tmp_path, scene):
    write_dng(tmp_path / "sky.dng", scene)
    image = read_image(tmp_path / "sky.dng")
    assert image.source_format == "raw" and image.header["white_level"] == 16383
    expected = np.zeros(scene.shape[:2], bool)
    expected[GLINT[0].start - 1:GLINT[0].stop + 1, GLINT[1].start - 1:GLINT[1].stop + 1] = True
    assert np.all(image.saturated[expected])
    assert not image.saturated[compared_sky()].any()


def test_the_exif_orientation_stands_the_pixels_up(tmp_path):
    stored = np.zeros((4, 6, 3), np.uint8)
    stored[0, 0] = 255  # a white top-left pixel as stored
    for orientation, displayed_at in [(1, (0, 0)), (3, (3, 5)), (6, (0, 3)), (8, (5, 0))]:
        path = tmp_path / f"o{orientation}.jpg"
        Image.fromarray(stored).save(path, quality=100, subsampling=0,
                                     exif=piexif.dump({"0th": {piexif.ImageIFD.Orientation: orientation}}))
        image = read_image(path)
        assert image.orientation == orientation
        assert image.rgb.shape[:2] == ((4, 6) if orientation in (1, 3) else (6, 4))
        brightest = np.unravel_index(np.argmax(image.rgb[..., 0]), image.rgb.shape[:2])
        assert brightest == displayed_at, orientation
        assert upright(stored, orientation).shape == image.rgb.shape


def nothing_in(folder) -> bool:
    """No file was written there (the command may have made the output folder before it read the photo)."""
    return not folder.exists() or not any(folder.iterdir())


def test_a_raw_camera_with_its_own_primaries_comes_out_in_linear_rec709(tmp_path):
    """The camera's colour matrix, not the sensor's own colours: a sensor that mixes sRGB's primaries is unmixed."""
    camera_of_srgb = np.array([[0.6, 0.3, 0.1], [0.15, 0.7, 0.15], [0.05, 0.25, 0.9]])
    rows, cols = np.mgrid[0:64, 0:128]
    rgb = np.stack([0.1 + 0.002 * cols, 0.3 + 0.003 * rows, 0.5 + 0.001 * (rows + cols)], axis=-1)
    write_dng(tmp_path / "mixing.dng", rgb, camera_of_srgb=camera_of_srgb)
    image = read_image(tmp_path / "mixing.dng")
    inner = (slice(2, -2), slice(2, -2))  # LibRaw's border interpolation aside
    np.testing.assert_allclose(image.rgb[inner], rgb[inner], rtol=2e-3)
    # Read as if the sensor were sRGB, the colours would be off by up to 20 %.
    assert np.abs(rgb @ camera_of_srgb.T / rgb - 1).max() > 0.2


@pytest.mark.parametrize("orientation", [6, 8, 3])
def test_a_turned_raw_file_stands_up_with_its_saturation_mask(tmp_path, orientation):
    stored = np.full((64, 128, 3), 0.3)
    stored[2:6, 2:8] = 2.0  # a saturated patch in the stored top-left corner
    write_dng(tmp_path / "turned.dng", stored, orientation=orientation)
    image = read_image(tmp_path / "turned.dng")
    assert image.orientation == orientation
    expected = upright(stored, orientation)
    assert image.rgb.shape == expected.shape and image.saturated.shape == expected.shape[:2]
    demosaic_reach = np.zeros(stored.shape[:2], bool)
    demosaic_reach[1:7, 1:9] = True  # the patch and the 8 neighbours of each of its pixels
    np.testing.assert_array_equal(image.saturated, upright(demosaic_reach, orientation))
    open_sky = np.ones(expected.shape[:2], bool)
    open_sky[:12, :12] = open_sky[:12, -12:] = open_sky[-12:, :12] = open_sky[-12:, -12:] = False
    assert not image.saturated[open_sky].any()
    np.testing.assert_allclose(image.rgb[open_sky], expected[open_sky], rtol=1e-3)


# ------------------------------------------------------------------------------ EXIF
ITHACA = dict(time="2013-09-24T13:10:00-04:00", lat=42.443449, lon=-76.481962)


def dms(degrees: float) -> tuple:
    """EXIF's (degrees, minutes, seconds) rationals of an angle's magnitude."""
    whole = abs(degrees)
    minutes = (whole - int(whole)) * 60.0
    return ((int(whole), 1), (int(minutes), 1), (int(round((minutes - int(minutes)) * 60.0 * 10000)), 10000))


def exif_bytes(*, local_time="2013:09:24 13:10:00", offset="-04:00", gps=True, gps_time=False, lens=None) -> bytes:
    exif, gps_ifd = {piexif.ExifIFD.DateTimeOriginal: local_time.encode()}, {}
    if offset:
        exif[piexif.ExifIFD.OffsetTimeOriginal] = offset.encode()
    if gps:
        gps_ifd.update({
            piexif.GPSIFD.GPSLatitudeRef: b"N", piexif.GPSIFD.GPSLatitude: dms(ITHACA["lat"]),
            piexif.GPSIFD.GPSLongitudeRef: b"W", piexif.GPSIFD.GPSLongitude: dms(ITHACA["lon"]),
        })
    if gps_time:
        gps_ifd.update({piexif.GPSIFD.GPSDateStamp: b"2013:09:24", piexif.GPSIFD.GPSTimeStamp: ((17, 1), (10, 1), (0, 1))})
    exif.update(lens or {})
    return piexif.dump({"0th": {piexif.ImageIFD.Make: b"Acme", piexif.ImageIFD.Model: b"Sky 1"}, "Exif": exif, "GPS": gps_ifd})


@pytest.fixture(scope="module")
def ithaca_sun() -> tuple[float, float]:
    return sun_zenith_azimuth_deg(ITHACA["time"], ITHACA["lat"], ITHACA["lon"])


def ithaca_jpeg(path, ithaca_sun, **exif) -> None:
    """An 8-bit panorama (yaw 0: column azimuths are compass bearings) with the sun drawn where SPA puts it over Ithaca."""
    zenith, azimuth = ithaca_sun
    rgb = synthetic_sky(SMALL, sun_zenith=zenith, sun_azimuth=azimuth, sun_disc=True) / 6.0
    Image.fromarray(srgb_codes(rgb, 8)).save(path, quality=95, subsampling=0, exif=exif_bytes(**exif))


def sun_from_exif(path) -> tuple:
    image = read_image(path)
    options = options_from_exif(read_exif(path), path.name, camera_model="equirect", width=SMALL.width, height=SMALL.height)
    placed = photo_to_samples(image, SMALL, time=options.time, lat=options.lat, lon=options.lon, n_samples=50)
    found = photo_to_samples(image, SMALL, n_samples=50)
    return options, placed, found


@pytest.mark.parametrize("exif", [dict(), dict(offset=None, gps_time=True)], ids=["offset", "gps-utc"])
def test_exif_time_and_gps_of_a_jpeg_give_the_sun_found_in_the_image(tmp_path, ithaca_sun, exif):
    path = tmp_path / "ithaca.jpg"
    ithaca_jpeg(path, ithaca_sun, **exif)
    options, placed, found = sun_from_exif(path)
    assert options.lat == pytest.approx(ITHACA["lat"], abs=1e-6) and options.lon == pytest.approx(ITHACA["lon"], abs=1e-6)
    assert options.time in (ITHACA["time"], "2013-09-24T17:10:00Z")
    assert [note.split()[0] for note in options.from_exif] == ["time", "lat", "lon"]
    assert placed.sun_source == "time_place" and found.sun_source == "found"
    assert angle_between_deg(placed.sun_zenith_deg, placed.sun_azimuth_deg, found.sun_zenith_deg, found.sun_azimuth_deg) < 1.0
    assert angle_between_deg(placed.sun_zenith_deg, placed.sun_azimuth_deg, *ithaca_sun) < 0.01
    assert placed.sun_found_apart_deg < 1.0 and found.sun_found_apart_deg is None


def test_the_command_says_which_values_came_from_exif(tmp_path, ithaca_sun, capsys):
    path = tmp_path / "ithaca.jpg"
    ithaca_jpeg(path, ithaca_sun)
    args = build_parser().parse_args(["fit", "--photo", str(path), "--camera", "equirect", "--lat", "42.4", "--samples-per-photo", "50"])
    _, photos = photo_samples(args)
    err = capsys.readouterr().err
    assert "from EXIF: time 2013-09-24T13:10:00-04:00 (DateTimeOriginal + OffsetTimeOriginal); lon -76.48" in err
    assert "lat" not in err.split("from EXIF:")[1].split("\n")[0]  # --lat was given: the option wins
    assert photos[0][0].sun_source == "time_place"
    assert "note: the sun found" not in err
    args = build_parser().parse_args(["fit", "--photo", str(path), "--camera", "equirect", "--no-exif", "--samples-per-photo", "50"])
    _, photos = photo_samples(args)
    assert "from EXIF" not in capsys.readouterr().err and photos[0][0].sun_source == "found"
    # A panorama whose first column is not north: the EXIF sun lands 40 degrees off the one in the image, and the command says so.
    args = build_parser().parse_args(["fit", "--photo", str(path), "--camera", "equirect", "--heading", "40", "--samples-per-photo", "50"])
    _, photos = photo_samples(args)
    apart = angle_between_deg(*ithaca_sun, ithaca_sun[0], ithaca_sun[1] + 40.0)  # 27 degrees across the sky at zenith 43
    assert photos[0][0].sun_found_apart_deg == pytest.approx(apart, abs=1.0)
    assert f"note: the sun found in the image is {photos[0][0].sun_found_apart_deg:.1f} deg from the one placed by time and place" in capsys.readouterr().err


def test_exif_is_not_used_for_the_sun_when_the_sun_is_given_or_the_time_is_missing(tmp_path, ithaca_sun):
    path = tmp_path / "ithaca.jpg"
    ithaca_jpeg(path, ithaca_sun)
    exif = read_exif(path)
    given = options_from_exif(exif, "p", camera_model="equirect", width=256, height=128, sun_given=True)
    assert (given.time, given.lat, given.lon, given.from_exif) == (None, None, None, [])
    no_time = options_from_exif(PhotoExif(lat_deg=42.0, lon_deg=-76.0), "p", camera_model="equirect", width=256, height=128)
    assert (no_time.time, no_time.lat, no_time.lon) == (None, None, None)  # a position without a time places no sun


@pytest.mark.parametrize("reference, heading", [(b"T", 123.5), (b"M", None)])
def test_a_true_gps_image_direction_is_a_lens_cameras_heading(tmp_path, reference, heading):
    path = tmp_path / "pointed.jpg"
    direction = {piexif.GPSIFD.GPSImgDirectionRef: reference, piexif.GPSIFD.GPSImgDirection: (1235, 10)}
    exif = piexif.load(exif_bytes())
    exif["GPS"].update(direction)
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(path, exif=piexif.dump(exif))
    read = read_exif(path)
    assert read.heading_deg == heading  # a magnetic bearing is not used: the declination is unknown
    pinhole = options_from_exif(read, "p", camera_model="pinhole", width=8, height=8, fov_deg=50.0)
    assert pinhole.heading_deg == heading
    assert any(note.startswith("heading 123.5 deg (GPSImgDirection") for note in pinhole.from_exif) == (heading is not None)
    # A panorama's heading is that of its first column, which GPSImgDirection does not give.
    assert options_from_exif(read, "p", camera_model="equirect", width=8, height=8).heading_deg is None
    assert options_from_exif(read, "p", camera_model="pinhole", width=8, height=8, fov_deg=50.0, heading_deg=10.0).heading_deg == 10.0


def test_exif_without_a_time_zone_asks_for_the_time(tmp_path, ithaca_sun, capsys):
    path = tmp_path / "ithaca.jpg"
    ithaca_jpeg(path, ithaca_sun, offset=None)
    with pytest.raises(InputFileError, match=r"ithaca\.jpg: its EXIF capture time 2013-09-24T13:10:00 has no time zone.*--time 2013-09-24T13:10:00\+HH:MM"):
        options_from_exif(read_exif(path), "ithaca.jpg", camera_model="equirect", width=256, height=128)
    out = tmp_path / "out"
    assert_user_error(*run_cli(capsys, "fit", "--photo", path, "--camera", "equirect", "-o", out / "f.json"), "ithaca.jpg", "no time zone", "--time")
    assert nothing_in(out)
    # With the time given, or the sun given otherwise, the same photo is fine.
    assert options_from_exif(read_exif(path), "p", camera_model="equirect", width=256, height=128, time=ITHACA["time"]).lat is not None
    assert options_from_exif(read_exif(path), "p", camera_model="equirect", width=256, height=128, sun_given=True).time is None


LENS_24MM = {
    piexif.ExifIFD.FocalLength: (24, 1), piexif.ExifIFD.PixelXDimension: 6000, piexif.ExifIFD.PixelYDimension: 4000,
    piexif.ExifIFD.FocalPlaneXResolution: (6000, 36), piexif.ExifIFD.FocalPlaneYResolution: (4000, 24),
    piexif.ExifIFD.FocalPlaneResolutionUnit: 4,  # pixels per mm: a 36 x 24 mm sensor
}


def test_the_field_of_view_comes_from_the_focal_length_and_the_sensor(tmp_path):
    path = tmp_path / "lens.jpg"
    Image.fromarray(np.zeros((40, 60, 3), np.uint8)).save(path, exif=exif_bytes(gps=False, lens=LENS_24MM))
    exif = read_exif(path)
    assert (exif.sensor_width_mm, exif.sensor_height_mm, exif.focal_length_mm) == pytest.approx((36.0, 24.0, 24.0))
    pinhole = math.degrees(2 * math.atan(18 / 24))  # 73.74 deg across 36 mm
    assert field_of_view_deg(exif, "pinhole", 60, 40)[0] == pytest.approx(pinhole)
    assert field_of_view_deg(exif, "pinhole", 40, 60, orientation=6)[0] == pytest.approx(math.degrees(2 * math.atan(12 / 24)))
    assert field_of_view_deg(exif, "fisheye-equidistant", 60, 40)[0] == pytest.approx(math.degrees(36 / 24))
    assert field_of_view_deg(exif, "fisheye-equisolid", 60, 40)[0] == pytest.approx(math.degrees(4 * math.asin(36 / 4 / 24)))
    assert field_of_view_deg(exif, "equirect", 60, 40) is None
    # A Camera built with that field of view has the focal length back, in pixels: 24 mm at 60 px / 36 mm.
    assert Camera("pinhole", 60, 40, fov_deg=pinhole).focal_length_px == pytest.approx(24 * 60 / 36)
    # The 35 mm equivalent alone: a 3:2 frame's width is 36 mm of the 43.27 mm diagonal, so 24 mm gives the same angle.
    equivalent = PhotoExif(focal_length_35mm_mm=24.0)
    assert field_of_view_deg(equivalent, "pinhole", 60, 40)[0] == pytest.approx(pinhole)
    options = options_from_exif(exif, "lens.jpg", camera_model="pinhole", width=60, height=40)
    assert options.fov_deg == pytest.approx(pinhole) and options.from_exif[0].startswith("fov 73.74 deg (FocalLength 24 mm")
    assert options_from_exif(exif, "lens.jpg", camera_model="pinhole", width=60, height=40, fov_deg=50.0).fov_deg == 50.0


def test_the_command_takes_a_lens_cameras_field_of_view_from_exif(tmp_path, capsys):
    camera = Camera("pinhole", 90, 60, fov_deg=math.degrees(2 * math.atan(18 / 24)), pitch_deg=30.0)
    path = tmp_path / "lens.jpg"
    Image.fromarray(srgb_codes(synthetic_sky(camera, sun_zenith=40.0, sun_azimuth=0.0) / 6.0, 8)).save(
        path, quality=95, exif=exif_bytes(gps=False, lens=LENS_24MM))
    base = ["fit", "--photo", str(path), "--camera", "pinhole", "--pitch", "30", "--sun-zenith", "40", "--sun-azimuth", "0"]
    _, photos = photo_samples(build_parser().parse_args(base + ["--samples-per-photo", "50"]))
    assert photos[0][2].fov_deg == pytest.approx(camera.fov_deg)
    assert "from EXIF: fov 73.74 deg (FocalLength 24 mm on a sensor 36.00 mm across)" in capsys.readouterr().err
    _, photos = photo_samples(build_parser().parse_args(base + ["--fov", "60", "--samples-per-photo", "50"]))
    assert photos[0][2].fov_deg == 60.0 and "from EXIF" not in capsys.readouterr().err


def test_files_without_exif_give_nothing(tmp_path, scene):
    write_exr(tmp_path / "sky.exr", scene)
    assert read_exif(tmp_path / "sky.exr") == PhotoExif()
    (tmp_path / "junk.jpg").write_bytes(b"\xff\xd8\xff\xe1\x00\x10Exif\x00\x00garbage")
    assert read_exif(tmp_path / "junk.jpg").capture_time() is None


# ------------------------------------------------------------------------------ bad files
def test_a_raw_file_from_a_camera_without_a_colour_matrix_is_refused(tmp_path, scene, capsys):
    path = tmp_path / "unknown.dng"
    write_dng(path, scene, colour_matrix=False, make="Nobody", model="Prototype 0")
    with pytest.raises(InputFileError, match=r"unknown\.dng comes from a camera LibRaw has no colour matrix for \(Nobody Prototype 0\)"):
        read_image(path)
    out = tmp_path / "out"
    assert_user_error(*run_cli(capsys, "fit", "--photo", path, "--camera", "equirect", "-o", out / "f.json"), "unknown.dng", "colour matrix")
    assert nothing_in(out)


def test_a_raw_file_libraw_cannot_read_is_refused(tmp_path, capsys):
    path = tmp_path / "photo.nef"
    path.write_bytes(b"II*\x00" + bytes(2000))
    with pytest.raises(InputFileError, match=r"photo\.nef is not a camera RAW file LibRaw .* can read"):
        read_image(path)
    assert_user_error(*run_cli(capsys, "fit", "--photo", path, "--camera", "equirect", "-o", tmp_path / "out" / "f.json"), "photo.nef")
    assert nothing_in(tmp_path / "out")


def test_a_palette_tiff_is_refused(tmp_path, capsys):
    path = tmp_path / "indexed.tif"
    Image.fromarray(srgb_codes(np.random.default_rng(0).random((16, 32, 3)), 8)).convert("P").save(path)
    with pytest.raises(InputFileError, match=r"indexed\.tif is a palette \(indexed-colour\) TIFF"):
        read_image(path)
    assert_user_error(*run_cli(capsys, "fit", "--photo", path, "--camera", "equirect", "-o", tmp_path / "out" / "f.json"), "indexed.tif", "palette")
    assert nothing_in(tmp_path / "out")


@pytest.mark.parametrize("name", ["sky16.tif", "sky.hdr", "sky16.png", "sky.dng"])
def test_truncated_and_unreadable_files_are_refused_in_one_line(tmp_path, scene, capfd, name):
    whole = tmp_path / f"whole_{name}"
    WRITERS[name](whole, scene)
    damaged = tmp_path / f"damaged_{name}"
    damaged.write_bytes(whole.read_bytes()[: len(whole.read_bytes()) // 2])
    garbage = tmp_path / f"garbage_{name}"
    garbage.write_bytes(b"this is not an image\n" * 10)
    for path in (damaged, garbage):
        with pytest.raises(InputFileError, match=path.name.replace(".", r"\.")) as error:
            read_image(path)
        assert "\n" not in str(error.value)
        assert capfd.readouterr() == ("", "")  # the libraries' own messages are in the error, not beside it
        assert_user_error(*run_cli(capfd, "fit", "--photo", path, "--camera", "equirect", "-o", tmp_path / "out" / "f.json"), path.name)
    assert nothing_in(tmp_path / "out")
