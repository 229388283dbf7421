// atmosphere_functions.glsl -- the rendering half of Bruneton's precomputed atmospheric scattering.
//
// A port of the lookup and rendering functions of atmosphere/functions.glsl from
// github.com/ebruneton/precomputed_atmospheric_scattering (Copyright (c) 2017 Eric Bruneton,
// BSD-3-Clause; see that file for the full licence), at the commit named in
// ../../../shared/docs/bruneton2017.md (d9954923, "More precise mapping for mu_s in single
// scattering"). Only what a viewer needs is here: transmittance, scattering and irradiance
// *lookups*, GetSkyRadiance, GetSkyRadianceToPoint and GetSunAndSkyIrradiance, without light
// shafts (shadow_length is always 0) and without COMBINED_SCATTERING_TEXTURES (the single Mie
// scattering has its own texture).
//
// Differences from Bruneton's file, all deliberate:
//   * The atmosphere is a set of uniforms instead of a struct constant, and the texture sizes
//     are uniforms instead of compile-time constants, so one compiled program serves tables of
//     any size (atmos-warp's sizes are runtime settings, see docs/conventions.md).
//   * Lengths are in kilometres (Bruneton's demo does the same with kLengthUnitInMeters =
//     1000). Only lengths are scaled: the tables hold dimensionless transmittance and
//     W m^-2 nm^-1 (ir)radiance-like values, which do not depend on the length unit.
//   * The mu_s mapping is the exact one of commit d9954923: A is computed from
//     DistanceToTopAtmosphereBoundary(bottom_radius, mu_s_min), not -2 mu_s_min R / (H - d_min).
//   * sqrt of a negative number is undefined in GLSL (Bruneton relies on NaN comparisons being
//     false); the two places that do this test the discriminant explicitly.
//
// The tables are read exactly as docs/conventions.md lays them out: transmittance is a 2D texture
// (width = mu, height = r), irradiance a 2D texture (width = mu_s, height = r), scattering and
// single Mie scattering 3D textures (width = NU * MU_S with x = nu_index * MU_S + mu_s_index,
// height = mu, depth = r), all GL_LINEAR with GL_CLAMP_TO_EDGE.

// ------------------------------------------------------------------------------------- inputs
uniform sampler2D transmittance_texture;
uniform sampler3D scattering_texture;
uniform sampler3D single_mie_scattering_texture;
uniform sampler2D irradiance_texture;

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
uniform float mie_phase_function_g;
uniform float mu_s_min;

const float PI = 3.14159265358979;

// ------------------------------------------------------------------------------ small helpers
float ClampCosine(float mu) { return clamp(mu, -1.0, 1.0); }
float ClampDistance(float d) { return max(d, 0.0); }
float ClampRadius(float r) { return clamp(r, bottom_radius, top_radius); }
float SafeSqrt(float a) { return sqrt(max(a, 0.0)); }

float DistanceToTopAtmosphereBoundary(float r, float mu) {
  float discriminant = r * r * (mu * mu - 1.0) + top_radius * top_radius;
  return ClampDistance(-r * mu + SafeSqrt(discriminant));
}

float DistanceToBottomAtmosphereBoundary(float r, float mu) {
  float discriminant = r * r * (mu * mu - 1.0) + bottom_radius * bottom_radius;
  return ClampDistance(-r * mu - SafeSqrt(discriminant));
}

bool RayIntersectsGround(float r, float mu) {
  return mu < 0.0 && r * r * (mu * mu - 1.0) + bottom_radius * bottom_radius >= 0.0;
}

// x in [0, 1] -> texture coordinate of the texel centres 0.5/n ... 1 - 0.5/n.
float GetTextureCoordFromUnitRange(float x, int texture_size) {
  return 0.5 / float(texture_size) + x * (1.0 - 1.0 / float(texture_size));
}

// --------------------------------------------------------------------------- transmittance
vec2 GetTransmittanceTextureUvFromRMu(float r, float mu) {
  // H: distance to the top boundary of a horizontal ray at ground level; rho: to the horizon.
  float H = sqrt(top_radius * top_radius - bottom_radius * bottom_radius);
  float rho = SafeSqrt(r * r - bottom_radius * bottom_radius);
  // Distance to the top boundary along (r, mu), and its extremes over mu: d_min for mu = 1,
  // d_max for the horizon.
  float d = DistanceToTopAtmosphereBoundary(r, mu);
  float d_min = top_radius - r;
  float d_max = rho + H;
  float x_mu = (d - d_min) / (d_max - d_min);
  float x_r = rho / H;
  return vec2(GetTextureCoordFromUnitRange(x_mu, transmittance_texture_width),
              GetTextureCoordFromUnitRange(x_r, transmittance_texture_height));
}

vec3 GetTransmittanceToTopAtmosphereBoundary(float r, float mu) {
  return texture(transmittance_texture, GetTransmittanceTextureUvFromRMu(r, mu)).rgb;
}

// Transmittance between the point (r, mu) and the point at distance d along the ray, as a ratio
// of two transmittances to the top boundary (reversed rays if the ray hits the ground).
vec3 GetTransmittance(float r, float mu, float d, bool ray_r_mu_intersects_ground) {
  float r_d = ClampRadius(sqrt(d * d + 2.0 * r * mu * d + r * r));
  float mu_d = ClampCosine((r * mu + d) / r_d);
  if (ray_r_mu_intersects_ground) {
    return min(GetTransmittanceToTopAtmosphereBoundary(r_d, -mu_d) /
               GetTransmittanceToTopAtmosphereBoundary(r, -mu), vec3(1.0));
  } else {
    return min(GetTransmittanceToTopAtmosphereBoundary(r, mu) /
               GetTransmittanceToTopAtmosphereBoundary(r_d, mu_d), vec3(1.0));
  }
}

// Transmittance to the Sun times the fraction of the solar disc above the horizon.
vec3 GetTransmittanceToSun(float r, float mu_s) {
  float sin_theta_h = bottom_radius / r;
  float cos_theta_h = -sqrt(max(1.0 - sin_theta_h * sin_theta_h, 0.0));
  return GetTransmittanceToTopAtmosphereBoundary(r, mu_s) *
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
  return k * (1.0 + nu * nu) / pow(1.0 + g * g - 2.0 * g * nu, 1.5);
}

// ------------------------------------------------------------------------------ scattering
// (r, mu, mu_s, nu) -> the 4D texture coordinates (u_nu, u_mu_s, u_mu, u_r).
vec4 GetScatteringTextureUvwzFromRMuMuSNu(float r, float mu, float mu_s, float nu,
                                          bool ray_r_mu_intersects_ground) {
  float H = sqrt(top_radius * top_radius - bottom_radius * bottom_radius);
  float rho = SafeSqrt(r * r - bottom_radius * bottom_radius);
  float u_r = GetTextureCoordFromUnitRange(rho / H, scattering_texture_r_size);

  // The mu axis has two halves: [0, 0.5) rays that hit the ground (0 at the horizon, 0.5
  // straight down), (0.5, 1] rays that reach the sky (0.5 straight up, 1 at the horizon).
  float r_mu = r * mu;
  float discriminant = r_mu * r_mu - r * r + bottom_radius * bottom_radius;
  float u_mu;
  if (ray_r_mu_intersects_ground) {
    float d = -r_mu - SafeSqrt(discriminant);
    float d_min = r - bottom_radius;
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
  float d = DistanceToTopAtmosphereBoundary(bottom_radius, mu_s);
  float d_min = top_radius - bottom_radius;
  float d_max = H;
  float a = (d - d_min) / (d_max - d_min);
  float D = DistanceToTopAtmosphereBoundary(bottom_radius, mu_s_min);
  float A = (D - d_min) / (d_max - d_min);
  float u_mu_s = GetTextureCoordFromUnitRange(max(1.0 - a / A, 0.0) / (1.0 + a),
                                              scattering_texture_mu_s_size);

  float u_nu = (nu + 1.0) / 2.0;
  return vec4(u_nu, u_mu_s, u_mu, u_r);
}

// The 4D lookup as two trilinear 3D lookups (nu is packed with mu_s along x), linearly blended
// in nu; returns the scattering texture and, in single_mie_scattering, the single Mie texture.
vec3 GetCombinedScattering(float r, float mu, float mu_s, float nu,
                           bool ray_r_mu_intersects_ground, out vec3 single_mie_scattering) {
  vec4 uvwz = GetScatteringTextureUvwzFromRMuMuSNu(r, mu, mu_s, nu, ray_r_mu_intersects_ground);
  float tex_coord_x = uvwz.x * float(scattering_texture_nu_size - 1);
  float tex_x = floor(tex_coord_x);
  float lerp = tex_coord_x - tex_x;
  vec3 uvw0 = vec3((tex_x + uvwz.y) / float(scattering_texture_nu_size), uvwz.z, uvwz.w);
  vec3 uvw1 = vec3((tex_x + 1.0 + uvwz.y) / float(scattering_texture_nu_size), uvwz.z, uvwz.w);
  vec3 scattering = texture(scattering_texture, uvw0).rgb * (1.0 - lerp) +
                    texture(scattering_texture, uvw1).rgb * lerp;
  single_mie_scattering = texture(single_mie_scattering_texture, uvw0).rgb * (1.0 - lerp) +
                          texture(single_mie_scattering_texture, uvw1).rgb * lerp;
  return scattering;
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

// Sky radiance along view_ray from camera (km, relative to the planet centre), and the
// transmittance to the top of the atmosphere along it (0 if the ray hits the ground).
vec3 GetSkyRadiance(vec3 camera, vec3 view_ray, vec3 sun_direction, out vec3 transmittance) {
  float r = length(camera);
  float rmu = dot(camera, view_ray);
  // A viewer in space is moved to where the ray enters the atmosphere; a ray that misses the
  // atmosphere sees nothing but the Sun (transmittance 1).
  float discriminant_top = rmu * rmu - r * r + top_radius * top_radius;
  float distance_to_top_atmosphere_boundary = -rmu - SafeSqrt(discriminant_top);
  if (discriminant_top >= 0.0 && distance_to_top_atmosphere_boundary > 0.0) {
    camera = camera + view_ray * distance_to_top_atmosphere_boundary;
    r = top_radius;
    rmu += distance_to_top_atmosphere_boundary;
  } else if (r > top_radius) {
    transmittance = vec3(1.0);
    return vec3(0.0);
  }
  float mu = rmu / r;
  float mu_s = dot(camera, sun_direction) / r;
  float nu = dot(view_ray, sun_direction);
  bool ray_r_mu_intersects_ground = RayIntersectsGround(r, mu);

  transmittance = ray_r_mu_intersects_ground ? vec3(0.0) :
      GetTransmittanceToTopAtmosphereBoundary(r, mu);
  vec3 single_mie_scattering;
  vec3 scattering = GetCombinedScattering(r, mu, mu_s, nu, ray_r_mu_intersects_ground,
                                          single_mie_scattering);
  return scattering * RayleighPhaseFunction(nu) +
      single_mie_scattering * MiePhaseFunction(mie_phase_function_g, nu);
}

// In-scattered radiance between camera and point (both km, relative to the planet centre):
// the scattering to the nearest boundary seen from the camera minus T(camera, point) times the
// one seen from the point, along the same ray.
vec3 GetSkyRadianceToPoint(vec3 camera, vec3 point, vec3 sun_direction,
                           out vec3 transmittance) {
  vec3 view_ray = normalize(point - camera);
  float r = length(camera);
  float rmu = dot(camera, view_ray);
  float discriminant_top = rmu * rmu - r * r + top_radius * top_radius;
  float distance_to_top_atmosphere_boundary = -rmu - SafeSqrt(discriminant_top);
  if (discriminant_top >= 0.0 && distance_to_top_atmosphere_boundary > 0.0) {
    camera = camera + view_ray * distance_to_top_atmosphere_boundary;
    r = top_radius;
    rmu += distance_to_top_atmosphere_boundary;
  }

  float mu = rmu / r;
  float mu_s = dot(camera, sun_direction) / r;
  float nu = dot(view_ray, sun_direction);
  float d = length(point - camera);
  bool ray_r_mu_intersects_ground = RayIntersectsGround(r, mu);

  transmittance = GetTransmittance(r, mu, d, ray_r_mu_intersects_ground);

  vec3 single_mie_scattering;
  vec3 scattering = GetCombinedScattering(r, mu, mu_s, nu, ray_r_mu_intersects_ground,
                                          single_mie_scattering);

  float r_p = ClampRadius(sqrt(d * d + 2.0 * r * mu * d + r * r));
  float mu_p = (r * mu + d) / r_p;
  float mu_s_p = (r * mu_s + d * nu) / r_p;
  vec3 single_mie_scattering_p;
  vec3 scattering_p = GetCombinedScattering(r_p, mu_p, mu_s_p, nu, ray_r_mu_intersects_ground,
                                            single_mie_scattering_p);

  scattering = scattering - transmittance * scattering_p;
  single_mie_scattering = single_mie_scattering - transmittance * single_mie_scattering_p;
  // Bruneton's hack against artefacts when the Sun is below the horizon.
  single_mie_scattering = single_mie_scattering * smoothstep(0.0, 0.01, mu_s);

  return scattering * RayleighPhaseFunction(nu) +
      single_mie_scattering * MiePhaseFunction(mie_phase_function_g, nu);
}

// Direct (returned) and sky (out) irradiance on a surface at point (km, relative to the planet
// centre) with the given normal; the sky term is the horizontal-surface texture scaled by
// (1 + n.up) / 2, the approximation of Bruneton's paper for tilted surfaces.
vec3 GetSunAndSkyIrradiance(vec3 point, vec3 normal, vec3 sun_direction,
                            out vec3 sky_irradiance) {
  float r = length(point);
  float mu_s = dot(point, sun_direction) / r;
  sky_irradiance = GetIrradiance(r, mu_s) * (1.0 + dot(normal, point) / r) * 0.5;
  return solar_irradiance * GetTransmittanceToSun(r, mu_s) *
      max(dot(normal, sun_direction), 0.0);
}
