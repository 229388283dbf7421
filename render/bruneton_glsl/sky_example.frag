// sky_example.frag: the smallest shader over the export. Assemble it as
//   atmosphere_header.glsl + functions.glsl (Bruneton's, unmodified) + atmosphere_api.glsl + this
// (load_textures.py's assemble_shader does), draw a full-screen quad, bind the textures with
// load_textures.py's upload_textures. Each pixel: the sky radiance seen from `camera` (km from
// the planet centre, z up at the ground point below it) through a pinhole of 90 degrees.
uniform vec3 camera;             // km, relative to the planet centre
uniform vec3 sun_direction;      // unit vector towards the sun
uniform vec2 viewport_size;      // pixels
uniform float exposure;          // tone mapping 1 - exp(-L exposure)
out vec4 color;

void main() {
  vec2 ndc = gl_FragCoord.xy / viewport_size * 2.0 - 1.0;
  // Looking north (+y), x east, z up: the ENU frame of docs/conventions.md.
  vec3 view_ray = normalize(vec3(ndc.x, 1.0, ndc.y * viewport_size.y / viewport_size.x));
  vec3 transmittance;
  vec3 radiance = GetSkyRadiance(camera, view_ray, 0.0, sun_direction, transmittance);
  if (dot(view_ray, sun_direction) > cos(ATMOSPHERE.sun_angular_radius)) {
    radiance += transmittance * GetSolarRadiance();
  }
  color = vec4(pow(vec3(1.0) - exp(-radiance * exposure), vec3(1.0 / 2.2)), 1.0);
}
