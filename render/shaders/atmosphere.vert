#version 330 core
// atmosphere.vert -- one full-screen triangle, for every pass of a preview frame (the
// classification, the three shading passes of atmosphere.frag, and the upscaling of
// upscale.frag). No vertex buffer: the corners come from gl_VertexID, (-1, -1), (3, -1) and
// (-1, 3) in normalised device coordinates, a triangle that covers the whole viewport with no
// interior edge, so each pixel is rasterised exactly once per pass (a tessellated mesh shades
// a pixel block once per triangle that touches it, on software rasterisers such as llvmpipe).
//
// pass_depth is the normalised device z of the triangle: the shading passes of atmosphere.frag
// draw at the depth the classification pass wrote for their kind of pixel and test it with
// GL_EQUAL (see render/preview/).

uniform float pass_depth;

void main() {
  vec2 corner = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));  // (0,0) (2,0) (0,2)
  gl_Position = vec4(corner * 2.0 - 1.0, pass_depth, 1.0);
}
