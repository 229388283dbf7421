"""The OpenGL preview (render/preview/) against expectations computed in numpy.

Every table here is synthetic, built in the test, so the expected pixels are known:

* constant tables give closed forms: a sky pixel is tone_map(C (S P_R(nu) + M P_M(nu))), a
  ground pixel tone_map(C albedo / pi (E_sun T (n.s) + E_sky)), with C the colour matrix of the
  wavelengths, atmos_warp.spectrum.spectral_radiance_to_linear_srgb_matrix (the aerial
  perspective of constant tables is exactly transparent: T(x, p) = T / T = 1 and S - 1 S = 0);
* smoothly varying tables of odd sizes, with 5 channels (two groups of three, the second
  padded), are compared with `reference_preview_frame`, the numpy port of the shaders that
  emulates GL_LINEAR texel for texel, which catches any layout, axis order, texture-coordinate
  or channel-group mistake.

GL frames are compared within 8-bit tolerance (2 levels; llvmpipe's 8-bit texture filter
weights and float32 leave ~1), away from the shading's discontinuities (planet limb, top of the
atmosphere from space, Sun limb), where float32 and float64 may classify a ray differently.
The GL tests skip, with the reason, only when no offscreen GL context can be created.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from atmos_warp.errors import InputFileError, OptionError
from atmos_warp.parameters import earth
from atmos_warp.spectrum import spectral_radiance_to_linear_srgb_matrix
from render import preview

REPO = Path(__file__).resolve().parents[1]
TOLERANCE = 2  # 8-bit levels
#: The wavelengths of the 5-channel `varying_tables`.
FIVE_WAVELENGTHS_NM = (680.0, 610.0, 550.0, 490.0, 440.0)


@pytest.fixture(scope="module")
def gl():
    available, info = preview.gl_context_available()
    if not available:
        pytest.skip(f"no offscreen OpenGL context can be created here: {info}")
    return info


# --------------------------------------------------------------------------- synthetic tables
def constant_tables(t=(0.9, 0.7, 0.5), s=(0.02, 0.05, 0.11), m=(0.004, 0.005, 0.006), e=(0.08, 0.12, 0.2)):
    """Constant tables, Bruneton's axis order, small odd sizes."""
    def full(shape, value):
        return np.broadcast_to(np.asarray(value, np.float32), shape + (3,)).copy()

    return {
        "transmittance": full((9, 17), t),
        "scattering": full((6, 16, 5, 7), s),
        "single_mie_scattering": full((6, 16, 5, 7), m),
        "irradiance": full((5, 11), e),
    }


def varying_tables(n_channels=5):
    """Smooth, distinct variation along every axis (nonlinear, so interpolation matters), and
    different values on the ground and sky halves of the mu axis."""
    def unit(n):
        return np.linspace(0.0, 1.0, n)

    c = 1.0 + 0.25 * np.arange(n_channels)
    r_t, mu_t = np.meshgrid(unit(9), unit(17), indexing="ij")
    optical = (0.2 + 1.5 * (1.0 - mu_t) ** 2) * (1.0 - 0.6 * r_t)
    transmittance = np.exp(-optical[..., None] * (0.3 * c))
    r, mu, nu, mu_s = np.meshgrid(unit(6), unit(16), unit(5), unit(7), indexing="ij")
    ground_half = mu < 0.5
    shape = (0.3 + 0.5 * r + 0.8 * mu**2 + 0.6 * nu + 2.0 * mu_s**2) * np.where(ground_half, 0.6, 1.0)
    scattering = 0.02 * shape[..., None] / c
    mie = 0.004 * (1.0 + 0.5 * r + 0.3 * (1.0 - mu) + 0.2 * nu**2 + 0.4 * mu_s)[..., None] * c / c.max()
    r_e, mu_s_e = np.meshgrid(unit(5), unit(11), indexing="ij")
    irradiance = 0.15 * (mu_s_e**1.5 * (1.0 + 0.2 * r_e))[..., None] / c
    return {
        "transmittance": transmittance.astype(np.float32),
        "scattering": scattering.astype(np.float32),
        "single_mie_scattering": mie.astype(np.float32),
        "irradiance": irradiance.astype(np.float32),
        # per-channel values for tables whose channels are not the parameters' wavelengths
        "solar_irradiance": np.linspace(1.4, 1.9, n_channels),
        "ground_albedo": np.linspace(0.05, 0.3, n_channels),
    }


# --------------------------------------------------------------------------- closed forms
def srgb_bytes(radiance, exposure, wavelengths_nm=None):
    """The bytes of spectral `radiance` (..., C) at `wavelengths_nm` (default earth()'s): its
    linear sRGB, tone mapped and encoded as the shaders do."""
    wavelengths_nm = earth().wavelengths_nm if wavelengths_nm is None else wavelengths_nm
    matrix = spectral_radiance_to_linear_srgb_matrix(wavelengths_nm)
    colour = np.asarray(radiance, dtype=np.float64) @ matrix.T
    x = np.clip(1.0 - np.exp(-colour * exposure), 0.0, 1.0)
    encoded = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1.0 / 2.4) - 0.055)
    return np.rint(encoded * 255.0)


def pixel_direction(col, row, width, height, fov_deg, forward, up):
    """Pinhole, horizontal fov, pixel centres at +0.5 from the top-left (docs/conventions.md)."""
    forward = np.asarray(forward, float) / np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    d = f * forward + (col + 0.5 - width / 2.0) * right + (height / 2.0 - row - 0.5) * true_up
    return d / np.linalg.norm(d)


def rayleigh(nu):
    return 3.0 / (16.0 * math.pi) * (1.0 + nu * nu)


def mie(g, nu):
    return 3.0 / (8.0 * math.pi) * (1.0 - g * g) / (2.0 + g * g) * (1.0 + nu * nu) / (1.0 + g * g - 2.0 * g * nu) ** 1.5


# --------------------------------------------------------------------------- tests
def test_constant_tables_match_closed_form_from_the_ground(gl):
    params = earth()
    tables = constant_tables()
    width, height, fov, exposure = 96, 72, 90.0, 0.1
    camera = np.array([0.0, 0.0, 1000.0])
    forward = np.array([1.0, 0.0, -0.1])  # east, a little down: sky above, ground below
    sun = np.array([0.0, math.sin(math.radians(60)), math.cos(math.radians(60))])  # zenith 60, north
    image, seconds = preview.render_preview_frame(
        params, tables, camera_position_m=camera, look_at_m=camera + 1e5 * forward, fov_deg=fov,
        sun_direction=sun, width=width, height=height, exposure=exposure)
    assert image.shape == (height, width, 3) and image.dtype == np.uint8
    assert seconds > 0.0

    s, m = np.array([0.02, 0.05, 0.11]), np.array([0.004, 0.005, 0.006])
    t, e = np.array([0.9, 0.7, 0.5]), np.array([0.08, 0.12, 0.2])
    g, albedo, e_sun = params.mie_phase_g, params.array("ground_albedo"), params.array("solar_irradiance_w_m2_nm")
    R = params.bottom_radius_m
    centre = np.array([0.0, 0.0, -R])
    checked = {"sky": 0, "ground": 0}
    for col, row in [(5, 3), (48, 10), (90, 20), (30, 50), (70, 65), (10, 70)]:
        v = pixel_direction(col, row, width, height, fov, forward, (0, 0, 1))
        p = camera - centre
        b = p @ v
        disc = R * R - (p @ p - b * b)
        if disc >= 0 and -b - math.sqrt(disc) > 0:
            point = p + v * (-b - math.sqrt(disc))
            n = point / np.linalg.norm(point)
            radiance = albedo / math.pi * (e_sun * t * max(n @ sun, 0.0) + e)
            checked["ground"] += 1
        else:
            nu = v @ sun
            radiance = s * rayleigh(nu) + m * mie(g, nu)
            checked["sky"] += 1
        expected = srgb_bytes(radiance, exposure)
        assert np.all(np.abs(image[row, col].astype(int) - expected) <= TOLERANCE), (col, row, image[row, col], expected)
        assert expected.max() > 20  # a real colour, not black
    assert checked["sky"] >= 2 and checked["ground"] >= 2


def test_mu_s_axis_uses_the_exact_mapping(gl):
    """The mu_s texture coordinate of commit d9954923 (A from the distance to the top at
    mu_s_min; A = 3.49197 for the Earth defaults, docs/bruneton2017.md section 5), checked on a
    sky whose scattering is a steep ramp along mu_s only."""
    params = earth()
    n_mu_s, k = 32, 0.05
    ramp = k * np.maximum(np.arange(n_mu_s) - 10.0, 0.0)
    scattering = np.broadcast_to(ramp[None, None, None, :, None], (2, 4, 2, n_mu_s, 3)).astype(np.float32)
    tables = constant_tables(t=(1.0, 1.0, 1.0), m=(0.0, 0.0, 0.0)) | {
        "scattering": scattering.copy(), "single_mie_scattering": np.zeros_like(scattering)}
    camera, sun = np.array([0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])  # the Sun on the horizon: mu_s = 0
    image, _ = preview.render_preview_frame(
        params, tables, camera_position_m=camera, look_at_m=(0.0, 0.0, 1e4), up=(0.0, 1.0, 0.0), fov_deg=10.0,
        sun_direction=sun, width=8, height=8, exposure=0.3)
    R, Rt = params.bottom_radius_m, params.top_radius_m
    H = math.sqrt(Rt * Rt - R * R)
    a = (H - (Rt - R)) / (H - (Rt - R))  # mu_s = 0: the distance to the top is H, so a = 1
    D = -R * params.mu_s_min + math.sqrt(R * R * (params.mu_s_min**2 - 1.0) + Rt * Rt)
    A = (D - (Rt - R)) / (H - (Rt - R))
    assert A == pytest.approx(3.49197, abs=1e-5)
    x = max(1.0 - a / A, 0.0) / (1.0 + a)
    v = pixel_direction(4, 4, 8, 8, 10.0, (0, 0, 1), (0, 1, 0))
    expected = srgb_bytes(rayleigh(v @ sun) * k * max(x * (n_mu_s - 1) - 10.0, 0.0) * np.ones(3), 0.3)
    assert np.all(np.abs(image[4, 4].astype(int) - expected) <= TOLERANCE), (image[4, 4], expected)
    old_a = -2.0 * params.mu_s_min * R / (H - (Rt - R))  # the mapping before d9954923
    old_x = max(1.0 - a / old_a, 0.0) / (1.0 + a)
    old = srgb_bytes(rayleigh(v @ sun) * k * max(old_x * (n_mu_s - 1) - 10.0, 0.0) * np.ones(3), 0.3)
    assert np.abs(old - expected).max() > 3 * TOLERANCE  # the test can tell the two apart


def test_sun_disc_is_drawn_and_attenuated_by_transmittance(gl):
    params = earth()
    camera = np.array([0.0, 0.0, 10.0])
    sun = preview.sun_direction_from_angles(45.0, 30.0)
    image, _ = preview.render_preview_frame(
        params, constant_tables(), camera_position_m=camera, look_at_m=camera + 1e5 * sun, fov_deg=5.0,
        sun_direction=sun, width=64, height=48)
    # The disc (0.27 deg across 5 deg: ~7 pixels) is far brighter than the sky around it.
    assert np.all(image[24, 32] == 255)
    assert np.all(image[2, 2] < 200)
    # With zero transmittance the Sun disappears: only the sky remains, its closed form.
    dark = constant_tables(t=(0.0, 0.0, 0.0))
    image, _ = preview.render_preview_frame(
        params, dark, camera_position_m=camera, look_at_m=camera + 1e5 * sun, fov_deg=5.0,
        sun_direction=sun, width=64, height=48)
    s, m = np.array([0.02, 0.05, 0.11]), np.array([0.004, 0.005, 0.006])
    for col, row in [(32, 24), (2, 2)]:
        nu = pixel_direction(col, row, 64, 48, 5.0, sun, (0, 0, 1)) @ sun
        expected = srgb_bytes(s * rayleigh(nu) + m * mie(params.mie_phase_g, nu), preview.DEFAULT_EXPOSURE)
        assert np.all(np.abs(image[row, col].astype(int) - expected) <= TOLERANCE), (col, row, image[row, col], expected)


@pytest.mark.parametrize("view", ["ground", "space", "high"])
def test_varying_tables_match_numpy_reference(gl, view):
    params = earth(FIVE_WAVELENGTHS_NM)
    tables = varying_tables()
    R = params.bottom_radius_m
    views = {
        "ground": dict(camera_position_m=(0.0, 0.0, 500.0), look_at_m=(3e4, 8e4, 1.2e4), fov_deg=100.0,
                       sun_direction=preview.sun_direction_from_angles(70.0, 20.0)),
        "space": dict(camera_position_m=(0.0, -2.2 * R, -0.3 * R), look_at_m=(0.0, 0.0, -R), fov_deg=60.0,
                      sun_direction=preview.sun_direction_from_angles(80.0, 200.0)),
        "high": dict(camera_position_m=(0.0, 0.0, 40e3), look_at_m=(1e6, 0.0, -1e5), fov_deg=70.0,
                     sun_direction=preview.sun_direction_from_angles(93.0, 90.0)),  # sun just set
    }[view]
    kwargs = dict(width=120, height=90, exposure=0.06, **views)
    image, _ = preview.render_preview_frame(params, tables, **kwargs)
    reference = preview.reference_preview_frame(params, tables, **kwargs)
    assert image.shape == reference.image.shape == (90, 120, 3)
    assert reference.stable.mean() > 0.8
    difference = np.abs(image.astype(int) - reference.image.astype(int)).max(axis=-1)
    worst = np.unravel_index(np.argmax(np.where(reference.stable, difference, -1)), difference.shape)
    assert difference[reference.stable].max() <= TOLERANCE, (
        f"pixel (row, col) {worst}: GL {image[worst]} vs numpy {reference.image[worst]}")
    # The view is not trivially uniform: the expectation has real structure.
    assert reference.image.std() > 5.0


def test_the_order_of_the_wavelengths_does_not_change_the_colours(gl):
    """The same atmosphere with its wavelengths (and the tables' channels) listed in another
    order gives the same frame: the colour comes from the wavelengths, not from the channel
    positions (a preview that showed channels 0, 1, 2 as R, G, B would swap colours here)."""
    order = [3, 0, 4, 2, 1]
    tables = varying_tables()
    reordered = {key: np.ascontiguousarray(value[..., order]) for key, value in tables.items()}
    view = dict(camera_position_m=(0.0, 0.0, 500.0), look_at_m=(3e4, 8e4, 1.2e4), fov_deg=100.0,
                sun_direction=preview.sun_direction_from_angles(70.0, 20.0), exposure=0.06, width=60, height=45)
    image, _ = preview.render_preview_frame(earth(FIVE_WAVELENGTHS_NM), tables, **view)
    listed_otherwise = earth(tuple(FIVE_WAVELENGTHS_NM[i] for i in order))
    same, _ = preview.render_preview_frame(listed_otherwise, reordered, **view)
    assert np.abs(image.astype(int) - same.astype(int)).max() <= 1  # float32 sums in another order
    # The tables' channels without their wavelengths would not do: the colours change.
    wrong, _ = preview.render_preview_frame(listed_otherwise, tables, **view)
    assert np.abs(image.astype(int) - wrong.astype(int)).max() > 10 * TOLERANCE


def test_an_explicit_colour_matrix_replaces_the_wavelengths_colour(gl):
    """colour_matrix (3, C) for tables whose channels are not the parameters' wavelengths: here
    channels 4, 2, 0 of five shown as red, green and blue, against the numpy reference."""
    params = earth()  # 3 wavelengths; the tables have 5 channels and carry their Sun and albedo
    selection = np.zeros((3, 5))
    selection[[0, 1, 2], [4, 2, 0]] = 1.0
    kwargs = dict(camera_position_m=(0.0, 0.0, 500.0), look_at_m=(3e4, 8e4, 1.2e4), fov_deg=100.0,
                  sun_direction=preview.sun_direction_from_angles(70.0, 20.0), exposure=6.0, width=60, height=45,
                  colour_matrix=selection)
    image, _ = preview.render_preview_frame(params, varying_tables(), **kwargs)
    reference = preview.reference_preview_frame(params, varying_tables(), **kwargs)
    np.testing.assert_allclose(reference.linear_srgb, reference.radiance[..., [4, 2, 0]], rtol=1e-12)
    difference = np.abs(image.astype(int) - reference.image.astype(int)).max(axis=-1)
    assert difference[reference.stable].max() <= TOLERANCE
    assert reference.image.std() > 5.0


def test_view_from_space_shows_the_planet_disc(gl):
    params = earth()
    R = params.bottom_radius_m
    image, _ = preview.render_preview_frame(
        params, constant_tables(),
        camera_position_m=(0.0, -4.0 * R, -R), look_at_m=(0.0, 0.0, -R), fov_deg=40.0,
        sun_direction=(0.0, -0.6, 0.8), width=80, height=60)
    assert image.shape == (60, 80, 3)
    centre, corner = image[30, 40].astype(int), image[0, 0].astype(int)
    assert np.abs(centre - corner).max() > 30
    assert np.all(corner == 0)  # empty space, no Sun there


def test_frame_has_requested_size_and_renderer_reuse(gl):
    params = earth()
    with preview.PreviewRenderer(params, constant_tables(), width=50, height=30) as renderer:
        view = dict(camera_position_m=(0, 0, 100), look_at_m=(1e4, 0, 0), fov_deg=60, sun_direction=(0, 0, 1))
        first = renderer.render(**view)
        assert first.shape == (30, 50, 3) and first.dtype == np.uint8
        renderer.set_tables(params, constant_tables(s=(0.1, 0.1, 0.1)))
        second = renderer.render(**view)
        assert not np.array_equal(first, second)  # new tables were uploaded
        assert "RENDERER" in renderer.gl_info()


def test_frame_rate_is_positive(gl):
    fps = preview.preview_frame_rate(earth(), constant_tables(), n_frames=2, width=64, height=48)
    assert fps > 0.0
    fps = preview.preview_frame_rate(earth(), constant_tables(), n_frames=2, width=64, height=48, render_scale=0.5)
    assert fps > 0.0


def test_render_scale_shades_fewer_pixels_and_upscales_bilinearly(gl):
    """render_scale 0.5: the frame is the numpy expectation at half the size (same field of
    view), upscaled with GL_LINEAR to the output size: each output pixel centre (x + 0.5) / W
    samples the internal image at the same texture coordinate."""
    params = earth(FIVE_WAVELENGTHS_NM)
    tables = varying_tables()
    width, height, scale = 120, 90, 0.5
    view = dict(camera_position_m=(0.0, 0.0, 500.0), look_at_m=(3e4, 8e4, 1.2e4), fov_deg=100.0,
                sun_direction=preview.sun_direction_from_angles(70.0, 20.0), exposure=0.06)
    image, _ = preview.render_preview_frame(params, tables, width=width, height=height, render_scale=scale, **view)
    assert image.shape == (height, width, 3)
    inner_width, inner_height = preview.internal_size(width, height, scale)
    assert (inner_width, inner_height) == (60, 45)
    inner = preview.reference_preview_frame(params, tables, width=inner_width, height=inner_height, **view)
    # GL_LINEAR of the 8-bit internal image at the output pixel centres (row 0 at the top: the
    # texture's v runs bottom-up, the same linear map flipped).
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    upscaled = preview.sample_texture_2d(inner.image.astype(np.float64), uu, vv)
    stable = preview.sample_texture_2d(inner.stable[..., None].astype(np.float64), uu, vv)[..., 0] == 1.0
    assert stable.mean() > 0.8
    expected = np.rint(upscaled)
    difference = np.abs(image.astype(int) - expected).max(axis=-1)
    assert difference[stable].max() <= TOLERANCE + 1, difference[stable].max()  # + the second rounding
    # And it is not the full-resolution frame: the upscaling is really there.
    full = preview.reference_preview_frame(params, tables, width=width, height=height, **view)
    assert np.abs(image.astype(int) - full.image.astype(int)).max() > TOLERANCE + 1


def test_render_scale_one_is_the_full_frame(gl):
    """render_scale 1 (the default of offscreen frames) shades every pixel: the frame equals the
    default one exactly, and a renderer's own scale is overridden per frame."""
    params = earth(FIVE_WAVELENGTHS_NM)
    view = dict(camera_position_m=(0, 0, 100), look_at_m=(1e4, 0, 0), fov_deg=60, sun_direction=(0, 0.5, 0.87))
    with preview.PreviewRenderer(params, varying_tables(), width=48, height=36, render_scale=0.5) as renderer:
        assert renderer.render_scale == 0.5
        half = renderer.render(**view)
        full = renderer.render(render_scale=1.0, **view)
    default, _ = preview.render_preview_frame(params, varying_tables(), width=48, height=36, **view)
    np.testing.assert_array_equal(full, default)
    assert not np.array_equal(half, full)


def test_render_scale_is_checked():
    for bad in (0.0, -0.5, 1.5, float("nan"), "half"):
        with pytest.raises(OptionError, match="render_scale"):
            preview.checked_render_scale(bad)
    assert preview.internal_size(800, 600, 0.5) == (400, 300)
    assert preview.internal_size(801, 601, 0.5) == (400, 300)  # round half to even, at least 1 pixel
    assert preview.internal_size(3, 2, 0.1) == (1, 1)


def test_closing_one_renderer_leaves_the_others_working(gl):
    """All EGL contexts of a process share one EGL display; closing a renderer must not
    terminate it (pyrender's own EGLPlatform does), so the other renderers keep rendering."""
    params = earth()
    view = dict(camera_position_m=(0, 0, 100), look_at_m=(1e4, 0, 0), fov_deg=60, sun_direction=(0, 0.5, 0.87))
    first = preview.PreviewRenderer(params, constant_tables(), width=40, height=30)
    second = preview.PreviewRenderer(earth(FIVE_WAVELENGTHS_NM), varying_tables(), width=40, height=30)
    try:
        first_frame, second_frame = first.render(**view), second.render(**view)
        assert not np.array_equal(first_frame, second_frame)  # each renderer has its own tables
        first.close()
        with pytest.raises(RuntimeError, match="closed"):
            first.render(**view)
        np.testing.assert_array_equal(second.render(**view), second_frame)
        # Opening and closing others (and probing for GL) leaves it working too.
        available, _ = preview.gl_context_available()
        assert available
        with preview.PreviewRenderer(params, constant_tables(), width=40, height=30) as third:
            np.testing.assert_array_equal(third.render(**view), first_frame)
        np.testing.assert_array_equal(second.render(**view), second_frame)
        assert "RENDERER" in second.gl_info()
    finally:
        first.close()
        second.close()
    second.close()  # closing twice is harmless


def test_bad_inputs_are_explained():
    tables = constant_tables()
    with pytest.raises(InputFileError, match="irradiance"):
        preview.prepare_tables({k: v for k, v in tables.items() if k != "irradiance"})
    with pytest.raises(InputFileError, match="5 axes"):
        preview.prepare_tables(tables | {"scattering": tables["scattering"].reshape(6, 16, 35, 3)})
    with pytest.raises(OptionError, match=r"colour_matrix has shape \(3, 2\); give .* \(3, 3\)"):
        preview.preview_atmosphere(earth(), tables, colour_matrix=np.ones((3, 2)))
    with pytest.raises(OptionError, match="solar_irradiance"):  # 5 channels, 3 wavelengths, no per-channel values
        five = {k: v for k, v in varying_tables().items() if k not in ("solar_irradiance", "ground_albedo")}
        preview.preview_atmosphere(earth(), five)
    with pytest.raises(OptionError, match=r"colour is unknown: pass colour_matrix of shape \(3, 5\)"):
        preview.preview_atmosphere(earth(), varying_tables())  # the Sun and albedo per channel, but no colour
    with pytest.raises(OptionError, match="parallel"):
        preview.look_at_pose((0, 0, 0), (0, 0, 10), up=(0, 0, 1))


def test_pixel_directions_follow_the_conventions():
    directions = preview.pinhole_view_directions((0, 0, 0), (0, 10, 0), (0, 0, 1), 90.0, 4, 2)
    # Looking north with a 90 deg horizontal fov: the left edge is north-west, top rows look up.
    assert directions.shape == (2, 4, 3)
    assert directions[0, 0, 0] < 0 and directions[0, 0, 2] > 0  # top-left: west and up
    assert directions[1, 3, 0] > 0 and directions[1, 3, 2] < 0  # bottom-right: east and down
    for col in range(4):
        np.testing.assert_allclose(directions[:, col],
                                   [pixel_direction(col, row, 4, 2, 90.0, (0, 1, 0), (0, 0, 1)) for row in range(2)])


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run is not installed (apt package xvfb)")
def test_viewer_runs_under_xvfb(tmp_path):
    """The interactive window in a fresh process (no EGL there), scripted: keys and a drag."""
    params = earth()
    params.save(tmp_path / "params.json")
    np.savez(tmp_path / "tables.npz", **constant_tables())
    script = textwrap.dedent(f"""
        import json, sys
        import numpy as np
        sys.path.insert(0, {str(REPO)!r})
        from render import preview
        calls = []
        def reload_tables(params):
            calls.append(params.bottom_radius_m)
            return dict(np.load({str(tmp_path / 'tables.npz')!r}))
        def script(viewer):
            import pyglet
            key, mouse = pyglet.window.key, pyglet.window.mouse
            for symbol in (key.LEFT, key.LEFT, key.UP, key.PLUS, key.P):
                viewer.dispatch_event("on_key_press", symbol, 0)
            viewer.dispatch_event("on_mouse_press", 100, 100, mouse.LEFT, 0)
            viewer.dispatch_event("on_mouse_drag", 180, 120, 80, 20, mouse.LEFT, 0)
            viewer.dispatch_event("on_mouse_release", 180, 120, mouse.LEFT, 0)
        result = preview.run_viewer({str(tmp_path / 'params.json')!r}, reload_tables, width=160, height=120,
                                    sun_zenith_deg=60.0, sun_azimuth_deg=135.0, close_after_s=2.5,
                                    screenshot_path={str(tmp_path / 'shot.png')!r}, on_start=script,
                                    report=lambda message: None)
        result["calls"] = len(calls)
        print("RESULT", json.dumps(result))
    """)
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    completed = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 640x480x24", sys.executable, "-c", script],
                               capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    lines = [line for line in completed.stdout.splitlines() if line.startswith("RESULT ")]
    assert completed.returncode == 0 and lines, completed.stderr[-3000:]
    result = json.loads(lines[-1][len("RESULT "):])
    assert result["calls"] == 2 and result["reloads"] == 1  # at start, and on p
    assert result["sun_azimuth_deg"] == pytest.approx(125.0) and result["sun_zenith_deg"] == pytest.approx(58.0)
    assert result["exposure"] == pytest.approx(0.125)
    assert result["frames"] >= 1
    start = np.array([0.0, -0.94, 0.34]) * 2.5 * params.bottom_radius_m + np.array([0.0, 0.0, -params.bottom_radius_m])
    assert np.linalg.norm(np.array(result["camera_position_m"]) - start) > 1e5  # the drag orbited the camera
    from PIL import Image

    shot = np.asarray(Image.open(tmp_path / "shot.png"))
    assert shot.shape == (120, 160, 3) and shot.max() > 50  # the planet is there


def test_camera_below_the_ground_is_refused(gl):
    with preview.PreviewRenderer(earth(), constant_tables(), width=16, height=12) as renderer:
        with pytest.raises(OptionError, match="below the ground"):
            renderer.render(camera_position_m=(0, 0, -10), look_at_m=(1e4, 0, 0), fov_deg=60, sun_direction=(0, 0, 1))
