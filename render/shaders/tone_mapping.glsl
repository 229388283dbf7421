// tone_mapping.glsl -- the display of a linear sRGB colour, as Bruneton's demo does it:
// 1 - exp(-colour exposure), clamped to [0, 1], then the sRGB transfer function. Included by
// tone_map.frag (the last pass of a frame of several channel groups) and by atmosphere.frag
// compiled with WRITE_TONE_MAPPED (a frame of one group, tone mapped where it is shaded).
// render/preview/_shading.py's tone_map is the same in numpy.

// The sRGB transfer function (IEC 61966-2-1), per channel, for values in [0, 1].
vec3 EncodeSrgb(vec3 linear) {
  vec3 low = 12.92 * linear;
  vec3 high = 1.055 * pow(linear, vec3(1.0 / 2.4)) - 0.055;
  return mix(high, low, vec3(lessThanEqual(linear, vec3(0.0031308))));
}

vec3 ToneMapAndEncode(vec3 colour, float exposure) {
  return EncodeSrgb(clamp(vec3(1.0) - exp(-colour * exposure), 0.0, 1.0));
}
