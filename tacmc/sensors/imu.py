"""Inertial-sensor error model, applied to ideal IMU increments.

The inverse mechanisation (``imu_truth``) gives, for each IMU interval of length ``dt`` (s),
the ideal **angle increment** ``Δθ = ∫ ω_ib^b dt`` (rad) and **velocity increment**
``Δv = ∫ f^b dt`` (m/s), both in the body axes b of the IMU (its sensor triad; right–forward–up
for a nominally mounted unit, see docs/conventions.md). This module corrupts them:

    gyro:   ω̃ = G ω + b_g + b_gm(t) + n_g,      accelerometer:   f̃ = A f + b_a + b_am(t) + n_a

written on increments over one interval:

    Δθ̃ = Q_g[ G Δθ + (b_g + b_gm,k) dt + arw · √dt · w_g ]
    Δṽ = Q_a[ A Δv + (b_a + b_am,k) dt + vrw · √dt · w_a ]

* ``G = I + diag(sf_g) + M_g`` (and ``A`` likewise): scale factor on the diagonal and axis
  misalignment (non-orthogonality) off the diagonal. Row i is sensor i, so ``M[i, j]`` is
  the sensitivity of sensor i to the rate / specific force along body axis j.
* ``b_g``, ``b_a``: constant (turn-on) biases (rad/s, m/s²).
* ``b_gm``, ``b_am``: bias instability, a first-order Gauss–Markov process per axis with
  stationary σ and correlation time τ, discretised exactly,
  ``b_{k+1} = e^{−dt/τ} b_k + σ √(1 − e^{−2dt/τ}) w``, started from its stationary
  distribution N(0, σ²). The value held over interval k is the one at the interval start,
  ``b_k``; the integral of the continuous process over the interval differs from ``b_k dt``
  by O(dt/τ) of the correlated part (< 1e-3 at 100 Hz for τ ≥ 10 s).
* ``arw`` (rad/√s), ``vrw`` ((m/s)/√s): white-noise densities; the increment noise has
  σ = density · √dt, so its Allan deviation at averaging time τ is density / √τ.
* ``Q``: quantisation to multiples of the output quantum (rad or m/s per LSB) with the
  rounding residual carried to the next interval, so no angle or velocity is lost: the
  cumulative quantised output never differs from the cumulative unquantised one by more
  than half a quantum. Quantum 0 switches it off on that axis (no division by zero).

Randomness is supplied by the caller as flat arrays of standard normals (it owns the RNG so
that realisation i is bit-identical in any batch):

* :func:`draw_errors` takes ``n_error_normals()`` (= 24) normals, once per realisation;
* :func:`init_state` takes ``n_init_normals()`` (= 6), once per realisation;
* :func:`measure` takes ``n_normals()`` (= 12) per IMU interval.

Everything is a pure function on NamedTuples of float64 arrays: jit-, vmap- and scan-safe,
with no Python branching on traced values (``random_bias`` and quantum 0 use ``jnp.where``;
only array *shapes*, which are static, are checked in Python). Specs are built from NumPy
arrays so that importing this module, or calling :func:`presets`, does not start a JAX
backend (XLA flags may still be set afterwards).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from tacmc.frames import vec
from tacmc.frames.vec import M3, V3
from tacmc.units import ARCSEC, DEG_PER_H, DEG_PER_SQRT_H, MRAD, PPM, UG, UG_PER_SQRT_HZ, G

__all__ = [
    "ImuSpec",
    "ImuErrors",
    "ImuState",
    "make_spec",
    "presets",
    "preset",
    "validate",
    "n_normals",
    "n_error_normals",
    "n_init_normals",
    "draw_errors",
    "init_state",
    "measure",
    "corrupt",
    "Errors",
    "State",
]


class ImuSpec(NamedTuple):
    """Error specification of one IMU grade, SI units, per body axis (shape (3,)).

    ``random_bias`` is static (a Python bool): if True, :func:`draw_errors` draws the
    constants (bias, scale factor, misalignment) per realisation as N(0, value²), the fields
    being 1σ; if False the field values are the constants themselves (e.g. the paper's fixed
    0.2 °/h gyro bias). Noise densities, bias instability and quantisation are always used as
    they are.
    """

    gyro_bias: Array  # rad/s: constant (turn-on) bias; 1σ if random_bias else the value
    accel_bias: Array  # m/s^2: likewise
    gyro_scale_factor: Array  # dimensionless (ppm * 1e-6): 1σ or value
    accel_scale_factor: Array  # dimensionless
    # rad: axis misalignment. Shape (3,): entry i applies to both off-diagonal terms of row i
    # (sensor i's sensitivity to the other two axes); shape (6,): the terms
    # [xy, xz, yx, yz, zx, zy] individually. 1σ of each term, or its value.
    gyro_misalignment: Array
    accel_misalignment: Array
    gyro_arw: Array  # angle random walk, rad/sqrt(s)
    accel_vrw: Array  # velocity random walk, (m/s)/sqrt(s) = (m/s^2)/sqrt(Hz)
    gyro_bias_instability: Array  # rad/s: stationary 1σ of the 1st-order Gauss-Markov bias
    gyro_bi_tau: Array  # s: its correlation time (> 0 where the σ is > 0; inf = random constant)
    accel_bias_instability: Array  # m/s^2
    accel_bi_tau: Array  # s
    gyro_quantum: Array  # rad per LSB of the angle increment; 0 = no quantisation
    accel_quantum: Array  # m/s per LSB of the velocity increment; 0 = no quantisation
    random_bias: bool = False


class ImuErrors(NamedTuple):
    """One realisation's constant sensor errors (body axes of the IMU)."""

    gyro_bias: Array  # (3,) rad/s
    accel_bias: Array  # (3,) m/s^2
    gyro_matrix: Array  # (3, 3) G = I + diag(sf) + off-diagonal misalignment
    accel_matrix: Array  # (3, 3) A likewise


class ImuState(NamedTuple):
    """Per-realisation running state of the error model."""

    gyro_markov: Array  # (3,) rad/s: Gauss-Markov bias at the start of the next interval
    accel_markov: Array  # (3,) m/s^2
    gyro_residual: Array  # (3,) rad: quantisation residual carried to the next interval
    accel_residual: Array  # (3,) m/s


_ARRAY_FIELDS = tuple(f for f in ImuSpec._fields if f != "random_bias")
_MISALIGNMENT_FIELDS = ("gyro_misalignment", "accel_misalignment")
_TAU_FIELDS = ("gyro_bi_tau", "accel_bi_tau")
_MARKOV_PAIRS = (("gyro_bias_instability", "gyro_bi_tau"),
                 ("accel_bias_instability", "accel_bi_tau"))
DEFAULT_BI_TAU = 3600.0  # s, correlation time used when none is given

# Off-diagonal positions of the six misalignment terms, in the order [xy, xz, yx, yz, zx, zy].
_OFF_ROWS = np.array([0, 0, 1, 1, 2, 2])
_OFF_COLS = np.array([1, 2, 0, 2, 0, 1])


def make_spec(random_bias: bool = False, **fields) -> ImuSpec:
    """Build an :class:`ImuSpec` from SI values; omitted fields are 0 (taus 3600 s).

    Each value may be a scalar (same on all three axes) or a per-axis sequence of 3 (6 for
    misalignment, see :class:`ImuSpec`). Values are stored as float64 NumPy arrays. An unknown
    field name raises ``ValueError`` naming it.
    """
    unknown = sorted(set(fields) - set(_ARRAY_FIELDS))
    if unknown:
        raise ValueError(
            f"make_spec: unknown ImuSpec field(s) {unknown}; allowed: {list(_ARRAY_FIELDS)}"
        )
    values = {}
    for name in _ARRAY_FIELDS:
        default = DEFAULT_BI_TAU if name in _TAU_FIELDS else 0.0
        a = np.asarray(fields.get(name, default), dtype=np.float64)
        if a.ndim == 0:
            a = np.full(3, float(a))
        values[name] = a.copy()
    return ImuSpec(**values, random_bias=bool(random_bias))


def presets() -> dict[str, ImuSpec]:
    """The named IMU grades (fresh arrays on each call). See the comments for sources."""
    grades = {
        # No errors at all: the output equals the ideal input bit for bit.
        "ideal": make_spec(),
        # High-grade ship master INS (navigation-grade RLG/FOG marine strapdown, the class of
        # the paper's "master inertial navigation system"): values are representative of
        # marine navigation-grade data sheets, assumed, not taken from the paper (which models
        # the master as error-free). Constants are 1σ, drawn per realisation. Quantisation
        # is off: the master data reaching the slave filter are its navigation solution;
        # set a quantum to model its raw increments.
        "master_navigation": make_spec(
            random_bias=True,
            gyro_bias=0.003 * DEG_PER_H,
            accel_bias=10.0 * UG,
            gyro_scale_factor=1.0 * PPM,
            accel_scale_factor=10.0 * PPM,
            gyro_misalignment=2.0 * ARCSEC,
            accel_misalignment=2.0 * ARCSEC,
            gyro_arw=0.0015 * DEG_PER_SQRT_H,
            accel_vrw=2.0 * UG_PER_SQRT_HZ,
            gyro_bias_instability=0.001 * DEG_PER_H,
            gyro_bi_tau=3600.0,
            accel_bias_instability=2.0 * UG,
            accel_bi_tau=3600.0,
        ),
        # The paper's slave IMU (§7): fixed constant gyro bias 0.2 °/h and accelerometer bias
        # 3e-4 g on every axis (the same value in every realisation, as in the paper). The
        # paper gives no noise densities for the simulated sensors (its filter Q uses
        # 0.1 °/h and 1e-4 g); ARW 0.01 °/√h and VRW 50 µg/√Hz are our assumption, typical
        # of the slave grade. Scale factor, misalignment, bias instability, quantisation: 0.
        "paper_slave": make_spec(
            random_bias=False,
            gyro_bias=0.2 * DEG_PER_H,
            accel_bias=3e-4 * G,
            gyro_arw=0.01 * DEG_PER_SQRT_H,
            accel_vrw=50.0 * UG_PER_SQRT_HZ,
        ),
        # Tactical grade (FOG / good MEMS class of a weapon or light aircraft INS); values
        # representative of tactical data sheets, assumed. Constants are 1σ, drawn per
        # realisation.
        "tactical": make_spec(
            random_bias=True,
            gyro_bias=1.0 * DEG_PER_H,
            accel_bias=1000.0 * UG,
            gyro_scale_factor=300.0 * PPM,
            accel_scale_factor=300.0 * PPM,
            gyro_misalignment=0.5 * MRAD,
            accel_misalignment=0.5 * MRAD,
            gyro_arw=0.1 * DEG_PER_SQRT_H,
            accel_vrw=100.0 * UG_PER_SQRT_HZ,
            gyro_bias_instability=0.3 * DEG_PER_H,
            gyro_bi_tau=3600.0,
            accel_bias_instability=50.0 * UG,
            accel_bi_tau=3600.0,
            gyro_quantum=1e-6,
            accel_quantum=1e-5,
        ),
    }
    # The paper's slave grade with its biases as 1σ of a per-realisation draw instead of one
    # fixed value: what a Monte Carlo over a fleet of such IMUs sees.
    grades["paper_slave_random"] = grades["paper_slave"]._replace(random_bias=True)
    return grades


def preset(name: str) -> ImuSpec:
    """The named preset; an unknown name raises ``ValueError`` listing the allowed ones."""
    table = presets()
    if name not in table:
        raise ValueError(
            f"preset(name={name!r}): unknown IMU preset; allowed names: "
            + ", ".join(sorted(table))
        )
    return table[name]


def validate(spec: ImuSpec) -> None:
    """Check a concrete spec (call it outside jit); raise ``ValueError`` naming the field.

    Rejected: a wrong shape; NaN; a negative value; an infinite value (except a +inf
    correlation time, which makes the Markov bias a random constant); a correlation time
    ≤ 0 on an axis whose bias instability is > 0; a non-bool ``random_bias``.
    """
    if not isinstance(spec, ImuSpec):
        raise TypeError(f"validate: expected an ImuSpec, got {type(spec).__name__}")
    if not isinstance(spec.random_bias, (bool, np.bool_)):
        raise ValueError(
            f"ImuSpec.random_bias must be a Python bool (static), got {spec.random_bias!r}"
        )
    arrays = {}
    for name in _ARRAY_FIELDS:
        try:
            a = np.asarray(getattr(spec, name), dtype=np.float64)
        except Exception as exc:  # e.g. a tracer inside jit
            raise ValueError(f"ImuSpec.{name}: cannot read a concrete value ({exc})") from exc
        shapes = ((3,), (6,)) if name in _MISALIGNMENT_FIELDS else ((3,),)
        if a.shape not in shapes:
            raise ValueError(f"ImuSpec.{name} has shape {a.shape}; expected one of {shapes}")
        if np.isnan(a).any():
            raise ValueError(f"ImuSpec.{name} contains NaN: {a}")
        if (a < 0).any():
            raise ValueError(f"ImuSpec.{name} must be >= 0, got {a}")
        if np.isinf(a).any() and name not in _TAU_FIELDS:
            raise ValueError(f"ImuSpec.{name} must be finite, got {a}")
        arrays[name] = a
    for sigma_name, tau_name in _MARKOV_PAIRS:
        bad = (arrays[sigma_name] > 0) & (arrays[tau_name] <= 0)
        if bad.any():
            raise ValueError(
                f"ImuSpec.{tau_name} must be > 0 where {sigma_name} > 0, "
                f"got {tau_name}={arrays[tau_name]} with {sigma_name}={arrays[sigma_name]}"
            )


def n_normals() -> int:
    """Standard normals consumed by :func:`measure` per IMU interval.

    Layout: [0:3] gyro white noise, [3:6] accelerometer white noise, [6:9] gyro Markov
    drive, [9:12] accelerometer Markov drive.
    """
    return 12


def has_white(spec: ImuSpec) -> bool:
    """Whether :func:`measure` reads its white-noise normals ([0:6]) for this grade."""
    return bool(np.any(np.asarray(spec.gyro_arw) > 0) or np.any(np.asarray(spec.accel_vrw) > 0))


def has_markov(spec: ImuSpec) -> bool:
    """Whether :func:`measure` reads its Markov-drive normals ([6:12]) for this grade."""
    return bool(np.any(np.asarray(spec.gyro_bias_instability) > 0)
                or np.any(np.asarray(spec.accel_bias_instability) > 0))


def n_error_normals() -> int:
    """Standard normals consumed by :func:`draw_errors` per realisation.

    Layout: [0:3] gyro bias, [3:6] accel bias, [6:9] gyro scale factor, [9:12] accel scale
    factor, [12:18] gyro misalignment, [18:24] accel misalignment (each 6 in the order
    [xy, xz, yx, yz, zx, zy]). All are consumed whether or not ``random_bias`` is set.
    """
    return 24


def n_init_normals() -> int:
    """Standard normals consumed by :func:`init_state`: [0:3] gyro, [3:6] accel Markov."""
    return 6


def _flat_normals(normals, n: int, what: str) -> Array:
    normals = jnp.asarray(normals, dtype=jnp.float64)
    if normals.shape != (n,):  # shapes are static: safe under jit/vmap
        raise ValueError(f"{what}: normals must have shape ({n},), got {normals.shape}")
    return normals


def _six(m) -> Array:
    """Misalignment field as the six off-diagonal terms [xy, xz, yx, yz, zx, zy]."""
    m = jnp.asarray(m, dtype=jnp.float64)
    if m.shape == (3,):
        return jnp.repeat(m, 2)
    if m.shape == (6,):
        return m
    raise ValueError(f"misalignment must have shape (3,) or (6,), got {m.shape}")


def _matrix(sf, off) -> Array:
    """I + diag(sf) + off-diagonal terms ``off`` (order [xy, xz, yx, yz, zx, zy])."""
    # built entry by entry (a stack, not a scatter into an identity)
    one = jnp.ones_like(sf[0])
    e = {(i, i): one + sf[i] for i in range(3)}
    e.update({(int(r), int(c)): off[k] for k, (r, c) in enumerate(zip(_OFF_ROWS, _OFF_COLS,
                                                                      strict=True))})
    return jnp.stack([jnp.stack([e[i, j] for j in range(3)]) for i in range(3)])


def draw_errors(spec: ImuSpec, normals) -> ImuErrors:
    """One realisation's constant errors from ``n_error_normals()`` standard normals.

    If ``spec.random_bias`` each constant is ``field * normal`` (field = 1σ); otherwise the
    field value itself (the normals are then unused). Selection is by ``jnp.where``, so a
    traced ``random_bias`` also works.
    """
    z = _flat_normals(normals, n_error_normals(), "draw_errors")
    rnd = spec.random_bias

    def pick(value, zz):
        value = jnp.asarray(value, dtype=jnp.float64)
        return jnp.where(rnd, value * zz, value)

    return ImuErrors(
        gyro_bias=pick(spec.gyro_bias, z[0:3]),
        accel_bias=pick(spec.accel_bias, z[3:6]),
        gyro_matrix=_matrix(pick(spec.gyro_scale_factor, z[6:9]),
                            pick(_six(spec.gyro_misalignment), z[12:18])),
        accel_matrix=_matrix(pick(spec.accel_scale_factor, z[9:12]),
                             pick(_six(spec.accel_misalignment), z[18:24])),
    )


def init_state(spec: ImuSpec, normals) -> ImuState:
    """Initial state: Markov biases from their stationary N(0, σ²), zero residuals."""
    z = _flat_normals(normals, n_init_normals(), "init_state")
    zero = jnp.zeros(3, dtype=jnp.float64)
    return ImuState(
        gyro_markov=jnp.asarray(spec.gyro_bias_instability, jnp.float64) * z[0:3],
        accel_markov=jnp.asarray(spec.accel_bias_instability, jnp.float64) * z[3:6],
        gyro_residual=zero,
        accel_residual=zero,
    )


def _markov_step(b, sigma, tau, dt, w):
    """Exact 1st-order Gauss-Markov step: e^{-dt/τ} b + σ √(1 − e^{−2dt/τ}) w."""
    sigma = jnp.asarray(sigma, jnp.float64)
    tau = jnp.asarray(tau, jnp.float64)
    tau_safe = jnp.where(tau > 0, tau, 1.0)  # τ ≤ 0 only where σ = 0 (validate)
    phi = jnp.exp(-dt / tau_safe)
    drive = sigma * jnp.sqrt(-jnp.expm1(-2.0 * dt / tau_safe))
    return phi * b + drive * w


def _quantise(x, residual, quantum):
    """Round x + residual to multiples of quantum; return (output, new residual).

    quantum 0 means off: output x + residual (= x, the residual then stays 0).
    """
    quantum = jnp.asarray(quantum, jnp.float64)
    on = quantum > 0
    q_safe = jnp.where(on, quantum, 1.0)
    total = x + residual
    out = jnp.where(on, jnp.round(total / q_safe) * q_safe, total)
    return out, jnp.where(on, total - out, 0.0)


class Errors(NamedTuple):
    """:class:`ImuErrors` as components (:mod:`tacmc.frames.vec`)."""

    gyro_bias: V3
    accel_bias: V3
    gyro_matrix: M3
    accel_matrix: M3

    @staticmethod
    def of(e: ImuErrors) -> Errors:
        return Errors(V3.of(e.gyro_bias), V3.of(e.accel_bias), M3.of(e.gyro_matrix),
                      M3.of(e.accel_matrix))


class State(NamedTuple):
    """:class:`ImuState` as components."""

    gyro_markov: V3
    accel_markov: V3
    gyro_residual: V3
    accel_residual: V3

    @staticmethod
    def of(s: ImuState) -> State:
        return State(*(V3.of(a) for a in s))

    def state(self) -> ImuState:
        return ImuState(*(f.arr() for f in self))


def _per_axis(f, *args: V3) -> V3:
    """f applied to each axis's components of the arguments (f returns one array)."""
    return V3(*(f(*xs) for xs in zip(*args, strict=True)))


def _spec3(a) -> V3:
    return V3.of(jnp.asarray(a, jnp.float64))


def corrupt(spec: ImuSpec, errors: Errors, state: State, dtheta: V3, dv: V3, dt, normals):
    """Corrupt one interval's ideal increments, on components; return
    ``(dtheta_meas, dv_meas, new_state)`` (:class:`~tacmc.frames.vec.V3`, :class:`State`).

    ``normals``: a sequence of ``n_normals()`` standard normals (arrays of the components'
    shape) in the layout of :func:`n_normals`; the rest as :func:`measure`.
    """
    z = list(normals)
    if len(z) != n_normals():
        raise ValueError(f"corrupt: {n_normals()} normals expected, got {len(z)}")
    sqrt_dt = jnp.sqrt(jnp.asarray(dt, jnp.float64))
    arw, vrw = _spec3(spec.gyro_arw) * sqrt_dt, _spec3(spec.accel_vrw) * sqrt_dt
    dth = (vec.mv(errors.gyro_matrix, dtheta) + (errors.gyro_bias + state.gyro_markov) * dt
           + V3(arw.x * z[0], arw.y * z[1], arw.z * z[2]))
    dvel = (vec.mv(errors.accel_matrix, dv) + (errors.accel_bias + state.accel_markov) * dt
            + V3(vrw.x * z[3], vrw.y * z[4], vrw.z * z[5]))
    qg = _per_axis(lambda x, r, q: _quantise(x, r, q), dth, state.gyro_residual,
                   _spec3(spec.gyro_quantum))
    qa = _per_axis(lambda x, r, q: _quantise(x, r, q), dvel, state.accel_residual,
                   _spec3(spec.accel_quantum))
    first = V3(*(x[0] for x in qg)), V3(*(x[0] for x in qa))
    residual = V3(*(x[1] for x in qg)), V3(*(x[1] for x in qa))
    new_state = State(
        gyro_markov=_per_axis(lambda b, sg, tau, w: _markov_step(b, sg, tau, dt, w),
                              state.gyro_markov, _spec3(spec.gyro_bias_instability),
                              _spec3(spec.gyro_bi_tau), V3(*z[6:9])),
        accel_markov=_per_axis(lambda b, sg, tau, w: _markov_step(b, sg, tau, dt, w),
                               state.accel_markov, _spec3(spec.accel_bias_instability),
                               _spec3(spec.accel_bi_tau), V3(*z[9:12])),
        gyro_residual=residual[0],
        accel_residual=residual[1],
    )
    return first[0], first[1], new_state


def measure(spec: ImuSpec, errors: ImuErrors, state: ImuState, dtheta, dv, dt, normals):
    """Corrupt one interval's ideal increments; return ``(dtheta_meas, dv_meas, new_state)``
    (:func:`corrupt` on arrays).

    Args:
      spec: the grade (noise densities, Markov σ/τ, quanta are read from it).
      errors: this realisation's constants from :func:`draw_errors`.
      state: running state (Markov biases at the interval start, quantisation residuals).
      dtheta: (3,) ideal angle increment ∫ω_ib^b dt over the interval, rad, IMU body axes.
      dv: (3,) ideal velocity increment ∫f^b dt, m/s, IMU body axes.
      dt: interval length, s (scalar; may be traced).
      normals: (n_normals(),) standard normals for this interval (layout: :func:`n_normals`).

    Returns:
      The measured increments (rad, m/s, IMU body axes; integer multiples of the quantum on
      quantised axes) and the state for the next interval.
    """
    z = _flat_normals(normals, n_normals(), "measure")
    dth, dvel, new = corrupt(spec, Errors.of(errors), State.of(state),
                             V3.of(jnp.asarray(dtheta, jnp.float64)),
                             V3.of(jnp.asarray(dv, jnp.float64)), dt,
                             [z[i] for i in range(n_normals())])
    return dth.arr(), dvel.arr(), new.state()
