"""GL plumbing of the preview: shader sources and programs, framebuffers, the table textures,
and the passes of a frame in one GL context (`_AtmosphereGL`)."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from atmos_warp.errors import OptionError

from ._camera import _unit_vector
from ._shading import _linear_weights
from ._tables import LENGTH_UNIT_M, PreviewAtmosphere, PreviewTables

SHADER_DIR = Path(__file__).resolve().parent.parent / "shaders"
VERTEX_SHADER = "atmosphere.vert"
FRAGMENT_SHADER = "atmosphere.frag"
UPSCALE_SHADER = "upscale.frag"
TONE_MAP_SHADER = "tone_map.frag"

#: The passes of a frame: atmosphere.frag compiled with PASS_<name> defined (see _AtmosphereGL).
FRAME_PASSES = ("CLASSIFY", "GROUND", "SKY", "SPACE")
#: The window depth the classification pass writes for each kind of view ray, at which the
#: shading pass of that kind draws (GL_EQUAL); exact in the float32 depth buffer.
KIND_DEPTHS = {"GROUND": 0.25, "SKY": 0.5, "SPACE": 0.75}
#: The channels shaded by one pass (a vec3 of the shaders): the tables' C channels are shaded in
#: ceil(C / 3) groups, each adding its colour to the frame (see _AtmosphereGL).
CHANNELS_PER_GROUP = 3
#: Texture units used for the four tables (unit 0 is the source image of the tone mapping and
#: of the upscaling).
FIRST_TEXTURE_UNIT = 8
#: The shaders' samplers and the textures bound to them, on texture units FIRST_TEXTURE_UNIT + 0, 1, ...
#: All 2D: the scattering tables are read one r layer at a time, their r = R layers at ground
#: points and, at the start of the view rays, the layers interpolated at the r where every ray
#: of the frame starts (`_AtmosphereGL._update_ray_start_layers`; see
#: GetCombinedScatteringOnLayer in atmosphere_functions.glsl).
_SAMPLER_NAMES = ("transmittance_texture", "irradiance_texture", "scattering_ground_texture",
                  "single_mie_scattering_ground_texture", "scattering_camera_texture",
                  "single_mie_scattering_camera_texture")
_TEXTURE_KEYS = ("transmittance", "irradiance", "scattering_ground", "single_mie_ground", "scattering_camera",
                 "single_mie_camera")



# ====================================================================== OpenGL
def _import_pyrender(offscreen: bool):
    """Import pyrender and PyOpenGL for offscreen EGL rendering or for an on-screen window."""
    if not hasattr(np, "infty"):
        np.infty = np.inf  # pyrender 0.1.45 still uses the alias NumPy 2 removed
    platform = os.environ.get("PYOPENGL_PLATFORM")
    if offscreen:
        if platform is None:
            if "OpenGL" in sys.modules:
                raise RuntimeError(
                    "PyOpenGL was already imported without PYOPENGL_PLATFORM; offscreen previews need "
                    "PYOPENGL_PLATFORM=egl (or osmesa) set before OpenGL is first imported"
                )
            os.environ["PYOPENGL_PLATFORM"] = "egl"
    elif platform in ("egl", "osmesa"):
        raise RuntimeError(
            f"the viewer needs a window, but PYOPENGL_PLATFORM={platform} binds PyOpenGL to offscreen "
            "rendering in this process; run the viewer in a fresh process without it "
            "(python -m render.preview view ...)"
        )
    import pyrender  # noqa: F401  (after the environment is set)

    return pyrender


def _gl():
    from OpenGL import GL

    return GL


def checked_render_scale(render_scale) -> float:
    """`render_scale` as a float, or an OptionError: it must be in (0, 1]."""
    try:
        value = float(render_scale)
    except (TypeError, ValueError):
        value = float("nan")
    if not 0.0 < value <= 1.0:
        raise OptionError(f"render_scale {render_scale!r} is out of range: valid 0 < render_scale <= 1 "
                          "(the share of the output resolution, per axis, at which the frame is shaded)")
    return value


def internal_size(width: int, height: int, render_scale: float) -> tuple[int, int]:
    """The size at which a `width` x `height` frame is shaded: round(width s) x round(height s), >= 1."""
    scale = checked_render_scale(render_scale)
    return max(1, int(round(width * scale))), max(1, int(round(height * scale)))


@dataclasses.dataclass(frozen=True)
class _FrameView:
    """One frame's camera and Sun in the shader's terms (float64 here, float32 in the shader)."""

    camera_km: np.ndarray  # camera position relative to the planet centre, km
    altitude_km: float  # |camera| - bottom radius, km, in float64 (the shader's r^2 - R^2 = h (2R + h))
    right: np.ndarray  # world directions of the image's right and up and of the view axis
    up: np.ndarray
    forward: np.ndarray
    tan_half_fov: tuple[float, float]  # tan of half the horizontal and half the vertical field of view
    sun_direction: np.ndarray
    exposure: float


def _frame_view(atmosphere: PreviewAtmosphere, pose: np.ndarray, tan_half_x: float, tan_half_y: float,
                sun_direction, exposure: float) -> _FrameView:
    """The view of a camera at `pose` (camera-to-world, pyrender's convention: it looks along -z)."""
    offset_m = np.asarray(pose[:3, 3], dtype=np.float64) - np.array([0.0, 0.0, -atmosphere.bottom_radius_m])
    return _FrameView(camera_km=offset_m / LENGTH_UNIT_M,
                      altitude_km=(float(np.linalg.norm(offset_m)) - atmosphere.bottom_radius_m) / LENGTH_UNIT_M,
                      right=np.asarray(pose[:3, 0], dtype=np.float64), up=np.asarray(pose[:3, 1], dtype=np.float64),
                      forward=-np.asarray(pose[:3, 2], dtype=np.float64),
                      tan_half_fov=(float(tan_half_x), float(tan_half_y)),
                      sun_direction=_unit_vector("sun_direction", sun_direction), exposure=float(exposure))


def _shader_source(filename: str, defines: Sequence[str] = ()) -> str:
    """A shader's text with `#include "file"` expanded and `#define NAME` lines after `#version`."""
    path = SHADER_DIR / filename
    lines = []
    for line in path.read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("#include"):
            included = stripped.split(None, 1)[1].strip().strip('"<>')
            lines.append((path.parent / included).read_text())
        else:
            lines.append(line)
        if stripped.startswith("#version"):
            lines.extend(f"#define {name}" for name in defines)
    return "\n".join(lines) + "\n"


class _Program:
    """A linked GLSL program and its uniform locations (the context must be current)."""

    def __init__(self, vertex_source: str, fragment_source: str, samplers: Mapping[str, int] | None = None):
        GL = _gl()
        from OpenGL.GL import shaders as gl_shader_utils

        # Linked without PyOpenGL's compileProgram, which validates the program before any
        # uniform is set: the 2D and 3D samplers all still point at unit 0 then, which fails.
        shader_ids = [gl_shader_utils.compileShader(vertex_source, GL.GL_VERTEX_SHADER),
                      gl_shader_utils.compileShader(fragment_source, GL.GL_FRAGMENT_SHADER)]
        program = GL.glCreateProgram()
        for shader in shader_ids:
            GL.glAttachShader(program, shader)
        GL.glLinkProgram(program)
        for shader in shader_ids:
            GL.glDetachShader(program, shader)
            GL.glDeleteShader(shader)
        if GL.glGetProgramiv(program, GL.GL_LINK_STATUS) != GL.GL_TRUE:
            log = GL.glGetProgramInfoLog(program)
            GL.glDeleteProgram(program)
            raise RuntimeError(f"linking the preview shaders failed: {log!r}")
        self.id = int(program)
        self._locations: dict[str, int] = {}
        self._values: dict[str, tuple] = {}  # the values last set, to skip unchanged uniforms
        GL.glUseProgram(self.id)
        for name, unit in (samplers or {}).items():
            GL.glUniform1i(self.location(name), unit)
        GL.glUseProgram(0)

    def location(self, name: str) -> int:
        if name not in self._locations:  # -1 (ignored by glUniform) where the pass does not use it
            self._locations[name] = int(_gl().glGetUniformLocation(self.id, name))
        return self._locations[name]

    def set_uniforms(self, ints: Mapping[str, int], floats: Mapping[str, tuple[float, ...]]) -> None:
        """glUniform1i for `ints`; glUniform1f .. 4f for `floats` (tuples, see `uniform_values`)
        by the number of values, glUniformMatrix3fv for 9 values (a mat3, given row by row); a
        uniform already holding its value is not set again."""
        GL = _gl()
        for name, value in ints.items():
            if self._values.get(name) != (value,) and self.location(name) >= 0:
                GL.glUniform1i(self.location(name), value)
                self._values[name] = (value,)
        setters = {1: GL.glUniform1f, 2: GL.glUniform2f, 3: GL.glUniform3f, 4: GL.glUniform4f,
                   9: lambda location, *values: GL.glUniformMatrix3fv(location, 1, GL.GL_TRUE, values)}
        for name, values in floats.items():
            if self._values.get(name) != values and self.location(name) >= 0:
                setters[len(values)](self.location(name), *values)
                self._values[name] = values

    @staticmethod
    def uniform_values(ints: Mapping[str, Any], floats: Mapping[str, Any]) -> tuple[dict, dict]:
        """`ints` as Python ints and `floats` as tuples of Python floats, for `set_uniforms`."""
        return ({name: int(value) for name, value in ints.items()},
                {name: tuple(float(x) for x in np.asarray(value, dtype=np.float64).reshape(-1))
                 for name, value in floats.items()})

    def delete(self) -> None:
        _gl().glDeleteProgram(self.id)


class _RenderTarget:
    """A framebuffer of one size: a colour texture, RGBA8 (GL_LINEAR, for upscaling) or, for
    `linear`, RGBA32F (the frame's linear sRGB, summed over the channel groups), and, if asked, a
    float32 depth buffer (the classification's depths are compared exactly)."""

    def __init__(self, width: int, height: int, depth: bool, linear: bool = False):
        GL = _gl()
        self.size = (int(width), int(height))
        self.texture = int(GL.glGenTextures(1))
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.texture)
        if linear:
            GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA32F, width, height, 0, GL.GL_RGBA, GL.GL_FLOAT, None)
        else:
            GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA8, width, height, 0, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, None)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
        for wrap in (GL.GL_TEXTURE_WRAP_S, GL.GL_TEXTURE_WRAP_T):
            GL.glTexParameteri(GL.GL_TEXTURE_2D, wrap, GL.GL_CLAMP_TO_EDGE)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self.depth = None
        if depth:
            self.depth = int(GL.glGenRenderbuffers(1))
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self.depth)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT32F, width, height)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)
        self.framebuffer = int(GL.glGenFramebuffers(1))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.framebuffer)
        GL.glFramebufferTexture2D(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_TEXTURE_2D, self.texture, 0)
        if self.depth is not None:
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, self.depth)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            self.delete()
            raise RuntimeError(f"the preview's {width}x{height} framebuffer is incomplete (status {int(status):#x})")

    def delete(self) -> None:
        GL = _gl()
        GL.glDeleteFramebuffers(1, [self.framebuffer])
        GL.glDeleteTextures([self.texture])
        if self.depth is not None:
            GL.glDeleteRenderbuffers(1, [self.depth])


def _rgba(array: np.ndarray) -> np.ndarray:
    """(..., 3) -> float32 (..., 4), alpha 1. The tables are uploaded as RGBA (alpha unused):
    llvmpipe filters 16-byte float texels about a quarter faster than 12-byte RGB ones
    (measured on 2 cores: 67 -> 52 ms of CPU per 800x600 frame from the ground)."""
    rgba = np.ones(array.shape[:-1] + (4,), dtype=np.float32)
    rgba[..., :3] = array
    return rgba


def channel_groups(n_channels: int) -> list[slice]:
    """The channels each group of CHANNELS_PER_GROUP shades: [0:3], [3:6], ...; the last group
    may be short (its missing channels are padded by `_padded_group`)."""
    return [slice(start, min(start + CHANNELS_PER_GROUP, n_channels))
            for start in range(0, n_channels, CHANNELS_PER_GROUP)]


def _padded_group(array: np.ndarray, group: slice, fill: float) -> np.ndarray:
    """The channels `group` of `array` (channel last), padded to CHANNELS_PER_GROUP with `fill`.
    Padding with a transmittance of 1 and with zero scattering, irradiance, Sun and albedo, and
    a zero column of the colour matrix, makes a padded channel black and harmless (no 0 / 0)."""
    part = np.asarray(array)[..., group]
    missing = CHANNELS_PER_GROUP - part.shape[-1]
    if missing == 0:
        return part
    return np.concatenate([part, np.full(part.shape[:-1] + (missing,), fill, dtype=part.dtype)], axis=-1)


#: What a padded channel of each texture holds (see `_padded_group`).
_PADDING = {"transmittance": 1.0, "irradiance": 0.0, "scattering_ground": 0.0, "single_mie_ground": 0.0,
            "scattering_camera": 0.0, "single_mie_camera": 0.0}


class _AtmosphereGL:
    """Everything the preview keeps in one GL context: the table textures, the programs, the
    framebuffers, and the drawing of a frame.

    `set` only queues tables; they are uploaded at the next frame, with the context current, so
    new tables can be given at any time, from any callback. Every other method needs the context
    current.

    A frame (see atmosphere.frag): at the internal size (the output size times render_scale,
    rounded), a classification pass writes each pixel's kind (ground, sky, space) as its depth
    in a float32 depth buffer, then three full-screen passes, one per kind, each draw at their
    kind's depth with GL_EQUAL and early fragment tests, so each pixel runs the shading of its
    own kind once (from inside the atmosphere the space pass is skipped, having no pixels).
    The scattering tables are sampled one r layer at a time (2D): the ground's, uploaded with
    the tables, and the layer at the r where the frame's rays start, blended on the CPU when
    that r changes (`_update_ray_start_layers`).

    Colour (see render/preview/_tables.py): the shading passes run once per group of three
    channels (`channel_groups`: one group for 3 wavelengths, 5 for 15), each with its group's
    textures, Sun, albedo and columns of the colour matrix, and each adds colour_matrix[:, g]
    L[g] to a float32 RGBA image (additive blending), so that the image holds linear sRGB =
    colour_matrix L over all channels. A last pass (tone_map.frag) tone maps and sRGB encodes it
    into an RGBA8 texture (a single group's passes write there directly, tone mapped), which is
    read back directly (render_scale 1) or drawn into the output with bilinear filtering
    (upscale.frag): the output framebuffer of an offscreen frame, or the window.
    """

    def __init__(self):
        self.textures: dict[tuple[int, str], int] = {}  # (group, texture key) -> GL texture
        self.tables: PreviewTables | None = None
        self.atmosphere: PreviewAtmosphere | None = None
        self.pending: tuple[PreviewAtmosphere, PreviewTables] | None = None
        self.programs: dict[str, _Program] = {}
        self.targets: dict[str, _RenderTarget] = {}
        self._vao: int | None = None
        self._ray_start_layer: tuple[int, int, float] | None = None  # what the *_camera textures hold

    # ------------------------------------------------------------------ resources
    def set(self, atmosphere: PreviewAtmosphere, tables: PreviewTables) -> None:
        """Queue new tables; they are uploaded at the next frame (context current)."""
        self.pending = (atmosphere, tables)

    def _upload_pending(self) -> None:
        if self.pending is None:
            return
        GL = _gl()
        atmosphere, tables = self.pending
        self.pending = None
        self._delete_textures()
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        arrays = {"transmittance": tables.transmittance, "irradiance": tables.irradiance,
                  "scattering_ground": tables.scattering[0], "single_mie_ground": tables.single_mie[0],
                  "scattering_camera": tables.scattering[0], "single_mie_camera": tables.single_mie[0]}
        for group_index, group in enumerate(channel_groups(tables.n_channels)):
            for name in _TEXTURE_KEYS:
                array = _padded_group(arrays[name], group, _PADDING[name])  # (height, width, 3)
                texture = int(GL.glGenTextures(1))
                GL.glBindTexture(GL.GL_TEXTURE_2D, texture)
                GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR)
                GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
                for wrap in (GL.GL_TEXTURE_WRAP_S, GL.GL_TEXTURE_WRAP_T):
                    GL.glTexParameteri(GL.GL_TEXTURE_2D, wrap, GL.GL_CLAMP_TO_EDGE)
                GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA32F, array.shape[1], array.shape[0], 0, GL.GL_RGBA,
                                GL.GL_FLOAT, _rgba(array))
                GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
                self.textures[group_index, name] = texture
        self.atmosphere, self.tables = atmosphere, tables
        self._ray_start_layer = None

    def _update_ray_start_layers(self, view: _FrameView, above: bool) -> None:
        """Fill the *_camera textures with the scattering tables at the r where every view ray
        of the frame starts: the camera's, or the top of the atmosphere for a camera above it
        (the shaders move such rays there). Bruneton's u_r = 0.5/n + (rho/H)(1 - 1/n), and the
        layer blended as GL_LINEAR blends it, at the exact weight (numpy, float64)."""
        a, t = self.atmosphere, self.tables
        h2 = a.top_radius_km**2 - a.bottom_radius_km**2
        rho2 = h2 if above else min(max(view.altitude_km * (2.0 * a.bottom_radius_km + view.altitude_km), 0.0), h2)
        n = t.r_size
        u_r = 0.5 / n + math.sqrt(rho2 / h2) * (1.0 - 1.0 / n)
        lower, upper, weight = _linear_weights(np.array(u_r), n)
        key = (int(lower), int(upper), float(weight[0]))
        if key == self._ray_start_layer:
            return
        GL = _gl()
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        for name, table in (("scattering_camera", t.scattering), ("single_mie_camera", t.single_mie)):
            f = key[2]
            layer = table[key[0]] if f == 0.0 else (table[key[0]].astype(np.float64) * (1.0 - f)
                                                    + table[key[1]].astype(np.float64) * f)
            for group_index, group in enumerate(channel_groups(t.n_channels)):
                part = _padded_group(layer, group, _PADDING[name])
                GL.glBindTexture(GL.GL_TEXTURE_2D, self.textures[group_index, name])
                GL.glTexSubImage2D(GL.GL_TEXTURE_2D, 0, 0, 0, part.shape[1], part.shape[0], GL.GL_RGBA, GL.GL_FLOAT,
                                   _rgba(part))
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self._ray_start_layer = key

    def _program(self, name: str, tone_mapped: bool = False) -> _Program:
        """The program of a pass (one of FRAME_PASSES, "TONE_MAP" or "UPSCALE"), compiled on first
        use; a shading pass `tone_mapped` writes its colour tone mapped (a frame of one group)."""
        key = f"{name}_TONE_MAPPED" if tone_mapped else name
        if key not in self.programs:
            vertex = _shader_source(VERTEX_SHADER)
            if name in ("UPSCALE", "TONE_MAP"):
                fragment = UPSCALE_SHADER if name == "UPSCALE" else TONE_MAP_SHADER
                self.programs[key] = _Program(vertex, _shader_source(fragment), {"shaded_image": 0})
            else:
                samplers = {sampler: FIRST_TEXTURE_UNIT + offset for offset, sampler in enumerate(_SAMPLER_NAMES)}
                defines = [f"PASS_{name}"] + (["WRITE_TONE_MAPPED"] if tone_mapped else [])
                self.programs[key] = _Program(vertex, _shader_source(FRAGMENT_SHADER, defines), samplers)
        return self.programs[key]

    def _target(self, name: str, size: tuple[int, int], depth: bool, linear: bool = False) -> _RenderTarget:
        target = self.targets.get(name)
        if target is not None and target.size != tuple(size):
            target.delete()
            target = None
        if target is None:
            target = self.targets[name] = _RenderTarget(size[0], size[1], depth, linear)
        return target

    def _delete_textures(self) -> None:
        if self.textures:
            _gl().glDeleteTextures(list(self.textures.values()))
        self.textures = {}

    def _delete_programs(self) -> None:
        for program in self.programs.values():
            program.delete()
        self.programs = {}

    def delete(self) -> None:
        """Free every GL object of this state (the context must be current)."""
        self._delete_textures()
        self._delete_programs()
        for target in self.targets.values():
            target.delete()
        self.targets = {}
        if self._vao is not None:
            _gl().glDeleteVertexArrays(1, [self._vao])
            self._vao = None
        self.tables = self.atmosphere = None

    # ------------------------------------------------------------------ drawing
    def _uniforms(self, view: _FrameView, size: tuple[int, int]) -> tuple[dict, dict]:
        """The uniforms every pass and group shares (`_group_uniforms` has the rest)."""
        a, t = self.atmosphere, self.tables
        d_min, d_max = a.top_radius_km - a.bottom_radius_km, math.sqrt(a.top_radius_km**2 - a.bottom_radius_km**2)
        # Bruneton's A of the mu_s mapping (commit d9954923), in float64.
        mu_s_min_distance = (-a.bottom_radius_km * a.mu_s_min
                             + math.sqrt(a.bottom_radius_km**2 * (a.mu_s_min**2 - 1.0) + a.top_radius_km**2))
        ints = {
            "transmittance_texture_width": t.transmittance.shape[1],
            "transmittance_texture_height": t.transmittance.shape[0],
            "scattering_texture_r_size": t.r_size,
            "scattering_texture_mu_size": t.mu_size,
            "scattering_texture_mu_s_size": t.mu_s_size,
            "scattering_texture_nu_size": t.nu_size,
            "irradiance_texture_width": t.irradiance.shape[1],
            "irradiance_texture_height": t.irradiance.shape[0],
        }
        floats = {
            "sun_angular_radius": a.sun_angular_radius,
            "bottom_radius": a.bottom_radius_km,
            "top_radius": a.top_radius_km,
            "atmosphere_h": d_max,
            "mu_s_mapping_a": (mu_s_min_distance - d_min) / (d_max - d_min),
            "mie_phase_function_g": a.mie_phase_g,
            "sun_size": (math.tan(a.sun_angular_radius), math.cos(a.sun_angular_radius)),
            "kind_depths": tuple(KIND_DEPTHS[kind] for kind in ("GROUND", "SKY", "SPACE")),
            "viewport_size": size,
            "camera": view.camera_km,
            "camera_altitude": view.altitude_km,
            "view_right": view.right,
            "view_up": view.up,
            "view_forward": view.forward,
            "view_tan_half_fov": view.tan_half_fov,
            "sun_direction": view.sun_direction,
        }
        return _Program.uniform_values(ints, floats)

    def _group_uniforms(self, group: slice) -> dict:
        """A channel group's Sun, albedo and columns of the colour matrix (a mat3, row by row)."""
        a = self.atmosphere
        return _Program.uniform_values({}, {
            "solar_irradiance": _padded_group(a.solar_irradiance, group, 0.0),
            "ground_albedo": _padded_group(a.ground_albedo, group, 0.0),
            "colour_matrix": _padded_group(a.colour_matrix, group, 0.0),
        })[1]

    def shade(self, view: _FrameView, size: tuple[int, int]) -> _RenderTarget:
        """A frame of `size` pixels into the 'shaded' target (RGBA8, tone mapped), which is
        returned: the classification, the shading passes of every channel group added up in the
        'linear' target, and the tone mapping. With one group (up to 3 wavelengths) there is
        nothing to add up: its shading passes tone map their colour into 'shaded' themselves,
        which saves a float32 image and a pass (about a fifth of the frame on llvmpipe)."""
        GL = _gl()
        self._upload_pending()
        if self.tables is None or self.atmosphere is None:
            raise RuntimeError("preview tables were never given to the renderer")
        if self._vao is None:
            self._vao = int(GL.glGenVertexArrays(1))  # no attributes: the corners come from gl_VertexID
        groups = channel_groups(self.tables.n_channels)
        one_group = len(groups) == 1
        target = self._target("shaded", size, depth=True) if one_group else self._target("linear", size, depth=True,
                                                                                           linear=True)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, target.framebuffer)
        GL.glViewport(0, 0, size[0], size[1])
        for capability in (GL.GL_BLEND, GL.GL_CULL_FACE, GL.GL_SCISSOR_TEST, GL.GL_STENCIL_TEST, GL.GL_MULTISAMPLE):
            GL.glDisable(capability)
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
        GL.glClearColor(0.0, 0.0, 0.0, 0.0)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthRange(0.0, 1.0)
        GL.glBindVertexArray(self._vao)
        # The shader's test of a camera above the atmosphere, r > top_radius with r = bottom_radius
        # + camera_altitude, in float32. From above, every shaded ray starts on the top of the
        # atmosphere; from inside, at the camera, and no ray can miss the atmosphere, so there
        # are no SPACE pixels and that pass is skipped.
        a = self.atmosphere
        above = bool(np.float32(a.bottom_radius_km) + np.float32(view.altitude_km) > np.float32(a.top_radius_km))
        self._update_ray_start_layers(view, above)
        ints, floats = self._uniforms(view, size)
        # Every pixel's kind as its depth, no colour.
        program = self._program("CLASSIFY")
        GL.glUseProgram(program.id)
        GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_ALWAYS)
        program.set_uniforms(ints, floats | {"pass_depth": (0.0,)})
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
        # Each group's colour added to the pixels of each kind, at that kind's depth only.
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
        GL.glDepthMask(GL.GL_FALSE)
        GL.glDepthFunc(GL.GL_EQUAL)
        if not one_group:
            GL.glEnable(GL.GL_BLEND)
            GL.glBlendEquation(GL.GL_FUNC_ADD)
            GL.glBlendFunc(GL.GL_ONE, GL.GL_ONE)
        exposure = {"exposure": (float(view.exposure),)}
        for group_index, group in enumerate(groups):
            for offset, key in enumerate(_TEXTURE_KEYS):
                GL.glActiveTexture(GL.GL_TEXTURE0 + FIRST_TEXTURE_UNIT + offset)
                GL.glBindTexture(GL.GL_TEXTURE_2D, self.textures[group_index, key])
            group_floats = floats | self._group_uniforms(group) | exposure
            for name in FRAME_PASSES[1:]:
                if name == "SPACE" and not above:
                    continue
                program = self._program(name, tone_mapped=one_group)
                GL.glUseProgram(program.id)
                program.set_uniforms(ints, group_floats | {"pass_depth": (2.0 * KIND_DEPTHS[name] - 1.0,)})
                GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glDisable(GL.GL_BLEND)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        if one_group:
            shaded = target
        else:  # tone mapping and sRGB encoding of the sum into the RGBA8 target
            GL.glDisable(GL.GL_DEPTH_TEST)
            shaded = self._target("shaded", size, depth=True)
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, shaded.framebuffer)
            program = self._program("TONE_MAP")
            GL.glUseProgram(program.id)
            program.set_uniforms({}, exposure | {"pass_depth": (0.0,)})
            GL.glBindTexture(GL.GL_TEXTURE_2D, target.texture)
            GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
            GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
            GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glUseProgram(0)
        GL.glBindVertexArray(0)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return shaded

    def upscale(self, source: _RenderTarget, framebuffer: int, size: tuple[int, int]) -> None:
        """Draw `source` over the whole of `framebuffer` (0: the window) of `size`, bilinearly."""
        GL = _gl()
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, framebuffer)
        GL.glViewport(0, 0, size[0], size[1])
        for capability in (GL.GL_DEPTH_TEST, GL.GL_BLEND, GL.GL_CULL_FACE, GL.GL_SCISSOR_TEST, GL.GL_STENCIL_TEST,
                           GL.GL_MULTISAMPLE):
            GL.glDisable(capability)
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
        program = self._program("UPSCALE")
        GL.glUseProgram(program.id)
        program.set_uniforms({}, {"output_size": (float(size[0]), float(size[1])), "pass_depth": (0.0,)})
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, source.texture)
        GL.glBindVertexArray(self._vao)
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
        GL.glBindVertexArray(0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glUseProgram(0)
        GL.glEnable(GL.GL_DEPTH_TEST)

    def draw(self, view: _FrameView, framebuffer: int, size: tuple[int, int], render_scale: float) -> None:
        """A frame shaded at `size` times `render_scale` and drawn over `framebuffer` of `size`."""
        shaded = self.shade(view, internal_size(size[0], size[1], render_scale))
        self.upscale(shaded, framebuffer, size)

    def render_offscreen(self, view: _FrameView, size: tuple[int, int], render_scale: float) -> np.ndarray:
        """A frame of `size`, read back: uint8 (height, width, 3), row 0 at the top."""
        GL = _gl()
        width, height = size
        shaded_size = internal_size(width, height, render_scale)
        source = self.shade(view, shaded_size)
        if shaded_size != (width, height):
            output = self._target("output", size, depth=False)
            self.upscale(source, output.framebuffer, size)
            source = output
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, source.framebuffer)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        data = GL.glReadPixels(0, 0, width, height, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, 0)
        return np.ascontiguousarray(np.flip(np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3), axis=0))

