"""Sky samples: the CSV round trip and every CSV error, the Kider 2014 reader, the sun's position."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from atmos_warp.errors import InputFileError, OptionError
from fit.samples import SkySamples, concatenate, read_kider2014, read_samples_csv, write_samples_csv
from atmos_warp.sun_position import sun_zenith_azimuth_deg

KIDER_SAMPLES = Path("/work/shared/data/kider2014/samples_2013-09-24.csv")
needs_kider = pytest.mark.skipif(not KIDER_SAMPLES.exists(), reason="Kider 2014 data not available")


def make_samples(count: int = 7, channels=("L_440", "L_550", "L_680"), group=0) -> SkySamples:
    """A small, irregular sample set whose numbers do not round-trip through short decimal forms."""
    rng = np.random.default_rng(3)
    return SkySamples(
        view_zenith_deg=rng.uniform(0, 180, count),
        azimuth_deg=rng.uniform(-180, 180, count),
        sun_zenith_deg=rng.uniform(0, 180, count),
        altitude_m=rng.uniform(0, 3000, count),
        weight=rng.uniform(0, 2, count),
        values=rng.uniform(0, 1, (count, len(channels))) / 3.0,
        channels=channels,
        group=np.full(count, group),
    )


def write_text(folder: Path, text: str, name: str = "samples.csv") -> Path:
    """Write a CSV text into the test folder and return its path."""
    path = folder / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("channels", [("L_440", "L_550", "L_680"), ("R", "G", "B"), ("L_532.5",)])
def test_csv_round_trip_gives_back_every_number_exactly(tmp_path, channels):
    samples = make_samples(channels=channels, group=3)
    write_samples_csv(tmp_path / "out.csv", samples)
    again = read_samples_csv(tmp_path / "out.csv")
    assert again.channels == samples.channels
    for name in ("view_zenith_deg", "azimuth_deg", "sun_zenith_deg", "altitude_m", "weight", "values", "group"):
        np.testing.assert_array_equal(getattr(again, name), getattr(samples, name), err_msg=name)
    assert again.is_rgb == (channels == ("R", "G", "B"))
    assert not list(tmp_path.glob(".*partial*")), "the atomic writer left a temporary file"


def test_csv_defaults_altitude_weight_and_group(tmp_path):
    path = write_text(tmp_path, "view_zenith_deg,azimuth_deg,sun_zenith_deg,R,G,B,comment\n10,20,30,1,2,3,hello\n")
    samples = read_samples_csv(path, group=4)
    assert samples.altitude_m.tolist() == [0.0] and samples.weight.tolist() == [1.0]
    assert samples.group.tolist() == [4] and samples.values.tolist() == [[1.0, 2.0, 3.0]]
    assert samples.wavelengths_nm is None


def test_wavelengths_of_spectral_channels():
    samples = make_samples(channels=("L_680", "L_550", "L_440"))
    assert samples.wavelengths_nm.tolist() == [680.0, 550.0, 440.0]
    assert not samples.is_rgb


def test_missing_file_is_named(tmp_path):
    with pytest.raises(InputFileError, match="nowhere.csv does not exist"):
        read_samples_csv(tmp_path / "nowhere.csv")


def test_missing_column_is_named(tmp_path):
    path = write_text(tmp_path, "view_zenith_deg,sun_zenith_deg,L_550\n10,30,0.1\n")
    with pytest.raises(InputFileError, match=r"samples.csv: missing column\(s\) azimuth_deg") as error:
        read_samples_csv(path)
    assert "\n" not in str(error.value)


def test_partial_rgb_names_the_missing_channel(tmp_path):
    path = write_text(tmp_path, "view_zenith_deg,azimuth_deg,sun_zenith_deg,R,G\n10,20,30,1,2\n")
    with pytest.raises(InputFileError, match=r"missing column\(s\) B"):
        read_samples_csv(path)


def test_non_numeric_cell_names_line_column_and_text(tmp_path):
    path = write_text(
        tmp_path, "view_zenith_deg,azimuth_deg,sun_zenith_deg,L_550\n10,20,30,0.1\n11,21,31,lots\n"
    )
    with pytest.raises(InputFileError, match=r"samples.csv line 3, column L_550: 'lots' is not a number"):
        read_samples_csv(path)


def test_header_without_rows_is_refused(tmp_path):
    path = write_text(tmp_path, "view_zenith_deg,azimuth_deg,sun_zenith_deg,L_550\n")
    with pytest.raises(InputFileError, match="no sample rows"):
        read_samples_csv(path)


def test_neither_spectral_nor_rgb_columns_is_refused(tmp_path):
    path = write_text(tmp_path, "view_zenith_deg,azimuth_deg,sun_zenith_deg,radiance\n10,20,30,0.1\n")
    with pytest.raises(InputFileError, match="neither L_<nm> columns"):
        read_samples_csv(path)


def test_both_spectral_and_rgb_columns_is_refused(tmp_path):
    path = write_text(tmp_path, "view_zenith_deg,azimuth_deg,sun_zenith_deg,L_550,R,G,B\n10,20,30,0.1,1,1,1\n")
    with pytest.raises(InputFileError, match="both spectral columns"):
        read_samples_csv(path)


@pytest.mark.parametrize(
    "row, message",
    [
        ("181,20,30,0.1", r"line 2, column view_zenith_deg: 181 is outside 0..180"),
        ("10,20,-1,0.1", r"line 2, column sun_zenith_deg: -1 is outside 0..180"),
        ("10,20,30,nan", r"line 2, column L_550: 'nan' is not a finite number"),
    ],
)
def test_out_of_range_or_non_finite_values_are_refused(tmp_path, row, message):
    path = write_text(tmp_path, f"view_zenith_deg,azimuth_deg,sun_zenith_deg,L_550\n{row}\n")
    with pytest.raises(InputFileError, match=message):
        read_samples_csv(path)


def test_negative_weight_is_refused(tmp_path):
    path = write_text(tmp_path, "view_zenith_deg,azimuth_deg,sun_zenith_deg,weight,L_550\n10,20,30,-2,0.1\n")
    with pytest.raises(InputFileError, match="column weight: -2 is negative"):
        read_samples_csv(path)


def test_construction_validates_ranges():
    with pytest.raises(OptionError, match=r"view_zenith_deg\[1\] is 190"):
        SkySamples([10, 190], [0, 0], [30, 30], 0.0, 1.0, [[1.0], [2.0]], ("L_550",), 0)
    with pytest.raises(OptionError, match="not valid"):
        SkySamples([10], [0], [30], 0.0, 1.0, [[1.0]], ("X",), 0)


def test_concatenate_renumbers_groups_and_subset_selects():
    first = make_samples(count=4, group=0)
    second = make_samples(count=3, group=0)
    joined = concatenate([first, second])
    assert joined.group.tolist() == [0, 0, 0, 0, 1, 1, 1]
    assert len(SkySamples.concatenate([joined, first])) == 11
    assert concatenate([joined, first]).groups.tolist() == [0, 1, 2]
    picked = joined.subset(joined.group == 1)
    np.testing.assert_array_equal(picked.values, second.values)
    with pytest.raises(OptionError, match="channels"):
        concatenate([first, make_samples(channels=("R", "G", "B"))])


@needs_kider
def test_kider2014_has_five_groups_and_drops_sample_zero_and_the_sun():
    samples = read_kider2014(KIDER_SAMPLES)
    assert samples.groups.tolist() == [0, 1, 2, 3, 4]
    assert samples.channels == ("L_440", "L_550", "L_680")
    # 405 samples, minus sample 0 of each of 5 scans, minus the one sample 3 degrees from the sun.
    assert len(samples) == 405 - 5 - 1
    assert np.all(samples.altitude_m == 300.0)
    # Sample 0 of the first scan looks due north (compass 0) at altitude 12.1 deg: it is gone.
    # The morning scan also loses its sample 23, 3.1 degrees from the sun.
    assert np.bincount(samples.group).tolist() == [79, 80, 80, 80, 80]
    north = np.isclose(samples.view_zenith_deg, 77.8849) & np.isclose(
        samples.azimuth_deg, ((0.0 - 99.347) + 180) % 360 - 180, atol=0.02
    )
    assert not north.any()
    # The first kept sample is sample 1: compass 348.75 minus the sun's 99.356.
    assert samples.azimuth_deg[0] == pytest.approx(348.75 - 99.356 - 360.0)
    assert samples.values[0].tolist() == [0.0509758, 0.0331639, 0.0161755]
    assert np.all(samples.values > 0)
    kept_all = read_kider2014(KIDER_SAMPLES, drop_flagged_sample0=False)
    assert len(kept_all) == 405 - 1


@needs_kider
def test_kider2014_five_nm_means_and_other_wavelengths():
    means = read_kider2014(KIDER_SAMPLES, wavelengths=(550,), use_5nm_means=True)
    assert means.channels == ("L_550",) and means.values[0, 0] == 0.0331226
    spectra = read_kider2014(KIDER_SAMPLES, wavelengths=(400, 700))
    assert spectra.wavelengths_nm.tolist() == [400.0, 700.0]
    assert spectra.values[0, 0] == pytest.approx(0.041537)
    with pytest.raises(OptionError, match="442 nm is not available"):
        read_kider2014(KIDER_SAMPLES, wavelengths=(442,))


def test_sun_position_matches_the_kider2014_readme():
    zenith, azimuth = sun_zenith_azimuth_deg("2013-09-24T07:50:00-04:00", 42.443449, -76.481962)
    assert zenith == pytest.approx(80.76, abs=0.05)
    assert azimuth == pytest.approx(99.347, abs=0.05)
    same = sun_zenith_azimuth_deg("2013-09-24T11:50:00Z", 42.443449, -76.481962)
    assert same == pytest.approx((zenith, azimuth), abs=1e-9)


@pytest.mark.parametrize(
    "time, lat, lon, message",
    [
        ("24/09/2013 07:50", 42.0, -76.0, "expected e.g. 2013-09-24T13:10:00-04:00"),
        ("2013-09-24T07:50:00", 42.0, -76.0, "has no UTC offset"),
        ("2013-09-24T07:50:00Z", 95.0, -76.0, "latitude 95.0 is out of range"),
        ("2013-09-24T07:50:00Z", 42.0, 200.0, "longitude 200.0 is out of range"),
    ],
)
def test_sun_position_refuses_bad_times_and_places(time, lat, lon, message):
    with pytest.raises(OptionError, match=message):
        sun_zenith_azimuth_deg(time, lat, lon)
