#version 330 core
// atmosphere.frag -- per-pixel shading of the preview, after Bruneton's
// atmosphere/demo/demo.glsl (Copyright (c) 2017 Eric Bruneton, BSD-3-Clause) without its
// sphere, shadows and light shafts: a Lambertian spherical planet lit by the Sun and the sky,
// seen through its atmosphere, the sky, and the solar disc.
//
// Every pixel is a view ray through its centre, cast from the camera and intersected with the
// exact spheres of the ground and the top of the atmosphere, as demo.glsl does with its
// full-screen quad. A ray is of one of three kinds, each shaded by its own code:
//   GROUND  it hits the planet: the ground, lit by GetSunAndSkyIrradiance, seen through the
//           aerial perspective of GetSkyRadianceToPoint (GetSkyRadianceToGroundPoint);
//   SKY     it misses the planet and crosses the atmosphere: GetSkyRadiance, and the solar
//           disc attenuated by the transmittance;
//   SPACE   it misses the atmosphere (camera in space): black, and the unattenuated solar disc.
//
// A frame is four full-screen passes of this file, compiled once per pass with PASS_* defined
// (render/preview/ inserts the #define after the #version line):
//   PASS_CLASSIFY  decides each pixel's kind and writes it as the pixel's depth (no colour);
//   PASS_GROUND, PASS_SKY, PASS_SPACE  draw at the depth of their kind with GL_EQUAL and
//           early fragment tests, so each pixel is shaded once, by the code of its kind only.
// One program that branched on the kind would cost every pixel both the ground and the sky
// code on software GL (Mesa's llvmpipe runs the shader on 8 or 16 pixels at a time and
// evaluates both sides of every branch, and `discard` does not stop it), which is most of the
// frame time; the depth test instead drops whole pixel blocks before the shader starts.
//
// Colour: the textures hold three channels of the tables (three wavelengths, a "group"), and a
// shading pass writes their linear sRGB contribution colour_matrix * radiance, where
// colour_matrix holds the group's three columns of the atmosphere's (3, C) matrix from spectral
// radiance to linear sRGB (atmos_warp/spectrum.py, as the Warp renderer converts its radiance).
// The shading passes run once per group and their outputs are added (additive blending into a
// float32 image); tone_map.frag then tone maps and encodes the sum. Padded channels of a short
// last group have a zero column, so they add nothing. A frame of one group (up to three
// wavelengths) compiles the passes with WRITE_TONE_MAPPED instead: they write the tone mapped
// colour themselves, with no float32 image and no last pass.
//
// Units: lengths in km inside the atmosphere functions (like Bruneton's demo with
// kLengthUnitInMeters = 1000); the camera position is given relative to the planet centre, in
// km, with its altitude above the ground from float64 (camera_altitude), whence the
// cancellation-free r^2 - R^2 = h (2 R + h) that decides the horizon (see
// atmosphere_functions.glsl). Directions are in the world frame of render/preview/ (x east,
// y north, z up at the ground point below the world origin, docs/conventions.md).

#if !defined(PASS_CLASSIFY)
// Shading passes: the depth test (GL_EQUAL against the classification) before the shader runs.
// (Mesa's llvmpipe does so anyway for a shader that neither discards nor writes depth; the
// layout makes it explicit for every implementation.)
#ifdef GL_ARB_shader_image_load_store
#extension GL_ARB_shader_image_load_store : enable
layout(early_fragment_tests) in;
#endif
#endif

uniform vec2 viewport_size;       // width and height of the image being shaded, pixels
uniform vec3 camera;              // camera position relative to the planet centre, km
uniform float camera_altitude;    // |camera| - bottom_radius, km (computed in float64)
uniform vec3 view_right;          // camera frame in the world: image right, image up, forward
uniform vec3 view_up;
uniform vec3 view_forward;
uniform vec2 view_tan_half_fov;   // tan of half the horizontal and the vertical field of view
uniform vec3 sun_direction;       // unit vector towards the Sun, world frame
uniform vec2 sun_size;            // (tan(sun angular radius), cos(sun angular radius))
uniform vec3 ground_albedo;       // Lambertian albedo per channel
uniform mat3 colour_matrix;       // linear sRGB from this group's three channels (see above)
// The window depths the classification writes for each kind (the shading passes draw there).
uniform vec3 kind_depths;         // (GROUND, SKY, SPACE)

out vec4 frag_color;

#include "atmosphere_functions.glsl"

// World direction of the ray through this fragment's pixel centre: a pinhole with square
// pixels spanning view_tan_half_fov, gl_FragCoord.xy being the pixel centre (x + 0.5, y + 0.5)
// counted from the bottom-left corner.
vec3 GetPixelViewDirection() {
  vec2 ndc = gl_FragCoord.xy / viewport_size * 2.0 - 1.0;
  return normalize(view_forward + ndc.x * view_tan_half_fov.x * view_right +
                   ndc.y * view_tan_half_fov.y * view_up);
}

// The camera's r and rho2 = r^2 - R^2, both from its altitude h: R + h and h (2 R + h).
float CameraRadius() { return bottom_radius + camera_altitude; }
float CameraRho2() { return camera_altitude * (2.0 * bottom_radius + camera_altitude); }

// Distance along view_direction to the ground (demo.glsl's ray-planet intersection), or a
// negative value if the ray does not hit it. The nearer root -p.v - sqrt((p.v)^2 - rho2) is
// computed as rho2 / (-p.v + sqrt(...)), without cancellation.
float DistanceToGround(float r_mu, float rho2) {
  float discriminant = r_mu * r_mu - rho2;
  float far_root = -r_mu + SafeSqrt(discriminant);
  return discriminant >= 0.0 && r_mu < 0.0 ? rho2 / far_root : -1.0;
}

#if defined(WRITE_TONE_MAPPED)
uniform float exposure;           // tone mapping: 1 - exp(-colour * exposure)
#include "tone_mapping.glsl"
#endif

// This group's share of the pixel's linear sRGB colour (added to the other groups' shares), or,
// compiled with WRITE_TONE_MAPPED for a frame of one group, the whole colour tone mapped.
void WriteColor(vec3 radiance) {
  vec3 colour = colour_matrix * radiance;
#if defined(WRITE_TONE_MAPPED)
  frag_color = vec4(ToneMapAndEncode(colour, exposure), 1.0);
#else
  frag_color = vec4(colour, 1.0);
#endif
}

void main() {
  vec3 view_direction = GetPixelViewDirection();
  float r = CameraRadius();
  float rho2 = CameraRho2();
  float r_mu = dot(camera, view_direction);
  float distance_to_ground = DistanceToGround(r_mu, rho2);

#if defined(PASS_CLASSIFY)
  float depth = distance_to_ground > 0.0 ? kind_depths.x :
      (RayMissesAtmosphere(r, rho2, r_mu) ? kind_depths.z : kind_depths.y);
  gl_FragDepth = depth;
  frag_color = vec4(0.0);  // colour writes are masked in this pass

#elif defined(PASS_GROUND)
  // The ground point, on the sphere of radius R: rho2 = 0 there exactly.
  vec3 point = camera + view_direction * distance_to_ground;
  vec3 normal = normalize(point);
  // Light reflected by the ground: albedo / pi times the sun and sky irradiance.
  vec3 sky_irradiance;
  vec3 sun_irradiance = GetSunAndSkyIrradiance(point, bottom_radius, 0.0, normal, sun_direction,
                                               sky_irradiance);
  vec3 ground_radiance = ground_albedo * (1.0 / PI) * (sun_irradiance + sky_irradiance);
  // Aerial perspective between the camera and the ground point.
  vec3 transmittance;
  vec3 in_scatter = GetSkyRadianceToGroundPoint(camera, r, rho2, view_direction,
                                                distance_to_ground, sun_direction, transmittance);
  WriteColor(ground_radiance * transmittance + in_scatter);

#elif defined(PASS_SKY)
  vec3 transmittance;
  vec3 radiance = GetSkyRadiance(camera, r, rho2, view_direction, sun_direction, transmittance);
  if (dot(view_direction, sun_direction) > sun_size.y) {
    radiance = radiance + transmittance * GetSolarRadiance();
  }
  WriteColor(radiance);

#elif defined(PASS_SPACE)
  bool in_sun = dot(view_direction, sun_direction) > sun_size.y;
  WriteColor(in_sun ? GetSolarRadiance() : vec3(0.0));

#else
#error "compile atmosphere.frag with one of PASS_CLASSIFY, PASS_GROUND, PASS_SKY, PASS_SPACE"
#endif
}
