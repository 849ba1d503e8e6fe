"""Which statistic reproduces Table 1's rate 1-sigma (8.49e-3 and 6.54e-3 deg/s)?

The bench's rate errors are ~20x below the paper's.  This study varies one thing at a time
around the Table 1 campaign (300 runs x 1000 s, seed 1, the default FSW) and prints the pooled
rate 1-sigma with its ratio to the paper's:

- the sampling window (which samples are pooled: from t = 0, 10, 100, 300, 500 s; only the
  first 100 s);
- the convergence handling (every sample; the subset selected with the truth; only the
  samples the FSW declared converged; each run's own 1-sigma averaged over runs; the paper's
  x0 = 0 start instead of the robust one);
- the process noise Q = q I (1e-14 .. 1e-8 per sample; the paper tuned it "by trial and
  error" to 1e-12);
- the TAM noise (25 .. 200 nT, truth and the FSW's noise model together).

    .venv/bin/python -m bench.studies.sensitivity [--runs 300] [--duration 1000] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace

import numpy as np

from bench.studies import mc_stats as S
from bench.studies import montecarlo as mc
from firmware_sim.config import FSWConfig

RATES = ("alpha_rate", "beta_rate")


def _rate_sigma(err_rad: np.ndarray) -> dict:
    """Pooled 1-sigma (deg/s) of the two rate errors of ``err_rad`` (..., 4)."""
    e = np.degrees(err_rad.reshape(-1, 4)[:, 2:])
    return {name: float(e[:, j].std()) if e.size else None for j, name in enumerate(RATES)}


def _errors(out) -> np.ndarray:
    return S.angle_errors(out["truth"], out["est"])


def _row(group, what, sig) -> dict:
    paper = S.PAPER_TABLE1
    return {"group": group, "statistic": what, **sig,
            **{f"{k}_ratio": (sig[k] / paper[k]["sigma_error"] if sig[k] else None)
               for k in RATES}}


def _pools(group, label, out, skip_s) -> list[dict]:
    """The convergence-handling rows of one campaign's arrays."""
    err = _errors(out)
    k0 = int(math.ceil(skip_s))
    conv = S.convergence_time_s(err)
    subset = [err[i, max(k0, int(conv[i])):] for i in range(err.shape[0]) if np.isfinite(conv[i])]
    declared = err[:, k0:][out["converged"][:, k0:]]
    per_run = np.degrees(err[:, k0:, 2:]).std(axis=1).mean(axis=0)
    return [
        _row(group, f"{label}: every sample from {skip_s:g} s (the headline)", _rate_sigma(
            err[:, k0:])),
        _row(group, f"{label}: subset selected with the truth (from convergence)",
             _rate_sigma(np.concatenate(subset) if subset else np.zeros((0, 4)))),
        _row(group, f"{label}: samples the FSW declared converged", _rate_sigma(declared)),
        _row(group, f"{label}: each run's own 1-sigma, averaged over runs",
             dict(zip(RATES, map(float, per_run)))),
    ]


def study(runs=300, duration_s=1000.0, seed=1, log=print) -> list[dict]:
    """Every row of the table (dicts with the two rate sigmas in deg/s and their ratios)."""
    base = mc.MonteCarloConfig(runs=runs, duration_s=duration_s, seed=seed)
    rows = []

    def campaign(cfg):
        t0 = time.perf_counter()
        out = mc.simulate_runs(cfg, range(cfg.runs))
        log(f"sensitivity: {cfg.fsw.estimator}, q {cfg.fsw.q:g}, TAM {cfg.sigma_tam_nt:g} nT: "
            f"{time.perf_counter() - t0:.1f} s")
        return out

    out = campaign(base)
    err = _errors(out)
    for skip in (0.0, 10.0, 100.0, 300.0, 500.0):
        rows.append(_row("sampling window", f"every sample from {skip:g} s",
                         _rate_sigma(err[:, int(skip):])))
    rows.append(_row("sampling window", "only the first 100 s", _rate_sigma(err[:, :100])))
    rows += _pools("convergence handling", "robust start", out, base.skip_s)
    paper = replace(base, fsw=FSWConfig(estimator="paper"))
    rows += _pools("convergence handling", "paper's x0 = 0 start", campaign(paper), base.skip_s)
    for q in (1e-14, 1e-10, 1e-8):
        cfg = replace(base, fsw=FSWConfig(q=q))
        e = _errors(campaign(cfg))
        rows.append(_row("process noise Q", f"q = {q:g} (every sample from 100 s)",
                         _rate_sigma(e[:, 100:])))
    for nt in (25.0, 100.0, 200.0):
        cfg = replace(base, sigma_tam_nt=nt, fsw=FSWConfig(sigma_tam_sc_nt=nt,
                                                           sigma_tam_tet_nt=nt))
        e = _errors(campaign(cfg))
        rows.append(_row("TAM noise", f"{nt:g} nT (every sample from 100 s)",
                         _rate_sigma(e[:, 100:])))
    return rows


def table(rows) -> str:
    """Markdown table of the rows (deg/s and ratio to Table 1)."""
    p = S.PAPER_TABLE1
    lines = ["| group | statistic | alpha_rate 1-sigma (deg/s) | ratio | beta_rate 1-sigma "
             "(deg/s) | ratio |", "|---|---|---|---|---|---|",
             f"| paper | Table 1 | {p['alpha_rate']['sigma_error']:.2e} | 1 | "
             f"{p['beta_rate']['sigma_error']:.2e} | 1 |"]
    for r in rows:
        def f(k):
            return f"{r[k]:.2e}" if r[k] is not None else "-"

        def g(k):
            return f"{r[k]:.3g}" if r[k] is not None else "-"
        lines.append(f"| {r['group']} | {r['statistic']} | {f('alpha_rate')} | "
                     f"{g('alpha_rate_ratio')} | {f('beta_rate')} | {g('beta_rate_ratio')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--duration", type=float, default=1000.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import sys

    rows = study(args.runs, args.duration, args.seed,
                 log=lambda m: print(m, file=sys.stderr, flush=True))
    print(json.dumps(rows) if args.json else table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
