#version 330 core
// upscale.frag -- the output pixels of a frame shaded at a lower internal resolution
// (render_scale < 1, see render/preview/): the internal image, already tone mapped and
// sRGB encoded, sampled with GL_LINEAR (bilinear, GL_CLAMP_TO_EDGE) at each output pixel's
// centre. Both images span the same field of view, so output pixel centre (x + 0.5) / W maps to
// the same texture coordinate in the internal image whatever its size. With an internal image
// of the output's own size the fetch lands on texel centres and copies the texels unchanged.

uniform sampler2D shaded_image;
uniform vec2 output_size;  // the output viewport's width and height in pixels

out vec4 frag_color;

void main() {
  frag_color = vec4(texture(shaded_image, gl_FragCoord.xy / output_size).rgb, 1.0);
}
