"""Statistics of the Table 1 Monte Carlo: which samples, which pools, which convergence.

Errors ``e_k = x_hat_k - x_k`` of the updated estimate at every 1 Hz sample against the truth
at t_k, angle errors wrapped to +-180 deg (an estimate that spun round during a transient is
the same tether direction), in deg and deg/s.

- **Headline** (``alpha`` ... ``beta_rate`` and ``all_after_skip``): every run, every sample
  from ``skip_s`` (default 100 s), transients included -- the paper's way as far as the paper
  says ("ensemble-averaged" over 300 runs of 1000 s).  Nothing is selected with the truth.
- **Selected with the truth** (secondary, labelled so): ``converged_subset`` takes each run
  from max(``skip_s``, the time its errors enter the band below and stay there); this filter
  bounds the errors it then reports.
- **Convergence** (truth-judged): per run, the first time from which the errors stay below
  0.3 deg and 0.01 deg/s; ``declared``: the first time the FSW raised CONVERGED and whether
  the truth agreed while it was raised; ``crlb_reference``: the first time from which the
  Cramer-Rao 1-sigma (:func:`bench.studies.mc_kernels.crlb_sigma`) of every state stays below
  that band -- the earliest an optimal estimator could be inside it, a physical floor.
"""
from __future__ import annotations

import math

import numpy as np

from firmware_sim.angles import wrap_pi

STATES = ("alpha", "beta", "alpha_rate", "beta_rate")
PAPER_TABLE1 = {  # deg, deg/s (paper Table 1)
    "alpha": {"mean_error": 2.17e-4, "sigma_error": 2.71e-2},
    "beta": {"mean_error": 3.10e-4, "sigma_error": 4.72e-2},
    "alpha_rate": {"mean_error": 3.44e-5, "sigma_error": 8.49e-3},
    "beta_rate": {"mean_error": 3.19e-5, "sigma_error": 6.54e-3},
}
# converged: |angle error| < 0.3 deg and |rate error| < 0.01 deg/s from then on (about 6-10
# and 30 times the steady 1-sigma errors, so noise alone practically never leaves the band)
CONV_ANGLE_RAD = math.radians(0.3)
CONV_RATE_RAD_S = math.radians(0.01)
BAND_RAD = np.array([CONV_ANGLE_RAD, CONV_ANGLE_RAD, CONV_RATE_RAD_S, CONV_RATE_RAD_S])
CRITERION = "errors stay < 0.3 deg and < 0.01 deg/s from then on"


def angle_errors(truth: np.ndarray, est: np.ndarray) -> np.ndarray:
    """x_hat - x with the angle errors wrapped to (-pi, pi]."""
    err = est - truth
    err[..., :2] = wrap_pi(err[..., :2])
    return err


def _settle_time_s(inside: np.ndarray) -> np.ndarray:
    """Per run (rows): the first sample index from which ``inside`` stays True, as a time
    (1 Hz samples); NaN if the last sample is outside."""
    n = inside.shape[1]
    out = np.full(inside.shape[0], np.nan)
    for i in range(inside.shape[0]):
        bad = np.flatnonzero(~inside[i])
        if bad.size == 0:
            out[i] = 0.0
        elif bad[-1] + 1 < n:
            out[i] = float(bad[-1] + 1)
    return out


def inside_band(err: np.ndarray) -> np.ndarray:
    """Samples whose four errors are all inside the converged band."""
    return np.all(np.abs(err) < BAND_RAD, axis=-1)


def convergence_time_s(err: np.ndarray) -> np.ndarray:
    """Per run: first sample time after which all errors stay within the converged band
    (NaN if the run never settles)."""
    return _settle_time_s(inside_band(err))


def _pool_stats(pooled_rad: np.ndarray) -> dict:
    out = {}
    for j, name in enumerate(STATES):
        e = np.degrees(pooled_rad[:, j])
        if e.size == 0:
            out[name] = {"mean_error": None, "sigma_error": None, "rms_error": None,
                         "max_abs_error": None}
            continue
        out[name] = {"mean_error": float(e.mean()), "sigma_error": float(e.std()),
                     "rms_error": float(np.sqrt(np.mean(e * e))),
                     "max_abs_error": float(np.abs(e).max())}
    return out


def _times(t: np.ndarray, skip_s: float) -> dict:
    """Distribution of per-run times (NaN = never)."""
    finite = t[np.isfinite(t)]
    return {
        "median": float(np.median(finite)) if finite.size else None,
        "p95": float(np.percentile(finite, 95)) if finite.size else None,
        "max": float(finite.max()) if finite.size else None,
        "within_20_s": int(np.sum(t <= 20)),
        "within_60_s": int(np.sum(t <= 60)),
        "runs_converged_by_skip": int(np.sum(t <= skip_s)),
        "unconverged_runs": int(np.sum(~np.isfinite(t))),
    }


def declared_convergence(err: np.ndarray, converged: np.ndarray, skip_s: float) -> dict:
    """When the FSW raised CONVERGED (first sample) and how often the truth disagreed while it
    was raised (samples outside the band; runs with any)."""
    first = np.array([float(np.argmax(c)) if c.any() else np.nan for c in converged])
    wrong = converged & ~inside_band(err)
    out = _times(first, skip_s)
    out.pop("runs_converged_by_skip")
    out["never"] = out.pop("unconverged_runs")
    out["false_samples"] = int(wrong.sum())
    out["false_runs"] = int(np.sum(wrong.any(axis=1)))
    out["samples_converged_fraction_after_skip"] = float(converged[:, int(math.ceil(skip_s)):]
                                                         .mean())
    out["criterion"] = ("first sample with FSW_HEALTH.CONVERGED = 1; false = raised while an "
                        "error is outside the band (" + CRITERION + ")")
    return out


def crlb_reference(crlb_sigma_rad: np.ndarray, skip_s: float) -> dict:
    """First time from which the Cramer-Rao 1-sigma of every state stays inside the band."""
    t = _settle_time_s(np.all(crlb_sigma_rad < BAND_RAD, axis=-1))
    out = _times(t, skip_s)
    out["beyond_60_s"] = int(np.sum(~(t <= 60)))            # NaN (never) counts as beyond
    out["criterion"] = ("truth-based reference: first time from which the Cramer-Rao 1-sigma "
                        "(optimal estimator, no prior) of every state stays inside the band")
    return out


def per_run_sigma_mean(err: np.ndarray, k0: int) -> dict:
    """Each run's own 1-sigma from ``k0`` on, averaged over the runs (deg, deg/s): one more
    reading of the paper's "ensemble-averaged" (sensitivity table)."""
    s = np.degrees(err[:, k0:, :]).std(axis=1).mean(axis=0)
    return {name: float(s[j]) for j, name in enumerate(STATES)}


def statistics(truth, est, nis, skip_s, converged=None, crlb_sigma_rad=None) -> dict:
    """The pools and convergence figures of the module doc (JSON-able)."""
    err = angle_errors(truth, est)
    k0 = int(math.ceil(skip_s))
    conv = convergence_time_s(err)
    parts = [err[i, max(k0, int(conv[i])):, :] for i in range(err.shape[0])
             if np.isfinite(conv[i])]
    pooled_conv = np.concatenate(parts) if parts else np.zeros((0, 4))
    all_after = err[:, k0:, :].reshape(-1, 4)
    out = {"all_after_skip": _pool_stats(all_after),
           "converged_subset": _pool_stats(pooled_conv),
           "convergence": {**_times(conv, skip_s), "criterion": CRITERION},
           "per_run_sigma_mean": per_run_sigma_mean(err, k0),
           "nis_mean": float(np.nanmean(nis[:, k0:])),
           "nis_median": float(np.nanmedian(nis[:, k0:])),
           "samples_converged_subset": int(pooled_conv.shape[0]),
           "samples_all_after_skip": int(all_after.shape[0])}
    if converged is not None:
        out["declared_convergence"] = declared_convergence(err, converged, skip_s)
    if crlb_sigma_rad is not None:
        out["crlb_reference"] = crlb_reference(crlb_sigma_rad, skip_s)
    return out


def compare_table(result: dict) -> str:
    """A plain-text comparison of the headline pool with the paper's Table 1."""
    lines = [f"{'state':11s} {'mean err':>11s} {'paper':>10s} {'1-sigma':>11s} {'paper':>10s}"
             f" {'ratio':>6s}"]
    for name in STATES:
        unit = "deg" if "rate" not in name else "deg/s"
        r, p = result[name], PAPER_TABLE1[name]

        def fmt(v):
            return f"{v:11.2e}" if v is not None else f"{'-':>11s}"
        ratio = (f"{r['sigma_error'] / p['sigma_error']:6.2f}" if r["sigma_error"] is not None
                 else f"{'-':>6s}")
        lines.append(f"{name:11s} {fmt(r['mean_error'])} {p['mean_error']:10.2e} "
                     f"{fmt(r['sigma_error'])} {p['sigma_error']:10.2e} {ratio}  {unit}")
    return "\n".join(lines)
