"""Tests of the atmosphere fit: the model's transforms and colours, its exact gradient, parameter
recovery from our own renderings, the Kider 2014 measurements, failure reporting, the outputs.

The default run takes about two minutes on two cores: the recovery fit (~40 s) and the Kider
fit (~60 s) dominate. The check of the standard-error approximation against exact per-residual
Gauss-Newton rows takes a few minutes more and is marked slow.
"""

from __future__ import annotations

import json
import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atmos_warp.errors import OptionError
from atmos_warp.lookups import TableLookup
from atmos_warp.parameters import AtmosphereParameters, earth
from atmos_warp.precompute import precompute_tables
from atmos_warp.spectrum import spectral_radiance_to_linear_srgb_matrix
from fit.model import (
    DEFAULT_FREE,
    FitError,
    ParameterTransform,
    SkyModel,
    WarpSkyRadiance,
    parameters_at_wavelengths,
    parse_free_parameters,
)
from fit.report import output_paths, physical_summary, write_fit_outputs
from fit.samples import SkySamples
from fit.solve import (
    evaluate_loss,
    evaluate_loss_and_gradient,
    evaluate_summary,
    fit_atmosphere,
    projected_information,
)

KIDER_SAMPLES = "/work/shared/data/kider2014/samples_2013-09-24.csv"
RECOVERY_FREE = ["rayleigh_scale_height_m", "mie_scale_height_m", "mie_scattering_per_m", "mie_extinction_per_m", "mie_phase_g"]


# ----------------------------------------------------------------------------------------------
# Synthetic skies


def recovery_truth() -> AtmosphereParameters:
    """The atmosphere the recovery test renders: H_R 7500 m, H_M 1600 m, twice Earth's aerosol, g 0.75."""
    p = earth()
    return p.replace(
        rayleigh_scale_height_m=7500.0,
        mie_scale_height_m=1600.0,
        mie_scattering_per_m=[2 * v for v in p.mie_scattering_per_m],
        mie_extinction_per_m=[2 * v for v in p.mie_extinction_per_m],
        mie_phase_g=0.75,
    )


def sky_geometry(sun_zeniths_deg, view_zeniths_deg=None, azimuths_deg=None, sun_margin_deg=5.0):
    """Views on a grid (every sun zenith is one group), without those within `sun_margin_deg` of the sun."""
    view_zeniths = list(np.arange(2, 90, 8)) + [86, 88.5] if view_zeniths_deg is None else view_zeniths_deg
    azimuths = np.arange(0, 181, 20) if azimuths_deg is None else azimuths_deg
    rows = []
    for group, sun in enumerate(sun_zeniths_deg):
        for view in view_zeniths:
            for azimuth in azimuths:
                cosine = (np.cos(np.radians(view)) * np.cos(np.radians(sun))
                          + np.sin(np.radians(view)) * np.sin(np.radians(sun)) * np.cos(np.radians(azimuth)))
                if np.degrees(np.arccos(np.clip(cosine, -1, 1))) >= sun_margin_deg:
                    rows.append((view, azimuth, sun, group))
    return np.array(rows, dtype=np.float64)


def rendered_samples(truth, geometry, sizes="small", noise=0.0, exposure_spread=0.0, rgb=False, seed=0) -> SkySamples:
    """Samples of our own tables: radiance (or linear sRGB) x a random exposure per group x lognormal noise."""
    rng = np.random.default_rng(seed)
    view, azimuth, sun, group = geometry.T
    group = group.astype(int)
    lookup = TableLookup(precompute_tables(truth, sizes))
    radiance, _ = lookup.sky_radiance(0.0, np.radians(view), np.radians(sun), np.radians(azimuth))
    values = radiance @ spectral_radiance_to_linear_srgb_matrix(truth.wavelengths_nm).T if rgb else radiance
    exposure = np.exp(rng.normal(0.0, exposure_spread, group.max() + 1))[group]
    values = values * exposure[:, None] * np.exp(rng.normal(0.0, noise, values.shape))
    channels = ("R", "G", "B") if rgb else tuple(f"L_{int(w)}" for w in truth.wavelengths_nm)
    return SkySamples(view_zenith_deg=view, azimuth_deg=azimuth, sun_zenith_deg=sun, altitude_m=0.0, weight=1.0,
                      values=values, channels=channels, group=group)


@pytest.fixture(scope="module")
def recovery_samples() -> SkySamples:
    # Six suns from high to the horizon (one exposure each), 13 view zeniths down to 88.5 deg,
    # 10 azimuths: 769 samples x 3 wavelengths. Low sun and horizon views separate the scale
    # heights from the coefficients; the colour ratios fix H_R despite the unknown exposures.
    return rendered_samples(recovery_truth(), sky_geometry((20, 45, 65, 78, 85, 89)), "small",
                            noise=0.01, exposure_spread=0.5, seed=1)


# ----------------------------------------------------------------------------------------------
# The model: names, transforms, wavelengths, colours, exposure


def test_free_parameter_names_parse_and_bad_ones_are_refused():
    parsed = parse_free_parameters(["mie_phase_g", "mie_extinction_per_m[*]", "ground_albedo"])
    assert [p.name for p in parsed] == ["mie_phase_g", "mie_extinction_per_m[*]", "ground_albedo"]
    assert parsed[1].per_wavelength_values and not parsed[2].per_wavelength_values
    assert [p.key for p in parse_free_parameters("rayleigh_scale_height_m, mie_phase_g")] == ["rayleigh_scale_height_m", "mie_phase_g"]
    for bad, words in [(["bottom_radius_m"], "not valid"), (["mie_phase_g[*]"], "single number"),
                       (["ground_albedo", "ground_albedo[*]"], "named twice"), ([], "at least one")]:
        with pytest.raises(OptionError, match=words):
            parse_free_parameters(bad)


def test_transforms_start_at_the_initial_values_and_stay_physical():
    initial = earth()
    names = [*DEFAULT_FREE[:3], "mie_extinction_per_m[*]", *DEFAULT_FREE[4:]]
    transform = ParameterTransform(initial, parse_free_parameters(names))
    assert transform.size == len(DEFAULT_FREE) + 2
    values = transform.values(jnp.zeros(transform.size))
    for key, value in values.items():
        np.testing.assert_allclose(np.asarray(value), initial.array(key) if np.ndim(value) else getattr(initial, key), rtol=1e-5)
    rng = np.random.default_rng(0)
    for _ in range(50):
        theta = rng.normal(0.0, 3.0, transform.size)
        values = {k: np.asarray(v) for k, v in transform.values(jnp.asarray(theta)).items()}
        assert np.all(values["mie_scattering_per_m"] <= values["mie_extinction_per_m"] * (1 + 1e-12))
        assert np.all(values["mie_scattering_per_m"] > 0)
        assert -0.99 < float(values["mie_phase_g"]) < 0.99
        assert np.all((values["ground_albedo"] > 0) & (values["ground_albedo"] < 1))
        assert values["rayleigh_scale_height_m"] > 0


def test_extinction_alone_keeps_scattering_below_it():
    transform = ParameterTransform(earth(), parse_free_parameters(["mie_extinction_per_m"]))
    values = transform.values(jnp.array([-20.0]))  # a huge decrease: extinction tends to the scattering
    assert np.all(np.asarray(values["mie_extinction_per_m"]) >= np.asarray(values["mie_scattering_per_m"]))
    np.testing.assert_allclose(values["mie_scattering_per_m"], earth().mie_scattering_per_m)


def test_parameters_at_other_wavelengths():
    p = earth()
    reordered = parameters_at_wavelengths(p, [440.0, 680.0, 550.0])
    assert reordered.wavelengths_nm == (440.0, 680.0, 550.0)
    assert reordered.rayleigh_scattering_per_m == (p.rayleigh_scattering_per_m[2], p.rayleigh_scattering_per_m[0], p.rayleigh_scattering_per_m[1])
    between = parameters_at_wavelengths(p, [500.0, 400.0, 700.0])
    np.testing.assert_allclose(between.rayleigh_scattering_per_m, earth([500.0, 400.0, 700.0]).rayleigh_scattering_per_m, rtol=1e-10)
    assert all(s <= e for s, e in zip(between.mie_scattering_per_m, between.mie_extinction_per_m))


def test_exposure_is_solved_in_closed_form_and_rgb_goes_through_the_colour_matrix():
    truth = earth()
    geometry = sky_geometry((30, 70), view_zeniths_deg=[10, 40, 70, 85], azimuths_deg=[0, 90, 180])
    spectral = rendered_samples(truth, geometry, "tiny", exposure_spread=1.0, seed=3)
    summary = evaluate_summary(spectral, truth, relative=True, sizes="tiny")
    assert summary.loss < 1e-10
    rng = np.random.default_rng(3)
    expected = np.exp(rng.normal(0.0, 1.0, 2))
    np.testing.assert_allclose(summary.exposure[:, 0], expected, rtol=1e-5)
    absolute = evaluate_summary(spectral, truth, relative=False, sizes="tiny")
    assert absolute.loss > 1e-3  # without the exposure the scales do not match
    rgb = rendered_samples(truth, geometry, "tiny", rgb=True)
    rgb_summary = evaluate_summary(rgb, truth, relative=False, sizes="tiny")
    assert rgb_summary.loss < 1e-10
    assert max(rgb_summary.rel_rms.values()) < 1e-5
    white = evaluate_summary(rendered_samples(truth, geometry, "tiny", rgb=True, exposure_spread=0.7, seed=4), truth,
                             relative=True, sizes="tiny", white_balance=True)
    assert white.exposure.shape == (2, 3) and white.loss < 1e-10


# ----------------------------------------------------------------------------------------------
# (2) The gradient of the loss against central finite differences (float64 tables)


def _perturbed(parameters: AtmosphereParameters, name: str, step: float) -> AtmosphereParameters:
    key = name.removesuffix("[*]")
    value = parameters.to_dict()[key]
    if isinstance(value, list):
        return parameters.replace(**{key: [v * (1.0 + step) for v in value]})
    return parameters.replace(**{key: value + step})


@pytest.mark.parametrize("rgb, relative", [(True, True), (False, False)])
def test_evaluate_gradient_matches_central_finite_differences(rgb, relative):
    truth = recovery_truth()
    geometry = sky_geometry((35, 80), view_zeniths_deg=[5, 30, 60, 80, 87], azimuths_deg=[0, 60, 120, 180])
    samples = rendered_samples(truth, geometry, "tiny", noise=0.05, exposure_spread=0.3, rgb=rgb, seed=5)
    start = earth().replace(ground_albedo=0.2)
    free = ["rayleigh_scale_height_m", "mie_scale_height_m", "mie_scattering_per_m", "mie_extinction_per_m[*]",
            "mie_phase_g", "ground_albedo"]
    options = dict(relative=relative, sizes="tiny", precision="float64")
    loss, gradient = evaluate_loss_and_gradient(samples, start, free, **options)
    json.dumps(gradient)  # plain numbers, as the CLI prints them
    assert loss == pytest.approx(evaluate_loss(samples, start, **options), rel=1e-12)
    steps = {"rayleigh_scale_height_m": 1.0, "mie_scale_height_m": 0.5, "mie_phase_g": 1e-4}
    for name in free:
        if name.endswith("[*]"):
            key = name[:-3]
            values = start.to_dict()[key]
            for index in range(len(values)):
                def at(sign):
                    changed = list(values)
                    changed[index] *= 1.0 + sign * 1e-4
                    return evaluate_loss(samples, start.replace(**{key: changed}), **options)
                numeric = (at(1) - at(-1)) / (2e-4 * values[index])
                assert gradient[name][index] == pytest.approx(numeric, rel=1e-3), (name, index)
        elif name in steps:
            h = steps[name]
            numeric = (evaluate_loss(samples, _perturbed(start, name, h), **options)
                       - evaluate_loss(samples, _perturbed(start, name, -h), **options)) / (2 * h)
            assert gradient[name] == pytest.approx(numeric, rel=1e-3), name
        else:  # one multiplier m on the list: dloss/dm at m = 1
            numeric = (evaluate_loss(samples, _perturbed(start, name, 1e-4), **options)
                       - evaluate_loss(samples, _perturbed(start, name, -1e-4), **options)) / 2e-4
            assert gradient[name] == pytest.approx(numeric, rel=1e-3), name


# ----------------------------------------------------------------------------------------------
# (1) Parameter recovery with unknown exposures


def test_parameter_recovery_from_our_own_tables(recovery_samples):
    truth = recovery_truth()
    steps = []
    result = fit_atmosphere(recovery_samples, earth(), RECOVERY_FREE, relative=True,
                            progress=lambda step, loss, seconds: steps.append((step, loss, seconds)))
    fitted = result.parameters
    print(f"\nrecovery: {result.message}; {result.wall_s:.1f} s; rel RMS {result.rel_rms_initial} -> {result.rel_rms_final}")
    print("recovery: fitted", json.dumps(result.fitted_values), "std", json.dumps(result.std_error))
    assert result.converged, result.message
    assert abs(fitted.rayleigh_scale_height_m / 7500.0 - 1) < 0.02
    assert abs(fitted.mie_scale_height_m / 1600.0 - 1) < 0.05
    assert abs(fitted.mie_scattering_per_m[1] / truth.mie_scattering_per_m[1] - 1) < 0.05
    assert abs(fitted.mie_phase_g - 0.75) < 0.02
    assert all(0.008 < v < 0.012 for v in result.rel_rms_final.values())  # the 1 % noise, no more
    assert result.loss_final < 0.05 * result.loss_initial
    assert len(steps) == len(result.history) and steps[-1][0] == len(steps)
    # The standard errors are finite and the true values lie within a few of them.
    for name, true_value in [("rayleigh_scale_height_m", 7500.0), ("mie_scale_height_m", 1600.0), ("mie_phase_g", 0.75)]:
        error = result.std_error[name]
        assert 0 < error < math.inf
        assert abs(getattr(fitted, name) - true_value) < 5 * error, name
    assert result.history_stage[-1] == "final" and result.steps == result.history_stage.count("final")


# ----------------------------------------------------------------------------------------------
# (3) The Kider et al. 2014 measurements, absolute radiance


def test_kider2014_fit_reduces_the_error_of_earth_defaults(tmp_path):
    from fit.samples import read_kider2014

    samples = read_kider2014(KIDER_SAMPLES)
    assert len(set(samples.group.tolist())) == 5
    result = fit_atmosphere(samples, earth(samples.wavelengths_nm), relative=False)
    physical = physical_summary(result.parameters, result.free)
    print(f"\nkider: {result.message}; {result.wall_s:.1f} s")
    print("kider: rel RMS initial", json.dumps(result.rel_rms_initial), "final", json.dumps(result.rel_rms_final))
    print("kider: fitted", json.dumps(result.fitted_values), "std", json.dumps(result.std_error))
    print("kider: AOD 550", physical["aerosol_optical_depth_550nm"], "SSA", physical["mie_single_scattering_albedo"])
    assert result.converged, result.message
    for channel in samples.channels:
        assert result.rel_rms_final[channel] < 0.7 * result.rel_rms_initial[channel], channel
    mean_before = np.mean(list(result.rel_rms_initial.values()))
    mean_after = np.mean(list(result.rel_rms_final.values()))
    assert mean_after < 0.6 * mean_before
    assert 0.01 < physical["aerosol_optical_depth_550nm"] < 0.5  # a clear continental day
    paths = write_fit_outputs(tmp_path / "FITTED.json", result, samples)
    assert AtmosphereParameters.load(paths["parameters"]) == result.parameters
    report = json.loads(paths["report"].read_text())
    for key in ("loss_initial", "loss_final", "rel_rms_initial", "rel_rms_final", "steps", "wall_s", "free", "std_error",
                "fitted_values", "converged", "message", "conversion_method", "exposure_final",
                "aerosol_optical_depth_550nm", "angstrom_exponent"):
        assert key in report, key
    assert paths["convergence"].stat().st_size > 1000 and paths["residual"].stat().st_size > 1000


# ----------------------------------------------------------------------------------------------
# (4) Failures are reported


def test_nan_targets_raise_a_clear_error():
    geometry = dict(view_zenith_deg=[10.0, 20.0], azimuth_deg=[0.0, 90.0], sun_zenith_deg=[40.0, 40.0],
                    altitude_m=[0.0, 0.0], weight=[1.0, 1.0], channels=("L_680", "L_550", "L_440"), group=[0, 0])
    with pytest.raises(OptionError, match="not a finite number"):
        SkySamples(values=np.full((2, 3), np.nan), **geometry)
    # A samples-like table that skipped that validation is refused by the fit itself.
    duck = types.SimpleNamespace(values=np.full((2, 3), np.nan), **geometry)
    with pytest.raises(FitError, match="all 6 sample values are NaN"):
        fit_atmosphere(duck, earth(), relative=True, sizes="tiny")
    duck.values = np.array([[1.0, np.nan, 1.0], [1.0, 1.0, 1.0]])
    with pytest.raises(FitError, match=r"values\[0, 1\] \(L_550\)"):
        fit_atmosphere(duck, earth(), sizes="tiny")
    duck.values = np.zeros((2, 3))
    with pytest.raises(FitError, match="no usable sample values"):
        fit_atmosphere(duck, earth(), sizes="tiny")


def test_bad_options_raise_clear_errors():
    samples = rendered_samples(earth(), sky_geometry((40,), [20, 60], [0, 90]), "tiny")
    with pytest.raises(OptionError, match="exposure absorbs it"):
        fit_atmosphere(samples, earth(), ["solar_irradiance_w_m2_nm"], relative=True, sizes="tiny")
    with pytest.raises(OptionError, match="white_balance needs relative"):
        fit_atmosphere(samples, earth(), relative=False, white_balance=True, sizes="tiny")
    with pytest.raises(OptionError, match="max_steps"):
        fit_atmosphere(samples, earth(), max_steps=0, sizes="tiny")


def test_max_steps_1_is_not_converged():
    samples = rendered_samples(recovery_truth(), sky_geometry((40, 80), [10, 40, 70, 85], [0, 90, 180]), "tiny", exposure_spread=0.3)
    result = fit_atmosphere(samples, earth(), RECOVERY_FREE, relative=True, sizes="tiny", coarse_sizes=None, max_steps=1)
    assert not result.converged
    assert "max_steps=1" in result.message
    assert result.steps == 1 and len(result.history) == 1
    assert all(v is None for v in result.std_error.values())
    assert "did not converge" in result.std_error_method


def test_nan_radiance_during_the_fit_is_reported_not_hidden(monkeypatch):
    samples = rendered_samples(recovery_truth(), sky_geometry((40, 80), [10, 40, 70, 85], [0, 90, 180]), "tiny", exposure_spread=0.3)
    original = WarpSkyRadiance._run_forward
    start_values: dict[int, bytes] = {}

    def nan_away_from_the_start(self, values):
        key = self._cache_key(values)
        start_values.setdefault(id(self), key)
        evaluation = original(self, values)
        if key != start_values[id(self)]:
            evaluation.radiance = np.full_like(evaluation.radiance, np.nan)
            self.last_error = "test: NaN radiance injected"
        return evaluation

    monkeypatch.setattr(WarpSkyRadiance, "_run_forward", nan_away_from_the_start)
    result = fit_atmosphere(samples, earth(), RECOVERY_FREE, relative=True, sizes="tiny", coarse_sizes=None, max_steps=40)
    assert not result.converged
    assert "rejected" in result.message and "NaN radiance injected" in result.message
    for key in ("rayleigh_scale_height_m", "mie_scale_height_m", "mie_phase_g"):  # the last good point: the start
        assert getattr(result.parameters, key) == pytest.approx(getattr(earth(), key), rel=1e-12)


def test_nan_gradient_is_reported(monkeypatch):
    samples = rendered_samples(recovery_truth(), sky_geometry((40, 80), [10, 40, 70, 85], [0, 90, 180]), "tiny", exposure_spread=0.3)

    def nan_gradient(self, evaluation, cotangent):
        return tuple(np.full(shape, np.nan) for shape in self._shapes())

    monkeypatch.setattr(WarpSkyRadiance, "vjp_numpy", nan_gradient)
    result = fit_atmosphere(samples, earth(), RECOVERY_FREE, relative=True, sizes="tiny", coarse_sizes=None, max_steps=5)
    assert not result.converged
    assert "NaN" in result.message


# ----------------------------------------------------------------------------------------------
# The outputs of a photo fit (pictures with image panels), without a fit


def test_report_writes_every_output_for_a_photo(tmp_path):
    samples = rendered_samples(earth(), sky_geometry((50,), [10, 30, 50, 70, 85], [0, 45, 90, 135, 180]), "tiny", rgb=True)
    n = len(samples)
    summary = evaluate_summary(samples, earth(), relative=True, sizes="tiny")
    from fit.solve import FitResult

    result = FitResult(
        parameters=earth(), loss_initial=0.1, loss_final=summary.loss, rel_rms_initial={"R": 0.3, "G": 0.2, "B": 0.1},
        rel_rms_final=summary.rel_rms, steps=3, wall_s=1.5, free=("mie_phase_g",), std_error={"mie_phase_g": 0.01},
        history=[0.1, 0.01, 0.001], converged=True, message="test", history_stage=["coarse", "final", "final"],
        model_values_initial=samples.values * 1.2, model_values_final=summary.model_values,
        exposure_final=[float(summary.exposure[0, 0])], conversion_method="sparse-lambda-3", relative=True,
    )
    height, width = 60, 120
    rng = np.random.default_rng(0)
    photo = types.SimpleNamespace(sky_mask=np.ones((height, width), dtype=bool),
                                  sample_pixels=np.stack([rng.integers(0, width, n), rng.integers(0, height, n)], axis=1))
    paths = write_fit_outputs(tmp_path / "photo_fit.json", result, samples, photo,
                              photo_image=np.full((height, width, 3), 0.2))
    assert paths == output_paths(tmp_path / "photo_fit.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["photo_fit.json", "photo_fit.report.json", "photo_fit.convergence.png", "photo_fit.residual.png"])
    report = json.loads(paths["report"].read_text())
    assert report["conversion_method"] == "sparse-lambda-3"
    assert report["aerosol_optical_depth_550nm"] == pytest.approx(earth().mie_extinction_per_m[1] * 1200.0)
    assert report["angstrom_exponent"] == pytest.approx(0.0, abs=1e-9)
    assert report["plausibility"]["mie_phase_g"] == {
        "value": 0.8, "earth_range": [0.55, 0.9], "range_source": "asymmetry of tropospheric aerosols", "plausible": True}


def test_the_fitted_sky_of_a_photo_residual_is_the_renderers_picture_of_the_fit(tmp_path):
    """The residual figure's fitted-sky panel (model_sky_colours) is what render_image draws of the
    fitted atmosphere, times the fit's exposure; and a photo fit's figure gets its image rows."""
    from fit.photo import photo_to_samples
    from fit.report import PhotoView, model_sky_colours
    from fit.solve import FitResult
    from atmos_warp.cameras import Camera
    from render.image import render_image
    from atmos_warp.image_reading import LoadedImage

    parameters = earth().replace(mie_phase_g=0.7)
    camera = Camera("equirect", 96, 48)
    tables = precompute_tables(parameters, "tiny", 4)
    sun_zenith, sun_azimuth = 70.0, 40.0
    picture = render_image(tables, camera, sun_zenith_rad=math.radians(sun_zenith), sun_azimuth_rad=math.radians(sun_azimuth),
                           include_sun_disc=False).rgb
    photo = photo_to_samples(LoadedImage(rgb=picture, source_format="exr", nonfinite_pixels=0), camera, sun_zenith_deg=sun_zenith,
                             sun_azimuth_deg=sun_azimuth, n_samples=40)
    exposure = 2.5
    result = FitResult(
        parameters=parameters, loss_initial=0.1, loss_final=0.01, rel_rms_initial={"R": 0.3, "G": 0.2, "B": 0.1},
        rel_rms_final={"R": 0.01, "G": 0.01, "B": 0.01}, steps=1, wall_s=1.0, free=("mie_phase_g",), std_error={"mie_phase_g": 0.01},
        history=[0.1, 0.01], converged=True, message="test", history_stage=["final", "final"], sizes="tiny", orders=4,
        model_values_initial=photo.samples.values, model_values_final=photo.samples.values * exposure,
        exposure_final=[exposure], group_ids=[0], relative=True,
    )
    view = PhotoView(photo, LoadedImage(rgb=picture, source_format="exr", nonfinite_pixels=0), camera)
    rows, cols = np.nonzero(photo.sky_mask)
    fitted_sky = model_sky_colours(result, view, cols + 0.5, rows + 0.5)
    np.testing.assert_allclose(fitted_sky, exposure * picture[rows, cols], rtol=2e-3)

    paths = write_fit_outputs(tmp_path / "fit.json", result, photo.samples, photo=[(photo, view.image, camera)])
    assert paths["residual"].stat().st_size > 0


def test_plausibility_flags_what_no_clear_earth_sky_shows():
    from fit.plausibility import implausible_summary, plausibility

    free = ("rayleigh_scale_height_m", "mie_phase_g", "mie_scattering_per_m")
    e = earth()
    hazy = e.replace(mie_phase_g=0.75, mie_scale_height_m=1600.0, mie_scattering_per_m=[2 * v for v in e.mie_scattering_per_m],
                     mie_extinction_per_m=[2 * v for v in e.mie_extinction_per_m])  # AOD 0.014
    report = physical_summary(hazy, free)
    verdicts = plausibility(report, hazy, free)
    assert set(verdicts) == {"rayleigh_scale_height_m", "mie_phase_g", "aerosol_optical_depth_550nm",
                             "mie_single_scattering_albedo", "rayleigh_optical_depth_550nm"}
    assert all(entry["plausible"] for entry in verdicts.values())
    assert implausible_summary({"plausibility": verdicts}) == ""

    odd = earth().replace(rayleigh_scale_height_m=13768.0, mie_phase_g=0.53)
    verdicts = plausibility(physical_summary(odd, free), odd, free)
    assert not verdicts["rayleigh_scale_height_m"]["plausible"] and not verdicts["mie_phase_g"]["plausible"]
    line = implausible_summary({"plausibility": verdicts})
    assert "rayleigh_scale_height_m 1.377e+04 (Earth: 7000-9000)" in line and "mie_phase_g 0.53" in line
    # A value that is not a number (no extinction: no single-scattering albedo) is never plausible, and is said so.
    unknown = {"mie_single_scattering_albedo": {"value": [None, 0.9, None], "earth_range": [0.75, 1.0], "plausible": False}}
    assert implausible_summary({"plausibility": unknown}) == "mie_single_scattering_albedo n/a, 0.9, n/a (Earth: 0.75-1)"


def test_the_earth_prior_is_flat_inside_the_ranges_and_quadratic_outside():
    from fit.plausibility import PRIOR_COST, prior_penalty

    inside = {"rayleigh_scale_height_m": jnp.asarray(8000.0), "mie_phase_g": jnp.asarray(0.7), "ground_albedo": jnp.asarray([0.1, 0.3, 0.5])}
    assert float(prior_penalty(inside)) == 0.0
    assert all(float(np.max(np.abs(g))) == 0.0 for g in jax.grad(lambda v: prior_penalty(v))(inside).values())
    outside = {"rayleigh_scale_height_m": jnp.asarray(12000.0), "mie_phase_g": jnp.asarray(0.5), "ground_albedo": jnp.asarray([1e-3, 0.3, 0.5])}
    expected = PRIOR_COST * ((math.log(12000 / 9000) / 0.1) ** 2 + (0.05 / 0.05) ** 2 + (math.log(0.02 / 1e-3) / 0.1) ** 2)
    assert float(prior_penalty(outside)) == pytest.approx(expected, rel=1e-12)
    gradient = jax.grad(lambda v: prior_penalty(v))(outside)
    assert float(gradient["rayleigh_scale_height_m"]) > 0 and float(gradient["mie_phase_g"]) < 0  # back towards the range
    assert float(prior_penalty({"mie_scale_height_m": jnp.asarray(1200.0), "ozone_width_m": jnp.asarray(1.0)})) == 0.0


def test_evaluate_gradient_with_the_prior_matches_central_finite_differences():
    """Every free key outside its Earth range, so the prior's gradient adds to the data's (float64)."""
    samples = rendered_samples(recovery_truth(), sky_geometry((40, 75), [10, 40, 70, 85], [0, 90, 180]), "tiny", noise=0.02, seed=3)
    start = earth().replace(rayleigh_scale_height_m=12000.0, mie_phase_g=0.5, ground_albedo=0.01)
    free = ["rayleigh_scale_height_m", "mie_phase_g", "ground_albedo"]
    options = dict(relative=True, sizes="tiny", precision="float64", prior="earth")
    loss, gradient = evaluate_loss_and_gradient(samples, start, free, **options)
    assert loss == pytest.approx(evaluate_loss(samples, start, free=free, **options), rel=1e-12)
    for name, h in (("rayleigh_scale_height_m", 1.0), ("mie_phase_g", 1e-4), ("ground_albedo", 1e-4)):
        numeric = (evaluate_loss(samples, _perturbed(start, name, h), free=free, **options)
                   - evaluate_loss(samples, _perturbed(start, name, -h), free=free, **options)) / (2 * h)
        assert gradient[name] == pytest.approx(numeric, rel=1e-4), name


def test_the_evaluated_loss_and_gradient_include_the_prior():
    samples = rendered_samples(earth(), sky_geometry((50,), [10, 40, 70], [0, 90, 180]), "tiny")
    start = earth().replace(rayleigh_scale_height_m=12000.0)
    free = ("rayleigh_scale_height_m", "mie_phase_g")
    plain_loss, plain_gradient = evaluate_loss_and_gradient(samples, start, free, False, sizes="tiny")
    prior_loss, prior_gradient = evaluate_loss_and_gradient(samples, start, free, False, sizes="tiny", prior="earth")
    distance = math.log(12000.0 / 9000.0) / 0.1
    assert prior_loss - plain_loss == pytest.approx(0.01 * distance**2, rel=1e-6)
    d_prior_d_height = 0.01 * 2 * distance / 0.1 / 12000.0
    assert prior_gradient["rayleigh_scale_height_m"] - plain_gradient["rayleigh_scale_height_m"] == pytest.approx(d_prior_d_height, rel=1e-6)
    assert prior_gradient["mie_phase_g"] == pytest.approx(plain_gradient["mie_phase_g"], rel=1e-9)  # g 0.8 is inside
    with pytest.raises(OptionError, match="prior 'mars' is not known"):
        evaluate_loss_and_gradient(samples, start, free, False, sizes="tiny", prior="mars")


def test_an_active_prior_narrows_the_standard_errors_an_inactive_one_leaves_them():
    from fit.solve import _standard_errors, projected_information

    samples = rendered_samples(earth(), sky_geometry((40, 70), [10, 30, 50, 70, 85], [0, 60, 120, 180]), "tiny", noise=0.01)
    free = parse_free_parameters(("rayleigh_scale_height_m", "mie_phase_g"))
    errors = {}
    for height in (8000.0, 12000.0):
        start = earth().replace(rayleigh_scale_height_m=height)
        data_only = SkyModel(samples, start, free, False, sizes="tiny")
        matrix, probes, _ = projected_information(data_only, data_only.initial_theta(), None, 1, curvature=True)
        for prior in ("none", "earth"):
            model = SkyModel(samples, start, free, False, sizes="tiny", prior=prior)
            errors[height, prior] = _standard_errors(model, model.initial_theta(), None, 1, (matrix, probes, "test"))[0]
    inactive, plain = errors[8000.0, "earth"], errors[8000.0, "none"]
    assert inactive["rayleigh_scale_height_m"] == pytest.approx(plain["rayleigh_scale_height_m"], rel=1e-9)
    assert errors[12000.0, "earth"]["rayleigh_scale_height_m"] < errors[12000.0, "none"]["rayleigh_scale_height_m"]


def test_physical_summary_of_a_spectral_aerosol():
    p = earth([440.0, 550.0, 680.0])
    alpha = 1.3
    extinction = [1e-5 * (w / 550.0) ** -alpha for w in p.wavelengths_nm]
    p = p.replace(mie_extinction_per_m=extinction, mie_scattering_per_m=[0.9 * e for e in extinction])
    summary = physical_summary(p, ("mie_extinction_per_m[*]",))
    assert summary["angstrom_exponent"] == pytest.approx(alpha, rel=1e-9)
    assert summary["aerosol_optical_depth_550nm"] == pytest.approx(1e-5 * 1200.0)
    assert summary["angstrom_note"].startswith("fitted")


# ----------------------------------------------------------------------------------------------
# The projected Gauss-Newton matrix against exact per-residual rows (slow: 1 pass per residual)


@pytest.mark.slow
def test_projected_information_is_close_to_the_exact_gauss_newton_matrix(recovery_samples):
    model = SkyModel(recovery_samples, earth(), RECOVERY_FREE, True, sizes="tiny")
    theta = np.array([math.log(7505 / 8000), math.log(1615 / 1200), 0.0, math.log(8.79e-6 / 4.44e-6),
                      math.atanh(0.7504 / 0.99) - math.atanh(0.8 / 0.99)])
    projected, probes, _ = projected_information(model, theta)
    obs = model.observations
    values, values_vjp = jax.vjp(model.values_tuple, jnp.asarray(theta))
    values_np = [np.asarray(v) for v in values]
    radiance = jnp.asarray(model.warp.forward_numpy(*values_np))
    _, residual_vjp = jax.vjp(lambda r: model.residuals_of_radiance(r)[0], radiance)
    cotangents = []
    for i, c in np.argwhere(obs.usable):
        unit = np.zeros(obs.usable.shape)
        unit[i, c] = 1.0
        cotangents.append(np.asarray(residual_vjp(jnp.asarray(unit))[0]))
    physical = model.warp.many_vjps(values_np, cotangents)
    rows = np.stack([np.asarray(values_vjp(tuple(jnp.asarray(p) for p in g))[0]) for g in physical])
    exact = rows.T @ rows
    ratio = np.sqrt(np.diag(np.linalg.inv(projected)) / np.diag(np.linalg.inv(exact)))
    print("\nstd error ratio projected / exact:", ratio, "with", probes, "passes instead of", len(rows))
    assert np.all(ratio >= 1 - 1e-6)  # a lower bound of the information: errors never understated
    assert np.all(ratio < 1.1)
