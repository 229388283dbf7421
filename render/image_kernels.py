"""The Warp kernel of the image renderer: what one pixel's view ray sees, from the precomputed tables.

One thread per pixel, no loops: every quantity is a handful of table lookups (Bruneton 2017's
rendering functions, section 7 of ../shared/docs/bruneton2017.md, as his demo shader uses them).

Two precisions, each where it is needed:

* The *geometry* of the view ray (where it enters the atmosphere, where it hits the ground, the
  r, mu, mu_s, nu of both ends) is computed in float64. A camera in space is 2e7 m from the
  planet centre; in float32 the ray-sphere discriminants (differences of squares of ~4e14 m^2)
  would lose metres, and the ground point's r_p, found from r and the distance d by
  sqrt(d^2 + 2 r mu d + r^2), would lose ~0.2 m even for a camera on the ground.
* The *lookups* use the float32 functions of `atmos_warp.kernels` (the same code as
  `TableLookup`), fed with the float64 values rounded once. A sky pixel therefore gets exactly
  the value that `TableLookup.sky_radiance` gives for its direction.

Frame: positions are relative to the planet centre, z up at the ground point below the origin
of the world frame (render/image.py converts the caller's camera position). The view and sun
directions are unit vectors of the same frame (the world's ENU frame at that ground point).

What a pixel shows (Bruneton's demo.glsl, without the sphere and its shadow):

* A ray that misses the atmosphere (camera in space): black, plus the sun's disc at full
  solar radiance if the pixel looks at it.
* A ray that does not hit the ground: the sky radiance L = S(r, mu, mu_s, nu) P_R(nu) +
  S_M(r, mu, mu_s, nu) P_M(nu) (`sky.sky_radiance`). The sun's disc is not drawn here: the
  kernel gives the sun's irradiance E_sun T along a ray of weight 1 (`sun_radiance`), and
  render/image.py spreads it over the disc's pixels, or writes it apart for a directional light.
* A ray that hits the ground at p: the light the ground sends back, L_p, seen through the
  transmittance T(x, p) of the path, plus the light scattered into the path in front of the
  ground (the aerial perspective): L = L_p T(x, p) + S(x -> p).

The ground point p is always lit "as if the planet were a sphere": its normal is n = p / |p|.
"""

import warp as wp

from atmos_warp.kernels.geometry import Atmosphere, ray_intersects_ground
from atmos_warp.kernels.phase import mie_phase, rayleigh_phase
from atmos_warp.kernels.precision import GROUND_ALBEDO, MIE_PHASE_G, PI, SOLAR_IRRADIANCE, real, vec3r
from atmos_warp.kernels.scattering_lookup import irradiance, scattering
from atmos_warp.kernels.sky import sky_radiance
from atmos_warp.kernels.transmittance import (
    transmittance_between_points,
    transmittance_to_sun,
    transmittance_to_top_atmosphere_boundary,
)

#: Values of Scene.ground_model.
GROUND_ALBEDO_MODEL = wp.constant(0)
GROUND_WATER_MODEL = wp.constant(1)

#: Schlick's reflectance at normal incidence for water, ((n - 1) / (n + 1))^2 with n = 1.33.
WATER_NORMAL_REFLECTANCE = wp.constant(real(((1.33 - 1.0) / (1.33 + 1.0)) ** 2))

ZERO = wp.constant(vec3r(real(0.0), real(0.0), real(0.0)))


@wp.struct
class Scene:
    """Everything a pixel needs besides its view direction and the tables (float64 geometry)."""

    camera: wp.vec3d  # camera position relative to the planet centre, m
    sun_direction: wp.vec3d  # unit vector towards the sun
    bottom_radius: wp.float64
    top_radius: wp.float64
    ground_model: int  # GROUND_ALBEDO_MODEL or GROUND_WATER_MODEL
    water_roughness: real  # rms slope of the sea's facets (Beckmann m)


@wp.struct
class ViewRay:
    """The view ray from where it starts inside the atmosphere, and where it ends on the ground.

    The start x is the camera, or the point where the ray enters the atmosphere for a camera
    above it. (r, mu, mu_s, nu) are Bruneton's coordinates at x; (r_p, mu_p, mu_s_p) the same at
    the ground point p, with mu_p = cos of the angle between the ray and the ground's normal at p.
    """

    enters_atmosphere: bool
    hits_ground: bool
    r: real
    mu: real
    mu_s: real
    nu: real
    r_p: real
    mu_p: real
    mu_s_p: real
    # The view-sun angle in float64, for the sun's disc: 1 - nu resolves 4e-5 in float32 only.
    nu_exact: wp.float64


# ----------------------------------------------------------------------------- geometry (float64)
@wp.func
def trace_view_ray(scene: Scene, atmosphere: Atmosphere, view: wp.vec3d) -> ViewRay:
    """Where the view ray from the camera enters the atmosphere and where it meets the ground.

    A ray from p along v reaches the sphere of radius rho at the distances t with
    t^2 + 2 (p.v) t + |p|^2 - rho^2 = 0, i.e. t = -p.v -+ sqrt((p.v)^2 - (|p| - rho)(|p| + rho)).
    A camera above the top radius Rt moves to the nearer root (the entry point), where r = Rt
    exactly; no real root, or a ray going away from the planet, misses the atmosphere.

    Whether the ray hits the ground is decided as the lookups decide it, by Bruneton's
    RayIntersectsGround on the float32 (r, mu): the scattering table has a ground half and a sky
    half, and a pixel must read the half it is shaded as. The ground distance is then the
    nearer root of the ground sphere from x (the discriminant clamped at 0 for a grazing ray),
    and p = x + d v, r_p = |p|, mu_p = p.v / r_p, mu_s_p = p.s / r_p.
    """
    ray = ViewRay()
    v = wp.normalize(view)
    s = scene.sun_direction
    x = scene.camera
    r = wp.length(x)
    rt = scene.top_radius
    ray.nu_exact = wp.dot(v, s)
    ray.nu = real(ray.nu_exact)
    ray.enters_atmosphere = True
    ray.hits_ground = False
    if r > rt:
        r_mu = wp.dot(x, v)
        discriminant = r_mu * r_mu - (r - rt) * (r + rt)
        if discriminant < wp.float64(0.0) or r_mu > wp.float64(0.0):
            ray.enters_atmosphere = False
            return ray
        x = x + v * (-r_mu - wp.sqrt(discriminant))
        r = rt
    ray.r = real(r)
    if r >= rt:
        ray.r = atmosphere.top_radius  # the exact top, so that no lookup sees r > Rt
    mu = wp.clamp(wp.dot(x, v) / r, wp.float64(-1.0), wp.float64(1.0))
    ray.mu = real(mu)
    ray.mu_s = real(wp.clamp(wp.dot(x, s) / r, wp.float64(-1.0), wp.float64(1.0)))
    ray.hits_ground = ray_intersects_ground(atmosphere, ray.r, ray.mu)
    if ray.hits_ground:
        rb = scene.bottom_radius
        r_mu = r * mu
        discriminant = wp.max(r_mu * r_mu - (r - rb) * (r + rb), wp.float64(0.0))
        p = x + v * wp.max(-r_mu - wp.sqrt(discriminant), wp.float64(0.0))
        r_p = wp.length(p)
        ray.r_p = wp.clamp(real(r_p), atmosphere.bottom_radius, atmosphere.top_radius)
        ray.mu_p = real(wp.clamp(wp.dot(p, v) / r_p, wp.float64(-1.0), wp.float64(1.0)))
        ray.mu_s_p = real(wp.clamp(wp.dot(p, s) / r_p, wp.float64(-1.0), wp.float64(1.0)))
    return ray


# ----------------------------------------------------------------------------- the path x -> p
@wp.func
def sky_radiance_to_point(
    atmosphere: Atmosphere,
    scalars: wp.array(dtype=real),
    scattering_table: wp.array4d(dtype=vec3r),
    single_mie_table: wp.array4d(dtype=vec3r),
    ray: ViewRay,
    path_transmittance: vec3r,
) -> vec3r:
    """The light scattered towards x by the air between x and p (Bruneton's GetSkyRadianceToPoint).

    The tables give S(x), the in-scattered light along the whole ray from x to the ground (or
    the top); the part beyond p is the same quantity seen from p, dimmed by the path:
    S(x -> p) = S(r, mu, mu_s, nu) - T(x, p) S(r_p, mu_p, mu_s_p, nu), for the combined table
    and for the single Mie table, both read in the half of the ray from x (the ray from p is
    the same ray). As Bruneton, the Mie term is faded out by smoothstep(0, 0.01, mu_s) with the
    sun below the horizon, where the difference of two large, interpolated values is noise.
    Not clamped at zero (Bruneton does not either): a few negative ulps of noise stay visible
    in the EXR.
    """
    ground = ray.hits_ground
    s_x = scattering(atmosphere, scattering_table, ray.r, ray.mu, ray.mu_s, ray.nu, ground)
    s_mie_x = scattering(atmosphere, single_mie_table, ray.r, ray.mu, ray.mu_s, ray.nu, ground)
    s_p = scattering(atmosphere, scattering_table, ray.r_p, ray.mu_p, ray.mu_s_p, ray.nu, ground)
    s_mie_p = scattering(atmosphere, single_mie_table, ray.r_p, ray.mu_p, ray.mu_s_p, ray.nu, ground)
    rayleigh_and_multiple = s_x - wp.cw_mul(path_transmittance, s_p)
    single_mie = (s_mie_x - wp.cw_mul(path_transmittance, s_mie_p)) * wp.smoothstep(real(0.0), real(0.01), ray.mu_s)
    return rayleigh_and_multiple * rayleigh_phase(ray.nu) + single_mie * mie_phase(scalars[MIE_PHASE_G], ray.nu)


# ----------------------------------------------------------------------------- the ground's light
@wp.func
def lambertian_ground_radiance(
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    transmittance: wp.array2d(dtype=vec3r),
    irradiance_table: wp.array2d(dtype=vec3r),
    r_p: real,
    mu_s_p: real,
) -> vec3r:
    """albedo / pi (E_sun + E_sky) at p: Bruneton's GetSunAndSkyIrradiance with the normal n = p / r_p.

    The sun's irradiance on the surface is E_sun T_sun(r_p, mu_s_p) max(n.s, 0), and n.s = mu_s_p.
    The sky's is E_sky(r_p, mu_s_p) (1 + n.p / r_p) / 2, the table's irradiance on a horizontal
    surface times the fraction of the sky a tilted surface sees; n.p / r_p = 1 for the sphere's
    own normal, so it is the table's value. A Lambertian surface of albedo a sends back the
    radiance a E / pi in every direction.
    """
    sun = wp.cw_mul(spectral[SOLAR_IRRADIANCE], transmittance_to_sun(atmosphere, transmittance, r_p, mu_s_p)) * wp.max(
        mu_s_p, real(0.0)
    )
    sky = irradiance(atmosphere, irradiance_table, r_p, mu_s_p)  # times (1 + n.p / r_p) / 2 = 1
    return wp.cw_mul(spectral[GROUND_ALBEDO], sun + sky) * (real(1.0) / PI)


@wp.func
def schlick_water_reflectance(cos_incidence: real) -> real:
    """Schlick's Fresnel approximation, F = F0 + (1 - F0)(1 - cos theta)^5, F0 of water (n = 1.33)."""
    c = real(1.0) - wp.clamp(cos_incidence, real(0.0), real(1.0))
    c2 = c * c
    return WATER_NORMAL_REFLECTANCE + (real(1.0) - WATER_NORMAL_REFLECTANCE) * c2 * c2 * c


@wp.func
def sun_glint_factor(scene: Scene, mu_p: real, mu_s_p: real, nu: real) -> real:
    """The sea's specular BRDF towards the sun times n.s: L_glint = factor * E_sun T_sun(p).

    A rough sea is a mirror made of facets whose normals h scatter around the mean normal n
    (Cox and Munk): the facets that reflect the sun into the camera are those with
    h = normalize(s - v) (v the view ray, -v points to the camera). With the Beckmann
    distribution of facet slopes of rms m, D(h) = exp(-tan^2 theta_h / m^2) / (pi m^2 cos^4 theta_h),
    the Cook-Torrance BRDF f = F(s.h) D(h) G / (4 (n.s)(n.-v)) gives the radiance
    L = f E (n.s) = F(s.h) D(h) G E / (4 n.-v), E the sun's irradiance at normal incidence.
    G = min(1, 2 (n.h)(n.-v) / (-v.h), 2 (n.h)(n.s) / (-v.h)) is Cook and Torrance's masking
    of facets by facets, which keeps the lobe finite at grazing views. In terms of the ray's
    cosines: n.-v = -mu_p, n.s = mu_s_p, and s - v has length sqrt(2 - 2 nu) (|s| = |v| = 1,
    s.v = nu), so n.h = (mu_s_p - mu_p) / |s - v| and s.h = -v.h = (1 - nu) / |s - v|.
    """
    cos_view = -mu_p
    cos_sun = mu_s_p
    if cos_view <= real(0.0) or cos_sun <= real(0.0):
        return real(0.0)
    half_length = wp.sqrt(wp.max(real(2.0) - real(2.0) * nu, real(1.0e-12)))
    cos_half = (cos_sun + cos_view) / half_length
    cos_sun_half = wp.max((real(1.0) - nu) / half_length, real(1.0e-6))
    if cos_half <= real(0.0):
        return real(0.0)
    m2 = scene.water_roughness * scene.water_roughness
    cos2 = cos_half * cos_half
    tan2 = (real(1.0) - cos2) / cos2
    distribution = wp.exp(-tan2 / m2) / (PI * m2 * cos2 * cos2)
    masking = wp.min(
        real(1.0), wp.min(real(2.0) * cos_half * cos_view / cos_sun_half, real(2.0) * cos_half * cos_sun / cos_sun_half)
    )
    return schlick_water_reflectance(cos_sun_half) * distribution * masking / (real(4.0) * cos_view)


@wp.func
def water_radiance(
    scene: Scene,
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    scalars: wp.array(dtype=real),
    transmittance: wp.array2d(dtype=vec3r),
    scattering_table: wp.array4d(dtype=vec3r),
    single_mie_table: wp.array4d(dtype=vec3r),
    ray: ViewRay,
) -> vec3r:
    """A sea at p: the sky mirrored in it through Fresnel, plus the sun's glint.

    The mirrored ray is v_r = v - 2 (v.n) n, so its cosine with the normal is -mu_p and its
    cosine with the sun nu_r = nu - 2 (v.n)(n.s) = nu - 2 mu_p mu_s_p. The sky radiance seen
    from p along v_r (a ray up from the ground: never the ground half) is reflected with
    Schlick's F(cos theta), cos theta = n.-v = -mu_p. The sun's own image is the glint lobe
    (`sun_glint_factor`), lit by E_sun T_sun(r_p, mu_s_p). The water body's own (upwelling)
    light is neglected: a deep sea sends back ~2 % diffusely, below the sky's reflection.
    """
    mu_mirrored = -ray.mu_p
    nu_mirrored = wp.clamp(ray.nu - real(2.0) * ray.mu_p * ray.mu_s_p, real(-1.0), real(1.0))
    mirrored_sky = sky_radiance(
        atmosphere, scalars, scattering_table, single_mie_table, ray.r_p, mu_mirrored, ray.mu_s_p, nu_mirrored
    )
    sky_reflection = mirrored_sky * schlick_water_reflectance(-ray.mu_p)
    sun_at_p = wp.cw_mul(spectral[SOLAR_IRRADIANCE], transmittance_to_sun(atmosphere, transmittance, ray.r_p, ray.mu_s_p))
    glint = sun_at_p * sun_glint_factor(scene, ray.mu_p, ray.mu_s_p, ray.nu)
    return sky_reflection + glint


# ----------------------------------------------------------------------------- one pixel
@wp.func
def sun_radiance(
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    transmittance: wp.array2d(dtype=vec3r),
    ray: ViewRay,
    sun_weight: wp.float64,
) -> vec3r:
    """The sun seen along `ray` with the weight w (sr^-1): E_sun w T(r, mu).

    With w = 1 sr^-1 along the sun's centre this is the sun's irradiance at the camera,
    E_sun T(camera -> sun); render/image.py spreads it over the pixels of the disc (each pixel
    gets its share of the disc per steradian, `sun_weight_per_pixel`). A view that hits the
    ground sees no sun (the planet hides it), one that misses the atmosphere sees it undimmed.
    """
    if sun_weight <= wp.float64(0.0) or ray.hits_ground:
        return ZERO
    sun = spectral[SOLAR_IRRADIANCE] * real(sun_weight)
    if not ray.enters_atmosphere:
        return sun
    return wp.cw_mul(sun, transmittance_to_top_atmosphere_boundary(atmosphere, transmittance, ray.r, ray.mu))


@wp.func
def pixel_radiance(
    scene: Scene,
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    scalars: wp.array(dtype=real),
    transmittance: wp.array2d(dtype=vec3r),
    scattering_table: wp.array4d(dtype=vec3r),
    single_mie_table: wp.array4d(dtype=vec3r),
    irradiance_table: wp.array2d(dtype=vec3r),
    ray: ViewRay,
) -> vec3r:
    """The radiance arriving at the camera along `ray`, the sun's disc apart (see the module notes)."""
    if not ray.enters_atmosphere:
        return ZERO
    if not ray.hits_ground:
        return sky_radiance(atmosphere, scalars, scattering_table, single_mie_table, ray.r, ray.mu, ray.mu_s, ray.nu)
    path_transmittance = transmittance_between_points(atmosphere, transmittance, ray.r, ray.mu, ray.r_p, ray.mu_p, True)
    ground = ZERO
    if scene.ground_model == GROUND_WATER_MODEL:
        ground = water_radiance(scene, atmosphere, spectral, scalars, transmittance, scattering_table, single_mie_table, ray)
    else:
        ground = lambertian_ground_radiance(atmosphere, spectral, transmittance, irradiance_table, ray.r_p, ray.mu_s_p)
    aerial_perspective = sky_radiance_to_point(atmosphere, scalars, scattering_table, single_mie_table, ray, path_transmittance)
    return wp.cw_mul(ground, path_transmittance) + aerial_perspective


@wp.kernel
def render_pixels(
    scene: Scene,
    atmosphere: Atmosphere,
    spectral: wp.array(dtype=vec3r),
    scalars: wp.array(dtype=real),
    transmittance: wp.array2d(dtype=vec3r),
    scattering_table: wp.array4d(dtype=vec3r),
    single_mie_table: wp.array4d(dtype=vec3r),
    irradiance_table: wp.array2d(dtype=vec3r),
    view_directions: wp.array(dtype=wp.vec3d),
    sun_weights: wp.array(dtype=wp.float64),
    radiance: wp.array(dtype=vec3r),
    sun: wp.array(dtype=vec3r),
):
    """One thread per pixel: radiance[i] (all but the sun) and sun[i] for view_directions[i], 3 wavelengths."""
    i = wp.tid()
    ray = trace_view_ray(scene, atmosphere, view_directions[i])
    radiance[i] = pixel_radiance(
        scene, atmosphere, spectral, scalars, transmittance, scattering_table, single_mie_table, irradiance_table, ray
    )
    sun[i] = sun_radiance(atmosphere, spectral, transmittance, ray, sun_weights[i])
