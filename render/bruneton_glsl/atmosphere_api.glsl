// atmosphere_api.glsl: the rendering API of Bruneton's Model (model.h: GetSolarRadiance,
// GetSkyRadiance, GetSkyRadianceToPoint, GetSunAndSkyIrradiance and their luminance versions)
// over the four textures `atmos-warp export --format bruneton-glsl` writes. Append it after
// atmosphere_header.glsl and his functions.glsl (commit d995492 or later); each function here
// passes ATMOSPHERE and the textures to the functions.glsl function of the same name.
// Lengths (camera, point, shadow_length) in km, as the header; radiance in W m^-2 sr^-1 nm^-1
// per channel (r, g, b = the wavelengths named in the header), luminance in cd m^-2.
uniform sampler2D transmittance_texture;
uniform sampler3D scattering_texture;
uniform sampler3D single_mie_scattering_texture;  // not read with COMBINED_SCATTERING_TEXTURES
uniform sampler2D irradiance_texture;

RadianceSpectrum GetSolarRadiance() {
  return ATMOSPHERE.solar_irradiance /
      (PI * ATMOSPHERE.sun_angular_radius * ATMOSPHERE.sun_angular_radius);
}

RadianceSpectrum GetSkyRadiance(Position camera, Direction view_ray, Length shadow_length,
                                Direction sun_direction, out DimensionlessSpectrum transmittance) {
  return GetSkyRadiance(ATMOSPHERE, transmittance_texture, scattering_texture,
                        single_mie_scattering_texture, camera, view_ray, shadow_length,
                        sun_direction, transmittance);
}

RadianceSpectrum GetSkyRadianceToPoint(Position camera, Position point, Length shadow_length,
                                       Direction sun_direction,
                                       out DimensionlessSpectrum transmittance) {
  return GetSkyRadianceToPoint(ATMOSPHERE, transmittance_texture, scattering_texture,
                               single_mie_scattering_texture, camera, point, shadow_length,
                               sun_direction, transmittance);
}

IrradianceSpectrum GetSunAndSkyIrradiance(Position p, Direction normal, Direction sun_direction,
                                          out IrradianceSpectrum sky_irradiance) {
  return GetSunAndSkyIrradiance(ATMOSPHERE, transmittance_texture, irradiance_texture, p, normal,
                                sun_direction, sky_irradiance);
}

Luminance3 GetSolarLuminance() {
  return GetSolarRadiance() * SUN_SPECTRAL_RADIANCE_TO_LUMINANCE;
}

Luminance3 GetSkyLuminance(Position camera, Direction view_ray, Length shadow_length,
                           Direction sun_direction, out DimensionlessSpectrum transmittance) {
  return GetSkyRadiance(camera, view_ray, shadow_length, sun_direction, transmittance) *
      SKY_SPECTRAL_RADIANCE_TO_LUMINANCE;
}

Luminance3 GetSkyLuminanceToPoint(Position camera, Position point, Length shadow_length,
                                  Direction sun_direction, out DimensionlessSpectrum transmittance) {
  return GetSkyRadianceToPoint(camera, point, shadow_length, sun_direction, transmittance) *
      SKY_SPECTRAL_RADIANCE_TO_LUMINANCE;
}

Illuminance3 GetSunAndSkyIlluminance(Position p, Direction normal, Direction sun_direction,
                                     out IrradianceSpectrum sky_irradiance) {
  IrradianceSpectrum sun_irradiance = GetSunAndSkyIrradiance(p, normal, sun_direction,
                                                             sky_irradiance);
  sky_irradiance *= SKY_SPECTRAL_RADIANCE_TO_LUMINANCE;
  return sun_irradiance * SUN_SPECTRAL_RADIANCE_TO_LUMINANCE;
}
