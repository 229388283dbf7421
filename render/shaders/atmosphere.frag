#version 330 core
// atmosphere.frag -- per-pixel shading of the preview scene, after Bruneton's
// atmosphere/demo/demo.glsl (Copyright (c) 2017 Eric Bruneton, BSD-3-Clause) without its
// sphere, shadows and light shafts: a Lambertian spherical planet lit by the Sun and the sky,
// seen through its atmosphere, the sky, and the solar disc.
//
// Why every mesh runs this same shader: the planet and atmosphere meshes are tessellated
// (flat triangles sit up to ~1 km inside the true spheres), so using the triangle itself as the
// surface would put the ground kilometres below a camera standing on it. Instead a fragment
// only tells us that its pixel is to be shaded: the view ray comes from the pixel's position
// (gl_FragCoord, the pixel centre) through the inverse projection and view matrices, and is
// intersected with the *exact* spheres, as demo.glsl does with its full-screen quad. Which
// mesh produced a fragment therefore never changes its colour (not even at a silhouette, where
// an interpolated surface point would be extrapolated far off the triangle); the meshes only
// decide which pixels get shaded (the planet mesh is inscribed in the true ground, the shell
// and space meshes circumscribe their spheres, so together they cover every pixel).
//
// Units: lengths in km inside the atmosphere functions (like Bruneton's demo with
// kLengthUnitInMeters = 1000); the world frame of the scene is in metres, with the planet
// centre at (0, 0, -bottom_radius), so z = 0 is the ground under the origin (x east, y north,
// z up, docs/conventions.md).

// Depth: every fragment gets window depth 0 (glDepthRange(0, 0), see render/preview.py), so the
// first fragment drawn at a pixel wins; early fragment tests reject the later ones before they
// are shaded (without this layout Mesa's llvmpipe runs the shader first and tests after).
#ifdef GL_ARB_shader_image_load_store
#extension GL_ARB_shader_image_load_store : enable
layout(early_fragment_tests) in;
#endif

uniform mat4 V;                  // view matrix (world -> camera), set by pyrender
uniform mat4 P;                  // projection matrix, set by pyrender
uniform vec3 cam_pos;            // camera position, metres, world frame, set by pyrender
uniform vec4 viewport;           // glViewport's x, y, width, height in pixels
uniform vec3 earth_center;       // planet centre, km, world frame
uniform vec3 sun_direction;      // unit vector towards the Sun, world frame
uniform vec2 sun_size;           // (tan(sun angular radius), cos(sun angular radius))
uniform vec3 ground_albedo;      // Lambertian albedo per channel
uniform float exposure;          // tone mapping: 1 - exp(-radiance * exposure)

out vec4 frag_color;

#include "atmosphere_functions.glsl"

// Radiance (per channel, W m^-2 sr^-1 nm^-1) reaching camera (km, world frame) along
// view_direction: the ground with aerial perspective if the ray hits the planet, else the sky
// and, inside the solar disc, the attenuated Sun.
vec3 GetViewRayRadiance(vec3 camera, vec3 view_direction) {
  // Intersection with the planet (demo.glsl): distance along the ray to the first hit.
  vec3 p = camera - earth_center;
  float p_dot_v = dot(p, view_direction);
  float p_dot_p = dot(p, p);
  float ray_earth_center_squared_distance = p_dot_p - p_dot_v * p_dot_v;
  float discriminant = bottom_radius * bottom_radius - ray_earth_center_squared_distance;
  float distance_to_intersection = -p_dot_v - SafeSqrt(discriminant);

  if (discriminant >= 0.0 && distance_to_intersection > 0.0) {
    vec3 point = camera + view_direction * distance_to_intersection;
    vec3 normal = normalize(point - earth_center);
    // Light reflected by the ground: albedo / pi times the sun and sky irradiance.
    vec3 sky_irradiance;
    vec3 sun_irradiance = GetSunAndSkyIrradiance(point - earth_center, normal, sun_direction,
                                                 sky_irradiance);
    vec3 ground_radiance = ground_albedo * (1.0 / PI) * (sun_irradiance + sky_irradiance);
    // Aerial perspective between the camera and the ground point.
    vec3 transmittance;
    vec3 in_scatter = GetSkyRadianceToPoint(camera - earth_center, point - earth_center,
                                            sun_direction, transmittance);
    return ground_radiance * transmittance + in_scatter;
  }

  vec3 transmittance;
  vec3 radiance = GetSkyRadiance(camera - earth_center, view_direction, sun_direction,
                                 transmittance);
  if (dot(view_direction, sun_direction) > sun_size.y) {
    radiance = radiance + transmittance * GetSolarRadiance();
  }
  return radiance;
}

// The sRGB transfer function (IEC 61966-2-1), per channel, for values in [0, 1].
vec3 EncodeSrgb(vec3 linear) {
  vec3 low = 12.92 * linear;
  vec3 high = 1.055 * pow(linear, vec3(1.0 / 2.4)) - 0.055;
  return mix(high, low, vec3(lessThanEqual(linear, vec3(0.0031308))));
}

// World direction of the ray through this fragment's pixel centre. With the camera looking
// along its -z, the point of view-space depth z = -1 that projects to normalised device
// coordinates (x_ndc, y_ndc) is ((x_ndc + P[2][0]) / P[0][0], (y_ndc + P[2][1]) / P[1][1], -1)
// (GLSL indexes matrices [column][row]); the view matrix's rotation, transposed, takes it to
// the world frame.
vec3 GetPixelViewDirection() {
  vec2 ndc = (gl_FragCoord.xy - viewport.xy) / viewport.zw * 2.0 - 1.0;
  vec3 camera_ray = vec3((ndc.x + P[2][0]) / P[0][0], (ndc.y + P[2][1]) / P[1][1], -1.0);
  return normalize(transpose(mat3(V)) * camera_ray);
}

void main() {
  vec3 view_direction = GetPixelViewDirection();
  vec3 radiance = GetViewRayRadiance(cam_pos / 1000.0, view_direction);
  vec3 tone_mapped = vec3(1.0) - exp(-radiance * exposure);
  frag_color = vec4(EncodeSrgb(clamp(tone_mapped, 0.0, 1.0)), 1.0);
}
