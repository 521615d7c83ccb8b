"""Slave mounting: nominal mounting, fixed misalignment μ and flexure θ between m and s.

Frames: m = master (ship) body, s0 = the slave's nominal body axes, s = its true axes.

    C_s^m = C_{s0}^m · exp([μ×]) · exp([θ×])        (docs/conventions.md §3)

μ (rad, fixed) and θ(t) (rad, flexure, :mod:`tacmc.truth.flexure`) are rotation vectors in slave
axes; to first order C_m^s = (I − [(μ+θ)×]) C_m^{s0}, so the rate-matching residual is
ω_s − C_m^{s0} ω_m ≈ [(C_m^{s0} ω_m)×](μ + θ) + θ̇, the paper's H. The relative angular
rate of s over m is exactly ω_ms^s = J_r(θ) θ̇ (J_r the right Jacobian of SO(3)).
"""

from __future__ import annotations

from typing import NamedTuple

from jax import Array

from tacmc.frames.rotation import euler_to_dcm, exp_so3, mm3, mv3, right_jacobian


class Mounting(NamedTuple):
    c_s0_m: Array  # (3, 3) nominal mounting C_{s0}^m
    mu: Array  # (3,) rad, fixed mounting misalignment μ in slave axes


def nominal(euler_s0_m) -> Array:
    """C_{s0}^m from the slave's nominal [pitch, roll, yaw] (rad) in master axes.

    The paper's case: the aircraft at 60° azimuth to the ship, ``[0, 0, 60°]``.
    """
    return euler_to_dcm(euler_s0_m)


def c_s_m(mount: Mounting, theta) -> Array:
    """True C_s^m for flexure θ (rad)."""
    return mm3(mm3(mount.c_s0_m, exp_so3(mount.mu)), exp_so3(theta))


def relative_rate(theta, theta_dot) -> Array:
    """ω_ms^s (rad/s): angular rate of s relative to m, in slave axes, = J_r(θ) θ̇."""
    return right_jacobian(theta) @ theta_dot


def flexure_in_master(mount: Mounting, v) -> Array:
    """A slave-axes small-angle vector (θ, θ̇) expressed in master axes via the nominal
    mounting, C_{s0}^m v: the frame the flexure-induced lever arm δr = θ^m × r₀ uses."""
    return mv3(mount.c_s0_m, v)
