#version 330 core
// atmosphere.vert -- the vertex shader of every mesh of the preview scene (planet, atmosphere
// shell, space sphere). It only places the mesh on screen: which pixels get shaded. All the
// shading is per-pixel ray casting in atmosphere.frag, from the pixel's own view ray.
//
// pyrender binds the vertex positions at location 0 and, for instancing, one model matrix per
// instance at location INST_M_LOC (a define pyrender substitutes into the source; it follows
// the locations of whatever other attributes the mesh has, such as normals).

layout(location = 0) in vec3 position;
layout(location = INST_M_LOC) in mat4 inst_m;

uniform mat4 M;  // model (node pose), set by pyrender
uniform mat4 V;  // view = inverse camera pose, set by pyrender
uniform mat4 P;  // projection, set by pyrender

void main() {
  gl_Position = P * V * M * inst_m * vec4(position, 1.0);
}
