"""Paper Table 1: Monte Carlo study of the libration EKF (Sec. V, "EKF Performance").

Each run puts the system at a random position on the 650 km, 65 deg circular orbit with random
initial libration angles and rates (amplitudes <= 30 deg, enforced through Vtilde), integrates
the TRUTH with the bench's plant (gravity gradient, ED torque with the OML current, IGRF
order 10, J2 orbit), samples both TAMs at 1 Hz with 50 nT (1 sigma) white noise, and runs the
flight software's EKF (firmware_sim, the same compiled code as edt-fsw) from x0 = 0 with the
paper's tuning (RK4 at 0.005 s, Q = 1e-12 I, (P0-)^-1 = 1e-8 I).  The headline statistics
pool the errors (angles wrapped to +-180 deg) of every run from t = max(--skip, that run's own
convergence time); "all_after_skip" pools every run from --skip (docs/estimator.md compares
both with Table 1).  Run i always uses SeedSequence(seed).spawn(runs)[i]: results do not depend on the
local/Dask partition.

examples:
  edt-bench montecarlo --runs 300 --duration 1000 --seed 1 --json     the paper's study
  edt-bench montecarlo --estimator paper --json                        ... with the paper's start
  edt-bench montecarlo --runs 20 --duration 300                        a quick look (table)
  edt-bench montecarlo --runs 0 --plot runs/ekf                        Figs. 7-10 only
  edt-bench montecarlo --runs 300 --scheduler tcp://10.0.0.5:8786     on a Dask cluster
  edt-bench montecarlo --runs 300 --workers 2                          on a local Dask cluster
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from bench.errors import BenchError


def _campaign_options() -> dict:
    """MonteCarloConfig field -> its option (the defaults shown are MonteCarloConfig's)."""
    from firmware_sim.options import FieldOption

    def num(field, flag, kind, unit, text):
        return FieldOption(field, flag, text, {"type": kind, "metavar": unit},
                           show_default="{:g}".format)
    return {o.field: o for o in (
        num("runs", "--runs", int, "N", "number of runs (default {default}; 0 with --plot: "
            "figures only)"),
        num("duration_s", "--duration", float, "S", "simulated time per run, s (default "
            "{default})"),
        num("skip_s", "--skip", float, "S", "statistics use the samples with t >= S seconds "
            "(default {default}: after the filter's self-initialisation)"),
        num("amp_max_deg", "--amp-max-deg", float, "DEG", "libration amplitude bound of the "
            "initial states, deg (default {default})"),
        num("sigma_tam_nt", "--sigma-nt", float, "NT", "TAM white noise, 1 sigma per axis, nT, "
            "of the truth and of the FSW's noise model (default {default})"),
        num("truth_step_s", "--truth-step-s", float, "S", "RK4 step of the plant truth, s "
            "(default {default}; must divide 1 s; libration and orbit periods are ~3000 and "
            "~5900 s)"),
    )}


HELP = "paper Table 1: EKF Monte Carlo (300 runs x 1000 s, TAMs at 1 Hz, 50 nT), Figs. 7-10"


def add_arguments(parser) -> None:
    from firmware_sim.options import add_field_arguments, add_fsw_arguments

    from bench import options as opt
    from bench.studies.montecarlo import MonteCarloConfig

    defaults = MonteCarloConfig()
    add_field_arguments(parser, _campaign_options(), defaults, keep_defaults=True,
                        what="campaign option")
    opt.add_seed_argument(parser, "the campaign: run i draws from SeedSequence(N).spawn(runs)[i]",
                          default=defaults.seed)
    add_fsw_arguments(parser, ["step_s", "phi", "estimator", "q", "update_iterations"],
                      title="the flight software's estimator (edt-fsw's options)")
    opt.add_density_argument(parser, "--ne-m3", "of the truth's OML current")
    opt.add_plot_argument(parser, "Figs. 7-10 (one run: alpha = 2 deg, beta = 5 deg, rates 0)",
                          folder=True)
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                        help="run the chunks of runs on this Dask scheduler (default: local)")
    parser.add_argument("--workers", type=int, default=0, metavar="N",
                        help="run on a local Dask cluster of N thread workers (default 0: no "
                        "Dask, numba threads over the runs)")
    parser.add_argument("--chunk-runs", type=int, default=0, metavar="N",
                        help="runs per Dask task (default: runs / (4 x workers))")
    opt.add_json_argument(parser, "the statistics")


def _config(args):
    from bench.studies.montecarlo import MonteCarloConfig
    from firmware_sim.config import ConfigError, FSWConfig
    from firmware_sim.options import fsw_overrides, given_fields

    try:
        fsw = FSWConfig(**fsw_overrides(args), sigma_tam_sc_nt=args.sigma_tam_nt,
                        sigma_tam_tet_nt=args.sigma_tam_nt).validate("montecarlo")
    except ConfigError as exc:
        raise BenchError(str(exc)) from None
    campaign = given_fields(args, _campaign_options())
    return MonteCarloConfig(**{**campaign, "runs": max(args.runs, 1)}, seed=args.seed,
                            ne_m3=args.ne_m3, fsw=fsw).validate()


def run(args) -> int:
    from bench.studies import montecarlo as mc
    from bench.studies.mc_plots import plot_typical_run

    if args.runs < 0 or (args.runs == 0 and not args.plot):
        raise BenchError("--runs must be >= 1 (or 0 together with --plot)")
    if args.workers < 0:
        raise BenchError(f"--workers must be >= 0 (got {args.workers})")
    cfg = _config(args)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    result = {}
    if args.runs > 0:
        log(f"montecarlo: {cfg.runs} runs x {cfg.duration_s:g} s, {cfg.fsw.estimator} "
            f"estimator, EKF step {cfg.fsw.step_s} s "
            f"(first call compiles numba kernels: up to ~1-2 min, cached in __pycache__)")
        result = mc.run_campaign(cfg, scheduler=args.scheduler, workers=args.workers or None,
                                 chunk_runs=args.chunk_runs or None, log=log)
    if args.plot:
        files = plot_typical_run(cfg, Path(args.plot))
        result["plots"] = [str(f) for f in files]
        log("montecarlo: wrote " + ", ".join(result["plots"]))
    if args.json:
        print(json.dumps(_clean(result), allow_nan=False, default=_jsonable))
    else:
        if args.runs > 0:
            _print_text(result, mc)
        for f in result.get("plots", []):
            print(f"wrote {f}")
    return 0


def _print_text(result, mc) -> None:
    print(mc.compare_table(result))
    c, d, b = result["convergence"], result["declared_convergence"], result["crlb_reference"]
    print(f"runs {result['runs']} ({result['estimator']} estimator), wall {result['wall_s']:.1f} s "
          f"({result['executed']}); NIS mean {result['nis_mean']:.2f}, median "
          f"{result['nis_median']:.2f} (3 and 2.37 if consistent)")
    print(f"convergence (truth: errors < 0.3 deg, 0.01 deg/s for good): median {c['median']} s, "
          f"p95 {c['p95']} s, max {c['max']} s, within 20 s {c['within_20_s']}, within 60 s "
          f"{c['within_60_s']}, never {c['unconverged_runs']}")
    print(f"declared (FSW CONVERGED): median {d['median']} s, p95 {d['p95']} s, max {d['max']} s, "
          f"within 60 s {d['within_60_s']}, never {d['never']}; raised while the truth was "
          f"outside the band: {d['false_samples']} samples in {d['false_runs']} runs")
    print(f"Cramer-Rao floor of the truth criterion: median {b['median']} s, p95 {b['p95']} s, "
          f"max {b['max']} s, beyond 60 s in {b['beyond_60_s']} runs")
    s = result["converged_subset"]
    print("selected with the truth (converged_subset, secondary): 1-sigma " + ", ".join(
        f"{k} {s[k]['sigma_error']:.2e}" for k in mc.STATES))
    print(result["statistics"])


def _clean(o):
    """NaN/inf -> None (JSON has no NaN), recursively."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _jsonable(o):
    if hasattr(o, "item"):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)
