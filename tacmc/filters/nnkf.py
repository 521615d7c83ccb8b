"""Neural-network-aided Kalman filter: a small network in place of the KF's gain.

The KF spends most of its per-epoch work on the covariance (ΦPΦᵀ, HPHᵀ, the Joseph form,
a Cholesky factor of S): O(n³) for n states. ``nnkf`` runs only the state part:

    x⁻ = Φ x,    K = g_θ(features) ⊙ s(t),    x⁺ = x⁻ + K (z − H x⁻)

features (17, dimensionless): t / T_train, log(1 + t/10 s) / log(1 + T_train/10 s),
C_m^{s0}ᵀ ω_m / (0.2 rad/s) (the master rate in slave axes, the rate rows' [ω̄×]),
f^n / g (the velocity rows' [f×] coupling), vec Ĉ_s^n (the bias and noise directions).
g_θ: 17 → H → H → n·m multilayer perceptron, tanh, on standardised inputs; s(t) the KF's
RMS gain per entry over the training runs (per epoch for the first 10 s, then per second),
so that the network's outputs are O(1) while the gains fall by orders of magnitude.

Training (``python -m tacmc.cli.train_nnkf``, :mod:`tacmc.cli.train_nnkf`) is end to end:
KF runs record per epoch the features, Φ, H and the true error state; the state recursion
above is replayed over them in a ``jax.lax.scan`` — closed loop, with the engine's
feedback and exact attitude reset, so that with the KF's gains it reproduces the engine's
errors to round-off — and θ is fitted by AdamW (:mod:`optax`) through the scan to the
estimation error (per state, in units of the KF's RMS error), warm-started by least
squares on the KF's gains in units of s(t). docs/filter.md has the design, the designs
that failed and the held-out results.

Its σ (for tables and NEES) is not propagated: it is the training ensemble's RMS KF σ at
that time, per state, as a diagonal P — stated in every result as "σ from the KF schedule".

``filter=nnkf filter.options.weights=FILE`` runs a weights file like any filter.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tacmc.filters import kalman
from tacmc.filters.base import Built, Filter, Step
from tacmc.schema import INPUT_FILE, ConfigError, resolve_file

N_FEATURES = 17
T_LOG_S = 10.0  # time scale of the log-time feature (s)
W_SCALE = 0.2  # rad/s, the master-rate feature's scale
G0 = 9.80665


def features(t, t_train, w_ref, f_n, c_s_n):
    """(17,) network input at time t (s) of a run trained over t_train (s); w_ref (rad/s,
    slave axes), f^n (m/s², ENU), Ĉ_s^n."""
    import jax.numpy as jnp

    t = jnp.asarray(t, dtype=jnp.float64)
    return jnp.concatenate([
        jnp.stack([t / t_train, jnp.log1p(t / T_LOG_S) / np.log1p(t_train / T_LOG_S)]),
        w_ref / W_SCALE, f_n / G0, c_s_n.reshape(-1)])


def identity(study) -> dict:
    """What a weights file must agree with to be used by a study's filter."""
    from tacmc.filters import error_model

    f, c = study.filter, study.chain
    lay = error_model.layout_of(f)
    return {"matching": f.matching, "groups": list(lay.groups), "model": f.model,
            "rate_h": f.rate_h, "tuning": f.tuning, "feedback": f.feedback,
            "lever_arm_compensation": bool(f.lever_arm_compensation),
            "filter_rate_hz": float(c.filter_rate_hz)}


class Network:
    """The trained gain network (NumPy arrays), its normalisation and σ schedule."""

    def __init__(self, data: dict):
        self.meta = json.loads(str(data["meta"]))
        n_layers = int(self.meta["n_layers"])
        self.weights = [(np.asarray(data[f"w{i}"]), np.asarray(data[f"b{i}"]))
                        for i in range(n_layers)]
        self.x_mean, self.x_std = np.asarray(data["x_mean"]), np.asarray(data["x_std"])
        self.y_mean, self.y_std = np.asarray(data["y_mean"]), np.asarray(data["y_std"])
        self.sigma_t = np.asarray(data["sigma_t"])  # (T_s,) s
        self.sigma = np.asarray(data["sigma"])  # (T_s, n)
        # the gain scale schedule (end-to-end trained files): K = network ⊙ scale(t)
        self.k_scale_t = np.asarray(data["k_scale_t"]) if "k_scale_t" in data else None
        self.k_scale = np.asarray(data["k_scale"]) if "k_scale" in data else None

    def gain(self, feat, t=None):
        """K (flattened n·m) for a feature vector at time t (s) (JAX, traceable); t is
        needed by a file with a gain scale schedule."""
        import jax.numpy as jnp

        h = (feat - self.x_mean) / self.x_std
        for i, (w, b) in enumerate(self.weights):
            h = h @ w + b
            if i < len(self.weights) - 1:
                h = jnp.tanh(h)
        k = h * self.y_std + self.y_mean
        if self.k_scale is not None:
            k = k * _last_at(self.k_scale_t, self.k_scale, t)
        return k

    def sigma_at(self, t):
        """(n,) the KF schedule σ at time t (s): the last stored time ≤ t (first before)."""
        return _last_at(self.sigma_t, self.sigma, t)


def _last_at(times, values, t):
    """values at the last of times ≤ t (the first before them); JAX, traceable."""
    import jax.numpy as jnp

    i = jnp.clip(jnp.searchsorted(jnp.asarray(times), t, side="right") - 1, 0, len(times) - 1)
    return jnp.asarray(values)[i]


def resolve(path: str) -> Path:
    """A weights path as given, or else relative to the project root (where the shipped
    ``nnkf_weights/`` lives), so that runs from any directory find it."""
    return resolve_file(path)


def load(path: str) -> Network:
    p = resolve(path)
    if not path or not p.is_file():
        raise ConfigError(f"filter.options.weights={path!r}: no such file; allowed: a weights "
                          "file written by `python -m tacmc.cli.train_nnkf --out FILE`")
    try:
        with np.load(p, allow_pickle=False) as d:
            return Network({k: d[k] for k in d.files})
    except (ValueError, KeyError, OSError) as e:
        raise ConfigError(f"filter.options.weights={path!r}: not a tacmc.filters.nnkf weights file "
                          f"({e})") from None


def check(study, weights: str) -> Network:
    """The weights file loads and was trained for this study's filter."""
    net = load(weights)
    want, have = identity(study), net.meta["identity"]
    diff = {k: (have.get(k), v) for k, v in want.items() if have.get(k) != v}
    if diff:
        k, (h, w) = next(iter(diff.items()))
        hint = (f"model={have['model']} (the model the file was trained for) or "
                if have.get("model") in ("rigid", "integrated") else "")
        raise ConfigError(f"filter.options.weights={weights!r}: trained for "
                          f"{k}={h!r}, the study has {k}={w!r}; allowed: {hint}retrain with "
                          f"`python -m tacmc.cli.train_nnkf` for this filter")
    return net




# ------------------------------------------------------------------------------------
# the filter
# ------------------------------------------------------------------------------------


@dataclass
class Options:
    # weights file (.npz) written by ``python -m tacmc.cli.train_nnkf``; an input file: its
    # SHA-256 is part of the cell's identity
    weights: str = field(default="", metadata=INPUT_FILE)


def validate(study, o: Options, lay) -> None:
    """The file loads, was trained for this study's filter, and its shapes fit the study:
    17 features in, n·m gains out, a σ schedule of n states."""
    from tacmc import matching

    net = check(study, o.weights)
    m = 3 * len(matching.scheme_channels(study.filter))
    n_in, n_out = net.weights[0][0].shape[0], net.weights[-1][0].shape[-1]
    want = {"features in": (n_in, N_FEATURES), "gains out": (n_out, lay.n * m),
            "σ schedule states": (net.sigma.shape[-1], lay.n)}
    for what, (have, need) in want.items():
        if have != need:
            raise ConfigError(f"filter.options.weights={o.weights!r}: the network's {what} "
                              f"is {have}, this study needs {need}; allowed: retrain with "
                              "`python -m tacmc.cli.train_nnkf` for this filter")


def build(study, o: Options, lay):
    """x⁻ = Φx, x⁺ = x⁻ + K(z − Hx⁻) with K from the network; P the KF schedule's diagonal."""
    import jax.numpy as jnp

    net = check(study, o.weights)
    t_train = net.meta["trained_duration_s"]

    def init(x0, p0, m):
        return kalman.init(x0, p0)

    def step(s: kalman.KfState, e) -> Step:
        x_pred = e.phi @ s.x
        k_nn = net.gain(features(e.t, t_train, e.w_ref, e.f_n, e.c_s_n), e.t).reshape(
            lay.n, e.z.shape[0])
        x_new = x_pred + k_nn @ (e.z - e.h @ x_pred)
        p_new = jnp.diag(net.sigma_at(e.t) ** 2)
        ok = jnp.all(jnp.isfinite(x_new)) & ~s.diverged
        prior = kalman.KfState(jnp.where(ok, x_pred, s.x), p_new, ~ok)
        post = kalman.KfState(jnp.where(ok, x_new, s.x), p_new, ~ok)
        return Step(prior, post, None)

    return Built(init, step)


FILTER = Filter("nnkf", Options, build, validate, covariance=False,
                description="neural-network-aided KF (gain from a trained network)")
