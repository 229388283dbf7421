"""`atmos-warp export`: Bruneton's GLSL header and textures, Unreal SkyAtmosphere settings.

The GLSL export is checked in a headless GL context (EGL; Mesa's llvmpipe works without a GPU):

* the header, compiled, read back from the GPU: every ATMOSPHERE field, texture size and
  luminance vector against the parameters in his units (km, km^-1), its density profiles
  evaluated with his DensityProfile rule against ours (atmos_warp.reference), his mu_s
  mapping's A from the header's fields against ours;
* the texture files, uploaded by the exported loader, fetched texel by texel in GL against
  the tables (the 3D layout: x = nu * MU_S + mu_s, y = mu, z = r);
* GetSkyRadiance at 19 views x 5 suns (zenith to 98 deg) from 4 altitudes (0 m to 12 km)
  against the lookups of `atmos-warp radiance` on the same tables (in float64), within 1e-3. Bruneton's own functions.glsl is not in this repository:
  this runs our port of it (render/shaders/atmosphere_functions.glsl), whose atmosphere uniforms
  are set from the header's values as the GPU read them; with ATMOS_WARP_BRUNETON_SHADERS=
  <his checkout>/atmosphere, it also runs his unmodified functions.glsl with the header and
  atmosphere_api.glsl.

The GL work runs in a fresh process (PyOpenGL binds its platform on first import).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from atmos_warp import reference
from atmos_warp.errors import OptionError
from atmos_warp.lookups import sky_coordinates
from atmos_warp.precompute import AtmospherePrecomputation
from atmos_warp.parameters import SPECTRAL_WAVELENGTHS_NM, earth, hillaire_earth
from atmos_warp.tables import AtmosphereTables, table_sizes
from render import export_bruneton_glsl as glsl
from render.engine_export import engine_rgb_channels, luminance_factors
from render.export_unreal import sky_atmosphere_settings
from test_bad_input import assert_user_error, run_cli

REPO = Path(__file__).resolve().parents[1]
PORT = REPO / "render" / "shaders" / "atmosphere_functions.glsl"
TOLERANCE = 1e-3


def synthetic_tables(parameters, sizes="tiny", seed=0) -> AtmosphereTables:
    """Random positive tables of the right shapes: enough for layout and ordering checks."""
    sizes = table_sizes(sizes)
    rng = np.random.default_rng(seed)
    c = parameters.n_wavelengths
    shape = sizes.scattering_shape
    return AtmosphereTables(
        parameters=parameters,
        sizes=sizes,
        orders=4,
        transmittance=rng.uniform(0.1, 1, (sizes.transmittance_r, sizes.transmittance_mu, c)).astype(np.float32),
        scattering=rng.uniform(0, 1, shape + (c,)).astype(np.float32),
        single_mie_scattering=rng.uniform(0, 1, shape + (c,)).astype(np.float32),
        irradiance=rng.uniform(0, 1, (sizes.irradiance_r, sizes.irradiance_mu_s, c)).astype(np.float32),
    )


def load_exported_loader(folder: Path):
    spec = importlib.util.spec_from_file_location("load_textures", folder / "load_textures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ------------------------------------------------------------------------- channels, layout
def test_engine_channels_are_red_green_blue_longest_first_in_any_order():
    assert engine_rgb_channels(earth()) == (0, 1, 2)  # our JSON: 680, 550, 440
    assert engine_rgb_channels(earth((440.0, 550.0, 680.0))) == (2, 1, 0)
    spectral = earth(SPECTRAL_WAVELENGTHS_NM)
    assert [spectral.wavelengths_nm[i] for i in engine_rgb_channels(spectral)] == [680.0, 550.0, 440.0]
    with pytest.raises(OptionError, match="680, 550, 440"):
        engine_rgb_channels(earth((400.0, 500.0, 600.0, 700.0)))


def test_header_and_textures_do_not_depend_on_the_order_of_the_wavelengths():
    descending = synthetic_tables(earth())
    order = [2, 1, 0]
    ascending = AtmosphereTables(
        parameters=earth((440.0, 550.0, 680.0)),
        sizes=descending.sizes,
        orders=descending.orders,
        **{name: getattr(descending, name)[..., order] for name in ("transmittance", "scattering", "single_mie_scattering", "irradiance")},
    )
    assert glsl.glsl_header(ascending) == glsl.glsl_header(descending)
    for name, array in glsl.texture_arrays(descending).items():
        np.testing.assert_array_equal(glsl.texture_arrays(ascending)[name], array)
    # and R is 680 nm: the red channel of the textures is the 680 nm table
    np.testing.assert_array_equal(glsl.texture_arrays(ascending)["transmittance_texture"][..., 0], descending.transmittance[..., 0])


def test_textures_have_brunetons_3d_layout_and_combined_alpha():
    tables = synthetic_tables(earth(SPECTRAL_WAVELENGTHS_NM))
    r, mu, nu, mu_s, _ = tables.scattering.shape
    red, green, blue = (SPECTRAL_WAVELENGTHS_NM.index(w) for w in (680.0, 550.0, 440.0))
    separate = glsl.texture_arrays(tables)
    combined = glsl.texture_arrays(tables, combined_scattering=True)
    assert set(separate) == {"transmittance_texture", "scattering_texture", "single_mie_scattering_texture", "irradiance_texture"}
    assert set(combined) == {"transmittance_texture", "scattering_texture", "irradiance_texture"}
    assert separate["scattering_texture"].shape == (r, mu, nu * mu_s, 3)
    # texel (x = nu_index * MU_S + mu_s_index, y = mu_index, z = r_index)
    for (ir, imu, inu, imu_s) in [(0, 0, 0, 0), (r - 1, mu - 1, nu - 1, mu_s - 1), (1, 5, 2, 3)]:
        x = inu * mu_s + imu_s
        expected = tables.scattering[ir, imu, inu, imu_s, [red, green, blue]]
        np.testing.assert_array_equal(separate["scattering_texture"][ir, imu, x], expected)
        np.testing.assert_array_equal(combined["scattering_texture"][ir, imu, x, :3], expected)
        assert combined["scattering_texture"][ir, imu, x, 3] == tables.single_mie_scattering[ir, imu, inu, imu_s, red]


def test_luminance_vectors_of_the_spectral_earth_are_brunetons_demo_values():
    """His published generated shader (demo Earth, 48 solar samples 360..830 nm) has these; our
    47-sample Earth (360..820 nm) gives them within the CIE weight beyond 820 nm."""
    sky, sun = luminance_factors(earth(SPECTRAL_WAVELENGTHS_NM))
    np.testing.assert_allclose(sky, [114974.916437, 71305.954816, 65310.548555], rtol=1e-4)
    np.testing.assert_allclose(sun, [98242.786222, 69954.398112, 66475.012354], rtol=1e-4)


def test_old_bruneton_functions_are_refused(tmp_path):
    loader = load_exported_loader(REPO / "render" / "bruneton_glsl")
    exact = "Length D = DistanceToTopAtmosphereBoundary(\n      atmosphere, atmosphere.bottom_radius, atmosphere.mu_s_min);"
    old = "Number A =\n      -2.0 * atmosphere.mu_s_min * atmosphere.bottom_radius / (d_max - d_min);"
    loader.check_functions_glsl(exact)
    for text in (old, "no mapping at all"):
        with pytest.raises(ValueError, match="d995492"):
            loader.check_functions_glsl(text)


# ------------------------------------------------------------------------------------ Unreal
def test_unreal_settings_of_brunetons_earth_are_unreals_own_defaults():
    """Unreal's SkyAtmosphere defaults are Bruneton's Earth: the export must land on them."""
    properties = sky_atmosphere_settings(earth())["properties"]
    value = lambda name: properties[name]["value"]  # noqa: E731
    colour = lambda name: [value(name)[c] for c in "RGB"]  # noqa: E731
    assert value("BottomRadius") == 6360.0 and value("AtmosphereHeight") == 60.0
    np.testing.assert_allclose(value("RayleighScatteringScale"), 0.0331, rtol=1e-4)
    np.testing.assert_allclose(colour("RayleighScattering"), [0.175287, 0.409607, 1.0], atol=2e-4)
    assert value("RayleighExponentialDistribution") == 8.0 and value("MieExponentialDistribution") == 1.2
    np.testing.assert_allclose([value("MieScatteringScale"), value("MieAbsorptionScale")], [0.003996, 0.000444], rtol=1e-9)
    np.testing.assert_allclose(colour("MieScattering") + colour("MieAbsorption"), [1.0] * 6)
    assert value("MieAnisotropy") == 0.8
    np.testing.assert_allclose(value("OtherAbsorptionScale"), 0.001881, rtol=1e-4)
    np.testing.assert_allclose(colour("OtherAbsorption"), [0.345561, 1.0, 0.045188], atol=2e-4)
    assert value("OtherTentDistribution") == {"TipAltitude": 25.0, "TipValue": 1.0, "Width": 15.0}
    assert value("GroundAlbedo")["R"] == round(255 * (1.055 * 0.1 ** (1 / 2.4) - 0.055))


def test_unreal_settings_give_back_the_atmosphere():
    """Unreal's coefficients (colour x scale, per km) are ours (per m), channel for channel."""
    parameters = hillaire_earth().replace(
        wavelengths_nm=[440.0, 550.0, 680.0], mie_phase_g=0.7, ozone_width_m=24000.0, ground_albedo=[0.3, 0.2, 0.1]
    )
    settings = sky_atmosphere_settings(parameters)
    properties = settings["properties"]
    assert settings["channel_wavelengths_nm"] == [680.0, 550.0, 440.0]

    def per_m(name):
        scale = properties[f"{name}Scale"]["value"]
        return np.array([properties[name]["value"][c] for c in "RGB"]) * scale / 1000.0

    rgb = lambda key: np.array(getattr(parameters, key))[[2, 1, 0]]  # noqa: E731
    np.testing.assert_allclose(per_m("RayleighScattering"), rgb("rayleigh_scattering_per_m"), rtol=1e-12)
    np.testing.assert_allclose(per_m("MieScattering") + per_m("MieAbsorption"), rgb("mie_extinction_per_m"), rtol=1e-12)
    np.testing.assert_allclose(per_m("OtherAbsorption"), rgb("ozone_absorption_per_m"), rtol=1e-12)
    assert properties["OtherTentDistribution"]["value"]["Width"] == 12.0
    assert properties["AtmosphereHeight"]["value"] == 100.0
    np.testing.assert_allclose(properties["GroundAlbedo"]["linear"], [0.1, 0.2, 0.3])
    light = settings["directional_light"]
    np.testing.assert_allclose(light["SourceAngle"]["value"], np.degrees(2 * parameters.sun_angular_radius_rad))
    assert light["Intensity"]["value"] > 0 and any("Henyey-Greenstein" in note for note in settings["not_mapped"])


def test_unreal_sun_illuminance_is_the_solar_spectrum_seen_by_the_eye():
    """With the spectral Earth, the Directional Light's lux is 683 lm/W times the integral of the
    solar spectrum against ybar (Bruneton's flat sun factors make each channel the spectrum's sRGB)."""
    from atmos_warp.spectrum import luminance_cd_m2
    from render.export_unreal import directional_light

    parameters = earth(SPECTRAL_WAVELENGTHS_NM)
    lux = directional_light(parameters)["Intensity"]["value"]
    expected = float(luminance_cd_m2(np.array(parameters.solar_irradiance_w_m2_nm), parameters.wavelengths_nm))
    np.testing.assert_allclose(lux, expected, rtol=1e-4)
    assert 1.2e5 < lux < 1.4e5  # the Sun above the atmosphere: about 128 000 - 133 000 lux


# ------------------------------------------------------------------------------------ CLI
def test_export_bad_input_says_one_line_and_writes_nothing(capsys, tmp_path):
    target = tmp_path / "out"
    assert_user_error(*run_cli(capsys, "export", "--format", "unity", "-o", target), "--format", "unity", "bruneton-glsl, unreal")
    assert not target.exists()
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "mine.txt").write_text("keep")
    assert_user_error(*run_cli(capsys, "export", "--format", "unreal", "-o", busy), "busy", "not empty")
    assert [p.name for p in busy.iterdir()] == ["mine.txt"]
    a_file = tmp_path / "a_file"
    a_file.write_text("keep")
    assert_user_error(*run_cli(capsys, "export", "--format", "bruneton-glsl", "--table-size", "tiny", "-o", a_file), "a_file", "existing file")
    assert a_file.read_text() == "keep"
    assert_user_error(*run_cli(capsys, "export", "--format", "unreal", "--combined-scattering", "-o", target), "--combined-scattering")
    assert_user_error(
        *run_cli(capsys, "export", "--format", "unreal", "--wavelengths", "400,500,600,700", "-o", target), "680, 550, 440"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "busy"]  # no temporary folder left


def test_unreal_export_writes_its_json_into_an_empty_folder(capsys, tmp_path):
    (tmp_path / "ue").mkdir()
    code, err = run_cli(capsys, "export", "--preset", "hillaire", "--format", "unreal", "-o", tmp_path / "ue")
    assert code == 0, err
    settings = json.loads((tmp_path / "ue" / "sky_atmosphere.json").read_text())
    assert settings["properties"]["AtmosphereHeight"] == {"value": 100.0, "unit": "km"}


# --------------------------------------------------------------------------- GL, end to end
@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """`atmos-warp export --format bruneton-glsl` of Earth tables (small size, 2 orders)."""
    folder = tmp_path_factory.mktemp("export") / "bruneton"
    params = folder.parent / "earth.json"
    earth().save(params)
    tables_path = folder.parent / "tables.npz"
    assert main(["--quiet", "precompute", "--params", str(params), "--size", "small", "--orders", "2", "-o", str(tables_path)]) == 0
    argv = ["--quiet", "export", "--format", "bruneton-glsl", "--params", str(params), "--table-size", "small", "--orders", "2",
            "--tables", str(tables_path), "-o", str(folder)]
    assert main(argv) == 0
    combined = folder.parent / "bruneton_combined"
    assert main(argv[:-1] + [str(combined), "--combined-scattering"]) == 0
    return folder, AtmosphereTables.load(tables_path)


def test_export_folder_holds_the_documented_files(exported):
    folder, tables = exported
    names = {p.name for p in folder.iterdir()}
    assert {"atmosphere_header.glsl", "atmosphere_api.glsl", "textures.json", "load_textures.py", "sky_example.frag",
            "transmittance.bin", "scattering.bin", "single_mie_scattering.bin", "irradiance.bin", "exr"} <= names
    description = json.loads((folder / "textures.json").read_text())
    assert description["bruneton_commit_at_least"].startswith("d995492")
    assert description["channel_wavelengths_nm"] == [680.0, 550.0, 440.0]
    arrays = load_exported_loader(folder).read_textures(folder)
    np.testing.assert_array_equal(arrays["transmittance_texture"], tables.transmittance)
    np.testing.assert_array_equal(arrays["scattering_texture"], tables.scattering.reshape(arrays["scattering_texture"].shape))
    assert (folder / "exr" / "scattering.exr").exists()


GL_CHILD = textwrap.dedent(
    r'''
    import importlib.util, json, os, sys
    os.environ["PYOPENGL_PLATFORM"] = "egl"
    import numpy as np
    if not hasattr(np, "infty"):
        np.infty = np.inf  # pyrender 0.1.45 with NumPy 2
    from pyrender.platforms import egl

    folder, port_path, job_path, out_path = (sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4])
    job = json.loads(open(job_path).read())
    platform = egl.EGLPlatform(8, 8, device=egl.get_device_by_index(int(os.environ.get("EGL_DEVICE_ID", "0"))))
    platform.init_context()
    platform.make_current()
    from OpenGL import GL

    spec = importlib.util.spec_from_file_location("load_textures", os.path.join(folder, "load_textures.py"))
    loader = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loader)

    VERTEX = "#version 330\nvoid main() { gl_Position = vec4(gl_VertexID == 1 ? 3.0 : -1.0, gl_VertexID == 2 ? 3.0 : -1.0, 0.0, 1.0); }\n"

    def compile_program(fragment):
        program = GL.glCreateProgram()
        for kind, source in ((GL.GL_VERTEX_SHADER, VERTEX), (GL.GL_FRAGMENT_SHADER, fragment)):
            shader = GL.glCreateShader(kind)
            GL.glShaderSource(shader, source)
            GL.glCompileShader(shader)
            if not GL.glGetShaderiv(shader, GL.GL_COMPILE_STATUS):
                raise SystemExit("compile: " + GL.glGetShaderInfoLog(shader).decode())
            GL.glAttachShader(program, shader)
        GL.glLinkProgram(program)
        if not GL.glGetProgramiv(program, GL.GL_LINK_STATUS):
            raise SystemExit("link: " + GL.glGetProgramInfoLog(program).decode())
        return program

    def draw(program, width, height, setup):
        """Run `program` over a width x height RGBA32F target; return its pixels (height, width, 4)."""
        target = GL.glGenTextures(1)
        GL.glActiveTexture(GL.GL_TEXTURE15)
        GL.glBindTexture(GL.GL_TEXTURE_2D, target)
        GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA32F, width, height, 0, GL.GL_RGBA, GL.GL_FLOAT, None)
        framebuffer = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, framebuffer)
        GL.glFramebufferTexture2D(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_TEXTURE_2D, target, 0)
        GL.glViewport(0, 0, width, height)
        GL.glUseProgram(program)
        setup(program)
        GL.glBindVertexArray(GL.glGenVertexArrays(1))
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
        data = GL.glReadPixels(0, 0, width, height, GL.GL_RGBA, GL.GL_FLOAT)
        return np.frombuffer(data, dtype=np.float32).reshape(height, width, 4).copy()

    def uniform(program, name, *values):
        location = GL.glGetUniformLocation(program, name)
        if location < 0:
            return
        if all(isinstance(v, int) for v in values):
            GL.glUniform1i(location, values[0])
        else:
            getattr(GL, f"glUniform{len(values)}f")(location, *[float(v) for v in values])

    textures = loader.upload_textures(folder)
    header = open(os.path.join(folder, "atmosphere_header.glsl")).read()
    results = {}

    # 1. The header as the GPU reads it.
    readback = header + job["readback_main"]
    results["header"] = draw(compile_program(readback), 64, 1, lambda program: None)[0]

    # 2. Texels of every texture, fetched at integer coordinates.
    fetch_source = "#version 330\nuniform sampler2D tex2d; uniform sampler3D tex3d; uniform int three_d;\n" + job["fetch_main"]
    fetch = compile_program(fetch_source)
    results["texels"] = {}
    description = loader.read_description(folder)["textures"]
    for name, (unit, handle, target) in textures.items():
        size = description[name]
        def setup(program, unit=unit, target=target):
            uniform(program, "tex3d" if target == GL.GL_TEXTURE_3D else "tex2d", unit)
            uniform(program, "tex2d" if target == GL.GL_TEXTURE_3D else "tex3d", 14)
            uniform(program, "three_d", int(target == GL.GL_TEXTURE_3D))
            GL.glActiveTexture(GL.GL_TEXTURE0 + unit)
            GL.glBindTexture(target, handle)
        results["texels"][name] = draw(fetch, size["width"], size["height"] * size["depth"], setup)

    if job.get("fetch_only"):
        np.savez(out_path, **{f"texels_{k}": v for k, v in results["texels"].items()})
        sys.exit(0)

    # 3. GetSkyRadiance: our port with the header's values, or his functions.glsl.
    arrays = loader.read_textures(folder)
    h = results["header"]
    def sky_setup(program, layer_index):
        uniform(program, "bottom_radius", h[0, 0]); uniform(program, "top_radius", h[0, 1])
        uniform(program, "sun_angular_radius", h[0, 2]); uniform(program, "mie_phase_function_g", h[0, 3])
        uniform(program, "solar_irradiance", *h[1, :3]); uniform(program, "atmosphere_h", h[2, 3])
        uniform(program, "mu_s_mapping_a", h[3, 3])
        for name, value in zip(("transmittance_texture_width", "transmittance_texture_height", "irradiance_texture_width",
                                "irradiance_texture_height", "scattering_texture_r_size", "scattering_texture_mu_size",
                                "scattering_texture_mu_s_size", "scattering_texture_nu_size"), [*h[7], *h[8]]):
            uniform(program, name, int(round(value)))
        loader.bind_textures(program, textures)
        if "single_mie_scattering_texture" not in arrays:
            return  # combined textures: Bruneton's functions only
        # the port's 2D layers: r = R (layer 0) and the camera's, blended in float64 between the two
        # layers around its fractional index as the trilinear lookup does (render/preview does so too)
        def layer(source, index):
            low = min(int(np.floor(index)), arrays[source].shape[0] - 1)
            high = min(low + 1, arrays[source].shape[0] - 1)
            f = index - low
            return ((1.0 - f) * arrays[source][low].astype(np.float64) + f * arrays[source][high]).astype(np.float32)
        for offset, (name, source, index) in enumerate((
                ("scattering_ground_texture", "scattering_texture", 0.0),
                ("single_mie_scattering_ground_texture", "single_mie_scattering_texture", 0.0),
                ("scattering_camera_texture", "scattering_texture", layer_index),
                ("single_mie_scattering_camera_texture", "single_mie_scattering_texture", layer_index))):
            unit = 8 + offset
            handle = GL.glGenTextures(1)
            GL.glActiveTexture(GL.GL_TEXTURE0 + unit)
            GL.glBindTexture(GL.GL_TEXTURE_2D, handle)
            for p in (GL.GL_TEXTURE_MIN_FILTER, GL.GL_TEXTURE_MAG_FILTER):
                GL.glTexParameteri(GL.GL_TEXTURE_2D, p, GL.GL_LINEAR)
            for p in (GL.GL_TEXTURE_WRAP_S, GL.GL_TEXTURE_WRAP_T):
                GL.glTexParameteri(GL.GL_TEXTURE_2D, p, GL.GL_CLAMP_TO_EDGE)
            data = np.ascontiguousarray(layer(source, index))
            GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGB32F, data.shape[1], data.shape[0], 0, GL.GL_RGB, GL.GL_FLOAT, data)
            uniform(program, name, unit)

    programs = {}
    if "single_mie_scattering_texture" in arrays:  # our port reads a separate single Mie table
        programs["port"] = compile_program("#version 330\n" + open(port_path).read() + job["port_main"])
    if job.get("bruneton_functions"):
        programs["bruneton"] = compile_program(loader.assemble_shader(folder, job["bruneton_functions"], job["bruneton_main"]))
        example = open(os.path.join(folder, "sky_example.frag")).read()
        compile_program(loader.assemble_shader(folder, job["bruneton_functions"], example))  # links, or exits
    views = np.array(job["views"], dtype=np.float32)
    suns = np.array(job["suns"], dtype=np.float32)
    for kind, program in programs.items():
        for camera in job["cameras"]:
            def setup(program, camera=camera):
                sky_setup(program, camera["layer_index"])
                uniform(program, "camera", 0.0, 0.0, camera["r_km"])
                uniform(program, "camera_altitude", camera["altitude_km"])
                GL.glUniform3fv(GL.glGetUniformLocation(program, "views"), len(views), views)
                GL.glUniform3fv(GL.glGetUniformLocation(program, "suns"), len(suns), suns)
            results[f"sky_{kind}_{camera['name']}"] = draw(program, len(views), len(suns), setup)
    np.savez(out_path, header=results["header"], **{f"texels_{k}": v for k, v in results["texels"].items()},
             **{k: v for k, v in results.items() if k.startswith("sky_")})
    '''
)

READBACK_MAIN = textwrap.dedent(
    """
    out vec4 value;
    float Density(DensityProfile profile, float h) {  // his GetProfileDensity rule
      DensityProfileLayer layer = h < profile.layers[0].width ? profile.layers[0] : profile.layers[1];
      return clamp(layer.exp_term * exp(layer.exp_scale * h) + layer.linear_term * h + layer.constant_term, 0.0, 1.0);
    }
    void main() {
      int i = int(gl_FragCoord.x);
      AtmosphereParameters a = ATMOSPHERE;
      float H = sqrt(a.top_radius * a.top_radius - a.bottom_radius * a.bottom_radius);
      float d_min = a.top_radius - a.bottom_radius;
      float D = -a.bottom_radius * a.mu_s_min +
          sqrt(a.bottom_radius * a.bottom_radius * (a.mu_s_min * a.mu_s_min - 1.0) + a.top_radius * a.top_radius);
      float A = (D - d_min) / (H - d_min);  // his mu_s mapping since d995492
      if (i == 0) value = vec4(a.bottom_radius, a.top_radius, a.sun_angular_radius, a.mie_phase_function_g);
      else if (i == 1) value = vec4(a.solar_irradiance, a.mu_s_min);
      else if (i == 2) value = vec4(a.rayleigh_scattering, H);
      else if (i == 3) value = vec4(a.mie_scattering, A);
      else if (i == 4) value = vec4(a.mie_extinction, 0.0);
      else if (i == 5) value = vec4(a.absorption_extinction, 0.0);
      else if (i == 6) value = vec4(a.ground_albedo, 0.0);
      else if (i == 7) value = vec4(TRANSMITTANCE_TEXTURE_WIDTH, TRANSMITTANCE_TEXTURE_HEIGHT,
                                    IRRADIANCE_TEXTURE_WIDTH, IRRADIANCE_TEXTURE_HEIGHT);
      else if (i == 8) value = vec4(SCATTERING_TEXTURE_R_SIZE, SCATTERING_TEXTURE_MU_SIZE,
                                    SCATTERING_TEXTURE_MU_S_SIZE, SCATTERING_TEXTURE_NU_SIZE);
      else if (i == 9) value = vec4(SKY_SPECTRAL_RADIANCE_TO_LUMINANCE, 0.0);
      else if (i == 10) value = vec4(SUN_SPECTRAL_RADIANCE_TO_LUMINANCE, 0.0);
      else {
        float h = float(i - 11);  // km
        value = vec4(Density(a.rayleigh_density, h), Density(a.mie_density, h), Density(a.absorption_density, h), h);
      }
    }
    """
)

FETCH_MAIN = textwrap.dedent(
    """
    out vec4 value;
    // Pixel (x, y) fetches texel (x, y) of a 2D texture, or (x, y mod height, y / height) of a 3D one
    // (pixels beyond the texture read 0).
    void main() {
      ivec2 p = ivec2(gl_FragCoord.xy);
      if (three_d == 1) {
        ivec3 size = textureSize(tex3d, 0);
        ivec3 t = ivec3(p.x, p.y % size.y, p.y / size.y);
        value = (t.x < size.x && t.z < size.z) ? texelFetch(tex3d, t, 0) : vec4(0.0);
      } else {
        ivec2 size = textureSize(tex2d, 0);
        value = (p.x < size.x && p.y < size.y) ? texelFetch(tex2d, p, 0) : vec4(0.0);
      }
    }
    """
)

SKY_MAIN = """
uniform vec3 camera;            // km from the planet centre
uniform float camera_altitude;  // km
uniform vec3 views[24];
uniform vec3 suns[8];
out vec4 value;
void main() {
  vec3 view = views[int(gl_FragCoord.x)];
  vec3 sun = suns[int(gl_FragCoord.y)];
  vec3 transmittance;
  %s
  value = vec4(radiance, 1.0);
}
"""
PORT_CALL = ("float r = bottom_radius + camera_altitude; float rho2 = camera_altitude * (2.0 * bottom_radius + camera_altitude);\n"
             "  vec3 radiance = GetSkyRadiance(camera, r, rho2, view, sun, transmittance);")
BRUNETON_CALL = "vec3 radiance = GetSkyRadiance(camera, view, 0.0, sun, transmittance);"

VIEW_ZENITHS_DEG = (0.0, 30.0, 60.0, 80.0, 88.0, 92.0, 120.0)
VIEW_AZIMUTHS_DEG = (0.0, 50.0, 180.0)
SUN_ZENITHS_DEG = (20.0, 60.0, 85.0, 93.0, 98.0)


def sky_job(tables):
    """Views (azimuths relative to the sun's, at 0), suns, and cameras from the ground to 12 km.

    Bruneton's float32 r * r - R * R (km^2, resolved to ~4 km^2 only) misplaces the horizon below
    about 1 km (measured at 63 m, Bruneton-size tables: 2.9e-3 off a view 2 deg below the horizon);
    our port's cancellation-free geometry does not: his code is checked from 1 km up.
    """
    views = [(0.0, 0.0, 1.0)] + [
        (np.sin(np.radians(z)) * np.cos(np.radians(a)), np.sin(np.radians(z)) * np.sin(np.radians(a)), np.cos(np.radians(z)))
        for z in VIEW_ZENITHS_DEG[1:] for a in VIEW_AZIMUTHS_DEG
    ]
    suns = [(np.sin(np.radians(z)), 0.0, np.cos(np.radians(z))) for z in SUN_ZENITHS_DEG]
    p = tables.parameters
    R, H = p.bottom_radius_m, np.sqrt(p.top_radius_m**2 - p.bottom_radius_m**2)
    rho_1 = H / (tables.sizes.scattering_r - 1)  # on the second layer: the 3D texture's r is exact there
    cameras = []
    for name, altitude_m in (("ground", 0.0), ("50m", 50.0), ("layer1", np.sqrt(rho_1**2 + R**2) - R), ("12km", 12e3)):
        r = R + altitude_m
        rho = np.sqrt(altitude_m * (2 * R + altitude_m))
        cameras.append({"name": name, "r_km": float(r / 1e3), "altitude_km": float(altitude_m / 1e3),
                        "layer_index": float(rho / H * (tables.sizes.scattering_r - 1)),
                        "bruneton": bool(altitude_m >= 1e3 or altitude_m == 0)})
    job = {"readback_main": READBACK_MAIN, "fetch_main": FETCH_MAIN, "views": views, "suns": suns, "cameras": cameras,
           "port_main": SKY_MAIN % PORT_CALL, "bruneton_main": SKY_MAIN % BRUNETON_CALL}
    bruneton = os.environ.get("ATMOS_WARP_BRUNETON_SHADERS")
    if bruneton:
        job["bruneton_functions"] = str(Path(bruneton) / "functions.glsl")
    return job


def run_gl_child(folder: Path, job: dict, work: Path) -> dict[str, np.ndarray]:
    from render import preview

    available, info = preview.gl_context_available()
    if not available:
        pytest.skip(f"no offscreen OpenGL context can be created here: {info}")
    (work / "job.json").write_text(json.dumps(job))
    (work / "child.py").write_text(GL_CHILD)
    done = subprocess.run(
        [sys.executable, str(work / "child.py"), str(folder), str(PORT), str(work / "job.json"), str(work / "out.npz")],
        capture_output=True, text=True, timeout=300, cwd=REPO,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    with np.load(work / "out.npz") as data:
        return {name: data[name] for name in data.files}


@pytest.fixture(scope="module")
def gl_results(exported, tmp_path_factory):
    folder, tables = exported
    job = sky_job(tables)
    return run_gl_child(folder, job, tmp_path_factory.mktemp("gl")), job, tables


def test_the_header_holds_the_atmosphere_in_brunetons_names_and_units(gl_results):
    results, _, tables = gl_results
    h = results["header"].astype(np.float64)
    p = tables.parameters
    f32 = dict(rtol=2e-7, atol=0)
    np.testing.assert_allclose(h[0], [p.bottom_radius_m / 1e3, p.top_radius_m / 1e3, p.sun_angular_radius_rad, p.mie_phase_g], **f32)
    np.testing.assert_allclose(h[1], [*p.solar_irradiance_w_m2_nm, p.mu_s_min], **f32)
    np.testing.assert_allclose(h[2, :3], np.array(p.rayleigh_scattering_per_m) * 1e3, **f32)
    np.testing.assert_allclose(h[3, :3], np.array(p.mie_scattering_per_m) * 1e3, **f32)
    np.testing.assert_allclose(h[4, :3], np.array(p.mie_extinction_per_m) * 1e3, **f32)
    np.testing.assert_allclose(h[5, :3], np.array(p.ozone_absorption_per_m) * 1e3, **f32)
    np.testing.assert_allclose(h[6, :3], p.ground_albedo, **f32)
    s = tables.sizes
    assert list(h[7]) == [s.transmittance_mu, s.transmittance_r, s.irradiance_mu_s, s.irradiance_r]
    assert list(h[8]) == [s.scattering_r, s.scattering_mu, s.scattering_mu_s, s.scattering_nu]
    sky, sun = luminance_factors(p)
    np.testing.assert_allclose(h[9, :3], sky, rtol=1e-6)
    np.testing.assert_allclose(h[10, :3], sun, rtol=1e-6)
    # his mu_s mapping constant A from the header's fields (float32) against ours (float64)
    H = np.sqrt(p.top_radius_m**2 - p.bottom_radius_m**2)
    d_min = p.atmosphere_thickness_m
    D = float(reference.distance_to_top_atmosphere_boundary(p, p.bottom_radius_m, p.mu_s_min))
    np.testing.assert_allclose(h[2, 3], H / 1e3, rtol=1e-6)
    np.testing.assert_allclose(h[3, 3], (D - d_min) / (H - d_min), rtol=1e-4)
    # the density profiles under his two-layer rule, against ours, at every km from 0 to 52
    altitude_m = h[11:, 3] * 1e3
    np.testing.assert_allclose(h[11:, 0], reference.rayleigh_density(p, altitude_m), rtol=1e-6)
    np.testing.assert_allclose(h[11:, 1], reference.mie_density(p, altitude_m), rtol=1e-5, atol=1e-30)
    np.testing.assert_allclose(h[11:, 2], reference.ozone_density(p, altitude_m), atol=2e-6)


@pytest.mark.parametrize("combined", [False, True], ids=["separate", "combined"])
def test_the_texture_files_load_in_gl_in_brunetons_layout(gl_results, exported, tmp_path, combined):
    folder, tables = exported
    if combined:
        folder = folder.parent / "bruneton_combined"
        results = run_gl_child(folder, dict(sky_job(tables), fetch_only=True), tmp_path)
    else:
        results = gl_results[0]
    arrays = load_exported_loader(folder).read_textures(folder)
    assert ("single_mie_scattering_texture" in arrays) != combined
    r, mu, nu, mu_s, _ = tables.scattering.shape
    np.testing.assert_array_equal(arrays["scattering_texture"][..., 3 if combined else 0],
                                  (tables.single_mie_scattering if combined else tables.scattering)[..., 0].reshape(r, mu, nu * mu_s))
    for name, array in arrays.items():
        fetched = results[f"texels_{name}"]
        channels = array.shape[-1]
        # pixel (x, y) = texel (x, y); of a 3D texture, texel (x, y mod MU, y div MU)
        expected = array.reshape(-1, array.shape[-2], channels)
        np.testing.assert_array_equal(fetched[..., :channels], expected, err_msg=name)


@pytest.mark.parametrize("kind", ["port", "bruneton"])
def test_get_sky_radiance_on_the_export_reproduces_the_lookups(gl_results, kind):
    """GetSkyRadiance in GL against the tables' lookups in float64: the same interpolation, exact
    (the float32 lookups of `atmos-warp radiance` are themselves 3.6e-3 off, measured 63 m above the
    ground 2 deg below the horizon with Bruneton-size tables)."""
    results, job, tables = gl_results
    if kind == "bruneton" and "bruneton_functions" not in job:
        pytest.skip("Bruneton's functions.glsl is not in this repository: set ATMOS_WARP_BRUNETON_SHADERS=<checkout>/atmosphere")
    lookup = AtmospherePrecomputation.from_tables(tables, precision="float64")
    views = np.array(job["views"])
    suns = np.array(job["suns"])
    worst = 0.0
    for camera in job["cameras"]:
        if kind == "bruneton" and not camera["bruneton"]:
            continue
        gl = results[f"sky_{kind}_{camera['name']}"][..., :3].astype(np.float64)  # (suns, views, 3)
        coordinates = sky_coordinates(
            tables.parameters, camera["altitude_km"] * 1e3, np.arccos(np.clip(views[:, 2], -1, 1))[None, :],
            np.arccos(suns[:, 2])[:, None], np.arctan2(views[:, 1], views[:, 0])[None, :],
        )
        radiance, _ = lookup.sky_radiance(*coordinates)
        expected = lookup.to_channels(radiance).reshape(gl.shape)
        scale = np.abs(expected).max(axis=(1, 2), keepdims=True)  # per sun: twilight skies are darker
        error = np.abs(gl - expected) / np.maximum(np.abs(expected), 1e-2 * scale)
        worst = max(worst, float(error.max()))
        assert error.max() <= TOLERANCE, (camera, np.unravel_index(error.argmax(), error.shape), error.max())
    print(f"GetSkyRadiance ({kind}) against the lookups: worst relative difference {worst:.2e}")


def test_table_exr_previews_show_colour_whatever_the_order_of_the_wavelengths(tmp_path):
    """The EXRs hold wavelengths as channels (data); the PNG beside them shows the table's colour."""
    from PIL import Image

    from render.table_export import export_tables_as_exr

    pngs = []
    for order in ((680.0, 550.0, 440.0), (440.0, 680.0, 550.0)):
        tables = AtmospherePrecomputation(earth(order), "tiny", 2).run().tables()
        folder = tmp_path / "_".join(f"{w:g}" for w in order)
        export_tables_as_exr(tables, folder)
        pngs.append(np.asarray(Image.open(folder / "scattering.png"), dtype=float))
    assert np.max(np.abs(pngs[0] - pngs[1])) <= 1.0
    red, green, blue = pngs[0].reshape(-1, 3).mean(axis=0)
    assert blue > green > red  # Rayleigh's sky is blue in any channel order
