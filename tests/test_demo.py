"""The main job end to end, at small table sizes: photo -> mask -> fit -> tables -> pictures -> report."""

import json

from app.demo import BUNDLED_PHOTO, run_demo


def test_demo_produces_the_report_and_its_pictures(tmp_path, monkeypatch):
    monkeypatch.setenv("ATMOS_WARP_CACHE", str(tmp_path / "cache"))
    index = run_demo(tmp_path / "demo", BUNDLED_PHOTO, table_size="tiny", fit_size="tiny", quiet=True, n_samples=150)
    folder = index.parent
    page = index.read_text()
    for picture in ("photo_vs_fitted.png", "fitted_sky.png", "planet_from_orbit.png", "single_vs_multiple.png", "mask.png",
                    "fitted.convergence.png", "fitted.residual.png"):
        assert (folder / picture).stat().st_size > 1000, picture
        assert picture in page
    for exr in ("fitted_sky.exr", "earth_default_sky.exr", "planet_from_orbit.exr"):
        assert (folder / exr).exists() and (folder / exr.replace(".exr", ".png")).exists()
    report = json.loads((folder / "fitted.report.json").read_text())
    assert report["loss_final"] < report["loss_initial"]
    for key in report["free"]:
        assert key in page and key in report["std_error"]
    # The fitted parameters are a parameters file the other commands read.
    from atmos_warp.parameters import AtmosphereParameters

    AtmosphereParameters.load(folder / "fitted.json")
