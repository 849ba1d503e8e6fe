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

``--convergence`` prints instead the trade-off of the FSW's converged bounds (angle, rate and
Vtilde 1-sigma): when CONVERGED is declared over the campaign, how often the truth disagrees,
the largest Vtilde error while it is raised, and when the ``active`` and ``demo`` scenario
starts converge (compiled closed loop, 400 s from the scenarios' libration at the node).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import replace

import numpy as np

from bench.studies import mc_stats as S
from bench.studies import montecarlo as mc
from bench.studies.study_cli import progress, study_parser
from firmware_sim.config import FSWConfig

# (angle 1-sigma deg, rate 1-sigma rad/s, Vtilde 1-sigma, exit factor): the first design, the
# bounds before the 2-sigma claim (the band itself, exit 2x), the default, two neighbours
BOUNDS = ((0.1, 5e-5, 1e3, 2.0), (0.3, 1.745e-4, 0.03, 2.0), (0.15, 8.727e-5, 0.03, 1.5),
          (0.3, 2e-4, 0.05, 1.5), (0.5, 2e-4, 0.02, 1.5))
SCENARIOS = (("active", 10.0, 15.0), ("demo", 15.0, 20.0))


def _rate_sigma(err_rad: np.ndarray) -> dict:
    """Pooled 1-sigma (deg, deg/s) of the four errors of ``err_rad`` (..., 4); the angles are
    kept beside the rates to show what a statistic that matches the rates does to them."""
    e = np.degrees(err_rad.reshape(-1, 4))
    return {name: float(e[:, j].std()) if e.size else None for j, name in enumerate(S.STATES)}


def _errors(out) -> np.ndarray:
    return S.angle_errors(out["truth"], out["est"])


def _row(group, what, sig) -> dict:
    paper = S.PAPER_TABLE1
    return {"group": group, "statistic": what, **sig,
            **{f"{k}_ratio": (sig[k] / paper[k]["sigma_error"] if sig.get(k) else None)
               for k in S.STATES}}


def _pools(group, label, out, skip_s) -> list[dict]:
    """The convergence-handling rows of one campaign's arrays."""
    err = _errors(out)
    k0 = int(math.ceil(skip_s))
    conv = S.convergence_time_s(err)
    subset = [err[i, max(k0, int(conv[i])):] for i in range(err.shape[0]) if np.isfinite(conv[i])]
    declared = err[:, k0:][out["converged"][:, k0:]]
    per_run = np.degrees(err[:, k0:, :]).std(axis=1).mean(axis=0)
    return [
        _row(group, f"{label}: every sample from {skip_s:g} s (the headline)", _rate_sigma(
            err[:, k0:])),
        _row(group, f"{label}: subset selected with the truth (from convergence)",
             _rate_sigma(np.concatenate(subset) if subset else np.zeros((0, 4)))),
        _row(group, f"{label}: samples the FSW declared converged", _rate_sigma(declared)),
        _row(group, f"{label}: each run's own 1-sigma, averaged over runs",
             dict(zip(S.STATES, map(float, per_run)))),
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
    for q in (1e-14, 1e-10, 1e-9, 1e-8):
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


def _v_tilde(x, w0):
    sa, ca = np.sin(x[..., 0]), np.cos(x[..., 0])
    sb, cb = np.sin(x[..., 1]), np.cos(x[..., 1])
    return ((x[..., 3] ** 2 + x[..., 2] ** 2 * cb ** 2) / w0 ** 2 + 3 * sa ** 2
            + 3 * ca ** 2 * sb ** 2 + sb ** 2)


def _scenario_start_s(fsw: FSWConfig, alpha_deg, beta_deg, seconds=400) -> float | None:
    """First CONVERGED sample of the compiled closed loop from a scenario's start."""
    from bench.plant.parameters import Environment, InitialState
    from bench.studies.active_deorbit import run_active_deorbit
    from bench.studies.active_kernels import TRACE_COLS

    env = Environment.build(ionosphere="constant", ne_m3=5e11, progress=False)
    init = InitialState(alpha_rad=math.radians(alpha_deg), beta_rad=math.radians(beta_deg))
    res = run_active_deorbit(None, env, init, replace(fsw, step_s=0.1), seed=1,
                             max_days=seconds / 86400, trace_steps=seconds)
    conv = res.trace[:, TRACE_COLS.index("converged")]
    return float(np.argmax(conv)) if conv.any() else None


def convergence_bounds(runs=300, duration_s=1000.0, seed=1, log=print) -> list[dict]:
    """The CONVERGED trade-off rows (module doc) over one campaign's readings."""
    from bench.studies import mc_kernels as K
    from firmware_sim import step

    base = mc.MonteCarloConfig(runs=runs, duration_s=duration_s, seed=seed)
    out = mc.simulate_runs(base, range(runs))
    truth, meas = out["truth"], out["meas"]
    rows = []
    for a_deg, r, v, f in BOUNDS:
        fsw = FSWConfig(angle_sigma_max_rad=math.radians(a_deg), rate_sigma_max_rad_s=r,
                        v_tilde_sigma_max=v, converged_exit_factor=f)
        cfg = step.make_config(fsw)
        est, nis = np.zeros_like(truth), np.zeros(truth.shape[:2])
        flags = np.zeros(truth.shape[:2] + (K.N_FLAGS,), dtype=np.int64)
        for i in range(runs):
            K.fsw_over_inputs(step.new_state(cfg), cfg, meas[i], est[i], nis[i], flags[i])
        err = _errors({"truth": truth, "est": est})
        conv = flags[..., K.F_CONVERGED].astype(bool)
        d = S.declared_convergence(err, conv, base.skip_s)
        w0 = fsw.omega0_resolved_rad_s
        dv = np.abs(_v_tilde(est, w0) - _v_tilde(truth, w0))[conv]
        rows.append({"angle_sigma_max_deg": a_deg, "rate_sigma_max_rad_s": r,
                     "v_tilde_sigma_max": v, "converged_exit_factor": f, **{k: d[k] for k in (
                         "median", "p95", "max", "within_60_s", "false_samples", "false_runs")},
                     "declared_samples": int(conv.sum()),
                     "max_v_tilde_error": float(dv.max()) if dv.size else None,
                     **{f"{n}_start_s": _scenario_start_s(fsw, a, b) for n, a, b in SCENARIOS}})
        log(f"sensitivity: bounds {a_deg:g} deg, {r:g} rad/s, {v:g}: done")
    return rows


def bounds_table(rows) -> str:
    """Markdown table of :func:`convergence_bounds`."""
    lines = ["| angle 1σ, rate 1σ, Ṽ 1σ bounds, exit factor | declared median / p95 / max (s) "
             "| within 60 s | outside the band while declared | max Ṽ error while declared "
             "| active / demo start (s) |", "|---|---|---|---|---|---|"]
    for r in rows:
        v = "–" if r["v_tilde_sigma_max"] >= 1e3 else f"{r['v_tilde_sigma_max']:g}"
        lines.append(f"| {r['angle_sigma_max_deg']:g}°, {r['rate_sigma_max_rad_s']:g} rad/s, "
                     f"{v}, {r['converged_exit_factor']:g} | {r['median']:.0f} / "
                     f"{r['p95']:.0f} / {r['max']:.0f} | "
                     f"{r['within_60_s']} | {r['false_samples']} of "
                     f"{r['declared_samples']} samples "
                     f"({r['false_samples'] / max(r['declared_samples'], 1):.1e}), "
                     f"{r['false_runs']} runs "
                     f"| {r['max_v_tilde_error']:.3f} | {r['active_start_s']:.0f} / "
                     f"{r['demo_start_s']:.0f} |")
    return "\n".join(lines)


def table(rows) -> str:
    """Markdown table of the rows: the rate 1-sigma (deg/s) with its ratio to Table 1, and the
    ratios of the angle 1-sigma for the same statistic."""
    p = S.PAPER_TABLE1
    lines = ["| group | statistic | alpha_rate 1-sigma (deg/s) | ratio | beta_rate 1-sigma "
             "(deg/s) | ratio | alpha, beta 1-sigma ratios |", "|---|---|---|---|---|---|---|",
             f"| paper | Table 1 | {p['alpha_rate']['sigma_error']:.2e} | 1 | "
             f"{p['beta_rate']['sigma_error']:.2e} | 1 | 1, 1 |"]
    for r in rows:
        def f(k):
            return f"{r[k]:.2e}" if r[k] is not None else "-"

        def g(k):
            return f"{r[k]:.3g}" if r[k] is not None else "-"
        lines.append(f"| {r['group']} | {r['statistic']} | {f('alpha_rate')} | "
                     f"{g('alpha_rate_ratio')} | {f('beta_rate')} | {g('beta_rate_ratio')} | "
                     f"{g('alpha_ratio')}, {g('beta_ratio')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = study_parser(__doc__)
    ap.add_argument("--convergence", action="store_true",
                    help="the converged bounds' trade-off instead of the rate-sigma table")
    args = ap.parse_args(argv)
    if args.convergence:
        rows = convergence_bounds(args.runs, args.duration, args.seed, progress)
        print(json.dumps(rows) if args.json else bounds_table(rows))
    else:
        rows = study(args.runs, args.duration, args.seed, progress)
        print(json.dumps(rows) if args.json else table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
