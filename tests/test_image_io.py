"""Image files: EXR and PNG round trips, the bundled photo, damaged files, tone mapping."""

import math
import struct
import zlib
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from PIL import Image

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.spectrum import LINEAR_SRGB_LUMINANCE_WEIGHTS, srgb_decode, srgb_encode
from atmos_warp import image_io
from atmos_warp.image_io import (
    HALF_MAX,
    PREVIEW_EXPOSURE_KEY,
    REC709_CHROMATICITIES,
    auto_exposure,
    metadata_from_header,
    tonemap_to_srgb8,
    write_exr,
    write_hdr_and_preview,
    write_png,
)
from atmos_warp.image_reading import read_image

PHOTO = Path("/work/shared/data/photos/venice_sunset_1k.exr")
needs_photo = pytest.mark.skipif(not PHOTO.exists(), reason="the bundled photo is not in ../shared")


def random_hdr_image(height=37, width=53, seed=0) -> np.ndarray:
    """Linear float32 values over many decades, negatives and subnormals included."""
    generator = np.random.default_rng(seed)
    image = (generator.standard_normal((height, width, 3)) * 10.0 ** generator.uniform(-8, 4, (height, width, 3))).astype(np.float32)
    image[0, 0] = [np.float32(1e-42), np.float32(3.4e38), np.float32(-0.0)]
    return image


def files_in(folder: Path) -> list[str]:
    return sorted(path.name for path in folder.iterdir())


# --------------------------------------------------------------------- EXR
def test_exr_round_trip_is_bit_exact_with_metadata(tmp_path):
    image = random_hdr_image()
    path = write_exr(tmp_path / "sky.exr", image, {"wavelengths_nm": "680,550,440", "sun_zenith_rad": 1.2345678901234567, "order": 4})
    loaded = read_image(path)
    assert loaded.source_format == "exr" and loaded.nonfinite_pixels == 0
    assert loaded.rgb.dtype == np.float32 and loaded.rgb.shape == image.shape
    np.testing.assert_array_equal(loaded.rgb.view(np.uint32), image.view(np.uint32))  # bit for bit
    metadata = metadata_from_header(loaded.header)
    assert metadata == {"wavelengths_nm": "680,550,440", "sun_zenith_rad": "1.2345678901234567", "order": "4"}
    assert float(metadata["sun_zenith_rad"]) == 1.2345678901234567
    assert loaded.header["atmos_warp_order"] == "4"  # stored as a string attribute, prefixed
    assert files_in(tmp_path) == ["sky.exr"]


def test_exr_writes_strided_views_correctly(tmp_path):
    # The binding reads buffers as C-contiguous; a transposed view must still come out right.
    image = random_hdr_image(20, 30).transpose(1, 0, 2)
    write_exr(tmp_path / "t.exr", image)
    np.testing.assert_array_equal(read_image(tmp_path / "t.exr").rgb, image)


def test_exr_is_written_as_float32_channels(tmp_path):
    write_exr(tmp_path / "f.exr", np.ones((2, 3, 3)))
    channels = OpenEXR.File(str(tmp_path / "f.exr"), separate_channels=True).channels()
    assert sorted(channels) == ["B", "G", "R"]
    assert all(channel.pixels.dtype == np.float32 for channel in channels.values())


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e39])
def test_write_exr_refuses_nonfinite_pixels_and_writes_nothing(tmp_path, bad):
    image = np.zeros((4, 5, 3))
    image[2, 3, 1] = bad
    with pytest.raises(ValueError, match=r"row 2, column 3"):
        write_exr(tmp_path / "bad.exr", image)
    assert files_in(tmp_path) == []


def test_write_exr_refuses_wrong_shapes_and_metadata(tmp_path):
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        write_exr(tmp_path / "x.exr", np.zeros((4, 5)))
    with pytest.raises(ValueError, match="list"):
        write_exr(tmp_path / "x.exr", np.zeros((4, 5, 3)), {"key": [1, 2]})
    assert files_in(tmp_path) == []


@needs_photo
def test_the_bundled_photo_reads_as_described():
    photo = read_image(PHOTO)
    assert photo.rgb.shape == (512, 1024, 3) and photo.rgb.dtype == np.float32
    assert photo.source_format == "exr" and photo.nonfinite_pixels == 0
    # The README's "peak value 2090" is the peak luminance, at the sun; the red channel peaks
    # at 6520 there (the sun's disc is deep orange-red at 3 degrees elevation).
    luminance = photo.rgb.astype(np.float64) @ LINEAR_SRGB_LUMINANCE_WEIGHTS
    assert luminance.max() == pytest.approx(2090, rel=0.01)
    assert photo.rgb[..., 0].max() == pytest.approx(6520, rel=0.01)
    # Lossy DWAB compression leaves a few tiny negative values in the dark; they are read as stored.
    assert photo.rgb.min() > -0.01


def test_exr_single_y_channel_is_grey_and_other_pixel_types_are_read(tmp_path):
    grey = np.linspace(0, 4, 12, dtype=np.float32).reshape(3, 4)
    OpenEXR.File({}, {"Y": grey.astype(np.float16)}).write(str(tmp_path / "y.exr"))
    loaded = read_image(tmp_path / "y.exr")
    np.testing.assert_array_equal(loaded.rgb, np.repeat(grey.astype(np.float16).astype(np.float32)[..., None], 3, -1))

    counts = np.arange(12, dtype=np.uint32).reshape(3, 4)
    OpenEXR.File({}, {"R": counts, "G": counts, "B": counts}).write(str(tmp_path / "u.exr"))
    np.testing.assert_array_equal(read_image(tmp_path / "u.exr").rgb[..., 2], counts.astype(np.float32))

    rgba = np.random.default_rng(1).random((3, 4, 4)).astype(np.float32)
    OpenEXR.File({}, {"RGBA": rgba}).write(str(tmp_path / "rgba.exr"))
    np.testing.assert_array_equal(read_image(tmp_path / "rgba.exr").rgb, rgba[..., :3])


def test_exr_without_colour_channels_is_refused(tmp_path):
    path = tmp_path / "depth.exr"
    OpenEXR.File({}, {"Z": np.zeros((3, 4), np.float32)}).write(str(path))
    with pytest.raises(InputFileError, match=r"depth\.exr.*channels Z.*R, G, B"):
        read_image(path)


def test_nan_pixels_are_kept_and_counted(tmp_path):
    image = np.ones((4, 6, 3), np.float32)
    image[0, 0, 0] = np.nan
    image[1, 2, :] = np.nan
    image[3, 5, 2] = np.inf
    path = tmp_path / "holes.exr"
    OpenEXR.File({}, {name: np.ascontiguousarray(image[..., i]) for i, name in enumerate("RGB")}).write(str(path))
    loaded = read_image(path)
    assert loaded.nonfinite_pixels == 3
    assert np.isnan(loaded.rgb[1, 2]).all() and np.isinf(loaded.rgb[3, 5, 2])


# --------------------------------------------------------------------- damaged and missing files
def truncated_copy(source: Path, folder: Path) -> Path:
    data = source.read_bytes()
    target = folder / f"truncated{source.suffix}"
    target.write_bytes(data[: len(data) // 2])
    return target


@needs_photo
def test_truncated_exr_is_refused_by_name_in_one_line(tmp_path, capfd):
    path = truncated_copy(PHOTO, tmp_path)
    with pytest.raises(InputFileError, match=r"truncated\.exr.*truncated or corrupt: ") as error:
        read_image(path)
    assert "\n" not in str(error.value)
    # The library's own diagnosis is in the error, and nothing is printed beside it.
    assert capfd.readouterr() == ("", "")


def test_truncated_written_exr_is_refused(tmp_path):
    write_exr(tmp_path / "whole.exr", random_hdr_image(64, 64))
    with pytest.raises(InputFileError, match=r"truncated\.exr"):
        read_image(truncated_copy(tmp_path / "whole.exr", tmp_path))


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_truncated_png_and_jpeg_are_refused_by_name(tmp_path, suffix):
    pixels = (np.random.default_rng(2).random((64, 80, 3)) * 255).astype(np.uint8)
    Image.fromarray(pixels).save(tmp_path / f"whole{suffix}")
    with pytest.raises(InputFileError, match=rf"truncated\{suffix}.*truncated or corrupt"):
        read_image(truncated_copy(tmp_path / f"whole{suffix}", tmp_path))


def test_missing_file_is_refused_by_name(tmp_path):
    with pytest.raises(InputFileError, match=r"nowhere\.exr does not exist"):
        read_image(tmp_path / "nowhere.exr")


@pytest.mark.parametrize("name", ["notes.exr", "notes.png", "notes.jpeg"])
def test_a_file_that_is_not_an_image_is_refused(tmp_path, name):
    (tmp_path / name).write_text("this is not an image\n")
    with pytest.raises(InputFileError, match=name.replace(".", r"\.")):
        read_image(tmp_path / name)


def test_unsupported_extension_is_refused(tmp_path):
    (tmp_path / "sky.gif").write_bytes(b"GIF89a")
    with pytest.raises(InputFileError, match=r"sky\.gif.*\.exr, \.hdr, .*\.png.*\.dng"):
        read_image(tmp_path / "sky.gif")


def test_a_file_whose_content_is_another_format_than_we_read_is_refused(tmp_path):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "sky.gif")
    (tmp_path / "sky.png").write_bytes((tmp_path / "sky.gif").read_bytes())  # a GIF named .png
    with pytest.raises(InputFileError, match=r"sky\.png holds a gif image: expected EXR, HDR, TIFF, PNG or JPEG"):
        read_image(tmp_path / "sky.png")


def test_a_folder_is_refused(tmp_path):
    (tmp_path / "folder.png").mkdir()
    with pytest.raises(InputFileError, match="not a regular file"):
        read_image(tmp_path / "folder.png")


# --------------------------------------------------------------------- PNG and JPEG
def test_png_round_trip_through_the_tone_map(tmp_path):
    linear = np.random.default_rng(3).random((40, 60, 3)).astype(np.float32)
    encoded = tonemap_to_srgb8(linear, exposure=1.0)
    write_png(tmp_path / "preview.png", encoded)
    loaded = read_image(tmp_path / "preview.png")
    assert loaded.source_format == "png" and loaded.rgb.dtype == np.float32 and loaded.rgb.shape == (40, 60, 3)
    # Decoding then encoding again gives back the very code values written ...
    np.testing.assert_array_equal(np.rint(srgb_encode(loaded.rgb.astype(np.float64)) * 255), encoded)
    # ... and the linear values within half a code value of the sRGB curve (steepest at 1).
    np.testing.assert_allclose(loaded.rgb, linear, atol=2.4 / 1.055 * 0.5 / 255 + 1e-6)


def test_png_from_floats_and_8bit_decoding_is_the_srgb_curve(tmp_path):
    ramp = np.repeat((np.arange(256) / 255.0)[None, :, None], 3, axis=2)
    write_png(tmp_path / "ramp.png", ramp)
    loaded = read_image(tmp_path / "ramp.png")
    np.testing.assert_allclose(loaded.rgb[0, :, 1], srgb_decode(np.arange(256) / 255.0), rtol=1e-7)
    assert loaded.header["bit_depth"] == 8


def test_grey_and_palette_pngs_become_rgb(tmp_path):
    grey = (np.arange(20, dtype=np.uint8) * 12).reshape(4, 5)
    Image.fromarray(grey, mode="L").save(tmp_path / "grey.png")
    loaded = read_image(tmp_path / "grey.png")
    np.testing.assert_array_equal(loaded.rgb[..., 0], loaded.rgb[..., 2])
    Image.fromarray(np.stack([grey] * 3, -1)).convert("P").save(tmp_path / "palette.png")
    assert read_image(tmp_path / "palette.png").rgb.shape == (4, 5, 3)


def test_jpeg_is_read_and_decoded_to_linear(tmp_path):
    flat = np.full((16, 16, 3), 128, np.uint8)
    Image.fromarray(flat).save(tmp_path / "flat.jpeg", quality=100)
    loaded = read_image(tmp_path / "flat.jpeg")
    assert loaded.source_format == "jpeg"
    np.testing.assert_allclose(loaded.rgb, srgb_decode(128 / 255), atol=0.01)


def encode_png_16bit(samples: np.ndarray, colour_type: int, filter_types) -> bytes:
    """A 16-bit PNG whose rows use the given filter types, written from the PNG specification.

    The encoder predicts from the *original* bytes (a: left, b: up, c: up-left), which is
    independent of any decoder, so a bit-exact decode checks the decoder's filters.
    """
    height, width = samples.shape[:2]
    raw = samples.astype(">u2").reshape(height, -1).view(np.uint8).astype(np.int32)
    bytes_per_pixel = samples.shape[2] * 2
    padded = np.zeros((height + 1, raw.shape[1] + bytes_per_pixel), np.int32)
    padded[1:, bytes_per_pixel:] = raw
    rows = []
    for r in range(height):
        x = padded[r + 1, bytes_per_pixel:]
        a = padded[r + 1, :-bytes_per_pixel]
        b = padded[r, bytes_per_pixel:]
        c = padded[r, :-bytes_per_pixel]
        p = a + b - c
        pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
        kind = filter_types[r % len(filter_types)]
        prediction = [0 * x, a, b, (a + b) // 2, paeth][kind]
        rows.append(bytes([kind]) + ((x - prediction) % 256).astype(np.uint8).tobytes())

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 16, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"".join(rows))) + chunk(b"IEND", b"")


@pytest.mark.parametrize("colour_type, channels", [(2, 3), (6, 4), (0, 1), (4, 2)])
def test_16bit_png_is_decoded_at_full_precision(tmp_path, colour_type, channels):
    samples = np.random.default_rng(colour_type).integers(0, 65536, (23, 17, channels), dtype=np.uint16)
    samples[0, 0] = 65535
    path = tmp_path / "deep.png"
    path.write_bytes(encode_png_16bit(samples, colour_type, filter_types=[0, 1, 2, 3, 4, 4, 3, 1]))
    loaded = read_image(path)
    colour = samples[..., :3] if channels >= 3 else np.repeat(samples[..., :1], 3, axis=-1)
    expected = srgb_decode(colour / 65535.0).astype(np.float32)
    np.testing.assert_array_equal(loaded.rgb, expected)
    assert loaded.header["bit_depth"] == 16 and loaded.rgb[0, 0, 0] == 1.0
    # Pillow, an independent decoder, agrees on the high bytes.
    with Image.open(path) as image:
        if colour_type in (2, 6):
            np.testing.assert_array_equal(np.asarray(image.convert("RGB")), colour >> 8)


def test_truncated_16bit_png_is_refused(tmp_path):
    samples = np.random.default_rng(5).integers(0, 65536, (50, 40, 3), dtype=np.uint16)
    (tmp_path / "deep.png").write_bytes(encode_png_16bit(samples, 2, [4]))
    with pytest.raises(InputFileError, match=r"truncated\.png.*truncated or corrupt"):
        read_image(truncated_copy(tmp_path / "deep.png", tmp_path))
    corrupt = bytearray((tmp_path / "deep.png").read_bytes())
    corrupt[60] ^= 0xFF  # inside the IDAT payload: the CRC no longer matches
    (tmp_path / "corrupt.png").write_bytes(bytes(corrupt))
    with pytest.raises(InputFileError, match=r"corrupt\.png.*truncated or corrupt"):
        read_image(tmp_path / "corrupt.png")


# --------------------------------------------------------------------- tone mapping and exposure
def test_tonemap_scales_clips_and_encodes():
    linear = np.array([[[0.0, 0.0031308, 0.5], [1.0, 7.0, -1.0], [np.nan, np.inf, -np.inf]]])
    encoded = tonemap_to_srgb8(linear, exposure=2.0)
    assert encoded.dtype == np.uint8 and encoded.shape == (1, 3, 3)
    expected_first = np.rint(srgb_encode(np.array([0.0, 0.0062616, 1.0])) * 255)
    np.testing.assert_array_equal(encoded[0, 0], expected_first)
    np.testing.assert_array_equal(encoded[0, 1], [255, 255, 0])
    np.testing.assert_array_equal(encoded[0, 2], [0, 255, 0])  # NaN black, +inf white


@pytest.mark.parametrize("exposure", [0.0, -1.0, math.nan, math.inf, "bright"])
def test_tonemap_refuses_bad_exposures(exposure):
    with pytest.raises(OptionError, match="exposure"):
        tonemap_to_srgb8(np.zeros((1, 1, 3)), exposure)


def test_auto_exposure_maps_the_percentile_to_the_target():
    luminance = np.linspace(0.01, 100.0, 10001)
    grey = np.repeat(luminance[None, :, None], 3, axis=2)  # grey: luminance = the value
    exposure = auto_exposure(grey, percentile=99.0, target=0.9)
    # Grey RGB = v has luminance v times the sum of the weights (1 to 4 digits).
    assert exposure * np.percentile(luminance, 99.0) * LINEAR_SRGB_LUMINANCE_WEIGHTS.sum() == pytest.approx(0.9, rel=1e-9)


def test_auto_exposure_ignores_zeros_and_nans():
    sky = np.full((10, 10, 3), 2.0)
    padded = np.zeros((30, 30, 3))
    padded[:10, :10] = sky
    padded[20:, 20:] = np.nan
    assert auto_exposure(padded) == pytest.approx(auto_exposure(sky)) == pytest.approx(0.45, rel=1e-3)
    assert auto_exposure(np.zeros((4, 4, 3))) == 1.0
    assert auto_exposure(np.full((4, 4, 3), np.nan)) == 1.0


def test_auto_exposure_refuses_bad_settings():
    with pytest.raises(OptionError, match="percentile"):
        auto_exposure(np.ones((2, 2, 3)), percentile=0.0)
    with pytest.raises(OptionError, match="target"):
        auto_exposure(np.ones((2, 2, 3)), target=-1.0)


# --------------------------------------------------------------------- EXR + preview, atomic writes
def test_hdr_and_preview_are_written_side_by_side(tmp_path):
    image = random_hdr_image(16, 32).__abs__()
    preview_path, exposure = write_hdr_and_preview(tmp_path / "render.exr", image, {"model": "rgb"})
    assert preview_path == tmp_path / "render.png" and files_in(tmp_path) == ["render.exr", "render.png"]
    assert exposure == pytest.approx(auto_exposure(image))
    loaded = read_image(tmp_path / "render.exr")
    np.testing.assert_array_equal(loaded.rgb, image)
    assert float(loaded.header[PREVIEW_EXPOSURE_KEY]) == exposure
    assert metadata_from_header(loaded.header)["model"] == "rgb"
    with Image.open(preview_path) as preview:
        np.testing.assert_array_equal(np.asarray(preview), tonemap_to_srgb8(image, exposure))

    _, fixed = write_hdr_and_preview(tmp_path / "fixed.exr", image, exposure=0.25)
    assert fixed == 0.25 and float(read_image(tmp_path / "fixed.exr").header[PREVIEW_EXPOSURE_KEY]) == 0.25


def test_hdr_and_preview_needs_an_exr_name(tmp_path):
    with pytest.raises(OptionError, match=r"render\.png.*\.exr"):
        write_hdr_and_preview(tmp_path / "render.png", np.ones((2, 2, 3)))


def test_a_failing_writer_leaves_no_file(tmp_path, monkeypatch):
    def broken_write(self, filename):
        Path(filename).write_bytes(b"half an EXR")  # as a writer interrupted halfway would
        raise RuntimeError("disk full")

    monkeypatch.setattr(image_io.OpenEXR.File, "write", broken_write)
    with pytest.raises(RuntimeError, match="disk full"):
        write_exr(tmp_path / "new.exr", np.ones((2, 2, 3)))
    assert files_in(tmp_path) == []


def test_a_failing_writer_keeps_the_previous_file(tmp_path, monkeypatch):
    write_png(tmp_path / "old.png", np.zeros((2, 2, 3), np.uint8))
    before = (tmp_path / "old.png").read_bytes()

    def broken_save(self, *arguments, **keywords):
        raise KeyboardInterrupt

    monkeypatch.setattr(Image.Image, "save", broken_save)
    with pytest.raises(KeyboardInterrupt):
        write_png(tmp_path / "old.png", np.full((2, 2, 3), 255, np.uint8))
    assert files_in(tmp_path) == ["old.png"] and (tmp_path / "old.png").read_bytes() == before


def test_write_png_refuses_bad_images(tmp_path):
    with pytest.raises(ValueError, match="NaN"):
        write_png(tmp_path / "x.png", np.full((2, 2, 3), np.nan))
    with pytest.raises(ValueError, match="uint8"):
        write_png(tmp_path / "x.png", np.zeros((2, 2, 3), np.uint16))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        write_png(tmp_path / "x.png", np.zeros((2, 2, 4), np.uint8))
    assert files_in(tmp_path) == []


# --------------------------------------------------------------------- half floats, standard attributes
def test_half_float_exr_clamps_what_half_cannot_hold_and_says_so(tmp_path):
    image = np.full((4, 6, 3), 0.25, np.float32)
    image[1, 2] = (2.0e6, 1.5e6, 7.0e4)  # a sun pixel: above half's 65504
    image[3, 5] = (65504.0, -1.0e5, 3.0)
    write_exr(tmp_path / "h.exr", image, {"model": "test"}, pixel_type="half")
    exr = OpenEXR.File(str(tmp_path / "h.exr"), separate_channels=True)
    channels = {name: channel.pixels for name, channel in exr.channels().items()}
    assert all(values.dtype == np.float16 and np.isfinite(values).all() for values in channels.values())
    np.testing.assert_array_equal([channels[c][1, 2] for c in "RGB"], [HALF_MAX] * 3)
    np.testing.assert_array_equal([channels[c][3, 5] for c in "RGB"], [HALF_MAX, -HALF_MAX, 3.0])
    assert channels["R"][0, 0] == np.float16(0.25)
    metadata = metadata_from_header(exr.header())
    assert float(metadata["half_float_clamp"]) == HALF_MAX == 65504.0
    assert int(metadata["half_float_clamped_pixels"]) == 2 and metadata["model"] == "test"


def test_float_exr_keeps_the_sun_and_has_no_clamp_attribute(tmp_path):
    image = np.full((2, 2, 3), 2.0e6, np.float32)
    write_exr(tmp_path / "f.exr", image)
    exr = OpenEXR.File(str(tmp_path / "f.exr"), separate_channels=True)
    assert exr.channels()["G"].pixels.dtype == np.float32 and exr.channels()["G"].pixels.max() == 2.0e6
    assert "half_float_clamp" not in metadata_from_header(exr.header())
    with pytest.raises(OptionError, match="pixel type 'double'"):
        write_exr(tmp_path / "d.exr", image, pixel_type="double")
    assert files_in(tmp_path) == ["f.exr"]


def test_standard_attributes_read_back_with_the_openexr_module(tmp_path):
    write_exr(tmp_path / "env.exr", np.ones((2, 4, 3)), white_luminance_cd_m2=683.0, latlong_envmap=True)
    header = OpenEXR.File(str(tmp_path / "env.exr")).header()
    np.testing.assert_allclose(header["chromaticities"], REC709_CHROMATICITIES, atol=1e-7)
    assert REC709_CHROMATICITIES[6:] == (0.3127, 0.3290)  # D65
    assert header["whiteLuminance"] == 683.0
    assert header["envmap"] == OpenEXR.ENVMAP_LATLONG
    write_exr(tmp_path / "plain.exr", np.ones((2, 4, 3)))
    plain = OpenEXR.File(str(tmp_path / "plain.exr")).header()
    assert not {"chromaticities", "whiteLuminance", "envmap"} & set(plain)
