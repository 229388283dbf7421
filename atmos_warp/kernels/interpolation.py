"""Interpolated fetches from the tables, and their adjoints.

Fetches interpolate with clamp-to-edge semantics and texel centres at (i + 0.5)/n, exactly as
GL textures do, so our tables can be loaded in an engine and sampled by hardware filtering.

Each fetch is split in two: a *stencil* (which texels, with which weights) and the weighted sum.
The adjoint of a fetch with respect to the table is the same stencil run backwards: it adds
weight x adjoint into each texel's gradient (`scatter_*`). The hand-written adjoints of the
precompute's heavy kernels use these; the texture coordinates themselves are never
differentiated, since they depend on the planet's radii and the texel grid only.
"""

import warp as wp

from .precision import real, vec2r, vec3r, vec4r


@wp.func
def texel_position(u: real, size: int) -> vec2r:
    """Split u * n - 0.5 into (index, weight): GL's linear filtering coordinate."""
    x = u * real(size) - real(0.5)
    i = wp.floor(x)
    return vec2r(i, x - i)


@wp.func
def clamp_index(i: int, size: int) -> int:
    return wp.clamp(i, 0, size - 1)


# ----------------------------------------------------------------------------- 2D tables
@wp.struct
class BilinearStencil:
    """Rows v0, v1 and columns u0, u1 of a bilinear fetch, with the weights of v1 and u1."""

    v0: int
    v1: int
    u0: int
    u1: int
    wv: real
    wu: real


@wp.func
def bilinear_stencil(size_v: int, size_u: int, uv: vec2r) -> BilinearStencil:
    pu = texel_position(uv[0], size_u)
    pv = texel_position(uv[1], size_v)
    stencil = BilinearStencil()
    stencil.u0 = clamp_index(int(pu[0]), size_u)
    stencil.u1 = clamp_index(int(pu[0]) + 1, size_u)
    stencil.v0 = clamp_index(int(pv[0]), size_v)
    stencil.v1 = clamp_index(int(pv[0]) + 1, size_v)
    stencil.wu = pu[1]
    stencil.wv = pv[1]
    return stencil


@wp.func
def fetch_bilinear(table: wp.array2d(dtype=vec3r), uv: vec2r) -> vec3r:
    """Bilinear fetch with clamp-to-edge: table[row = v axis, column = u axis]."""
    s = bilinear_stencil(table.shape[0], table.shape[1], uv)
    top = table[s.v0, s.u0] * (real(1.0) - s.wu) + table[s.v0, s.u1] * s.wu
    bottom = table[s.v1, s.u0] * (real(1.0) - s.wu) + table[s.v1, s.u1] * s.wu
    return top * (real(1.0) - s.wv) + bottom * s.wv


@wp.func
def scatter_bilinear(adj_table: wp.array2d(dtype=vec3r), uv: vec2r, adj_value: vec3r):
    """Adjoint of fetch_bilinear with respect to the table: adj_table += d(fetch)/d(table)^T adj_value."""
    s = bilinear_stencil(adj_table.shape[0], adj_table.shape[1], uv)
    top = adj_value * (real(1.0) - s.wv)
    bottom = adj_value * s.wv
    wp.atomic_add(adj_table, s.v0, s.u0, top * (real(1.0) - s.wu))
    wp.atomic_add(adj_table, s.v0, s.u1, top * s.wu)
    wp.atomic_add(adj_table, s.v1, s.u0, bottom * (real(1.0) - s.wu))
    wp.atomic_add(adj_table, s.v1, s.u1, bottom * s.wu)


# ----------------------------------------------------------------------------- 4D scattering tables
@wp.struct
class ScatteringStencil:
    """The 16 texels of a 4D fetch: two nu slices (n), two r (q), mu (m) and mu_s (s) texels each."""

    n0: int
    n1: int
    q0: int
    q1: int
    m0: int
    m1: int
    s0: int
    s1: int
    w_nu: real
    wr: real
    wm: real
    ws: real


@wp.func
def scattering_stencil(size_r: int, size_mu: int, size_nu: int, size_mu_s: int, uvwz: vec4r) -> ScatteringStencil:
    """Bruneton's GetScattering on a (r, mu, nu, mu_s) table: two trilinear fetches blended in nu.

    tex_x = floor(u_nu (NU - 1)) selects the two nu slices; inside a slice the mu_s coordinate
    is filtered between mu_s texels only (the half-texel mapping never reaches the next slice).
    """
    tex_coord_x = uvwz[0] * real(size_nu - 1)
    tex_x = wp.floor(tex_coord_x)
    ps = texel_position(uvwz[1], size_mu_s)
    pm = texel_position(uvwz[2], size_mu)
    pr = texel_position(uvwz[3], size_r)
    stencil = ScatteringStencil()
    stencil.n0 = clamp_index(int(tex_x), size_nu)
    stencil.n1 = clamp_index(int(tex_x) + 1, size_nu)
    stencil.s0 = clamp_index(int(ps[0]), size_mu_s)
    stencil.s1 = clamp_index(int(ps[0]) + 1, size_mu_s)
    stencil.m0 = clamp_index(int(pm[0]), size_mu)
    stencil.m1 = clamp_index(int(pm[0]) + 1, size_mu)
    stencil.q0 = clamp_index(int(pr[0]), size_r)
    stencil.q1 = clamp_index(int(pr[0]) + 1, size_r)
    stencil.w_nu = tex_coord_x - tex_x
    stencil.ws = ps[1]
    stencil.wm = pm[1]
    stencil.wr = pr[1]
    return stencil


@wp.func
def _trilinear_in_slice(table: wp.array4d(dtype=vec3r), s: ScatteringStencil, n: int) -> vec3r:
    a = (table[s.q0, s.m0, n, s.s0] * (real(1.0) - s.ws) + table[s.q0, s.m0, n, s.s1] * s.ws) * (real(1.0) - s.wm) + (
        table[s.q0, s.m1, n, s.s0] * (real(1.0) - s.ws) + table[s.q0, s.m1, n, s.s1] * s.ws
    ) * s.wm
    b = (table[s.q1, s.m0, n, s.s0] * (real(1.0) - s.ws) + table[s.q1, s.m0, n, s.s1] * s.ws) * (real(1.0) - s.wm) + (
        table[s.q1, s.m1, n, s.s0] * (real(1.0) - s.ws) + table[s.q1, s.m1, n, s.s1] * s.ws
    ) * s.wm
    return a * (real(1.0) - s.wr) + b * s.wr


@wp.func
def fetch_scattering(table: wp.array4d(dtype=vec3r), uvwz: vec4r) -> vec3r:
    s = scattering_stencil(table.shape[0], table.shape[1], table.shape[2], table.shape[3], uvwz)
    return _trilinear_in_slice(table, s, s.n0) * (real(1.0) - s.w_nu) + _trilinear_in_slice(table, s, s.n1) * s.w_nu


@wp.func
def _scatter_trilinear_in_slice(adj_table: wp.array4d(dtype=vec3r), s: ScatteringStencil, n: int, adj_value: vec3r):
    for corner in range(8):  # (r, mu, mu_s) corner bits; a static loop, unrolled
        q = s.q0
        weight = real(1.0) - s.wr
        if corner & 4:
            q = s.q1
            weight = s.wr
        m = s.m0
        weight_m = real(1.0) - s.wm
        if corner & 2:
            m = s.m1
            weight_m = s.wm
        mu_s = s.s0
        weight_s = real(1.0) - s.ws
        if corner & 1:
            mu_s = s.s1
            weight_s = s.ws
        wp.atomic_add(adj_table, q, m, n, mu_s, adj_value * (weight * weight_m * weight_s))


@wp.func
def scatter_scattering(adj_table: wp.array4d(dtype=vec3r), uvwz: vec4r, adj_value: vec3r):
    """Adjoint of fetch_scattering with respect to the table."""
    s = scattering_stencil(adj_table.shape[0], adj_table.shape[1], adj_table.shape[2], adj_table.shape[3], uvwz)
    _scatter_trilinear_in_slice(adj_table, s, s.n0, adj_value * (real(1.0) - s.w_nu))
    _scatter_trilinear_in_slice(adj_table, s, s.n1, adj_value * s.w_nu)


# ----------------------------------------------------------------------------- 4D fetch at a texel's r and mu_s
@wp.struct
class TexelRowStencil:
    """fetch_scattering when r and mu_s sit exactly on texel centres: 2 mu x 2 nu texels."""

    m0: int
    m1: int
    n0: int
    n1: int
    wm: real
    w_nu: real


@wp.func
def texel_row_stencil(size_mu: int, size_nu: int, u_mu: real, u_nu: real) -> TexelRowStencil:
    tex_coord_x = u_nu * real(size_nu - 1)
    tex_x = wp.floor(tex_coord_x)
    pm = texel_position(u_mu, size_mu)
    stencil = TexelRowStencil()
    stencil.n0 = clamp_index(int(tex_x), size_nu)
    stencil.n1 = clamp_index(int(tex_x) + 1, size_nu)
    stencil.m0 = clamp_index(int(pm[0]), size_mu)
    stencil.m1 = clamp_index(int(pm[0]) + 1, size_mu)
    stencil.w_nu = tex_coord_x - tex_x
    stencil.wm = pm[1]
    return stencil


@wp.func
def fetch_scattering_at_texel_r_mu_s(table: wp.array4d(dtype=vec3r), i_r: int, i_mu_s: int, u_mu: real, u_nu: real) -> vec3r:
    """fetch_scattering when r and mu_s sit exactly on texel centres (i_r, i_mu_s).

    The scattering density is evaluated at texel centres, and its incoming radiance is looked up
    at the same r and mu_s: the r and mu_s weights are then exactly 0 or 1, and only 4 of the 16
    texels contribute. Equal to fetch_scattering up to rounding (tested).
    """
    s = texel_row_stencil(table.shape[1], table.shape[2], u_mu, u_nu)
    slice0 = table[i_r, s.m0, s.n0, i_mu_s] * (real(1.0) - s.wm) + table[i_r, s.m1, s.n0, i_mu_s] * s.wm
    slice1 = table[i_r, s.m0, s.n1, i_mu_s] * (real(1.0) - s.wm) + table[i_r, s.m1, s.n1, i_mu_s] * s.wm
    return slice0 * (real(1.0) - s.w_nu) + slice1 * s.w_nu


@wp.func
def scatter_scattering_at_texel_r_mu_s(
    adj_table: wp.array4d(dtype=vec3r), i_r: int, i_mu_s: int, u_mu: real, u_nu: real, adj_value: vec3r
):
    """Adjoint of fetch_scattering_at_texel_r_mu_s with respect to the table."""
    s = texel_row_stencil(adj_table.shape[1], adj_table.shape[2], u_mu, u_nu)
    slice0 = adj_value * (real(1.0) - s.w_nu)
    slice1 = adj_value * s.w_nu
    wp.atomic_add(adj_table, i_r, s.m0, s.n0, i_mu_s, slice0 * (real(1.0) - s.wm))
    wp.atomic_add(adj_table, i_r, s.m1, s.n0, i_mu_s, slice0 * s.wm)
    wp.atomic_add(adj_table, i_r, s.m0, s.n1, i_mu_s, slice1 * (real(1.0) - s.wm))
    wp.atomic_add(adj_table, i_r, s.m1, s.n1, i_mu_s, slice1 * s.wm)
