"""Our panoramas in the programs users load them into: Mitsuba 3 and Blender (Cycles through bpy).

Each test writes a small lat-long map in a client's frame (`--frame`), loads the EXR file in the
client with no rotation of its own (Mitsuba's z-up scene gets the to_world that the frame
states), renders a white diffuse sphere lit by it from two opposite orthographic cameras that
together see every normal, and checks that the lit side faces the sun within 5 degrees:

* the sun's own light is the difference of two renders, with the disc in the map and without
  it (`--sun none`); for a Lambertian sphere it is L(n) = rho / pi E_sun max(n.s, 0), so a
  least-squares fit of L = n.b over the pixels well inside the lit side gives b along s, with
  |b| = rho / pi Y(E_sun): the map's sun carries the irradiance it should in the client too;
* the sun written apart (`--sun separate`) as the client's directional light, built from the
  JSON exactly as written, lights the sphere as the disc in the map does.

Mitsuba 3 is a test dependency (pyproject's `test` extra). bpy pins numpy < 2, which this
project cannot share, so the Blender test runs Blender's Python in a separate environment,
named by ATMOS_WARP_BPY_PYTHON (or this interpreter if it has bpy), and is skipped without it:

    python3.11 -m venv ../venv-bpy && ../venv-bpy/bin/pip install bpy==5.0.1
    ATMOS_WARP_BPY_PYTHON=../venv-bpy/bin/python .venv/bin/python -m pytest tests/test_clients.py
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from atmos_warp.cameras import PANORAMA_FRAMES, direction_from_zenith_azimuth
from atmos_warp.parameters import earth
from atmos_warp.precompute import precompute_tables
from atmos_warp.spectrum import LINEAR_SRGB_LUMINANCE_WEIGHTS
from render.image import render_image, sun_light_path, write_render

#: The sun of these tests: 50 deg up in the east-south-east, so that a frame turned by any
#: multiple of 90 deg, or mirrored, puts it far from where it should be.
SUN_ZENITH_DEG, SUN_AZIMUTH_DEG = 40.0, 120.0
MAP_SIZE = (128, 64)
ALBEDO = 0.8
#: The two cameras' directions (ENU) : a generic axis, so that no image edge lines up with the sun.
CAMERA_AXIS_ENU = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])


@pytest.fixture(scope="module")
def tables():
    return precompute_tables(earth(), "tiny", 2)


def write_maps(tables, folder, frame_name):
    """The map with the sun's disc, without the sun, and with the sun apart (+ its JSON); paths and the JSON."""
    frame = PANORAMA_FRAMES[frame_name]
    paths = {}
    for sun in ("disc", "none", "separate"):
        result = render_image(
            tables,
            frame.camera(*MAP_SIZE),
            sun_zenith_rad=math.radians(SUN_ZENITH_DEG),
            sun_azimuth_rad=math.radians(SUN_AZIMUTH_DEG),
            include_sun_disc=sun == "disc",
        )
        paths[sun] = folder / f"{frame_name}_{sun}.exr"
        write_render(paths[sun], result, frame=frame, sun_light=sun == "separate")
    return paths, json.loads(sun_light_path(paths["separate"]).read_text())


def luminance(rgb):
    return np.asarray(rgb, dtype=np.float64) @ LINEAR_SRGB_LUMINANCE_WEIGHTS


def fitted_sun_term(normals, sun_light, sky_light):
    """b of L = n.b fitted where the sun's light L (images with minus without the sun) is well inside the lit side."""
    on_sphere = np.linalg.norm(normals, axis=-1) > 0.5
    light = luminance(sun_light) - luminance(sky_light)
    lit = on_sphere & (light > 0.25 * np.max(light[on_sphere]))
    assert lit.sum() > 200
    b, *_ = np.linalg.lstsq(normals[lit], light[lit], rcond=None)
    return b


def angle_deg(a, b):
    return math.degrees(math.acos(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))


def expected_sun(frame_name):
    enu = direction_from_zenith_azimuth(math.radians(SUN_ZENITH_DEG), math.radians(SUN_AZIMUTH_DEG))
    return PANORAMA_FRAMES[frame_name].client_direction(enu)


def check_lit_side(frame_name, normals, with_disc, without_sun, with_directional, described):
    s = expected_sun(frame_name)
    np.testing.assert_allclose(described["direction_to_sun"], s, atol=1e-12)
    b_disc = fitted_sun_term(normals, with_disc, without_sun)
    b_light = fitted_sun_term(normals, with_directional, without_sun)
    assert angle_deg(b_disc, s) < 5.0, (b_disc, s)
    assert angle_deg(b_light, s) < 5.0, (b_light, s)
    expected_strength = ALBEDO / math.pi * described["irradiance_w_m2"]
    assert np.linalg.norm(b_disc) == pytest.approx(expected_strength, rel=0.05)
    assert np.linalg.norm(b_light) == pytest.approx(expected_strength, rel=0.05)
    print(f"{frame_name}: lit side {angle_deg(b_disc, s):.2f} deg from the sun (disc in the map), {angle_deg(b_light, s):.2f} deg (directional light); "
          f"strength {np.linalg.norm(b_disc) / expected_strength:.4f} (disc), {np.linalg.norm(b_light) / expected_strength:.4f} (light) of rho/pi E")


# ----------------------------------------------------------------------------- Mitsuba 3
@pytest.mark.parametrize("frame_name", ["mitsuba-y-up", "mitsuba-z-up"])
def test_mitsuba_lights_the_sphere_from_the_sun_in_the_documented_frame(tables, tmp_path, frame_name):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    transform = mi.ScalarTransform4f
    paths, described = write_maps(tables, tmp_path, frame_name)
    z_up = frame_name == "mitsuba-z-up"
    # the to_world that the frame states for a z-up scene: rotate(x, 90 deg)
    envmap_to_world = transform().rotate([1, 0, 0], 90.0) if z_up else transform()
    up = [0, 0, 1] if z_up else [0, 1, 0]

    def render(map_path, axis, extra=None):
        scene = {
            "type": "scene",
            "integrator": {"type": "aov", "aovs": "nn:sh_normal", "integrator": {"type": "direct"}},
            "sensor": {
                "type": "orthographic",
                "to_world": transform().look_at(origin=(4.0 * axis).tolist(), target=[0, 0, 0], up=up) @ transform().scale([1.1, 1.1, 1.0]),
                "film": {"type": "hdrfilm", "width": 40, "height": 40, "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": 64},
            },
            "sky": {"type": "envmap", "filename": str(map_path), "to_world": envmap_to_world},
            "sphere": {"type": "sphere", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": ALBEDO}}},
        }
        if extra:
            scene["sun"] = extra
        image = np.array(mi.render(mi.load_dict(scene)), dtype=np.float64)
        return image[..., :3], image[..., 3:6]

    images = {"disc": [], "none": [], "light": [], "normals": []}
    for axis in (PANORAMA_FRAMES[frame_name].client_direction(CAMERA_AXIS_ENU),) * 1:
        for side in (axis, -axis):
            rgb, normals = render(paths["disc"], side)
            images["disc"].append(rgb)
            images["normals"].append(normals)
            images["none"].append(render(paths["none"], side)[0])
            # the directional light exactly as the JSON gives it
            images["light"].append(render(paths["separate"], side, described["mitsuba_directional"])[0])
    stack = {key: np.concatenate(value) for key, value in images.items()}
    check_lit_side(frame_name, stack["normals"], stack["disc"], stack["none"], stack["light"], described)


# ----------------------------------------------------------------------------- Blender (bpy)
BLENDER_SCRIPT = textwrap.dedent(
    '''
    import json, math, sys
    import bpy
    from mathutils import Vector

    job = json.loads(sys.argv[-1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = job["samples"]
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 0  # direct light only
    scene.render.resolution_x = scene.render.resolution_y = job["size"]
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.render.use_compositing = False  # write the render passes themselves
    scene.render.use_sequencer = False
    world = bpy.data.worlds.new("sky")
    scene.world = world
    if hasattr(world, "use_nodes") and not world.node_tree:
        world.use_nodes = True
    tree = world.node_tree
    environment = tree.nodes.new("ShaderNodeTexEnvironment")  # equirectangular, no Mapping node
    environment.image = bpy.data.images.load(job["map"])
    tree.links.new(environment.outputs["Color"], tree.nodes["Background"].inputs["Color"])
    bpy.ops.mesh.primitive_uv_sphere_add(segments=96, ring_count=48, radius=1.0)
    sphere = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    material = bpy.data.materials.new("white")
    if hasattr(material, "use_nodes") and not material.node_tree:
        material.use_nodes = True
    nodes = material.node_tree.nodes
    for node in list(nodes):
        if node.type != "OUTPUT_MATERIAL":
            nodes.remove(node)
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (job["albedo"],) * 3 + (1.0,)
    material.node_tree.links.new(diffuse.outputs["BSDF"], nodes["Material Output"].inputs["Surface"])
    sphere.data.materials.append(material)
    if job.get("sun"):
        sun = job["sun"]
        light = bpy.data.lights.new("sun", "SUN")
        light.energy = sun["strength_w_m2"]
        light.color = sun["color"]
        light.angle = sun["angle_rad"]
        light_object = bpy.data.objects.new("sun", light)
        light_object.rotation_euler = sun["rotation_euler_xyz_rad"]
        scene.collection.objects.link(light_object)
    camera = bpy.data.cameras.new("camera")
    camera.type = "ORTHO"
    camera.ortho_scale = 2.2
    camera_object = bpy.data.objects.new("camera", camera)
    axis = Vector(job["axis"])
    camera_object.location = 4.0 * axis
    camera_object.rotation_euler = (-axis).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(camera_object)
    scene.camera = camera_object
    bpy.context.view_layer.update()
    with open(job["output"] + ".camera.json", "w") as file:  # the camera's right and up axes, world
        json.dump({"right": list(camera_object.matrix_world.col[0][:3]), "up": list(camera_object.matrix_world.col[1][:3])}, file)
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):  # Blender 5: multilayer EXR is a media type
        settings.media_type = "MULTI_LAYER_IMAGE"
    settings.file_format = "OPEN_EXR_MULTILAYER"
    settings.color_depth = "32"
    scene.render.filepath = job["output"]
    bpy.ops.render.render(write_still=True)
    '''
)


def blender_python():
    """An interpreter that has bpy: ATMOS_WARP_BPY_PYTHON, or this one; None if neither."""
    candidate = os.environ.get("ATMOS_WARP_BPY_PYTHON") or sys.executable
    probe = subprocess.run([candidate, "-c", "import bpy"], capture_output=True, timeout=120)
    return candidate if probe.returncode == 0 else None


def read_blender_render(path, axis, size):
    """Blender's RGB (rows from the top) and the sphere's normal at each pixel (0 off the sphere).

    Blender 5 writes no Normal pass to the multilayer EXR of a still, so the normals come from
    the orthographic camera: ortho_scale 2.2 spans x, y in [-1.1, 1.1] along its right and up
    axes, and the ray through (x, y) meets the unit sphere at x right + y up + sqrt(1 - x^2 - y^2) axis.
    """
    import OpenEXR

    channels = {name: channel.pixels for name, channel in OpenEXR.File(str(path), separate_channels=True).channels().items()}
    rgb = np.stack([channels[next(n for n in channels if n.endswith("Combined." + c))] for c in "RGB"], axis=-1)
    frame = json.loads(path.with_name(path.name + ".camera.json").read_text())
    centres = ((np.arange(size) + 0.5) / size - 0.5) * 2.2
    x, y = centres[None, :], -centres[:, None]
    depth = np.sqrt(np.clip(1.0 - x**2 - y**2, 0.0, None))
    normals = x[..., None] * np.asarray(frame["right"]) + y[..., None] * np.asarray(frame["up"]) + depth[..., None] * axis
    normals[x**2 + y**2 >= 0.98] = 0.0  # off the sphere, or on its (faceted) rim
    return rgb.astype(np.float64), normals


def test_blender_lights_the_sphere_from_the_sun_in_the_blender_frame(tables, tmp_path):
    python = blender_python()
    if python is None:
        pytest.skip("no bpy: set ATMOS_WARP_BPY_PYTHON to a Python with bpy 5.0 (see the module notes)")
    paths, described = write_maps(tables, tmp_path, "blender")
    script = tmp_path / "render_sphere.py"
    script.write_text(BLENDER_SCRIPT)
    images = {"disc": [], "none": [], "light": [], "normals": []}
    axis = PANORAMA_FRAMES["blender"].client_direction(CAMERA_AXIS_ENU)
    for index, side in enumerate((axis, -axis)):
        for kind, map_path, sun in (("disc", paths["disc"], None), ("none", paths["none"], None), ("light", paths["separate"], described["blender_sun"])):
            output = tmp_path / f"{kind}_{index}.exr"
            job = {"map": str(map_path), "output": str(output), "axis": side.tolist(), "samples": 64, "size": 40, "albedo": ALBEDO, "sun": sun}
            done = subprocess.run([python, str(script), json.dumps(job)], capture_output=True, text=True, timeout=300)
            assert done.returncode == 0 and output.exists(), done.stdout[-2000:] + done.stderr[-2000:]
            rgb, normals = read_blender_render(output, side, 40)
            images[kind].append(rgb)
            if kind == "disc":
                images["normals"].append(normals)
    stack = {key: np.concatenate(value) for key, value in images.items()}
    check_lit_side("blender", stack["normals"], stack["disc"], stack["none"], stack["light"], described)
