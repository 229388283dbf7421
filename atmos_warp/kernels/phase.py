"""Phase functions, in sr^-1, each normalised to 1 over the sphere.

Rayleigh: P_R(nu) = 3 / (16 pi) (1 + nu^2).
Mie (Cornette-Shanks 1992): P_M(g, nu) = 3 / (8 pi) (1 - g^2) / (2 + g^2) (1 + nu^2) / (1 + g^2 - 2 g nu)^1.5,
a Henyey-Greenstein-like lobe with the Rayleigh-like (1 + nu^2) factor; g is the asymmetry.
"""

import warp as wp

from .precision import PI, real


@wp.func
def rayleigh_phase(nu: real) -> real:
    k = real(3.0) / (real(16.0) * PI)
    return k * (real(1.0) + nu * nu)


@wp.func
def mie_phase(g: real, nu: real) -> real:
    k = real(3.0) / (real(8.0) * PI) * (real(1.0) - g * g) / (real(2.0) + g * g)
    t = real(1.0) + g * g - real(2.0) * g * nu
    return k * (real(1.0) + nu * nu) / (t * wp.sqrt(t))  # t^1.5 without pow: this is the hot loop


@wp.func
def mie_phase_derivative_g(g: real, nu: real) -> real:
    """d P_M / d g, for the hand-written adjoint of the scattering density.

    With k(g) = 3 / (8 pi) (1 - g^2) / (2 + g^2) and t = 1 + g^2 - 2 g nu:
    dk/dg = -18 g / (8 pi (2 + g^2)^2), d t^-1.5 / dg = -3 (g - nu) t^-2.5.
    """
    k = real(3.0) / (real(8.0) * PI) * (real(1.0) - g * g) / (real(2.0) + g * g)
    dk_dg = real(-18.0) * g / (real(8.0) * PI * (real(2.0) + g * g) * (real(2.0) + g * g))
    t = real(1.0) + g * g - real(2.0) * g * nu
    t_pow_1_5 = t * wp.sqrt(t)
    return (real(1.0) + nu * nu) * (dk_dg - k * real(3.0) * (g - nu) / t) / t_pow_1_5
