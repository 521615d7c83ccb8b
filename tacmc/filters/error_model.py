"""Linear error-state model of transfer alignment (the paper's eq. 3 and its extensions).

State (rad, m/s, SI), in this order; optional blocks by config:

    X = [δv (3), φ (3), μ (3), θ (3), θ̇ (3) | ε (3), ∇ (3) | δr (3) | δΔ (1) | ε_m (3)
         | ∇_m (3), δA_m (9) | φ_m (3)]

* δv = v̂_s − v_s: slave INS velocity error, ENU (m/s);
* φ: slave INS attitude error, ENU, Ĉ_s^n = (I − [φ×]) C_s^n (docs/conventions.md §3);
* μ, θ, θ̇: mounting misalignment, flexure and its rate, slave axes;
* ε, ∇ (optional ``bias_states``): slave gyro bias (rad/s) and accelerometer bias (m/s²),
  body axes, random constants;
* δr (optional ``lever_arm_states``): lever-arm error r − r̂, master axes (m), a random
  constant (r̂ the surveyed arm the filter compensates with, 0 without compensation);
* δΔ (optional ``delay_state``, one state): the master data's latency Δ (s) less the
  filter's running estimate Δ̂, by which it reads its own slave data late so that the
  residual stays small (fed back into Δ̂ like φ into the attitude);
* ε_m (optional ``master_bias_states``): the master's gyro bias (rad/s, master body axes),
  a random constant, seen by the rate row (its attitude drifts by −Ĉ_m^n ε_m against the
  slave's) and, through φ_m, by the attitude row;
* ∇_m, δA_m (optional ``master_accel_bias_states``): the master's specific-force error
  (A − I) f^m + ∇_m (:mod:`tacmc.sensors.imu`), master body axes: ∇_m its accelerometers'
  bias and bias instability (m/s²), a random constant up to the instability's wander, which
  drives it (Q_d = 2σ²/τ T per axis), and δA_m the columns of A − I, its scale factor
  (diagonal) and misalignment (dimensionless random constants; group δA_m,j = (A − I) e_j,
  the triad's error per unit specific force along master axis j). Seen by the
  specific-force row only, −C_m^{s0} ((A − I) f̄^m + ∇_m): the sway turns f̄^m by degrees
  every few seconds, so (A − I) f̄^m is not a constant. The master's navigation output is
  aided, so the velocity row does not see them.
* φ_m (optional ``master_attitude_states``): the master strapdown INS's own attitude error,
  ENU (rad), Ĉ_m^n = (I − [φ_m×]) C_m^n like φ; it starts at 0 (the chain's master starts
  at the truth) and drifts with the master gyro's bias and random walk. Seen by the attitude
  row only (z_a ≈ φ − Ĉ(μ + θ) − φ_m), which otherwise reads the drift, a random walk of
  ≈ 2″ over 600 s for the navigation grade, as information against its 1″ noise.

Continuous dynamics (Ĉ = Ĉ_s^n, f^n the slave specific force in ENU):

    δv̇ = [f^n×] φ + Ĉ ∇ + Ĉ w_a          φ̇ = −[ω_in^n×] φ − Ĉ ε − Ĉ w_g
    μ̇ = 0        θ̈ = −β² θ − 2β θ̇ + η    ε̇ = 0        ∇̇ = 0        δṙ = 0    δΔ̇ = 0
    ε̇_m = 0      ∇̇_m = w_m     φ̇_m = −[ω_in^n×] φ_m − Ĉ_m^n ε_m − Ĉ_m^n w_g,m

(Coriolis and transport terms of δv and the earth-rate part of δω_in are O(Ω) and are
dropped, as in the paper's model.) Discretisation over a filter interval T:
Φ = I + F T + (F T)²/2 for the INS block, the flexure block exactly (:mod:`tacmc.truth.flexure`);
Q_d = G Q_c Gᵀ T for the INS block, exact for the flexure block.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from tacmc.frames.rotation import exp_so3, log_so3, skew
from tacmc.truth import flexure

BASE_GROUPS = ("dv", "phi", "mu", "theta", "theta_dot")
BIAS_GROUPS = ("eps", "nabla")
LEVER_ARM_GROUP = "dr"  # lever-arm error, master axes (m)
DELAY_GROUP = "delay"  # residual master-data latency (s), one state
MASTER_BIAS_GROUP = "eps_m"  # the master's gyro bias, master body axes (rad/s)
MASTER_ACCEL_GROUP = "nabla_m"  # the master's accelerometer bias, master body axes (m/s²)
# the columns of the master accelerometers' A − I (scale factor, misalignment), dimensionless
MASTER_ACCEL_MATRIX_GROUPS = ("dA_m_x", "dA_m_y", "dA_m_z")
MASTER_ATT_GROUP = "phi_m"  # the master INS's attitude error, ENU (rad)
SIZES = {DELAY_GROUP: 1}  # every other group has 3 states


class Layout(NamedTuple):
    groups: tuple  # group names in state order

    @property
    def n(self) -> int:
        return sum(SIZES.get(g, 3) for g in self.groups)

    def sl(self, name: str) -> slice:
        i = self.groups.index(name)
        start = sum(SIZES.get(g, 3) for g in self.groups[:i])
        return slice(start, start + SIZES.get(name, 3))

    def has(self, name: str) -> bool:
        return name in self.groups


def layout(bias_states: bool, lever_arm_states: bool = False, delay_state: bool = False,
           master_bias_states: bool = False, master_accel_bias_states: bool = False,
           master_attitude_states: bool = False) -> Layout:
    return Layout(BASE_GROUPS + (BIAS_GROUPS if bias_states else ())
                  + ((LEVER_ARM_GROUP,) if lever_arm_states else ())
                  + ((DELAY_GROUP,) if delay_state else ())
                  + ((MASTER_BIAS_GROUP,) if master_bias_states else ())
                  + ((MASTER_ACCEL_GROUP, *MASTER_ACCEL_MATRIX_GROUPS)
                     if master_accel_bias_states else ())
                  + ((MASTER_ATT_GROUP,) if master_attitude_states else ()))


def layout_of(f) -> Layout:
    """The layout a filter configuration (:class:`tacmc.schema.FilterConfig`) asks for."""
    return layout(f.bias_states, f.lever_arm_states, f.delay_state, f.master_bias_states,
                  f.master_accel_bias_states, f.master_attitude_states)


class NoiseDensities(NamedTuple):
    """Continuous white-noise densities driving the model (per axis)."""

    accel: Array  # (m/s²)²/Hz = (m/s)²/s on δv
    gyro: Array  # rad²/s on φ
    flexure: flexure.FlexureParams  # q = 4β³σ² on θ̈
    master_accel: Array | None = None  # (m/s²)²/s on ∇_m (None: a random constant)
    master_gyro: Array | None = None  # rad²/s on φ_m, the master gyro's ARW (None: no φ_m)


def transition(lay: Layout, f_n, w_in_n, c_s_n, flex_disc: flexure.FlexureDiscrete, dt,
               c_m_n=None):
    """Φ (n×n) over dt (s) at the slave's f^n (m/s²), ω_in^n (rad/s), Ĉ_s^n; ``c_m_n`` the
    master's Ĉ_m^n (read with φ_m states only)."""
    n = lay.n
    f = jnp.zeros((n, n))
    dv, phi, th, thd = lay.sl("dv"), lay.sl("phi"), lay.sl("theta"), lay.sl("theta_dot")
    f = f.at[dv, phi].set(skew(f_n))
    f = f.at[phi, phi].set(-skew(w_in_n))
    if lay.has("eps"):
        f = f.at[phi, lay.sl("eps")].set(-c_s_n)
        f = f.at[dv, lay.sl("nabla")].set(c_s_n)
    if lay.has(MASTER_ATT_GROUP):
        pm = lay.sl(MASTER_ATT_GROUP)
        f = f.at[pm, pm].set(-skew(w_in_n))
        if lay.has(MASTER_BIAS_GROUP):
            f = f.at[pm, lay.sl(MASTER_BIAS_GROUP)].set(-c_m_n)
    ft = f * dt
    # only the δv, φ (and φ_m) rows of F are non-zero: F² contracts over them alone
    rows = np.concatenate([np.arange(n)[lay.sl(g)] for g in ("dv", "phi", MASTER_ATT_GROUP)
                           if lay.has(g)])
    phi_m = jnp.eye(n) + ft + 0.5 * (ft[:, rows] @ ft[rows, :])
    # flexure block: exact (axis-wise 2×2 blocks of [θ, θ̇])
    p = flex_disc.phi
    phi_m = phi_m.at[th, th].set(jnp.diag(p[:, 0, 0])).at[th, thd].set(jnp.diag(p[:, 0, 1]))
    phi_m = phi_m.at[thd, th].set(jnp.diag(p[:, 1, 0])).at[thd, thd].set(jnp.diag(p[:, 1, 1]))
    return phi_m


def propagate_large(lay: Layout, x, phi_m, f_n, w_in_n, c_s_n, dt):
    """Nonlinear error-state propagation over dt (s) for a large attitude error φ.

    The large-misalignment model composes φ as a rotation, C_s^n = exp([φ×]) Ĉ_s^n, where
    the linear model of :func:`transition` uses (I + [φ×]):

        φ' = log( exp([(exp(−[ω_in^n T×]) φ)×]) exp(−[(Ĉ ε T)×]) )
        δv' = δv + T (I − exp([φ̄×])) f^n + T Ĉ ∇,          φ̄ = (φ + φ')/2

    (Ṙ = −[ω_in×]R + R[ω_in×] − R[(Ĉε)×] for R = C Ĉᵀ: the transport by ω_in rotates the
    axis of φ exactly, the gyro bias composes on the right; the velocity error of a slave
    that resolves its specific force through the wrong attitude is f̂^n − R f̂^n). Every
    other block is linear and is taken from Φ (``phi_m``). For small φ this is Φx to second
    order in T; the unmodelled noise is additive (Q_d as in the linear model).
    """
    y = phi_m @ x
    dv, ph = lay.sl("dv"), lay.sl("phi")
    phi0 = x[ph]
    phi1 = exp_so3(-w_in_n * dt) @ phi0
    if lay.has("eps"):
        phi1 = log_so3(exp_so3(phi1) @ exp_so3(-(c_s_n @ x[lay.sl("eps")]) * dt))
    phi_bar = 0.5 * (phi0 + phi1)
    dv1 = x[dv] + dt * (f_n - exp_so3(phi_bar) @ f_n)
    if lay.has("nabla"):
        dv1 = dv1 + dt * (c_s_n @ x[lay.sl("nabla")])
    return y.at[dv].set(dv1).at[ph].set(phi1)


def process_noise(lay: Layout, q: NoiseDensities, c_s_n, flex_disc: flexure.FlexureDiscrete,
                  dt, c_m_n=None):
    """Q_d (n×n) over dt (s); ``c_m_n`` the master's Ĉ_m^n (read with φ_m states only)."""
    n = lay.n
    dv, phi, th, thd = lay.sl("dv"), lay.sl("phi"), lay.sl("theta"), lay.sl("theta_dot")
    qd = jnp.zeros((n, n))
    qd = qd.at[dv, dv].set(c_s_n @ jnp.diag(q.accel) @ c_s_n.T * dt)
    qd = qd.at[phi, phi].set(c_s_n @ jnp.diag(q.gyro) @ c_s_n.T * dt)
    fq = flexure.process_noise(flex_disc)  # (3, 2, 2)
    qd = qd.at[th, th].set(jnp.diag(fq[:, 0, 0])).at[th, thd].set(jnp.diag(fq[:, 0, 1]))
    qd = qd.at[thd, th].set(jnp.diag(fq[:, 1, 0])).at[thd, thd].set(jnp.diag(fq[:, 1, 1]))
    if lay.has(MASTER_ACCEL_GROUP) and q.master_accel is not None:
        m = lay.sl(MASTER_ACCEL_GROUP)
        qd = qd.at[m, m].set(jnp.diag(q.master_accel) * dt)
    if lay.has(MASTER_ATT_GROUP):
        pm = lay.sl(MASTER_ATT_GROUP)
        qd = qd.at[pm, pm].set(c_m_n @ jnp.diag(q.master_gyro) @ c_m_n.T * dt)
    return qd


def quantity_names(lay: Layout) -> list:
    return [g if SIZES.get(g, 3) == 1 else f"{g}_{a}" for g in lay.groups
            for a in ("xyz" if SIZES.get(g, 3) == 3 else "_")]

