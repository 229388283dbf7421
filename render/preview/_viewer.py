"""The interactive preview window: pyrender's Viewer (window, trackball) drawing the frames of
`_AtmosphereGL`, with keys for the Sun, the exposure, the render scale and reloading."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from atmos_warp.errors import OptionError
from atmos_warp.parameters import AtmosphereParameters

from ._camera import (MAX_CAMERA_DISTANCE_IN_TOP_RADII, _checked_size, look_at_pose, sun_direction_from_angles,
                      vertical_fov_rad)
from ._gl import _AtmosphereGL, _frame_view, _gl, _import_pyrender, checked_render_scale
from ._shading import DEFAULT_EXPOSURE
from ._tables import preview_atmosphere, prepare_tables

#: The interactive viewer's default render_scale (`run_viewer`): the window's pixels shaded at
#: half the resolution per axis and upscaled bilinearly (the x key toggles full resolution).
VIEWER_RENDER_SCALE = 0.5


def run_viewer(params_path, reload_tables: Callable[[AtmosphereParameters], Mapping[str, Any]], *,
               tables: Mapping[str, Any] | None = None, colour_matrix=None,
               camera_position_m=None, look_at_m=None, up=(0.0, 0.0, 1.0), view_center_m=None,
               fov_deg: float = 50.0, sun_zenith_deg: float = 60.0, sun_azimuth_deg: float = 135.0,
               width: int = 1024, height: int = 768, exposure: float = DEFAULT_EXPOSURE, solar_irradiance=None,
               ground_albedo=None, render_scale: float = VIEWER_RENDER_SCALE, close_after_s: float | None = None,
               screenshot_path=None, on_start: Callable[[Any], None] | None = None,
               report: Callable[[str], None] | None = None) -> dict[str, Any]:
    """An interactive preview window (pyrender's Viewer); returns when the window closes.

    `params_path`: the JSON parameters file, read now and again on each `p` key press;
    `reload_tables(params) -> tables` turns parameters into tables (the precompute), called at
    start (unless `tables` is given) and on each reload; a failing reload keeps the old tables
    and shows the error.

    `render_scale` (default VIEWER_RENDER_SCALE = 0.5): the window is shaded at this share of
    its resolution per axis and upscaled bilinearly (the sky and the aerial perspective are
    smooth; software GL reaches interactive rates only so); 1 shades every pixel.

    Controls: mouse = pyrender's trackball (left drag orbits about `view_center_m`, default
    the look-at point; wheel or right drag zooms; shift/middle drag pans; ctrl drag rolls);
    arrow keys or j/l (azimuth) and i/k (zenith) move the Sun; p reloads the parameters;
    +/- change the exposure; x toggles between `render_scale` and full resolution; z resets
    the view; q quits. The window caption shows the frame rate, the render time of a frame,
    the Sun's angles, the exposure, the render scale and the last key's effect (not a text
    overlay: pyrender 0.1.45's font loading fails with current freetype).

    The default view is from space, 2.5 planet radii from the planet's centre, orbiting it.
    `close_after_s` closes the window by itself (for tests and benchmarks), `screenshot_path`
    saves the last frame shown as a PNG, `on_start(viewer)` is called once the window is up
    (to script it: dispatch key or mouse events), `report` receives the reload messages
    (default: stderr). Returns {'frames', 'fps', 'render_ms'} measured over the session (the
    first frame, which compiles the shaders, not counted) and the final 'sun_zenith_deg',
    'sun_azimuth_deg', 'exposure', 'render_scale', 'reloads' (successful reloads) and
    'camera_position_m'.

    Needs an X display and a process in which PyOpenGL was not imported for EGL.
    """
    pyrender = _import_pyrender(offscreen=False)
    import pyglet
    from pyrender.trackball import Trackball

    params_path = Path(params_path)
    params = AtmosphereParameters.load(params_path)
    if tables is None:
        tables = reload_tables(params)
    width, height = _checked_size(width, height)
    scales = [checked_render_scale(render_scale), 1.0]  # [current, the other one of the x key]
    overrides = dict(colour_matrix=colour_matrix, solar_irradiance=solar_irradiance, ground_albedo=ground_albedo)
    atmosphere = preview_atmosphere(params, tables, **overrides)
    gl_state = _AtmosphereGL()
    gl_state.set(atmosphere, prepare_tables(tables))
    centre = np.array([0.0, 0.0, -atmosphere.bottom_radius_m])
    if camera_position_m is None:
        camera_position_m = centre + 2.5 * atmosphere.bottom_radius_m * np.array([0.0, -0.94, 0.34])
    if look_at_m is None:
        look_at_m = centre
    if view_center_m is None:
        view_center_m = look_at_m
    pose = look_at_pose(camera_position_m, look_at_m, up)
    # The scene holds only the camera: the frame is drawn by _AtmosphereGL, not by pyrender.
    scene = pyrender.Scene(bg_color=np.array([0.0, 0.0, 0.0, 1.0]), ambient_light=np.zeros(3))
    scene.add(pyrender.PerspectiveCamera(yfov=vertical_fov_rad(fov_deg, width, height), znear=1.0, zfar=None),
              name="camera", pose=pose)
    say = report or (lambda message: print(message, file=sys.stderr))
    stats = {"frames": 0, "render_seconds": 0.0, "start": None, "reloads": 0, "camera": pose[:3, 3].copy()}
    sun_angles = [float(sun_zenith_deg), float(sun_azimuth_deg)]
    view_state = {"exposure": float(exposure)}
    key = pyglet.window.key

    class AtmosphereViewer(pyrender.Viewer):
        """pyrender's Viewer (window, trackball) drawing the atmosphere with _AtmosphereGL, with
        Sun / reload / exposure / render-scale keys and a frame-rate caption."""

        def _init_and_start_app(self):
            self._fps, self._caption_time, self._frames_since_caption = 0.0, 0.0, 0
            self._note, self._note_until = "", 0.0
            self._screenshot_pending = False
            if close_after_s is not None:
                pyglet.clock.schedule_once(lambda dt: self._finish(), float(close_after_s))
            if on_start is not None:
                pyglet.clock.schedule_once(lambda dt: on_start(self), 0.0)
            super()._init_and_start_app()

        def _reset_view(self):
            # pyrender scales panning with the scene's bounding box, which is empty here; scale
            # it with the distance to the orbit centre instead.
            super()._reset_view()
            distance = float(np.linalg.norm(self._default_camera_pose[:3, 3] - np.asarray(view_center_m)))
            self._trackball = Trackball(self._default_camera_pose, self.viewport_size, max(distance, 1000.0),
                                        np.asarray(view_center_m, dtype=np.float64))

        def _finish(self):
            if screenshot_path is None:
                self.on_close()
            else:  # the next frame saves itself from the back buffer, then the window closes
                self._screenshot_pending = True

        def _frame_size(self) -> tuple[int, int]:
            return tuple(int(v) for v in self.get_framebuffer_size())

        def _render(self):
            camera_pose = self._trackball.pose
            # Keep the camera between 1 m above the ground and MAX_CAMERA_DISTANCE_IN_TOP_RADII.
            offset = camera_pose[:3, 3] - centre
            r = float(np.linalg.norm(offset))
            r_ok = min(max(r, atmosphere.bottom_radius_m + 1.0),
                       MAX_CAMERA_DISTANCE_IN_TOP_RADII * atmosphere.top_radius_m)
            if r_ok != r and r > 0.0:
                camera_pose[:3, 3] = centre + offset * (r_ok / r)  # the trackball's own pose, moved
            self._camera_node.matrix = camera_pose.copy()
            stats["camera"] = camera_pose[:3, 3].copy()
            frame_width, frame_height = self._frame_size()
            tan_half_y = math.tan(self._default_persp_cam.yfov / 2.0)
            view = _frame_view(atmosphere, camera_pose, tan_half_y * frame_width / frame_height, tan_half_y,
                               sun_direction_from_angles(*sun_angles), view_state["exposure"])
            GL = _gl()
            start = time.perf_counter()
            gl_state.draw(view, 0, (frame_width, frame_height), scales[0])
            GL.glFinish()
            now = time.perf_counter()
            if stats["start"] is None:
                stats["start"] = now  # the first frame compiles the shaders: not counted
            else:
                stats["frames"] += 1
                stats["render_seconds"] += now - start
            self._frames_since_caption += 1
            self._message_text = None  # pyrender's own key messages would need its broken fonts
            if now - self._caption_time > 0.5:
                if self._caption_time > 0.0:
                    self._fps = self._frames_since_caption / (now - self._caption_time)
                note = f"  |  {self._note}" if now < self._note_until else ""
                self.set_caption(f"atmos-warp preview: {self._fps:.1f} fps, {1e3 * (now - start):.0f} ms/frame  |  "
                                 f"sun zenith {sun_angles[0]:.0f} azimuth {sun_angles[1]:.0f} deg  |  "
                                 f"exposure {view_state['exposure']:.3g}  |  render scale {scales[0]:g}{note}")
                self._caption_time, self._frames_since_caption = now, 0

        def on_draw(self):
            # pyrender's on_draw, without its text: pyrender 0.1.45's font loading fails with
            # current freetype (IndexError on an empty glyph bitmap), so the frame rate and the
            # key messages go to the window caption instead of an overlay.
            if self._renderer is None:
                return
            if self.run_in_thread:
                self.render_lock.acquire()
            self.switch_to()
            self._render()  # covers every pixel of the window: no clear needed
            if self._screenshot_pending:
                self._save_back_buffer(screenshot_path)
                self._screenshot_pending = False
                pyglet.clock.schedule_once(lambda dt: self.on_close(), 0.0)
            if self.run_in_thread:
                self.render_lock.release()

        def on_close(self):
            if self._renderer is not None:  # the context is still there: free our GL objects
                self.switch_to()
                gl_state.delete()
            super().on_close()

        def _save_back_buffer(self, path):
            from PIL import Image

            GL = _gl()
            w, h = self._frame_size()
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, 0)
            GL.glReadBuffer(GL.GL_BACK)
            GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
            data = GL.glReadPixels(0, 0, w, h, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
            image = np.flip(np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3), axis=0)
            Image.fromarray(np.ascontiguousarray(image)).save(str(path))

        def _message(self, text: str):
            self._note, self._note_until = text, time.perf_counter() + 3.0
            self._caption_time = 0.0  # refresh the caption at the next frame

        def on_key_press(self, symbol, modifiers):
            moves = {key.LEFT: (0, -5.0), key.J: (0, -5.0), key.RIGHT: (0, 5.0), key.L: (0, 5.0),
                     key.UP: (1, -2.0), key.I: (1, -2.0), key.DOWN: (1, 2.0), key.K: (1, 2.0)}
            if symbol in moves:
                axis, step = moves[symbol]
                if axis == 0:
                    sun_angles[1] = (sun_angles[1] + step) % 360.0
                else:
                    sun_angles[0] = min(max(sun_angles[0] + step, 0.0), 180.0)
                self._message(f"Sun zenith {sun_angles[0]:.0f}, azimuth {sun_angles[1]:.0f} deg")
            elif symbol in (key.PLUS, key.EQUAL, key.NUM_ADD):
                view_state["exposure"] *= 1.25
                self._message(f"exposure {view_state['exposure']:.3g}")
            elif symbol in (key.MINUS, key.NUM_SUBTRACT):
                view_state["exposure"] /= 1.25
                self._message(f"exposure {view_state['exposure']:.3g}")
            elif symbol == key.X:
                scales.reverse()
                self._message(f"render scale {scales[0]:g}")
            elif symbol == key.P:
                self._reload()
            elif symbol == key.O:  # pyrender's orthographic camera: the shading is a pinhole's
                self._message("orthographic view not available")
            else:
                super().on_key_press(symbol, modifiers)

        def _reload(self):
            try:
                new_params = AtmosphereParameters.load(params_path)
                new_tables = reload_tables(new_params)
                new_atmosphere = preview_atmosphere(new_params, new_tables, **overrides)
                if (new_atmosphere.bottom_radius_km, new_atmosphere.top_radius_km) != (
                        atmosphere.bottom_radius_km, atmosphere.top_radius_km):
                    raise OptionError("the planet's radii changed; restart the viewer to see a new planet size")
                gl_state.set(new_atmosphere, prepare_tables(new_tables))
            except Exception as error:  # keep the old tables; show why
                say(f"reload of {params_path} failed: {error}")
                self._message("reload failed (see the terminal)")
                return
            stats["reloads"] += 1
            self._message(f"reloaded {params_path.name}")
            say(f"reloaded {params_path}")

    AtmosphereViewer(scene, viewport_size=(width, height), window_title="atmos-warp preview",
                     refresh_rate=60.0, view_center=np.asarray(view_center_m, dtype=np.float64),
                     use_raymond_lighting=False, use_direct_lighting=False)
    frames = stats["frames"]
    render_s = stats["render_seconds"]
    return {"frames": float(frames), "fps": frames / render_s if render_s > 0 else 0.0,
            "render_ms": 1e3 * render_s / frames if frames else 0.0, "sun_zenith_deg": sun_angles[0],
            "sun_azimuth_deg": sun_angles[1], "exposure": view_state["exposure"], "render_scale": scales[0],
            "reloads": float(stats["reloads"]), "camera_position_m": [float(x) for x in stats["camera"]]}

