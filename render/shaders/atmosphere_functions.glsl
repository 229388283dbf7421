// atmosphere_functions.glsl -- the rendering half of Bruneton's precomputed atmospheric scattering.
//
// A port of the lookup and rendering functions of atmosphere/functions.glsl from
// github.com/ebruneton/precomputed_atmospheric_scattering (Copyright (c) 2017 Eric Bruneton,
// BSD-3-Clause; see that file for the full licence), at the commit named in
// ../../../shared/docs/bruneton2017.md (d9954923, "More precise mapping for mu_s in single
// scattering"). Only what a viewer needs is here: transmittance, scattering and irradiance
// *lookups*, GetSkyRadiance, GetSkyRadianceToPoint (for a point on the ground) and
// GetSunAndSkyIrradiance, without light shafts (shadow_length is always 0) and without
// COMBINED_SCATTERING_TEXTURES (the single Mie scattering has its own texture).
//
// Differences from Bruneton's file, all deliberate:
//   * The atmosphere is a set of uniforms instead of a struct constant, and the texture sizes
//     are uniforms instead of compile-time constants, so one compiled program serves tables of
//     any size (atmos-warp's sizes are runtime settings, see docs/conventions.md). H and the
//     mu_s mapping's A, which depend only on the atmosphere, are uniforms computed in float64.
//   * Lengths are in kilometres (Bruneton's demo does the same with kLengthUnitInMeters =
//     1000). Only lengths are scaled: the tables hold dimensionless transmittance and
//     W m^-2 nm^-1 (ir)radiance-like values, which do not depend on the length unit.
//   * The mu_s mapping is the exact one of commit d9954923: A is computed from
//     DistanceToTopAtmosphereBoundary(bottom_radius, mu_s_min), not -2 mu_s_min R / (H - d_min).
//   * sqrt of a negative number is undefined in GLSL (Bruneton relies on NaN comparisons being
//     false); the places that could do this clamp or test the discriminant explicitly.
//   * Cancellation-free geometry in float32: every function that needs r^2 - R^2 takes it as
//     an argument, rho2 (rho is Bruneton's distance to the horizon, rho2 its square), instead
//     of forming r * r - R * R. In float32 r^2 ~ 4e7 km^2 is resolved to ~4 km^2 only, so for a
//     camera 10 m above the ground (rho2 = 127 km^2) that difference is off by a few percent,
//     which moves the horizon by ~3e-5 rad and shades the sky just above it as grazing ground.
//     The callers know rho2 exactly: the camera's from its altitude h as h (2 R + h) (h from
//     float64 on the CPU), the top of the atmosphere's is H^2, a ground point's is 0. Every
//     discriminant is written with it, r^2 (mu^2 - 1) + R^2 = (r mu)^2 - rho2 and
//     r^2 (mu^2 - 1) + Rt^2 = (r mu)^2 - rho2 + H^2, as are r - R = rho2 / (r + R), the
//     horizon's cos = -sqrt(rho2) / r, and the distance to the ground as rho2 over the far
//     root. These are Bruneton's quantities, evaluated without the large terms.
//   * GetTransmittance selects the two (r, mu) pairs of its ground or sky case before its two
//     transmittance lookups instead of branching around two pairs of lookups (software GL
//     evaluates both sides of a branch), and takes the end point's (r_d, rho2_d, mu_d).
//   * GetSkyRadianceToPoint is GetSkyRadianceToGroundPoint: the point is where the view ray
//     meets the ground, given by its distance d; there r_p = R exactly (Bruneton finds r_p from
//     r, mu and d, which in float32 is off by ~0.3 m), and its lookups read 2D copies of the
//     r = R layers of the scattering textures, the same texels at half the cost
//     (GetCombinedScatteringOnLayer).
//   * The lookups at the start of the view rays, which all start at the same r in a frame (the
//     camera's, or the top of the atmosphere's for a camera above it), read the tables
//     interpolated at that r once per frame on the CPU (GetCombinedScatteringAtRayStart): the
//     same values as the trilinear lookups, with their r weight exact. No 3D lookup is left:
//     they cost twice the 2D ones on software GL.
//   * The Mie phase function's pow(x, 1.5) is x sqrt(x).
//
// The tables are read exactly as docs/conventions.md lays them out: transmittance is a 2D texture
// (width = mu, height = r), irradiance a 2D texture (width = mu_s, height = r), scattering and
// single Mie scattering Bruneton's 3D textures (width = NU * MU_S with x = nu_index * MU_S +
// mu_s_index, height = mu, depth = r), here as 2D textures of one r each (width and height as
// the 3D ones), all GL_LINEAR with GL_CLAMP_TO_EDGE.

// ------------------------------------------------------------------------------------- inputs
uniform sampler2D transmittance_texture;
uniform sampler2D irradiance_texture;
// The scattering and single Mie scattering tables at one r each (see
// GetCombinedScatteringOnLayer): their r = R (first) layers, and the tables interpolated in r
// by render/preview/, for each frame, at the r where all the frame's view rays start.
uniform sampler2D scattering_ground_texture;
uniform sampler2D single_mie_scattering_ground_texture;
uniform sampler2D scattering_camera_texture;
uniform sampler2D single_mie_scattering_camera_texture;

uniform int transmittance_texture_width;   // MU_T
uniform int transmittance_texture_height;  // R_T
uniform int scattering_texture_r_size;     // R
uniform int scattering_texture_mu_size;    // MU
uniform int scattering_texture_mu_s_size;  // MU_S
uniform int scattering_texture_nu_size;    // NU
uniform int irradiance_texture_width;      // MU_S_E
uniform int irradiance_texture_height;     // R_E

uniform vec3 solar_irradiance;        // W m^-2 nm^-1 at the top of the atmosphere, per channel
uniform float sun_angular_radius;     // rad
uniform float bottom_radius;          // km
uniform float top_radius;             // km
uniform float atmosphere_h;           // H = sqrt(top_radius^2 - bottom_radius^2), km
uniform float mu_s_mapping_a;         // A = (D(R, mu_s_min) - (Rt - R)) / (H - (Rt - R))
uniform float mie_phase_function_g;

const float PI = 3.14159265358979;

// ------------------------------------------------------------------------------ small helpers
float ClampCosine(float mu) { return clamp(mu, -1.0, 1.0); }
float ClampDistance(float d) { return max(d, 0.0); }
float SafeSqrt(float a) { return sqrt(max(a, 0.0)); }

// Bruneton's DistanceToTopAtmosphereBoundary(r, mu) and RayIntersectsGround(r, mu), from
// r_mu = r mu and rho2 = r^2 - R^2.
float DistanceToTopAtmosphereBoundary(float r_mu, float rho2) {
  float discriminant = r_mu * r_mu - rho2 + atmosphere_h * atmosphere_h;
  return ClampDistance(-r_mu + SafeSqrt(discriminant));
}

bool RayIntersectsGround(float r_mu, float rho2) {
  return r_mu < 0.0 && r_mu * r_mu - rho2 >= 0.0;
}

// x in [0, 1] -> texture coordinate of the texel centres 0.5/n ... 1 - 0.5/n.
float GetTextureCoordFromUnitRange(float x, int texture_size) {
  return 0.5 / float(texture_size) + x * (1.0 - 1.0 / float(texture_size));
}

// --------------------------------------------------------------------------- transmittance
vec2 GetTransmittanceTextureUvFromRMu(float r, float rho2, float mu) {
  // H: distance to the top boundary of a horizontal ray at ground level; rho: to the horizon.
  float H = atmosphere_h;
  float rho = SafeSqrt(rho2);
  // Distance to the top boundary along (r, mu), and its extremes over mu: d_min for mu = 1,
  // d_max for the horizon.
  float d = DistanceToTopAtmosphereBoundary(r * mu, rho2);
  float d_min = top_radius - r;
  float d_max = rho + H;
  float x_mu = (d - d_min) / (d_max - d_min);
  float x_r = rho / H;
  return vec2(GetTextureCoordFromUnitRange(x_mu, transmittance_texture_width),
              GetTextureCoordFromUnitRange(x_r, transmittance_texture_height));
}

vec3 GetTransmittanceToTopAtmosphereBoundary(float r, float rho2, float mu) {
  return texture(transmittance_texture, GetTransmittanceTextureUvFromRMu(r, rho2, mu)).rgb;
}

// Transmittance between the point (r, mu) and the point (r_d, mu_d) further along the
// ray, as a ratio of two transmittances to the top boundary (of the reversed rays if the ray
// hits the ground).
vec3 GetTransmittance(float r, float rho2, float mu, float r_d, float rho2_d, float mu_d,
                      bool ray_r_mu_intersects_ground) {
  // ground: T(r_d, -mu_d) / T(r, -mu); sky: T(r, mu) / T(r_d, mu_d).
  float mu_sign = ray_r_mu_intersects_ground ? -1.0 : 1.0;
  float r_a = ray_r_mu_intersects_ground ? r_d : r;
  float rho2_a = ray_r_mu_intersects_ground ? rho2_d : rho2;
  float mu_a = mu_sign * (ray_r_mu_intersects_ground ? mu_d : mu);
  float r_b = ray_r_mu_intersects_ground ? r : r_d;
  float rho2_b = ray_r_mu_intersects_ground ? rho2 : rho2_d;
  float mu_b = mu_sign * (ray_r_mu_intersects_ground ? mu : mu_d);
  return min(GetTransmittanceToTopAtmosphereBoundary(r_a, rho2_a, mu_a) /
             GetTransmittanceToTopAtmosphereBoundary(r_b, rho2_b, mu_b), vec3(1.0));
}

// Transmittance to the Sun times the fraction of the solar disc above the horizon.
vec3 GetTransmittanceToSun(float r, float rho2, float mu_s) {
  float sin_theta_h = bottom_radius / r;
  float cos_theta_h = -SafeSqrt(rho2) / r;  // -sqrt(1 - sin_theta_h^2)
  return GetTransmittanceToTopAtmosphereBoundary(r, rho2, mu_s) *
      smoothstep(-sin_theta_h * sun_angular_radius, sin_theta_h * sun_angular_radius,
                 mu_s - cos_theta_h);
}

// ------------------------------------------------------------------------- phase functions
float RayleighPhaseFunction(float nu) {
  float k = 3.0 / (16.0 * PI);
  return k * (1.0 + nu * nu);
}

float MiePhaseFunction(float g, float nu) {
  float k = 3.0 / (8.0 * PI) * (1.0 - g * g) / (2.0 + g * g);
  float x = 1.0 + g * g - 2.0 * g * nu;
  return k * (1.0 + nu * nu) / (x * sqrt(x));  // pow(x, 1.5), cheaper and more precise
}

// ------------------------------------------------------------------------------ scattering
// (r, mu, mu_s, nu) -> the 4D texture coordinates (u_nu, u_mu_s, u_mu, u_r).
vec4 GetScatteringTextureUvwzFromRMuMuSNu(float r, float rho2, float mu, float mu_s, float nu,
                                          bool ray_r_mu_intersects_ground) {
  float H = atmosphere_h;
  float rho = SafeSqrt(rho2);
  float u_r = GetTextureCoordFromUnitRange(rho / H, scattering_texture_r_size);

  // The mu axis has two halves: [0, 0.5) rays that hit the ground (0 at the horizon, 0.5
  // straight down), (0.5, 1] rays that reach the sky (0.5 straight up, 1 at the horizon).
  float r_mu = r * mu;
  float discriminant = r_mu * r_mu - rho2;
  float u_mu;
  if (ray_r_mu_intersects_ground) {
    // The distance to the ground, -r_mu - sqrt(discriminant), as rho2 over the other root.
    float d = rho2 / max(-r_mu + SafeSqrt(discriminant), 1e-30);
    float d_min = rho2 / (r + bottom_radius);  // r - R
    float d_max = rho;
    u_mu = 0.5 - 0.5 * GetTextureCoordFromUnitRange(
        d_max == d_min ? 0.0 : (d - d_min) / (d_max - d_min), scattering_texture_mu_size / 2);
  } else {
    float d = -r_mu + SafeSqrt(discriminant + H * H);
    float d_min = top_radius - r;
    float d_max = rho + H;
    u_mu = 0.5 + 0.5 * GetTextureCoordFromUnitRange(
        (d - d_min) / (d_max - d_min), scattering_texture_mu_size / 2);
  }

  // mu_s: through the distance to the top boundary of a sun ray from the *ground*, so it
  // depends only on the radii and mu_s_min (every mu_s < mu_s_min maps to x = 0).
  float d = DistanceToTopAtmosphereBoundary(bottom_radius * mu_s, 0.0);
  float d_min = top_radius - bottom_radius;
  float d_max = H;
  float a = (d - d_min) / (d_max - d_min);
  float A = mu_s_mapping_a;
  float u_mu_s = GetTextureCoordFromUnitRange(max(1.0 - a / A, 0.0) / (1.0 + a),
                                              scattering_texture_mu_s_size);

  float u_nu = (nu + 1.0) / 2.0;
  return vec4(u_nu, u_mu_s, u_mu, u_r);
}

// Bruneton's GetCombinedScattering (the 4D lookup: two trilinear 3D lookups, nu packed with
// mu_s along x, linearly blended in nu) at a point of radius r, from the tables' layer at that
// r given as 2D textures. The trilinear lookup is a blend in r of two bilinear lookups in its
// neighbouring layers, (1 - f) L(i) + f L(i + 1), which is the bilinear lookup of the blended
// layer, the same for every point of that r. On the first layer (r = R: u_r = 0.5 / R_SIZE,
// f = 0) that is scattering_ground_texture; for the start of the view rays, which all have the
// same r in a frame, render/preview/ blends the layer on the CPU (in float64, at the exact
// f, where GL filters with 8-bit weights).
vec3 GetCombinedScatteringOnLayer(sampler2D scattering_layer,
                                  sampler2D single_mie_scattering_layer, float r, float rho2,
                                  float mu, float mu_s, float nu, bool ray_r_mu_intersects_ground,
                                  out vec3 single_mie_scattering) {
  vec4 uvwz = GetScatteringTextureUvwzFromRMuMuSNu(r, rho2, mu, mu_s, nu,
                                                  ray_r_mu_intersects_ground);
  float tex_coord_x = uvwz.x * float(scattering_texture_nu_size - 1);
  float tex_x = floor(tex_coord_x);
  float lerp = tex_coord_x - tex_x;
  vec2 uv0 = vec2((tex_x + uvwz.y) / float(scattering_texture_nu_size), uvwz.z);
  vec2 uv1 = vec2((tex_x + 1.0 + uvwz.y) / float(scattering_texture_nu_size), uvwz.z);
  vec3 scattering = texture(scattering_layer, uv0).rgb * (1.0 - lerp) +
                    texture(scattering_layer, uv1).rgb * lerp;
  single_mie_scattering = texture(single_mie_scattering_layer, uv0).rgb * (1.0 - lerp) +
                          texture(single_mie_scattering_layer, uv1).rgb * lerp;
  return scattering;
}

// GetCombinedScattering at the start (r, rho2) of a view ray, where GetSkyRadiance and
// GetSkyRadianceToGroundPoint look it up after MoveToTopAtmosphereBoundary: the camera's r for
// a camera inside the atmosphere, Rt (or beyond, clamped to the last layer) for one above it,
// the same for every pixel of a frame, whose layer render/preview/ provides.
vec3 GetCombinedScatteringAtRayStart(float r, float rho2, float mu, float mu_s, float nu,
                                     bool ray_r_mu_intersects_ground,
                                     out vec3 single_mie_scattering) {
  return GetCombinedScatteringOnLayer(scattering_camera_texture,
                                      single_mie_scattering_camera_texture, r, rho2, mu, mu_s, nu,
                                      ray_r_mu_intersects_ground, single_mie_scattering);
}

// ------------------------------------------------------------------------------ irradiance
vec2 GetIrradianceTextureUvFromRMuS(float r, float mu_s) {
  float x_r = (r - bottom_radius) / (top_radius - bottom_radius);
  float x_mu_s = mu_s * 0.5 + 0.5;
  return vec2(GetTextureCoordFromUnitRange(x_mu_s, irradiance_texture_width),
              GetTextureCoordFromUnitRange(x_r, irradiance_texture_height));
}

vec3 GetIrradiance(float r, float mu_s) {
  return texture(irradiance_texture, GetIrradianceTextureUvFromRMuS(r, mu_s)).rgb;
}

// ------------------------------------------------------------------------------- rendering
// Solar radiance as Bruneton's GPU shader has it: E_sun / (pi alpha_s^2).
vec3 GetSolarRadiance() {
  return solar_irradiance / (PI * sun_angular_radius * sun_angular_radius);
}

// Moves a viewer in space to where view_ray enters the atmosphere (Bruneton's first step of
// GetSkyRadiance and GetSkyRadianceToPoint): camera, r, rho2 and r_mu = r mu become those of the
// entry point, and the distance moved is returned (0 for a viewer inside the atmosphere, or
// for a ray that misses it).
float MoveToTopAtmosphereBoundary(inout vec3 camera, inout float r, inout float rho2,
                                  inout float r_mu, vec3 view_ray) {
  float discriminant_top = r_mu * r_mu - rho2 + atmosphere_h * atmosphere_h;
  float distance_to_top_atmosphere_boundary = -r_mu - SafeSqrt(discriminant_top);
  bool enters = discriminant_top >= 0.0 && distance_to_top_atmosphere_boundary > 0.0;
  float moved = enters ? distance_to_top_atmosphere_boundary : 0.0;
  camera = camera + view_ray * moved;
  r = enters ? top_radius : r;
  rho2 = enters ? atmosphere_h * atmosphere_h : rho2;
  r_mu += moved;
  return moved;
}

// Whether view_ray from camera (radius r, rho2) misses the atmosphere: the camera is above it
// and the ray does not enter it. Such a ray sees nothing but the Sun (transmittance 1).
bool RayMissesAtmosphere(float r, float rho2, float r_mu) {
  float discriminant_top = r_mu * r_mu - rho2 + atmosphere_h * atmosphere_h;
  float distance_to_top_atmosphere_boundary = -r_mu - SafeSqrt(discriminant_top);
  return !(discriminant_top >= 0.0 && distance_to_top_atmosphere_boundary > 0.0) &&
      r > top_radius;
}

// Sky radiance along view_ray from camera (km, relative to the planet centre; r = |camera|,
// rho2 = r^2 - R^2), and the transmittance to the top of the atmosphere along it (0 if the ray
// hits the ground). The ray must enter the atmosphere (see RayMissesAtmosphere).
vec3 GetSkyRadiance(vec3 camera, float r, float rho2, vec3 view_ray, vec3 sun_direction,
                    out vec3 transmittance) {
  float r_mu = dot(camera, view_ray);
  MoveToTopAtmosphereBoundary(camera, r, rho2, r_mu, view_ray);
  float mu = r_mu / r;
  float mu_s = dot(camera, sun_direction) / r;
  float nu = dot(view_ray, sun_direction);
  bool ray_r_mu_intersects_ground = RayIntersectsGround(r_mu, rho2);

  transmittance = ray_r_mu_intersects_ground ? vec3(0.0) :
      GetTransmittanceToTopAtmosphereBoundary(r, rho2, mu);
  vec3 single_mie_scattering;
  vec3 scattering = GetCombinedScatteringAtRayStart(r, rho2, mu, mu_s, nu,
                                                    ray_r_mu_intersects_ground,
                                                    single_mie_scattering);
  return scattering * RayleighPhaseFunction(nu) +
      single_mie_scattering * MiePhaseFunction(mie_phase_function_g, nu);
}

// In-scattered radiance between camera (km, relative to the planet centre; r, rho2 as above)
// and the point where view_ray meets the ground, at distance d: the scattering to the nearest
// boundary seen from the camera minus T(camera, point) times the one seen from the point,
// along the same ray. This is Bruneton's GetSkyRadianceToPoint for a point on the ground (the
// only kind the preview needs): there r_p = R and rho2_p = 0 exactly instead of the radius
// found from r, mu and d, and the point's lookups read the r = R layers
// (GetCombinedScatteringOnLayer).
vec3 GetSkyRadianceToGroundPoint(vec3 camera, float r, float rho2, vec3 view_ray, float d,
                                 vec3 sun_direction, out vec3 transmittance) {
  float r_mu = dot(camera, view_ray);
  d -= MoveToTopAtmosphereBoundary(camera, r, rho2, r_mu, view_ray);

  float mu = r_mu / r;
  float mu_s = dot(camera, sun_direction) / r;
  float nu = dot(view_ray, sun_direction);
  bool ray_r_mu_intersects_ground = RayIntersectsGround(r_mu, rho2);

  float r_p = bottom_radius;
  float mu_p = ClampCosine((r_mu + d) / r_p);
  float mu_s_p = (r * mu_s + d * nu) / r_p;

  transmittance = GetTransmittance(r, rho2, mu, r_p, 0.0, mu_p, ray_r_mu_intersects_ground);

  vec3 single_mie_scattering;
  vec3 scattering = GetCombinedScatteringAtRayStart(r, rho2, mu, mu_s, nu,
                                                    ray_r_mu_intersects_ground,
                                                    single_mie_scattering);
  vec3 single_mie_scattering_p;
  vec3 scattering_p = GetCombinedScatteringOnLayer(
      scattering_ground_texture, single_mie_scattering_ground_texture, bottom_radius, 0.0, mu_p,
      mu_s_p, nu, ray_r_mu_intersects_ground, single_mie_scattering_p);

  scattering = scattering - transmittance * scattering_p;
  single_mie_scattering = single_mie_scattering - transmittance * single_mie_scattering_p;
  // Bruneton's hack against artefacts when the Sun is below the horizon.
  single_mie_scattering = single_mie_scattering * smoothstep(0.0, 0.01, mu_s);

  return scattering * RayleighPhaseFunction(nu) +
      single_mie_scattering * MiePhaseFunction(mie_phase_function_g, nu);
}

// Direct (returned) and sky (out) irradiance on a surface at point (km, relative to the planet
// centre; r = |point|, rho2 = r^2 - R^2) with the given normal; the sky term is the
// horizontal-surface texture scaled by (1 + n.up) / 2, the approximation of Bruneton's paper
// for tilted surfaces.
vec3 GetSunAndSkyIrradiance(vec3 point, float r, float rho2, vec3 normal, vec3 sun_direction,
                            out vec3 sky_irradiance) {
  float mu_s = dot(point, sun_direction) / r;
  sky_irradiance = GetIrradiance(r, mu_s) * (1.0 + dot(normal, point) / r) * 0.5;
  return solar_irradiance * GetTransmittanceToSun(r, rho2, mu_s) *
      max(dot(normal, sun_direction), 0.0);
}
