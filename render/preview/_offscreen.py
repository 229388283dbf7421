"""Offscreen preview frames: a GL context of its own per renderer (EGL or OSMesa), the
`PreviewRenderer` kept open across frames, one-frame and frame-rate helpers."""

from __future__ import annotations

import functools
import math
import os
import time
from typing import Any, Mapping

import numpy as np

from atmos_warp.errors import OptionError
from atmos_warp.parameters import AtmosphereParameters

from ._camera import _check_camera_position, _checked_size, look_at_pose, vertical_fov_rad
from ._gl import _AtmosphereGL, _frame_view, _gl, _import_pyrender, checked_render_scale
from ._shading import DEFAULT_EXPOSURE
from ._tables import PreviewAtmosphere, preview_atmosphere, prepare_tables

# ====================================================================== offscreen contexts
@functools.lru_cache(maxsize=None)
def _context_only_egl_platform():
    """pyrender's EGLPlatform, except that deleting a context leaves the EGL display initialised.

    Every EGL context of a process lives on the same EGLDisplay (eglGetDisplay returns one
    display per device), and pyrender's EGLPlatform.delete_context calls eglTerminate on it,
    which pulls the display from under every other context still open: closing one preview
    renderer would break all the others. This one destroys its own context only; the display
    stays initialised, for the renderers still open and for later ones, until the process ends
    (eglInitialize of an initialised display is a no-op, so each new context just uses it).
    """
    from pyrender.platforms.egl import EGLPlatform

    class ContextOnlyEGLPlatform(EGLPlatform):
        def delete_context(self):
            from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

            if self._egl_display is None:
                return
            if self._egl_context is not None:
                # Release the thread's current context (each renderer makes its own current
                # before it draws), then destroy ours; never eglTerminate the shared display.
                eglMakeCurrent(self._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
                eglDestroyContext(self._egl_display, self._egl_context)
                self._egl_context = None
            self._egl_display = None

    return ContextOnlyEGLPlatform


class _OffscreenContext:
    """A GL context of its own for one offscreen renderer: EGL (PYOPENGL_PLATFORM=egl, the
    default; Mesa's llvmpipe works without a GPU) or OSMesa, through pyrender's platforms."""

    def __init__(self, width: int = 8, height: int = 8):
        _import_pyrender(offscreen=True)
        name = os.environ.get("PYOPENGL_PLATFORM")
        if name == "egl":
            from pyrender.platforms import egl

            device = egl.get_device_by_index(int(os.environ.get("EGL_DEVICE_ID", "0")))
            platform = _context_only_egl_platform()(width, height, device=device)
        elif name == "osmesa":
            from pyrender.platforms.osmesa import OSMesaPlatform  # each context its own buffer

            platform = OSMesaPlatform(width, height)
        else:
            raise RuntimeError(f"offscreen previews need PYOPENGL_PLATFORM=egl or osmesa, not {name!r}")
        platform.init_context()
        self._platform = platform

    def make_current(self) -> None:
        self._platform.make_current()

    def delete(self) -> None:
        self._platform.delete_context()


# ====================================================================== offscreen rendering
class PreviewRenderer:
    """An offscreen (EGL) preview renderer kept open across frames.

        with PreviewRenderer(params, tables, width=800, height=600) as renderer:
            image = renderer.render(camera_position_m=(0, 0, 100), look_at_m=(1e4, 0, 100),
                                    fov_deg=90, sun_direction=(0, 0.5, 0.87))

    `render_scale` (default 1: every output pixel shaded) shades the frame at round(width s) x
    round(height s) pixels and upscales it bilinearly to width x height (see the module notes);
    `render(..., render_scale=...)` overrides it for one frame. The first `render` compiles the
    shaders (slow on software GL); later ones only draw. Each renderer has its own GL context;
    closing one leaves the others working.

    The tables hold one channel per wavelength of `params`, shown in the colours the renderer
    gives them (render.preview's Colour notes); `colour_matrix` (3, C), `solar_irradiance` and
    `ground_albedo` (C,) are for tables whose channels are not the parameters' wavelengths.
    """

    def __init__(self, params: AtmosphereParameters, tables: Mapping[str, Any], *, width: int = 800,
                 height: int = 600, colour_matrix=None, solar_irradiance=None, ground_albedo=None,
                 render_scale: float = 1.0):
        self.width, self.height = _checked_size(width, height)
        self.render_scale = checked_render_scale(render_scale)
        self._gl_state = _AtmosphereGL()
        self._atmosphere: PreviewAtmosphere | None = None
        self._context: _OffscreenContext | None = None
        self.set_tables(params, tables, colour_matrix=colour_matrix, solar_irradiance=solar_irradiance,
                        ground_albedo=ground_albedo)
        self._context = _OffscreenContext(self.width, self.height)

    def set_tables(self, params: AtmosphereParameters, tables: Mapping[str, Any], *,
                   colour_matrix=None, solar_irradiance=None, ground_albedo=None) -> None:
        """Replace the atmosphere (uploaded at the next frame). The planet's radii must not change."""
        atmosphere = preview_atmosphere(params, tables, colour_matrix=colour_matrix,
                                        solar_irradiance=solar_irradiance, ground_albedo=ground_albedo)
        current = self._atmosphere
        if current is not None and (current.bottom_radius_km, current.top_radius_km) != (
                atmosphere.bottom_radius_km, atmosphere.top_radius_km):
            raise OptionError("set_tables cannot change the planet's radii; make a new PreviewRenderer")
        self._gl_state.set(atmosphere, prepare_tables(tables))
        self._atmosphere = atmosphere

    def render(self, *, camera_position_m, look_at_m, up=(0.0, 0.0, 1.0), fov_deg: float, sun_direction,
               exposure: float = DEFAULT_EXPOSURE, render_scale: float | None = None) -> np.ndarray:
        """One frame, uint8 (height, width, 3), row 0 at the top."""
        if self._context is None:
            raise RuntimeError("this PreviewRenderer is closed")
        scale = self.render_scale if render_scale is None else checked_render_scale(render_scale)
        pose = look_at_pose(camera_position_m, look_at_m, up)
        _check_camera_position(pose[:3, 3], self._atmosphere)
        tan_half_y = math.tan(vertical_fov_rad(fov_deg, self.width, self.height) / 2.0)
        view = _frame_view(self._atmosphere, pose, math.tan(math.radians(fov_deg) / 2.0), tan_half_y, sun_direction,
                           exposure)
        self._context.make_current()
        return self._gl_state.render_offscreen(view, (self.width, self.height), scale)

    def gl_info(self) -> dict[str, str]:
        """GL_RENDERER, GL_VERSION and GL_SHADING_LANGUAGE_VERSION of this renderer's context."""
        if self._context is None:
            raise RuntimeError("this PreviewRenderer is closed")
        self._context.make_current()
        return _gl_strings()

    def close(self) -> None:
        """Free this renderer's GL objects and context (other renderers are not affected)."""
        if self._context is None:
            return
        try:
            self._context.make_current()
            self._gl_state.delete()
        finally:
            self._context.delete()
            self._context = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # a renderer never closed frees its context when collected
        try:
            self.close()
        except Exception:
            pass


def _gl_strings() -> dict[str, str]:
    GL = _gl()
    return {name: GL.glGetString(getattr(GL, f"GL_{name}")).decode()
            for name in ("RENDERER", "VERSION", "SHADING_LANGUAGE_VERSION")}


def render_preview_frame(params: AtmosphereParameters, tables: Mapping[str, Any], *, camera_position_m, look_at_m,
                         up=(0.0, 0.0, 1.0), fov_deg: float, sun_direction, width: int = 800, height: int = 600,
                         exposure: float = DEFAULT_EXPOSURE, colour_matrix=None, solar_irradiance=None,
                         ground_albedo=None, render_scale: float = 1.0) -> tuple[np.ndarray, float]:
    """One offscreen frame, uint8 (height, width, 3), and the seconds it took to render.

    The seconds exclude creating the context, uploading the tables and compiling the shaders
    (a first, untimed frame does those), and include reading the frame back. `render_scale`
    < 1 shades fewer pixels and upscales (see PreviewRenderer); the default 1 shades them all.
    """
    view = dict(camera_position_m=camera_position_m, look_at_m=look_at_m, up=up, fov_deg=fov_deg,
                sun_direction=sun_direction, exposure=exposure)
    with PreviewRenderer(params, tables, width=width, height=height, colour_matrix=colour_matrix,
                         solar_irradiance=solar_irradiance, ground_albedo=ground_albedo,
                         render_scale=render_scale) as renderer:
        renderer.render(**view)
        start = time.perf_counter()
        image = renderer.render(**view)
        seconds = time.perf_counter() - start
    return image, seconds


def preview_frame_rate(params: AtmosphereParameters, tables: Mapping[str, Any], *, n_frames: int = 20,
                       camera_position_m=(0.0, 0.0, 1000.0), look_at_m=(100e3, 0.0, 1000.0), up=(0.0, 0.0, 1.0),
                       fov_deg: float = 90.0, sun_zenith_deg: float = 70.0, width: int = 800, height: int = 600,
                       exposure: float = DEFAULT_EXPOSURE, colour_matrix=None, solar_irradiance=None,
                       ground_albedo=None, render_scale: float = 1.0) -> float:
    """Frames per second of the offscreen preview over `n_frames` frames (the Sun turning in
    azimuth from frame to frame), after one untimed frame that compiles the shaders."""
    if int(n_frames) != n_frames or n_frames < 1:
        raise OptionError(f"n_frames {n_frames!r} must be a whole number >= 1")
    zenith = math.radians(sun_zenith_deg)

    def sun(i: int) -> np.ndarray:
        azimuth = 2.0 * math.pi * i / max(int(n_frames), 1)
        return np.array([math.sin(azimuth) * math.sin(zenith), math.cos(azimuth) * math.sin(zenith), math.cos(zenith)])

    view = dict(camera_position_m=camera_position_m, look_at_m=look_at_m, up=up, fov_deg=fov_deg, exposure=exposure)
    with PreviewRenderer(params, tables, width=width, height=height, colour_matrix=colour_matrix,
                         solar_irradiance=solar_irradiance, ground_albedo=ground_albedo,
                         render_scale=render_scale) as renderer:
        renderer.render(sun_direction=sun(0), **view)
        start = time.perf_counter()
        for i in range(int(n_frames)):
            renderer.render(sun_direction=sun(i), **view)
        seconds = time.perf_counter() - start
    return int(n_frames) / seconds


def gl_context_available() -> tuple[bool, str]:
    """Whether an offscreen GL context can be created here, and the renderer string or the reason."""
    try:
        context = _OffscreenContext(8, 8)
    except Exception as error:  # any failure means "no GL here"
        return False, f"{type(error).__name__}: {error}"
    try:
        context.make_current()
        strings = _gl_strings()
        info = f"{strings['RENDERER']} / {strings['VERSION']}"
    finally:
        context.delete()
    return True, info

