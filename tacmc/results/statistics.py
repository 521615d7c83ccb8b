"""Ensemble statistics over realisations: mean / std / RMS / quantiles of the error, the
filter σ, NEES with its χ² bounds, convergence time, and a streaming reducer that keeps one
chunk in memory (SI units in, SI units out)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from tacmc.results.tables import STAT_KEYS, _array, _expect_shape

# --------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------


def ensemble_stats(errors, sigmas, valid=None, *, chunk_elems: int = 1 << 24) -> dict:
    """Ensemble statistics over the valid realisations (NumPy reference implementation).

    ``errors``, ``sigmas``: (N, T, Q) estimation errors and filter σ; ``valid``: (N,) bool,
    False for diverged realisations, which are left out entirely. NaN entries of valid
    realisations are skipped per element. Returns (T, Q) arrays ``mean``, ``std`` (population,
    ddof=0, so ``rms² = mean² + std²``), ``rms``, ``q05``, ``q50``, ``q95`` (quantiles of the
    signed error, linear interpolation), ``sigma`` (RMS of the filter σ) and ``n_valid``
    (number of finite errors counted, int). Elements with no data are NaN (n_valid 0).
    Work is done in slices of the time axis of at most ``chunk_elems`` elements.
    """
    err = _array("errors", errors, 3)
    n, nt, q = err.shape
    sig = _array("sigmas", sigmas, 3)
    _expect_shape("sigmas", sig, (n, nt, q))
    if valid is None:
        valid = np.ones(n, dtype=bool)
    v = np.asarray(valid)
    if v.dtype.kind != "b":
        raise ValueError(f"valid: expected booleans, got dtype {v.dtype}")
    _expect_shape("valid", v, (n,))

    out = {k: np.full((nt, q), np.nan) for k in STAT_KEYS}
    out["n_valid"] = np.zeros((nt, q), dtype=np.int64)
    idx = np.flatnonzero(v)
    if idx.size == 0 or nt == 0 or q == 0:
        return out
    step = max(1, int(chunk_elems) // max(1, idx.size * q))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices -> NaN
        for t0 in range(0, nt, step):
            sl = slice(t0, min(nt, t0 + step))
            e = err[idx, sl, :]
            s = sig[idx, sl, :]
            out["n_valid"][sl] = np.sum(np.isfinite(e), axis=0)
            out["mean"][sl] = np.nanmean(e, axis=0)
            out["std"][sl] = np.nanstd(e, axis=0)
            out["rms"][sl] = np.sqrt(np.nanmean(e * e, axis=0))
            qs = np.nanquantile(e, [0.05, 0.5, 0.95], axis=0)
            out["q05"][sl], out["q50"][sl], out["q95"][sl] = qs
            out["sigma"][sl] = np.sqrt(np.nanmean(s * s, axis=0))
    return out


def nees_bounds(n_realisations, dof, alpha: float = 0.05):
    """Two-sided (1 − α) χ² interval of the *mean* NEES over N realisations.

    With N independent NEES values each χ²(dof), N·mean is χ²(N·dof), so the bounds are
    ``chi2.ppf(α/2, N·dof)/N`` and ``chi2.ppf(1 − α/2, N·dof)/N``. ``n_realisations`` may be an
    array (e.g. the per-time count of valid realisations); the bounds then have its shape.
    N = 0 gives NaN bounds. Example: N=1, dof=2 → (0.0506, 7.378).
    """
    from scipy.stats import chi2

    n = np.asarray(n_realisations)
    if n.dtype.kind not in "iuf" or np.any(n < 0) or np.any(n != np.round(n)):
        raise ValueError(f"n_realisations: expected integers >= 0, got {n_realisations!r}")
    if not (isinstance(dof, (int, np.integer)) and dof >= 1):
        raise ValueError(f"dof: expected an integer >= 1, got {dof!r}")
    if not (0.0 < float(alpha) < 1.0):
        raise ValueError(f"alpha: expected 0 < alpha < 1, got {alpha!r}")
    n = n.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        safe = np.where(n > 0, n, np.nan)
        lo = chi2.ppf(alpha / 2, safe * dof) / safe
        hi = chi2.ppf(1 - alpha / 2, safe * dof) / safe
    if lo.ndim == 0:
        return float(lo), float(hi)
    return lo, hi


def nees_summary(nees, valid=None, dof: int = 1, alpha: float = 0.05) -> dict:
    """Mean NEES over the valid realisations with its χ² bounds, ready for ``timeseries_table``.

    ``nees``: (N, T) per-realisation NEES; ``valid``: (N,) bool. NaN entries are skipped; the
    bounds use the per-time count of realisations averaged. Returns ``mean, lo, hi`` (T,),
    ``dof`` and ``n`` (T,).
    """
    x = _array("nees", nees, 2)
    n, nt = x.shape
    v = np.ones(n, dtype=bool) if valid is None else np.asarray(valid)
    if v.dtype.kind != "b":
        raise ValueError(f"valid: expected booleans, got dtype {v.dtype}")
    _expect_shape("valid", v, (n,))
    x = x[v]
    cnt = np.sum(np.isfinite(x), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(x, axis=0) if x.shape[0] else np.full(nt, np.nan)
    lo, hi = nees_bounds(cnt, dof, alpha)
    return {"mean": mean, "lo": np.asarray(lo), "hi": np.asarray(hi), "dof": int(dof), "n": cnt}


def convergence_time(t_s, error, threshold) -> np.ndarray:
    """First stored time after which |error| stays below ``threshold`` until the end.

    ``t_s``: (T,) increasing times; ``error``: (N, T, Q); ``threshold``: (Q,) or a scalar.
    Returns (N, Q) times in the units of ``t_s``; NaN where the last stored sample is not
    below threshold (never converged). A NaN error counts as not below threshold; a NaN
    threshold marks a quantity whose convergence is not assessed (all NaN).
    """
    t = _array("t_s", t_s, 1)
    err = _array("error", error, 3)
    n, nt, q = err.shape
    _expect_shape("t_s", t, (nt,))
    if nt > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("t_s: times must be strictly increasing")
    thr = np.asarray(threshold, dtype=float)
    if thr.ndim == 0:
        thr = np.full(q, thr)
    _expect_shape("threshold", thr, (q,))
    if np.any(thr < 0):
        raise ValueError("threshold: expected values >= 0 (or NaN: not assessed)")
    with np.errstate(invalid="ignore"):
        below = np.abs(err) < thr  # NaN error or NaN threshold -> False
    # stays[:, k, :] is True iff below for every j >= k: a suffix of True along time.
    stays = np.flip(np.logical_and.accumulate(np.flip(below, axis=1), axis=1), axis=1)
    count = stays.sum(axis=1)  # length of the trailing run
    first = nt - count
    out = np.full((n, q), np.nan)
    ok = count > 0
    out[ok] = t[first[ok]]
    return out



class StreamingSummary:
    """The run's statistics built chunk by chunk, so memory does not grow with duration.

    Feed each chunk of stored times with :meth:`add`; :meth:`finish` returns what the tables
    need: ``t_s``, ``stats`` (as :func:`ensemble_stats`), ``nees`` (as :func:`nees_summary`),
    per-realisation ``final_error``, ``final_sigma``, ``convergence_time_s`` (as
    :func:`convergence_time`) and ``diverged``. Only (N, Q) running state and the per-time
    (T, Q) statistics are kept.

    A realisation counts in a chunk's statistics unless it has diverged by the end of that
    chunk (diverged = the filter's sticky flag or a non-finite error so far); the full-history
    path instead leaves a realisation that diverges at any time out of every time. Without
    divergence both give the same numbers (``tests/results/test_results.py``).
    """

    def __init__(self, n: int, quantities: Sequence[str], dof: int, threshold):
        self.quantities = list(quantities)
        q = len(self.quantities)
        self.dof = int(dof)
        thr = np.asarray(threshold, dtype=float)
        self.threshold = np.full(q, thr) if thr.ndim == 0 else thr
        _expect_shape("threshold", self.threshold, (q,))
        self.diverged = np.zeros(n, dtype=bool)
        self.last_bad = np.full((n, q), -1, dtype=np.int64)  # last stored index not below
        self.final_error = np.full((n, q), np.nan)
        self.final_sigma = np.full((n, q), np.nan)
        self.t, self.stats, self.nees = [], [], []
        self.n_t = 0

    def add(self, t_s, errors, sigmas, nees, diverged) -> None:
        """One chunk: ``t_s`` (T,), ``errors``/``sigmas`` (N, T, Q), ``nees`` (N, T),
        ``diverged`` (N, T) bool, the filter's flag at each stored time."""
        err = _array("errors", errors, 3)
        self.diverged |= np.asarray(diverged)[:, -1] | ~np.all(np.isfinite(err), axis=(1, 2))
        valid = ~self.diverged
        self.stats.append(ensemble_stats(err, sigmas, valid))
        self.nees.append(nees_summary(nees, valid, self.dof))
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(err) < self.threshold)  # NaN error or threshold: not below
        nt = err.shape[1]
        last = nt - 1 - np.argmax(bad[:, ::-1, :], axis=1)
        self.last_bad = np.where(bad.any(axis=1), self.n_t + last, self.last_bad)
        self.final_error, self.final_sigma = err[:, -1], np.asarray(sigmas)[:, -1]
        self.t.append(np.asarray(t_s, dtype=float))
        self.n_t += nt

    def finish(self) -> dict:
        t = np.concatenate(self.t)
        stats = {k: np.concatenate([s[k] for s in self.stats]) for k in self.stats[0]}
        nees = {k: np.concatenate([np.atleast_1d(s[k]) for s in self.nees])
                for k in ("mean", "lo", "hi", "n")}
        nees["dof"] = self.dof
        first = self.last_bad + 1
        conv = np.full(first.shape, np.nan)
        ok = first < self.n_t
        conv[ok] = t[first[ok]]
        return {"t_s": t, "stats": stats, "nees": nees, "final_error": self.final_error,
                "final_sigma": self.final_sigma, "convergence_time_s": conv,
                "diverged": self.diverged.copy()}

