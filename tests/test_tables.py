"""Table files: save/load round trip with manifest, and corrupt files detected."""

import numpy as np
import pytest

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import earth
from atmos_warp.precompute import precompute_tables
from atmos_warp.tables import AtmosphereTables, table_sizes


@pytest.fixture(scope="module")
def tables():
    return precompute_tables(earth(), "tiny", orders=2)


def test_save_load_round_trip(tables, tmp_path):
    path = tmp_path / "tables.npz"
    tables.save(path)
    loaded = AtmosphereTables.load(path)
    assert loaded.parameters == tables.parameters and loaded.sizes == tables.sizes and loaded.orders == 2
    for name in ("transmittance", "scattering", "single_mie_scattering", "irradiance"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(tables, name))
    manifest = loaded.manifest()
    assert manifest["arrays"]["scattering"]["axes"] == ["r", "mu", "nu", "mu_s", "wavelength"]
    # Bruneton's 3D texture layout: depth r, height mu, width nu * MU_S + mu_s.
    r, mu, nu, mu_s, c = tables.scattering.shape
    texture = tables.scattering.reshape(r, mu, nu * mu_s, c)
    assert texture[1, 2, 3 * mu_s + 4, 0] == tables.scattering[1, 2, 3, 4, 0]


def test_corrupt_and_truncated_files_are_refused(tables, tmp_path):
    path = tmp_path / "tables.npz"
    tables.save(path)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputFileError, match="corrupt"):
        AtmosphereTables.load(truncated)
    with pytest.raises(InputFileError, match="does not exist"):
        AtmosphereTables.load(tmp_path / "none.npz")


def test_size_specifications():
    assert table_sizes("bruneton").scattering_shape == (32, 128, 8, 32)
    assert table_sizes("bruneton,scattering_nu=32").scattering_nu == 32
    with pytest.raises(OptionError, match="unknown preset"):
        table_sizes("huge")
    with pytest.raises(OptionError, match="scattering_mu = 33 must be even"):
        table_sizes("small,scattering_mu=33")
    with pytest.raises(OptionError, match="out of range"):
        table_sizes("small,scattering_r=1")
