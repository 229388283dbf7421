"""The OpenGL preview (render/preview/) against the Warp image renderer (render/image.py).

Both renderers shade the same view rays with Bruneton's rendering functions from the same
precomputed tables (small Earth tables, 4 orders), so for one camera and one Sun their frames
must agree up to how each evaluates them. What is compared, like with like:

* the colours: the preview's frame is uint8 sRGB-encoded 1 - exp(-C exposure) of the linear
  sRGB C = M L of its spectral radiance L, M the colour matrix of the atmosphere's wavelengths
  (atmos_warp.spectrum.spectral_radiance_to_linear_srgb_matrix); the image renderer's
  `RenderResult.rgb` is the same conversion of its radiance, which goes through the same tone
  map and the same rounding to bytes (`preview.tone_map`, `preview.to_uint8`). Three
  atmospheres: Bruneton's Earth at 680, 550, 440 nm (every view), the same Earth with its
  wavelengths listed as 440, 680, 550 nm, and at 15 wavelengths (400 to 680 nm, five channel
  groups in the preview), each on three views (ATMOSPHERE_VIEWS);
* the same rays: `Camera('pinhole', W, H, fov, yaw, pitch, 0)` and the preview's look-at camera
  with up = +z are the same pinhole (horizontal fov, square pixels, pixel centres at +0.5, row 0
  at the top), checked below to 1e-12;
* the same Sun: the image renderer draws the disc at its true radius here
  (sun_integrated_over_pixels=False, as the preview draws it; by default it integrates the disc
  over each pixel), at E_sun / (pi alpha^2) times the transmittance, as the preview does;
* the same ground: the Lambertian sphere (ground='albedo').

The tolerance, in 8-bit levels, on the pixels away from the discontinuities of the shading:

* each frame is rounded to bytes on its own, so two renderers that agree to float precision
  still differ by 1 level wherever the exact value falls near a rounding boundary;
* llvmpipe (as GPUs) filters textures with 8-bit sub-texel weights (1/256 of a texel) and
  evaluates everything in float32, lengths in km (r ~ 6360 km resolves ~0.5 m), where the Warp
  kernel uses exact weights and float64 geometry; along the steep mu axis of the scattering
  table near the horizon this moves a value by up to another level;

so the median must be <= 1 level (it is 0), the 99th percentile <= 2 levels and the maximum
<= 6 levels (a margin for a steep texel pair). Excluded: the pixels within MARGIN_PX pixels of
the planet's limb (the horizon line seen from the ground), of the top of the atmosphere seen
from space and of the Sun's limb, where float32 and float64 can put a ray on different sides of
the edge (ground or sky, sky or space, in or out of the Sun) and the difference is the full
contrast of the edge; the test also bounds how many pixels differ by more than 6 levels over
the whole frame.

The horizon seen from the ground is then checked on its own (`test_horizon_from_10_m_...`),
with the same tolerances, on the band of pixels within MARGIN_PX of it: the preview used to
form the ray-planet discriminant R^2 - (|p|^2 - (p.v)^2) in float32 km, where the ulp of
|p|^2 ~ 4e7 km^2 is ~4 km^2, which moved the horizon by ~3e-5 rad: from 10 m the rays that miss
the ground by that much were shaded as grazing ground hits, 50 to 115 levels darker than the
Warp kernel's horizon sky, in one row of pixels. The shaders now take r^2 - R^2 = h (2R + h)
from the camera's altitude h (float64 on the CPU), which resolves the horizon to ~1e-7 rad.

Measured on llvmpipe (Mesa 22.3.6), 200x150: median 0, 99th percentile 0, maximum 1 level on
the compared pixels of every view and atmosphere, 0 in the Sun's disc, and 0 (ground views) or
1 (space) on the edge bands, the horizon included. The tolerance does catch real mistakes: the
Sun's zenith angle off by 0.5 deg in one renderer gives a 99th percentile of 21 levels at
sunset and 4 from space; showing the channels 0, 1, 2 as red, green and blue whatever their
wavelengths gives 68 (440, 680, 550 nm) and 79 (15 wavelengths) levels
(`test_channels_shown_as_red_green_blue_would_not_pass`).

The test skips, with the reason, only when no offscreen GL context can be created.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from atmos_warp.cameras import Camera
from atmos_warp.parameters import earth
from atmos_warp.precompute import precompute_tables
from render import preview
from render.image import render_image

WIDTH, HEIGHT = 200, 150
#: Pixels excluded on either side of the horizon / limb / Sun's limb (as tests/test_preview.py).
MARGIN_PX = 2.0
MEDIAN_LEVELS = 1
P99_LEVELS = 2
MAX_LEVELS = 6
#: At most this share of the whole frame (edges included) may differ by more than MAX_LEVELS.
EDGE_SHARE = 0.005
#: The ground camera: a 10 m mast (the preview's float32 km positions resolve ~0.5 m, so
#: views from less than a few metres are precision limited by design, see render/preview/).
GROUND_ALTITUDE_M = 10.0
SUN_AZIMUTH_DEG = 135.0


def _forward(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    return np.array([math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch), math.sin(pitch)])


def _ground_view(sun_zenith_deg: float, pitch_deg: float, exposure: float = preview.DEFAULT_EXPOSURE) -> dict:
    """From the ground, looking towards the Sun's azimuth with a 90 deg horizontal fov."""
    return dict(position=np.array([0.0, 0.0, GROUND_ALTITUDE_M]), yaw=SUN_AZIMUTH_DEG, pitch=pitch_deg, fov=90.0,
                sun_zenith=sun_zenith_deg, sun_azimuth=SUN_AZIMUTH_DEG, exposure=exposure)


def _space_view(sun_zenith_deg: float, sun_azimuth_deg: float) -> dict:
    """The whole planet from ~2.6 planet radii from its centre, the Sun lighting it from the side."""
    radius = earth().bottom_radius_m
    position = np.array([0.0, -2.5 * radius, -0.2 * radius])
    to_centre = np.array([0.0, 0.0, -radius]) - position
    to_centre /= np.linalg.norm(to_centre)
    return dict(position=position, yaw=math.degrees(math.atan2(to_centre[0], to_centre[1])),
                pitch=math.degrees(math.asin(to_centre[2])), fov=60.0, sun_zenith=sun_zenith_deg,
                sun_azimuth=sun_azimuth_deg, exposure=preview.DEFAULT_EXPOSURE)


VIEWS = {
    # The Sun 30 deg from the zenith, in the upper part of the image (Mie glow), sky only.
    "sun_zenith_30": _ground_view(30.0, 45.0),
    # Sky, horizon and ground with aerial perspective.
    "sun_zenith_60": _ground_view(60.0, 15.0),
    "sun_zenith_80": _ground_view(80.0, 12.0),
    # Sunset: the Sun on the horizon (mu_s = 0), red sky, the disc cut by the horizon.
    "sunset": _ground_view(90.0, 12.0),
    # Twilight: the Sun 6 deg below the horizon (the Mie term of the aerial perspective faded).
    "twilight": _ground_view(96.0, 12.0, exposure=4.0 * preview.DEFAULT_EXPOSURE),
    # The planet from space: day side, terminator, night side, the limb, empty space.
    "space": _space_view(60.0, 250.0),
}


#: The atmospheres compared: Bruneton's Earth (680, 550, 440 nm), the same with its wavelengths
#: listed in another order, and at 15 wavelengths.
ATMOSPHERES = {
    "earth": earth(),
    "earth_440_680_550": earth((440.0, 680.0, 550.0)),
    "earth_15_wavelengths": earth(tuple(float(w) for w in np.linspace(400.0, 680.0, 15))),
}
#: The views on which the other atmospheres are compared (sky, ground and aerial perspective;
#: sunset; the planet from space).
ATMOSPHERE_VIEWS = ("sun_zenith_60", "sunset", "space")


@pytest.fixture(scope="module")
def gl():
    available, info = preview.gl_context_available()
    if not available:
        pytest.skip(f"no offscreen OpenGL context can be created here: {info}")
    return info


@pytest.fixture(scope="module")
def all_tables():
    """Small tables, 4 orders, of each atmosphere, computed when first asked for."""
    computed = {}

    def tables_of(name: str):
        if name not in computed:
            computed[name] = precompute_tables(ATMOSPHERES[name], "small", 4)
        return computed[name]

    return tables_of


@pytest.fixture(scope="module")
def all_renderers(gl, all_tables):
    """One offscreen preview renderer per atmosphere for every view (WIDTH x HEIGHT), at
    render_scale 1 (every pixel shaded, the default of offscreen frames)."""
    opened = {}

    def renderer_of(name: str):
        if name not in opened:
            tables = all_tables(name)
            mapping = {key: getattr(tables, key) for key in preview.TABLE_KEYS}
            opened[name] = preview.PreviewRenderer(tables.parameters, mapping, width=WIDTH, height=HEIGHT)
        return opened[name]

    yield renderer_of
    for renderer in opened.values():
        renderer.close()


@pytest.fixture(scope="module")
def tables(all_tables):
    return all_tables("earth")


@pytest.fixture(scope="module")
def renderer(all_renderers):
    return all_renderers("earth")


def _angle_from_limb(directions: np.ndarray, position: np.ndarray, radius_m: float, bottom_radius_m: float) -> np.ndarray:
    """(H, W) angle (rad) of each pixel's ray from the limb of the sphere of `radius_m` (its
    tangent cone from `position`), the planet centre at (0, 0, -bottom_radius_m)."""
    to_centre = np.array([0.0, 0.0, -bottom_radius_m]) - position
    distance = float(np.linalg.norm(to_centre))
    angle_from_centre = np.arccos(np.clip(directions @ (to_centre / distance), -1.0, 1.0))
    return angle_from_centre - math.asin(radius_m / distance)


def _edge_free_pixels(directions: np.ndarray, position: np.ndarray, sun: np.ndarray, fov_deg: float, width: int,
                      params) -> np.ndarray:
    """(H, W) True farther than MARGIN_PX pixels (in angle) from the planet's limb, the top of
    the atmosphere's limb (both only where the camera is outside that sphere) and the Sun's limb."""
    margin = MARGIN_PX * math.radians(fov_deg) / width
    radius_m, top_radius_m = params.bottom_radius_m, params.top_radius_m
    distance = float(np.linalg.norm(np.array([0.0, 0.0, -radius_m]) - position))
    keep = np.ones(directions.shape[:2], dtype=bool)
    for sphere in (radius_m, top_radius_m):
        if distance > sphere:
            keep &= np.abs(_angle_from_limb(directions, position, sphere, radius_m)) > margin
    angle_from_sun = np.arccos(np.clip(directions @ sun, -1.0, 1.0))
    keep &= np.abs(angle_from_sun - params.sun_angular_radius_rad) > margin
    return keep


def _both_frames(renderer, tables, view: dict):
    """(preview uint8, Warp colour tone-mapped to uint8, compared-pixel mask, Warp radiance)."""
    params = tables.parameters
    width, height = renderer.width, renderer.height
    position = view["position"]
    forward = _forward(view["yaw"], view["pitch"])
    sun = preview.sun_direction_from_angles(view["sun_zenith"], view["sun_azimuth"])
    camera = Camera("pinhole", width, height, view["fov"], view["yaw"], view["pitch"], 0.0)

    # The same rays: the Warp camera and the preview's look-at camera (up = +z, no roll).
    directions, valid = camera.pixel_directions()
    directions = directions.reshape(height, width, 3)
    assert valid.all()
    np.testing.assert_allclose(
        preview.pinhole_view_directions(position, position + 1e5 * forward, (0.0, 0.0, 1.0), view["fov"], width,
                                        height), directions, atol=1e-12)

    frame = renderer.render(camera_position_m=position, look_at_m=position + 1e5 * forward,
                            up=(0.0, 0.0, 1.0), fov_deg=view["fov"], sun_direction=sun,
                            exposure=view["exposure"])
    result = render_image(tables, camera, sun_zenith_rad=math.radians(view["sun_zenith"]),
                          sun_azimuth_rad=math.radians(view["sun_azimuth"]), camera_position_m=position,
                          include_sun_disc=True, ground="albedo", sun_integrated_over_pixels=False)
    assert result.radiance.shape == (height, width, params.n_wavelengths) and result.rgb.shape == (height, width, 3)
    expected = preview.to_uint8(preview.tone_map(result.rgb, view["exposure"]))
    keep = _edge_free_pixels(directions, position, sun, view["fov"], width, params)
    return frame, expected, keep, result.radiance


def _levels(frame: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Per pixel, the largest absolute difference over the three channels, in 8-bit levels."""
    return np.abs(frame.astype(np.int64) - expected.astype(np.int64)).max(axis=-1)


COMPARED = [("earth", name) for name in VIEWS] + [
    (atmosphere, name) for atmosphere in ATMOSPHERES if atmosphere != "earth" for name in ATMOSPHERE_VIEWS]


@pytest.mark.parametrize("atmosphere, name", COMPARED)
def test_preview_frame_agrees_with_the_image_renderer(all_renderers, all_tables, atmosphere, name):
    view = VIEWS[name]
    frame, expected, keep, _ = _both_frames(all_renderers(atmosphere), all_tables(atmosphere), view)
    name = f"{atmosphere} {name}"
    assert frame.shape == expected.shape == (HEIGHT, WIDTH, 3) and frame.dtype == np.uint8

    # The views are not trivial: real structure, not saturated (at the preview's default exposure
    # but for the twilight), and almost every pixel compared.
    assert expected.std() > 5.0, f"{name}: the expected frame is nearly uniform"
    assert (expected == 255).all(axis=-1).mean() < 0.02, f"{name}: the expected frame is saturated"
    assert keep.mean() > 0.85, f"{name}: only {keep.mean():.1%} of the pixels are away from the edges"

    levels = _levels(frame, expected)
    compared = levels[keep]
    median, p99, worst = float(np.median(compared)), float(np.percentile(compared, 99)), int(compared.max())
    edge_share = float((levels > MAX_LEVELS).mean())
    print(f"{name}: {keep.mean():.1%} of pixels compared, median {median:g}, p99 {p99:g}, max {worst} levels; "
          f"{edge_share:.2%} of the frame (edges included) over {MAX_LEVELS} levels (max {levels.max()})")
    row, col = np.unravel_index(np.argmax(np.where(keep, levels, -1)), levels.shape)
    where = f"worst compared pixel (row {row}, col {col}): preview {frame[row, col]} vs Warp {expected[row, col]}"
    assert median <= MEDIAN_LEVELS, f"{name}: median {median} levels; {where}"
    assert p99 <= P99_LEVELS, f"{name}: 99th percentile {p99} levels; {where}"
    assert worst <= MAX_LEVELS, f"{name}: max {worst} levels; {where}"
    assert edge_share <= EDGE_SHARE, f"{name}: {edge_share:.2%} of the frame differs by more than {MAX_LEVELS} levels"


@pytest.mark.parametrize("sun_zenith_deg", [30.0, 89.0])
def test_sun_disc_agrees_with_the_image_renderer(renderer, tables, sun_zenith_deg):
    """The solar disc itself, E_sun / (pi alpha^2) T: a 3 deg view centred on the Sun (the disc
    ~18 pixels in radius), at an exposure that keeps it below white (the sky is then ~black)."""
    sun = preview.sun_direction_from_angles(sun_zenith_deg, SUN_AZIMUTH_DEG)
    view = dict(position=np.array([0.0, 0.0, GROUND_ALTITUDE_M]), yaw=SUN_AZIMUTH_DEG,
                pitch=math.degrees(math.asin(sun[2])), fov=3.0, sun_zenith=sun_zenith_deg,
                sun_azimuth=SUN_AZIMUTH_DEG, exposure=5e-7)
    frame, expected, keep, radiance = _both_frames(renderer, tables, view)
    # 680 nm, at the centre of the disc: E_sun / (pi alpha^2) times a transmittance in (0, 1).
    params = tables.parameters
    disc_radiance = params.array("solar_irradiance_w_m2_nm")[0] / (math.pi * params.sun_angular_radius_rad**2)
    assert 0.1 * disc_radiance < radiance[HEIGHT // 2, WIDTH // 2, 0] < disc_radiance
    inside = keep & (np.arccos(np.clip(preview.pinhole_view_directions(
        view["position"], view["position"] + 1e5 * sun, (0.0, 0.0, 1.0), 3.0, WIDTH, HEIGHT) @ sun, -1.0, 1.0))
        < params.sun_angular_radius_rad)
    assert inside.sum() >= 500
    assert 20 < expected[inside].max() < 255  # the disc is visible, not clipped
    levels = _levels(frame, expected)
    print(f"sun disc at zenith {sun_zenith_deg:g} deg: {inside.sum()} disc pixels, max {levels[inside].max()} "
          f"levels; all compared pixels max {levels[keep].max()}")
    assert levels[inside].max() <= P99_LEVELS
    assert levels[keep].max() <= MAX_LEVELS


#: The ground views whose frame shows the horizon (sun_zenith_30 looks 45 deg up: sky only).
HORIZON_VIEWS = ("sun_zenith_60", "sun_zenith_80", "sunset", "twilight")


@pytest.mark.parametrize("name", HORIZON_VIEWS)
def test_horizon_from_10_m_agrees_with_the_image_renderer(renderer, tables, name):
    """The band of pixels within MARGIN_PX of the horizon seen from 10 m (which the test above
    leaves out) against the Warp renderer, with the same tolerances: the ground/sky decision of
    the preview is made from r^2 - R^2 = h (2R + h), not from |p|^2 - (p.v)^2 in float32 (see
    the module notes), so the sky just above the horizon is sky and the ground just below it
    ground, as in the float64 kernel."""
    view = VIEWS[name]
    frame, expected, _, _ = _both_frames(renderer, tables, view)
    params = tables.parameters
    position, forward = view["position"], _forward(view["yaw"], view["pitch"])
    directions = preview.pinhole_view_directions(position, position + 1e5 * forward, (0.0, 0.0, 1.0), view["fov"],
                                                 WIDTH, HEIGHT)
    pixel_angle = math.radians(view["fov"]) / WIDTH
    from_horizon = _angle_from_limb(directions, position, params.bottom_radius_m, params.bottom_radius_m)
    sun = preview.sun_direction_from_angles(view["sun_zenith"], view["sun_azimuth"])
    off_sun_limb = np.abs(np.arccos(np.clip(directions @ sun, -1.0, 1.0)) - params.sun_angular_radius_rad) > (
        MARGIN_PX * pixel_angle)
    band = (np.abs(from_horizon) <= MARGIN_PX * pixel_angle) & off_sun_limb
    # The band is the horizon: across the frame (but for the Sun's limb at sunset), ground rays
    # (inside the limb) and sky rays.
    assert band.any(axis=0).mean() > 0.9, f"{name}: the horizon does not cross the frame"
    assert (band & (from_horizon < 0)).sum() >= WIDTH and (band & (from_horizon > 0)).sum() >= WIDTH

    levels = _levels(frame, expected)[band]
    median, p99, worst = float(np.median(levels)), float(np.percentile(levels, 99)), int(levels.max())
    print(f"{name} horizon: {band.sum()} pixels within {MARGIN_PX:g} px of it, median {median:g}, p99 {p99:g}, "
          f"max {worst} levels")
    rows, cols = np.nonzero(band)
    row, col = rows[int(np.argmax(levels))], cols[int(np.argmax(levels))]
    where = f"worst pixel (row {row}, col {col}): preview {frame[row, col]} vs Warp {expected[row, col]}"
    assert median <= MEDIAN_LEVELS, f"{name}: median {median} levels on the horizon; {where}"
    assert p99 <= P99_LEVELS, f"{name}: 99th percentile {p99} levels on the horizon; {where}"
    assert worst <= MAX_LEVELS, f"{name}: max {worst} levels on the horizon; {where}"


@pytest.mark.parametrize("atmosphere", ["earth_440_680_550", "earth_15_wavelengths"])
def test_channels_shown_as_red_green_blue_would_not_pass(all_tables, gl, atmosphere):
    """The comparison above catches a preview that shows the tables' channels 0, 1, 2 as red,
    green and blue whatever the wavelengths (as the preview once did): for these atmospheres
    that is 440 nm as red and 550 nm as blue, or 400, 420, 440 nm, far from the renderer's
    colours. (The old preview's exposure applied to spectral radiance: a selection matrix
    scaled by 100 = its exposure 10 over DEFAULT_EXPOSURE 0.1.)"""
    tables = all_tables(atmosphere)
    n = tables.parameters.n_wavelengths
    first_three = np.zeros((3, n))
    first_three[[0, 1, 2], [0, 1, 2]] = 10.0 / preview.DEFAULT_EXPOSURE
    mapping = {key: getattr(tables, key) for key in preview.TABLE_KEYS}
    with preview.PreviewRenderer(tables.parameters, mapping, width=WIDTH, height=HEIGHT,
                                 colour_matrix=first_three) as naive:
        frame, expected, keep, _ = _both_frames(naive, tables, VIEWS["sun_zenith_60"])
    p99 = float(np.percentile(_levels(frame, expected)[keep], 99))
    print(f"{atmosphere}, channels 0, 1, 2 shown as R, G, B: 99th percentile {p99:g} levels from the renderer")
    assert p99 > 10 * P99_LEVELS
