"""Master-to-slave transmission delay: a ring buffer of master data with fractional reads.

The master INS publishes one flat float64 vector per IMU step (for example
``[q_b^n (4), v^n (3, m/s), ω (3, rad/s)]``; the layout is the caller's). The vectors are
pushed into a :class:`DelayLine` at the IMU rate (step ``dt``, s). At a filter epoch the
slave sees the master data of time ``t − Δt − jitter``, where ``t`` is the time of the newest
pushed sample; :func:`read` returns it, given the delay in *samples*
(``delay_samples = delay_s / dt``, a float, may be traced).

Interpolation. Write the delay as ``d = k + f`` samples, ``k = floor(d)``, ``0 ≤ f < 1``,
and let ``x_j`` be the sample ``j`` steps older than the newest (``x_0`` newest).

* ``f == 0`` (an integer delay): ``x_k`` itself is returned — bitwise, no arithmetic.
  Delays within ``SNAP_SAMPLES`` (1e-9 samples) of an integer are snapped to it, so that
  ``0.05 / 0.01`` style roundings still give exact reads.
* ``k ≥ 1``: 4-point (cubic) Lagrange interpolation on the centred stencil
  ``x_{k−1}, x_k, x_{k+1}, x_{k+2}`` (nodes at ``s = −1, 0, 1, 2``, target ``s = f``).
  For a signal with bounded fourth derivative the error is
  ``|e| ≤ h⁴ max|x''''| · max_{s∈[0,1]} |(s+1)s(s−1)(s−2)| / 4! = (3/128) h⁴ max|x''''|``
  (``h = dt``; the maximum 9/16 of the node polynomial is at ``s = 1/2``).
* ``k == 0`` (delay under one sample; there is no sample newer than ``x_0`` to centre the
  stencil on): linear interpolation between ``x_0`` and ``x_1``,
  ``|e| ≤ h² max|x''| / 8``.

Component-wise interpolation of a quaternion is not unit-norm (the defect is of the order
of the interpolation error); normalise after reading if a unit quaternion is required.

Range. ``delay_samples`` is clipped to ``[0, capacity − 3]`` inside :func:`read` (the cubic
stencil needs two samples beyond ``k``); :func:`validate` checks, before a run, that the
configured delay plus ``JITTER_SIGMAS`` standard deviations of jitter fits. Before the line
has been filled, reads that reach past the first pushed sample return the sample given to
:func:`init` (the master data "held" before the start).

All functions are pure and jit/vmap-safe except :func:`capacity_for` and :func:`validate`,
which run on concrete Python/NumPy values at configuration time.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

SNAP_SAMPLES = 1e-9  # delays this close (in samples) to an integer are read exactly
JITTER_SIGMAS = 5.0  # validate() requires delay + JITTER_SIGMAS·jitter to fit in the line
STENCIL_MARGIN = 3  # ring length − largest servable delay (samples): x_0..x_k, x_{k+1}, x_{k+2}


class DelayLine(NamedTuple):
    """Ring buffer of the last ``L`` master samples.

    buffer: (L, d) float64, master data vectors (units as pushed).
    head:   int32 scalar, row of ``buffer`` holding the newest sample.
    """

    buffer: Array
    head: Array


def capacity_for(max_delay_s: float, dt: float) -> int:
    """Ring length (Python int, samples) able to serve delays up to ``max_delay_s`` (s).

    ``ceil(max_delay_s / dt) + 3``: the ``k + 1`` samples ``x_0 … x_k`` from the newest to
    the delayed one, plus ``x_{k+1}, x_{k+2}`` needed by the cubic stencil. ``dt`` is the
    push interval (s).
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    if not (math.isfinite(max_delay_s) and max_delay_s >= 0.0):
        raise ValueError(f"max_delay_s must be finite and >= 0, got {max_delay_s!r}")
    n = max_delay_s / dt
    k = math.ceil(n - SNAP_SAMPLES) if n > SNAP_SAMPLES else 0
    return int(k) + STENCIL_MARGIN


def init(sample, capacity: int) -> DelayLine:
    """A line of ``capacity`` rows, every row equal to ``sample`` (d,), head at row 0."""
    sample = jnp.asarray(sample, dtype=jnp.float64)
    buffer = jnp.broadcast_to(sample, (int(capacity),) + sample.shape)
    return DelayLine(buffer=jnp.array(buffer), head=jnp.zeros((), dtype=jnp.int32))


def push(line: DelayLine, sample) -> DelayLine:
    """Append ``sample`` (d,) as the newest entry (overwrites the oldest)."""
    cap = line.buffer.shape[0]
    head = (line.head + 1) % cap
    buffer = line.buffer.at[head].set(jnp.asarray(sample, dtype=line.buffer.dtype))
    return DelayLine(buffer=buffer, head=head.astype(jnp.int32))


def _lagrange4(f):
    """Weights of the cubic Lagrange interpolant on nodes s = −1, 0, 1, 2 at s = f."""
    fm1, fp1, fm2 = f - 1.0, f + 1.0, f - 2.0
    return (
        -f * fm1 * fm2 / 6.0,
        fp1 * fm1 * fm2 / 2.0,
        -fp1 * f * fm2 / 2.0,
        fp1 * f * fm1 / 6.0,
    )


def read(line: DelayLine, delay_samples) -> Array:
    """Master data at (time of newest sample − ``delay_samples``·dt), shape (d,).

    ``delay_samples`` is a float ≥ 0 in samples (traced values are fine); it is clipped to
    ``[0, L − 3]``. Exact (bitwise) at integer delays, cubic Lagrange between samples,
    linear below one sample; see the module docstring for the stencil and error bounds.
    """
    buf = line.buffer
    cap = buf.shape[0]
    d = jnp.clip(jnp.asarray(delay_samples, dtype=jnp.float64), 0.0, float(cap - STENCIL_MARGIN))
    r = jnp.round(d)
    d = jnp.where(jnp.abs(d - r) <= SNAP_SAMPLES, r, d)
    kf = jnp.floor(d)
    f = d - kf
    k = kf.astype(jnp.int32)

    def at(j):
        return buf[(line.head - j) % cap]

    xm1, x0, x1, x2 = at(k - 1), at(k), at(k + 1), at(k + 2)
    wm1, w0, w1, w2 = _lagrange4(f)
    cubic = (wm1 * xm1 + w0 * x0) + (w1 * x1 + w2 * x2)
    linear = x0 + f * (x1 - x0)
    out = jnp.where(k == 0, linear, cubic)
    return jnp.where(f == 0.0, x0, out)


def jittered_delay(delay_s, jitter_s, normal) -> Array:
    """Delay of one read (s): ``max(Δt + jitter_s · normal, 0)``, ``normal`` ~ N(0, 1).

    The clip at 0 (data cannot arrive before they are produced) leaves the std equal to
    ``jitter_s`` only while ``jitter_s ≪ delay_s``; for jitter comparable to the delay the
    distribution is a rectified normal (mean above ``delay_s``, std below ``jitter_s``).
    The jitter is white (independent per read), so successive reads may be non-monotone
    in master time, as with real packet jitter without re-ordering protection.
    Divide by ``dt`` to obtain the ``delay_samples`` of :func:`read`.
    """
    return jnp.maximum(delay_s + jitter_s * normal, 0.0)


def _check_nonneg(name, value):
    a = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (not NaN/inf), got {value!r}")
    if np.any(a < 0.0):
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return a


def validate(delay_s, jitter_s, dt, capacity) -> None:
    """Raise ``ValueError`` naming the offending parameter, else return None.

    Checks: ``delay_s`` (s) and ``jitter_s`` (s, 1σ) finite and ≥ 0 (scalars or arrays);
    ``dt`` (s) finite and > 0; ``capacity`` an int ≥ 3; and
    ``max(delay_s) + JITTER_SIGMAS · max(jitter_s) ≤ (capacity − 3) · dt`` (reads beyond
    that would be clipped by :func:`read`).
    """
    d = _check_nonneg("delay_s", delay_s)
    j = _check_nonneg("jitter_s", jitter_s)
    dt_a = np.asarray(dt, dtype=np.float64)
    if dt_a.ndim != 0 or not np.isfinite(dt_a) or dt_a <= 0.0:
        raise ValueError(f"dt must be a finite scalar > 0, got {dt!r}")
    if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)):
        raise ValueError(f"capacity must be an int, got {capacity!r}")
    if capacity < STENCIL_MARGIN:
        raise ValueError(f"capacity must be >= {STENCIL_MARGIN}, got {capacity}")
    max_s = (capacity - STENCIL_MARGIN) * float(dt_a)
    need = float(np.max(d)) + JITTER_SIGMAS * float(np.max(j))
    if need > max_s * (1.0 + 1e-12):
        raise ValueError(
            f"delay_s + {JITTER_SIGMAS:g}*jitter_s = {need:.6g} s exceeds the delay line "
            f"capacity ({capacity} samples at dt={float(dt_a):g} s serve up to {max_s:.6g} s);"
            f" use capacity_for(max_delay_s, dt)"
        )
