"""Load an `atmos-warp export --format bruneton-glsl` folder into OpenGL, for Bruneton's shaders.

An example, standalone (numpy, and PyOpenGL for the GL part), copied into every export:

    import load_textures as atmosphere
    source = atmosphere.assemble_shader(EXPORT, "precomputed_atmospheric_scattering/atmosphere/functions.glsl",
                                        open(EXPORT / "sky_example.frag").read())
    program = ...compile `source` as the fragment shader of a full-screen quad...
    textures = atmosphere.upload_textures(EXPORT)          # with a GL 3.3 context current
    glUseProgram(program); atmosphere.bind_textures(program, textures)

textures.json says, per texture, its file (raw little-endian float32, channels interleaved,
width fastest, then height, then depth), GL target, size and formats: the bytes go to
glTexImage2D / glTexImage3D as they are, GL_LINEAR, GL_CLAMP_TO_EDGE, as Bruneton's model.cc
creates his textures. Row 0 of a file is texel row 0 (v = 0.5 / height).
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np

SHADER_ORDER = ("atmosphere_header.glsl", "functions.glsl", "atmosphere_api.glsl")

# The mu_s mapping of Bruneton's functions.glsl: since commit d995492 (Nov 2020) its A is the
# exact (D(R, mu_s_min) - d_min) / (d_max - d_min), which our tables use; before, it was
# -2 mu_s_min R / (d_max - d_min), a different texture coordinate for every sun off the zenith.
_EXACT_MU_S_MAPPING = re.compile(r"DistanceToTopAtmosphereBoundary\(\s*atmosphere,\s*atmosphere\.bottom_radius,\s*atmosphere\.mu_s_min\s*\)")
_OLD_MU_S_MAPPING = re.compile(r"-\s*2\.0\s*\*\s*atmosphere\.mu_s_min\s*\*\s*atmosphere\.bottom_radius")


def read_description(folder) -> dict:
    return json.loads((Path(folder) / "textures.json").read_text())


def read_textures(folder) -> dict[str, np.ndarray]:
    """The textures as float32 arrays, (height, width, C) or (depth, height, width, C), checked."""
    folder = Path(folder)
    arrays = {}
    for name, texture in read_description(folder)["textures"].items():
        data = (folder / texture["file"]).read_bytes()
        if len(data) != texture["bytes"] or hashlib.sha256(data).hexdigest() != texture["sha256"]:
            raise ValueError(f"{folder / texture['file']}: size or checksum differs from textures.json (corrupt file)")
        channels = 4 if texture["format"] == "GL_RGBA" else 3
        shape = (texture["height"], texture["width"], channels)
        if texture["target"] == "GL_TEXTURE_3D":
            shape = (texture["depth"],) + shape
        arrays[name] = np.frombuffer(data, dtype="<f4").reshape(shape)
    return arrays


def check_functions_glsl(text: str, path="functions.glsl") -> None:
    """Refuse a functions.glsl older than Bruneton's commit d995492: it reads these tables at the wrong mu_s."""
    if _OLD_MU_S_MAPPING.search(text) or not _EXACT_MU_S_MAPPING.search(text):
        raise ValueError(
            f"{path}: its mu_s mapping predates Bruneton's commit d995492 (Nov 2020); these tables need "
            "the exact mapping of that commit or later (older shaders are 7 % off at sunset, 37-97 % at twilight)"
        )


def assemble_shader(folder, functions_glsl_path, main_source: str) -> str:
    """The fragment shader source: the header, his functions.glsl, the API, then `main_source`."""
    folder = Path(folder)
    functions = Path(functions_glsl_path).read_text()
    check_functions_glsl(functions, functions_glsl_path)
    parts = [(folder / "atmosphere_header.glsl").read_text(), functions, (folder / "atmosphere_api.glsl").read_text()]
    return "\n".join(parts + [main_source])


def upload_textures(folder, first_unit: int = 0) -> dict[str, tuple[int, int, int]]:
    """Create the GL textures (a GL 3.3 context must be current): {uniform name: (unit, texture, target)}."""
    from OpenGL import GL

    textures = {}
    description = read_description(folder)["textures"]
    for unit, (name, array) in enumerate(read_textures(folder).items(), start=first_unit):
        texture = description[name]
        target = getattr(GL, texture["target"])
        internal_format, data_format = getattr(GL, texture["internal_format"]), getattr(GL, texture["format"])
        handle = int(GL.glGenTextures(1))
        GL.glActiveTexture(GL.GL_TEXTURE0 + unit)
        GL.glBindTexture(target, handle)
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 4)
        for parameter in (GL.GL_TEXTURE_MIN_FILTER, GL.GL_TEXTURE_MAG_FILTER):
            GL.glTexParameteri(target, parameter, GL.GL_LINEAR)
        for wrap in (GL.GL_TEXTURE_WRAP_S, GL.GL_TEXTURE_WRAP_T, GL.GL_TEXTURE_WRAP_R):
            GL.glTexParameteri(target, wrap, GL.GL_CLAMP_TO_EDGE)
        data = np.ascontiguousarray(array)
        if target == GL.GL_TEXTURE_3D:
            GL.glTexImage3D(target, 0, internal_format, texture["width"], texture["height"], texture["depth"], 0,
                            data_format, GL.GL_FLOAT, data)
        else:
            GL.glTexImage2D(target, 0, internal_format, texture["width"], texture["height"], 0, data_format,
                            GL.GL_FLOAT, data)
        textures[name] = (unit, handle, target)
    return textures


def bind_textures(program: int, textures: dict[str, tuple[int, int, int]]) -> None:
    """Bind each texture to its unit and set the sampler uniform of the same name (program in use)."""
    from OpenGL import GL

    for name, (unit, handle, target) in textures.items():
        GL.glActiveTexture(GL.GL_TEXTURE0 + unit)
        GL.glBindTexture(target, handle)
        location = GL.glGetUniformLocation(program, name)
        if location >= 0:
            GL.glUniform1i(location, unit)
