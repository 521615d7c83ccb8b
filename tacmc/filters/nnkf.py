"""Neural-network-aided Kalman filter: the KF's gain on a covariance the network adapts.

The KF spends most of its per-epoch work on propagating the covariance (ΦPΦᵀ, the Joseph
form): O(n³) for n states, twice. ``nnkf`` propagates none. Its prior covariance comes from
a schedule over time, adapted by a small network to the epoch's motion, and the gain is the
KF's formula on it:

    x⁻ = Φ x,   P̂⁻ = Tᵀ D (L̄ + ΔL_θ)(L̄ + ΔL_θ)ᵀ D T,   K = (P̂⁻Hᵀ + C) S⁻¹,
    S = HP̂⁻Hᵀ + R (+ HC + CᵀHᵀ),   x⁺ = x⁻ + K (z − H x⁻)

- D(t), L̄(t): the KF's prior covariance averaged over the training runs at that time, as its
  standard deviations and the Cholesky factor of its correlation matrix (per epoch for the
  first 10 s, per second to 60 s, then per 5 s), with φ taken into slave axes first;
- T: the identity but on φ, where it is Ĉ_s^nᵀ (ENU → slave axes). In slave axes the
  prior's φ, μ and θ correlations are nearly the same for every sway phase; averaged in ENU
  they are not, and the averaged prior makes attitude matching's loop unstable;
- ΔL_θ: the lower triangle of a 17 → H → H → n(n+1)/2 tanh network's output, fed with the
  features below, zero at the start of training: what the sway phase, which the KF's P
  depends on and the average hides, changes in the correlations.

features (17, dimensionless): t / T_train, log(1 + t/10 s) / log(1 + T_train/10 s),
C_m^{s0}ᵀ ω_m / (0.2 rad/s) (the master rate in slave axes, the rate rows' [ω̄×]),
f^n / g (the velocity rows' [f×] coupling), vec Ĉ_s^n.

The reported P is the Joseph-form posterior of P̂⁻ under this gain, in factored form
(P⁺ = BBᵀ + KRKᵀ, B = (I − KH) Tᵀ D L): the filter's own σ and NEES, not the KF's.

Training (``python -m tacmc.cli.train_nnkf``, :mod:`tacmc.cli.train_nnkf`) is end to end:
KF runs record per epoch the features, Φ, H, R, the KF's prior P and the true error
state; the closed loop is replayed over them in a ``jax.lax.scan`` with this gain and the
engine's feedback and exact attitude reset, and θ is fitted by AdamW (:mod:`optax`) through
the scan to the estimation error (per state, in units of the KF's RMS error).
docs/filter.md has the design, the designs that failed and the held-out results.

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


def mlp(params, h):
    """The network on standardised inputs: tanh hidden layers, a linear output."""
    import jax.numpy as jnp

    for i, (w, b) in enumerate(params):
        h = h @ w + b
        if i < len(params) - 1:
            h = jnp.tanh(h)
    return h


def n_outputs(n: int) -> int:
    """The network's outputs for n states: the lower triangle of ΔL."""
    return n * (n + 1) // 2


# the schedule's frame: which groups it holds in the other axes than the state's
FRAMES = {"slave": ("phi",),  # φ (ENU in the state) in slave axes
          "enu": ("mu", "theta", "theta_dot")}  # the slave-axis angles in ENU


def rotations(lay, frame: str) -> tuple:
    """(start, stop, transpose) per group of ``lay`` that the schedule of ``frame`` holds in
    other axes: the filter's rows of A are R A with R = Ĉ_s^n (transpose False: an ENU
    group held in slave axes) or Ĉ_s^nᵀ (True: a slave-axis group held in ENU)."""
    if frame not in FRAMES:
        raise ConfigError(f"frame={frame!r}; allowed: {', '.join(FRAMES)}")
    return tuple((lay.sl(g).start, lay.sl(g).stop, frame == "enu")
                 for g in FRAMES[frame] if lay.has(g))


def prior_factor(params, x_mean, x_std, sd, chol, feat, c_s_n, rot):
    """A (n, n) with P̂⁻ = AAᵀ: Tᵀ D (L̄ + ΔL_θ) for one epoch (JAX, traceable).

    sd (n,), chol (n, n): the schedule's D and L̄ at the epoch's time; feat (17,) its
    features; c_s_n (3, 3) Ĉ_s^n; rot the schedule frame's :func:`rotations`."""
    import jax.numpy as jnp

    n = sd.shape[-1]
    rows, cols = np.tril_indices(n)
    dl = jnp.zeros((n, n), dtype=chol.dtype).at[rows, cols].set(
        mlp(params, (feat - x_mean) / x_std))
    a = sd[:, None] * (chol + dl)
    for i0, i1, transpose in rot:
        a = a.at[i0:i1].set((c_s_n.T if transpose else c_s_n) @ a[i0:i1])
    return a


def gain_and_posterior(a, h, r, c=None):
    """The KF's gain on P̂⁻ = AAᵀ, K = (P̂⁻Hᵀ + C) S⁻¹, and the Joseph-form posterior under
    it: (K (n, m), P⁺). S is factorised by :func:`tacmc.filters.linalg.cholesky_unrolled`
    (no LAPACK call: see there why training needs that). c (n, m): the prior error's
    cross-covariance with the measurement noise, as for
    :func:`tacmc.filters.kalman.update` (None: none)."""
    import jax.numpy as jnp

    from tacmc.filters.linalg import cho_solve_unrolled, cholesky_unrolled

    ha = h @ a
    pht = a @ ha.T if c is None else a @ ha.T + c
    s_mat = ha @ ha.T + r if c is None else h @ pht + c.T @ h.T + r
    k = cho_solve_unrolled(cholesky_unrolled(0.5 * (s_mat + s_mat.T)), pht.T).T
    b = a - k @ ha
    p = b @ b.T + k @ r @ k.T
    if c is not None:
        cross = (jnp.eye(a.shape[0]) - k @ h) @ c @ k.T
        p = p - cross - cross.T
    return k, 0.5 * (p + p.T)


def identity(study) -> dict:
    """What a weights file must agree with to be used by a study's filter."""
    from tacmc.filters import error_model

    f, c = study.filter, study.chain
    lay = error_model.layout_of(f)
    return {"matching": f.matching, "groups": list(lay.groups), "model": f.model,
            "rate_h": f.rate_h, "tuning": f.tuning, "feedback": f.feedback,
            "lever_arm_compensation": bool(f.lever_arm_compensation),
            "filter_rate_hz": float(c.filter_rate_hz)}


# filter keys that are not the trained setup: which filter runs, its own options, and how
# the outputs are stored (the network sees neither)
_NOT_SETUP = ("name", "options", "store_every_s", "chunk_s", "converged_arcmin")


def setup(study) -> dict:
    """The configuration the network learnt from, flattened to ``chain.…`` and ``filter.…``
    keys: the whole chain but its duration (the file records that apart), and the filter's
    model, scheme and tuning. A weights file is refused under any other (:func:`check`)."""
    import dataclasses

    def flat(prefix, obj):
        out = {}
        for k, v in (dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else obj).items():
            key = f"{prefix}.{k}"
            out.update(flat(key, v) if isinstance(v, dict) else
                       {key: list(v) if isinstance(v, (list, tuple)) else v})
        return out

    chain = {k: v for k, v in flat("chain", study.chain).items() if k != "chain.duration_s"}
    filt = {k: v for k, v in flat("filter", study.filter).items()
            if k.split(".")[1] not in _NOT_SETUP}
    return json.loads(json.dumps({**chain, **filt}))  # the values as a JSON file holds them


def trained_setup(net) -> dict | None:
    """The setup a weights file records (:func:`setup` of its training study; None for a
    file written before the record)."""
    return net.meta.get("setup")


class Network:
    """The trained network (NumPy arrays), its input normalisation and the covariance
    schedule it adapts."""

    def __init__(self, data: dict):
        self.meta = json.loads(str(data["meta"]))
        n_layers = int(self.meta["n_layers"])
        self.weights = [(np.asarray(data[f"w{i}"]), np.asarray(data[f"b{i}"]))
                        for i in range(n_layers)]
        self.x_mean, self.x_std = np.asarray(data["x_mean"]), np.asarray(data["x_std"])
        self.p_t = np.asarray(data["p_t"])  # (B,) s, bin start times
        self.p_sd = np.asarray(data["p_sd"])  # (B, n) D
        self.p_chol = np.asarray(data["p_chol"])  # (B, n, n) L̄

    def factor(self, feat, t, c_s_n, rot):
        """A with P̂⁻ = AAᵀ at time t (s) (JAX, traceable): :func:`prior_factor`."""
        import jax.numpy as jnp

        i = _last_index(self.p_t, t)
        return prior_factor(self.weights, self.x_mean, self.x_std, jnp.asarray(self.p_sd)[i],
                            jnp.asarray(self.p_chol)[i], feat, c_s_n, rot)


def _last_index(times, t):
    """The index of the last of times ≤ t (0 before them); JAX, traceable."""
    import jax.numpy as jnp

    return jnp.clip(jnp.searchsorted(jnp.asarray(times), t, side="right") - 1, 0,
                    len(times) - 1)


def _last_at(times, values, t):
    """values at the last of times ≤ t (the first before them); JAX, traceable."""
    import jax.numpy as jnp

    return jnp.asarray(values)[_last_index(times, t)]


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


def check(study, weights: str, allow_other_setup: bool = False) -> Network:
    """The weights file loads, was trained for this study's filter (its states, scheme and
    rows: always) and on this study's setup (:func:`setup`: the chain, the sensors, the
    installation; unless ``allow_other_setup``)."""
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
    if not allow_other_setup:
        have, want = trained_setup(net), setup(study)
        if have is None:
            raise ConfigError(f"filter.options.weights={weights!r}: the file does not record "
                              "the setup it was trained on; allowed: weights written by "
                              "`python -m tacmc.cli.train_nnkf`, or "
                              "filter.options.allow_other_setup=true")
        diff = [k for k in sorted(set(have) | set(want)) if have.get(k) != want.get(k)]
        if diff:
            k = diff[0]
            more = f" (and {len(diff) - 1} more keys)" if len(diff) > 1 else ""
            raise ConfigError(
                f"filter.options.weights={weights!r}: trained with {k}={have.get(k)!r} "
                f"(training overrides: {' '.join(net.meta.get('overrides', [])) or 'none'}), "
                f"the study has {k}={want.get(k)!r}{more}; allowed: the setup "
                "it was trained on, weights trained on this one (`python -m "
                "tacmc.cli.train_nnkf --out FILE OVERRIDES`), or "
                "filter.options.allow_other_setup=true to run it here anyway")
    return net




# ------------------------------------------------------------------------------------
# the filter
# ------------------------------------------------------------------------------------


@dataclass
class Options:
    # weights file (.npz) written by ``python -m tacmc.cli.train_nnkf``; an input file: its
    # SHA-256 is part of the cell's identity
    weights: str = field(default="", metadata=INPUT_FILE)
    # run the weights under a setup (chain, sensors, installation, tuning) other than the one
    # they were trained on: the filter's states and rows must still be theirs
    allow_other_setup: bool = False


def validate(study, o: Options, lay) -> None:
    """The file loads, was trained for this study's filter, and its shapes fit the study:
    17 features in, n(n+1)/2 outputs, a covariance schedule of n states."""
    net = check(study, o.weights, o.allow_other_setup)
    n_in, n_out = net.weights[0][0].shape[0], net.weights[-1][0].shape[-1]
    want = {"features in": (n_in, N_FEATURES), "outputs": (n_out, n_outputs(lay.n)),
            "covariance schedule states": (net.p_sd.shape[-1], lay.n)}
    for what, (have, need) in want.items():
        if have != need:
            raise ConfigError(f"filter.options.weights={o.weights!r}: the network's {what} "
                              f"is {have}, this study needs {need}; allowed: retrain with "
                              "`python -m tacmc.cli.train_nnkf` for this filter")


def build(study, o: Options, lay):
    """x⁻ = Φx, x⁺ = x⁻ + K(z − Hx⁻) with the KF's gain on the network's P̂⁻."""
    import jax.numpy as jnp

    net = check(study, o.weights, o.allow_other_setup)
    t_train = net.meta["trained_duration_s"]
    rot = rotations(lay, net.meta.get("frame", "slave"))

    def init(x0, p0, m):
        return kalman.init(x0, p0)

    def step(s: kalman.KfState, e) -> Step:
        x_pred = e.phi @ s.x
        a = net.factor(features(e.t, t_train, e.w_ref, e.f_n, e.c_s_n), e.t, e.c_s_n, rot)
        k, p_new = gain_and_posterior(a, e.h, e.r, e.cross)
        x_new = x_pred + k @ (e.z - e.h @ x_pred)
        ok = jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.isfinite(p_new)) & ~s.diverged
        prior = kalman.KfState(jnp.where(ok, x_pred, s.x), jnp.where(ok, a @ a.T, s.p), ~ok)
        post = kalman.KfState(jnp.where(ok, x_new, s.x), jnp.where(ok, p_new, s.p), ~ok)
        return Step(prior, post)

    return Built(init, step)


FILTER = Filter("nnkf", Options, build, validate, covariance=False,
                description="neural-network-aided KF (the KF's gain on a network-adapted "
                            "covariance schedule)")
