#version 330 core
// tone_map.frag -- the last pass of a preview frame of several channel groups
// (render/preview/_gl.py): the frame's linear sRGB colour, which the shading passes of
// atmosphere.frag added up over the groups in a float32 image, tone mapped and sRGB encoded
// (tone_mapping.glsl), one texel per pixel (the two images have the same size).

uniform sampler2D shaded_image;  // the linear sRGB image (float32)
uniform float exposure;          // tone mapping: 1 - exp(-colour * exposure)

out vec4 frag_color;

#include "tone_mapping.glsl"

void main() {
  vec3 colour = texelFetch(shaded_image, ivec2(gl_FragCoord.xy), 0).rgb;
  frag_color = vec4(ToneMapAndEncode(colour, exposure), 1.0);
}
