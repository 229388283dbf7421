"""Real-time OpenGL preview of a precomputed atmosphere: offscreen frames, a benchmark, a viewer.

The tables of Bruneton & Neyret's precomputed scattering (docs/conventions.md) are uploaded as
float textures and sampled by a GLSL port of Bruneton's rendering functions
(render/shaders/atmosphere_functions.glsl, after atmosphere/functions.glsl of
github.com/ebruneton/precomputed_atmospheric_scattering), and the scene is shaded as in his
demo (render/shaders/atmosphere.frag, after atmosphere/demo/demo.glsl): a spherical Lambertian
planet lit by GetSunAndSkyIrradiance and seen through GetSkyRadianceToPoint, the sky from
GetSkyRadiance, the solar disc; the spectral radiance is converted to linear sRGB by the
colour matrix of the atmosphere's wavelengths (the renderer's, see Colour below), then tone
mapped with the exposure, 1 - exp(-colour exposure), and the sRGB transfer curve.

Entry points:

* `render_preview_frame(params, tables, ...)`: one offscreen (EGL) frame, uint8 (H, W, 3), and
  the seconds it took.
* `preview_frame_rate(params, tables, ...)`: frames per second over N offscreen frames.
* `PreviewRenderer`: the offscreen renderer kept open, for many frames or new tables. Each has
  its own GL context; any number can be open at once, and closing one leaves the others working.
* `run_viewer(params_path, reload_tables, ...)`: an interactive window (pyrender's Viewer):
  the mouse orbits the camera (pyrender's trackball), the arrow keys or j/l/i/k move the Sun,
  p reloads the parameters file through `reload_tables(params) -> tables`, +/- change the
  exposure, x toggles full resolution; the frame rate is shown in the window caption.
* `reference_preview_frame(...)` and `reference_view_ray_radiance(...)`: the same shading in
  numpy (float64, with GL_LINEAR texture sampling emulated texel for texel), the expectation
  the GL frames are tested against, and reusable to compare any other renderer with.

The frame. World frame in metres: x east, y north, z up, the planet centre at
(0, 0, -bottom_radius) so that z = 0 is the ground under the origin. Every pixel is the view
ray through its centre, intersected in the fragment shader with the exact spheres of the ground
and of the top of the atmosphere (as Bruneton's demo does with its full-screen quad), and is of
one of three kinds: ground, sky, or space (a ray from a camera above the atmosphere that misses
it). A frame is passes of one full-screen triangle (no meshes: nothing but the rays decides
a colour): a classification pass writes each pixel's kind as its depth, then one shading pass
per kind draws at that depth with GL_EQUAL and early fragment tests, so each pixel is shaded once
per group of three channels and runs only the code of its kind (atmosphere.frag explains why
this matters on software GL), then a tone mapping pass.
Inside the shaders lengths are in km (as Bruneton's demo); the camera's altitude comes from
float64 so that r^2 - R^2, which decides the horizon, is exact (atmosphere_functions.glsl), and
float32 then resolves the camera's distance to the planet centre to ~0.5 m elsewhere.

Render scale. `render_scale` s in (0, 1] shades the frame at round(W s) x round(H s) pixels (the
same field of view) and draws that image, tone mapped and sRGB encoded, over the W x H output
with bilinear filtering (GL_LINEAR, render/shaders/upscale.frag). The sky and the aerial
perspective vary smoothly, so s = 0.5 mostly softens the horizon line and the Sun's limb, at a
quarter of the shading cost. Offscreen frames default to s = 1 (every pixel shaded, what the
tests compare); the interactive viewer defaults to VIEWER_RENDER_SCALE = 0.5.

Tables. A mapping with float32 arrays 'transmittance' (R_T, MU_T, C), 'scattering'
(R, MU, NU, MU_S, C), 'single_mie_scattering' (same) and 'irradiance' (R_E, MU_S_E, C), one
channel per wavelength of the parameters (any number, in any order). The solar irradiance and
the ground albedo per channel come from, in order: the `solar_irradiance` / `ground_albedo`
arguments, optional (C,) arrays of the same names in the tables mapping (tables whose channels
are not the parameters' wavelengths carry their own), or the parameters when they have exactly
C wavelengths.

Colour. A pixel's colour is linear sRGB = M L, L its spectral radiance at the C channels and M
the (3, C) matrix atmos_warp.spectrum.spectral_radiance_to_linear_srgb_matrix(wavelengths_nm),
the one render/image.py converts its radiance with, so both renderers give the same colours
(tests/test_preview_vs_render.py), whatever the wavelengths and their order. The shaders shade
three channels per pass and add up each group's share M[:, g] L[g] (render/preview/_tables.py
says why the tables themselves cannot be converted to colour first): one group for the usual 3
wavelengths, 5 for 15, 16 for 47, each costing about a 3-wavelength frame. `colour_matrix`
(3, C) replaces M, for tables whose channels are not the parameters' wavelengths.

Cameras: pinhole, `fov_deg` is the *horizontal* field of view, square pixels, pixel centres at
+0.5 from the top-left corner (docs/conventions.md), looking from `camera_position_m` at
`look_at_m` with `up` as the image's up direction.

Platform notes (pyrender 0.1.45 with NumPy 2, Mesa): pyrender needs `np.infty`, which NumPy 2
removed, so it is restored before pyrender is imported. Offscreen rendering uses EGL
(PYOPENGL_PLATFORM=egl, set before OpenGL is first imported; Mesa's llvmpipe works without a
GPU) through pyrender's EGL platform, except that closing a renderer destroys only its own
context: every EGL context of a process shares one EGL display, which pyrender's
`delete_context` terminates, breaking every other open renderer; here the display stays
initialised until the process ends. The viewer needs an X display (Xvfb will do:
`xvfb-run -s "-screen 0 1280x800x24"`) and must run in a process where OpenGL was *not*
imported for EGL: PyOpenGL binds its platform on first import, so call it from a fresh process
or use `python -m render.preview view ...`; pyrender provides its window and trackball, and the
frames are drawn by this package. The tables are uploaded with PyOpenGL (`pyrender.Texture`
stores float data as 8 bits) as GL_RGBA32F (alpha unused: llvmpipe filters 16-byte texels
faster than 12-byte ones), GL_LINEAR, GL_CLAMP_TO_EDGE.

Modules (the public names are re-exported here; import them from `render.preview`):

* `_tables`: the tables in the layout of GL textures (`prepare_tables`), the shader's scalars
  and the colour matrix of the wavelengths (`preview_atmosphere`);
* `_camera`: the pinhole look-at camera, its pixel directions, the Sun's direction;
* `_shading`: the numpy twin of the shaders (`reference_preview_frame`) and the tone map;
* `_gl`: GL plumbing: shader sources, programs, framebuffers, the table textures and the
  passes of a frame in one GL context (`_AtmosphereGL`);
* `_offscreen`: offscreen contexts (EGL, OSMesa), `PreviewRenderer`, `render_preview_frame`,
  `preview_frame_rate`, `gl_context_available`;
* `_viewer`: the interactive window, `run_viewer`;
* `__main__`: the command line, `python -m render.preview view|frame|bench`.
"""

from ._camera import (MAX_CAMERA_DISTANCE_IN_TOP_RADII, look_at_pose, pinhole_view_directions,
                      sun_direction_from_angles, vertical_fov_rad)
from ._gl import (FIRST_TEXTURE_UNIT, FRAGMENT_SHADER, FRAME_PASSES, KIND_DEPTHS, SHADER_DIR, UPSCALE_SHADER,
                  VERTEX_SHADER, checked_render_scale, internal_size)
from ._offscreen import PreviewRenderer, gl_context_available, preview_frame_rate, render_preview_frame
from ._shading import (DEFAULT_EXPOSURE, ReferenceFrame, reference_preview_frame, reference_view_ray_radiance,
                       sample_texture_2d, sample_texture_3d, to_uint8, tone_map)
from ._tables import LENGTH_UNIT_M, TABLE_KEYS, PreviewAtmosphere, PreviewTables, prepare_tables, preview_atmosphere
from ._viewer import VIEWER_RENDER_SCALE, run_viewer

__all__ = [
    "DEFAULT_EXPOSURE", "FIRST_TEXTURE_UNIT", "FRAGMENT_SHADER", "FRAME_PASSES", "KIND_DEPTHS", "LENGTH_UNIT_M",
    "MAX_CAMERA_DISTANCE_IN_TOP_RADII", "SHADER_DIR", "TABLE_KEYS", "UPSCALE_SHADER", "VERTEX_SHADER",
    "VIEWER_RENDER_SCALE", "PreviewAtmosphere", "PreviewRenderer", "PreviewTables", "ReferenceFrame",
    "checked_render_scale", "gl_context_available", "internal_size", "look_at_pose", "pinhole_view_directions",
    "prepare_tables", "preview_atmosphere", "preview_frame_rate", "reference_preview_frame",
    "reference_view_ray_radiance", "render_preview_frame", "run_viewer", "sample_texture_2d", "sample_texture_3d",
    "sun_direction_from_angles", "to_uint8", "tone_map", "vertical_fov_rad",
]
