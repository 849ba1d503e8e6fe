"""The passive deorbit of the paper's Sec. IV: 650 -> 200 km with libration (Figs. 4-5).

Integrates orbit (two-body + J2 + ED force), tether libration (rigid dumbbell, gravity-gradient
and ED torques, not orbit-averaged), IGRF-14 order 10, the ionosphere (PyIRI daily grid for the
epoch's day and F10.7, cached in .cache/ionosphere/, or a constant n_e) and the exact OML
bare-tether current, with fixed-step RK4 (default 20 s). It stops when the altitude averaged
over one orbit (|r| - R_E) reaches the end altitude.

Reported (--json, one object on stdout): deorbit_days, max_abs_alpha_deg, max_abs_beta_deg,
mean_current_ma (time mean of the along-tether mean current I_m), mean_cathode_current_ma,
harmonic_mean_current_ma (per one-orbit block, weighted by the decay of a^{5/2}) with
eq12_days_with_harmonic_current and eq12_days_with_time_mean_current (Eq. 12, the paper's
constant-current estimate, with those currents), inclination_drift_deg, fraction_em_nonpositive
(time with no current because E_m <= 0), first_below_end_days (first perigee pass below
the end altitude) and eccentricity_end, wall_s, sim_real_ratio, and the resolved config.
Progress goes to stderr.

--control active closes the loop offline: the flight software's EKF on the simulated TAMs
(never the truth) and its Sec. V switch law decide the circuit every 1 s. The default engine
(compiled, bench/studies/active_deorbit.py) runs plant, sensors and the FSW step in numba
chunks (the same firmware_sim step edt-fsw runs; ~3 min of CPU for 650 -> 200 km, the wall
time grows with the machine's load);
--active-engine python steps the Plant object from Python and calls FlightSoftware.cycle
(hours for a full run; for cross-checks). The JSON adds switch_open_fraction, fsw_reasons
(cycle counts by reason code), fsw_filter_resets, fsw_step_s and engine.

examples:
  edt-bench deorbit --json                               F10.7 = 150, PyIRI, 2 strands
  edt-bench deorbit --f107 78 --out runs/deorbit78       Figs. 4-5 + series in runs/deorbit78
  edt-bench deorbit --ionosphere constant --ne-scale 1   the paper's n_e = 5e11 m^-3
  edt-bench deorbit --strands 1 --cathode-drop-v 20 --json
  edt-bench deorbit --control active --v-tilde-threshold 0.005 --json   the law acting
"""
from __future__ import annotations

import json
import math
import sys
import time
from datetime import datetime
from pathlib import Path

from bench import options as opt
from bench.errors import BenchError
from bench.plots import finish_figure

#: The EKF's RK4 step of --control active (bench.studies.active_deorbit.OFFLINE_STEP_S; a
#: test keeps them equal): 0.1 s, not the paper's 0.005 s, to fly a 121-day deorbit.
ACTIVE_FSW_STEP_S = 0.1

HELP = "passive deorbit 650 -> 200 km with libration (paper Sec. IV, Figs. 4-5)"


def add_arguments(parser) -> None:
    """The options, in the groups --help prints: environment, tether system, run, output."""
    _environment_arguments(parser)
    _run_arguments(parser)
    _output_arguments(parser)


def _environment_arguments(parser) -> None:
    env = parser.add_argument_group("environment")
    opt.add_f107_argument(env)
    env.add_argument("--ionosphere", choices=("pyiri", "constant"), default="pyiri",
                     help="n_e model: PyIRI daily grid for the epoch's day (cached; default) or "
                     "a constant (--ne-constant-m3)")
    env.add_argument("--ne-scale", type=float, default=1.0, metavar="X",
                     help="multiply n_e by X (sensitivity runs; default 1)")
    opt.add_density_argument(env, "--ne-constant-m3", "of --ionosphere constant")
    opt.add_epoch_argument(env)
    env.add_argument("--igrf-degree", type=int, default=10, metavar="N",
                     help="IGRF truncation degree 1..13 (default 10, the paper's)")


def _run_arguments(parser) -> None:
    from firmware_sim.options import add_fsw_arguments

    sysg = parser.add_argument_group("tether system (optimized: 1 km Cu + 1.4 km Kevlar)")
    sysg.add_argument("--strands", type=int, choices=(1, 2), default=2,
                      help="copper strands (default 2, the optimized configuration)")
    opt.add_cathode_argument(sysg)
    run = parser.add_argument_group("run")
    run.add_argument("--control", choices=("passive", "active"), default="passive",
                     help="passive: current always on (Sec. IV); active: the Sec. V switch "
                     "law of the flight software (EKF on the simulated TAMs, 1 s steps)")
    add_fsw_arguments(parser, ["step_s", "v_tilde_threshold", "estimator"],
                      defaults={"step_s": ACTIVE_FSW_STEP_S}, flags={"step_s": "--fsw-step-s"},
                      title="flight software of --control active (edt-fsw's options)",
                      help_prefix="with --control active: ")
    run.add_argument("--active-engine", choices=("compiled", "python"), default="compiled",
                     help="with --control active: compiled (default; numba chunks, the plant's "
                     "field held over each 1 s RK4 step) or python (the Plant object and "
                     "FlightSoftware.cycle from Python, ~100x slower; cross-checks)")
    run.add_argument("--field-per-stage", action="store_true",
                     help="with the compiled engine: re-evaluate the field at every RK4 stage "
                     "as the python engine does (~1.3x slower)")
    opt.add_seed_argument(run, "the sensor noise of --control active (numpy default_rng(N); "
                          "both engines draw the same stream)", default=0)
    _orbit_arguments(run)


def _orbit_arguments(run) -> None:
    run.add_argument("--alt-start-km", type=float, default=650.0, metavar="KM",
                     help="initial circular altitude above R_E (default 650)")
    run.add_argument("--alt-end-km", type=float, default=200.0, metavar="KM",
                     help="stop when the one-orbit mean altitude reaches this (default 200)")
    run.add_argument("--inclination-deg", type=float, default=65.0, metavar="DEG",
                     help="inclination (default 65)")
    opt.add_rk4_step_argument(run, default_s=20.0, max_s=60.0,
                              why="converged, see hil_tests/test_simulator.py")
    run.add_argument("--decimate-s", type=float, default=60.0, metavar="S",
                     help="interval of the stored series (default 60 s)")
    run.add_argument("--max-days", type=float, default=400.0, metavar="D",
                     help="give up after D simulated days (default 400)")


def _output_arguments(parser) -> None:
    out = parser.add_argument_group("output")
    opt.add_json_argument(out, "the summary")
    opt.add_out_argument(out, "fig4_altitude.png, fig5_libration.png, series.npz, series.csv, "
                         "config.json and summary.json", shown="nothing is written")
    out.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _check(args) -> datetime:
    epoch = opt.parse_epoch(args.epoch)
    opt.check_f107(args.f107)
    if not (math.isfinite(args.ne_scale) and args.ne_scale > 0):
        raise BenchError(f"--ne-scale must be > 0 (got {args.ne_scale:g})")
    if not (math.isfinite(args.ne_constant_m3) and args.ne_constant_m3 > 0):
        raise BenchError(f"--ne-constant-m3 must be > 0 m^-3 (got {args.ne_constant_m3:g})")
    if not (math.isfinite(args.dt_s) and 0 < args.dt_s <= 60.0):
        raise BenchError(f"--dt-s must be in (0, 60] s: the libration periods are ~50 min and "
                         f"20 s is converged (got {args.dt_s:g})")
    if not (math.isfinite(args.cathode_drop_v) and args.cathode_drop_v >= 0):
        raise BenchError(f"--cathode-drop-v must be >= 0 V (got {args.cathode_drop_v:g})")
    if not (1 <= args.igrf_degree <= 13):
        raise BenchError(f"--igrf-degree must be 1..13 (got {args.igrf_degree})")
    if not (100.0 <= args.alt_end_km < args.alt_start_km <= 2000.0):
        raise BenchError(f"need 100 <= --alt-end-km < --alt-start-km <= 2000 (got "
                         f"{args.alt_end_km:g} and {args.alt_start_km:g})")
    if not (0.0 <= args.inclination_deg < 90.0):
        raise BenchError(f"--inclination-deg must be in [0, 90) for a deorbit with the cathode "
                         f"at the bottom (got {args.inclination_deg:g})")
    return epoch


def _fsw_config(args):
    """The flight software's configuration of ``--control active`` (BenchError if bad)."""
    from bench.studies.active_deorbit import fsw_config
    from firmware_sim.options import fsw_overrides

    if not (math.isfinite(args.step_s) and 0 < args.step_s <= 1.0):
        raise BenchError(f"--fsw-step-s must be in (0, 1] s (got {args.step_s:g})")
    opt.check_seed(args.seed)
    return fsw_config(**{"orbit_alt_m": args.alt_start_km * 1e3, **fsw_overrides(args)})


class _Progress:
    """A tqdm bar on stderr driven by run_deorbit's progress callback."""

    def __init__(self, enabled):
        self.bar = None
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=1000, file=sys.stderr, unit="‰", leave=False,
                            bar_format="{l_bar}{bar}| {elapsed} {postfix}")
            self.bar.set_description("deorbit")

    def __call__(self, frac, info):
        if self.bar is None:
            return
        self.bar.n = int(frac * 1000)
        self.bar.set_postfix_str(f"day {info['day']:.1f}, {info['alt_km']:.0f} km")

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _plots(out_dir: Path, series, summary, config):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    days = series["t_s"] / 86400.0
    scale = "" if config["ne_scale"] == 1 else f" x{config['ne_scale']:g}"
    title = (f"F10.7 = {config['f107']:g}, {config['ionosphere']}{scale}, "
             f"{config['strands']} strand(s)")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(days, series["alt_m"] / 1e3, lw=1)
    ax.set_xlabel("time (days)")
    ax.set_ylabel("altitude |r| - R_E (km)")
    ax.set_title(f"Fig. 4: altitude vs time ({title}); "
                 f"{summary['deorbit_days'] or float('nan'):.1f} days", fontsize=9)
    finish_figure(fig, (ax,), out_dir / "fig4_altitude.png")
    fig, axs = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    axs[0].plot(days, np.degrees(series["alpha_rad"]), lw=0.5)
    axs[0].set_ylabel("alpha (deg)")
    axs[1].plot(days, np.degrees(series["beta_rad"]), lw=0.5, color="C1")
    axs[1].set_ylabel("beta (deg)")
    axs[1].set_xlabel("time (days)")
    what = ("Fig. 5: libration angles, uncontrolled" if config["control"] == "passive" else
            f"Fig. 11: libration angles, controlled (V~_th = {config['v_tilde_threshold']:g})")
    axs[0].set_title(f"{what} ({title})", fontsize=9)
    finish_figure(fig, axs, out_dir / "fig5_libration.png")


def _write_out(out_dir: Path, result, config):
    import numpy as np

    from bench.plant.deorbit_stats import OUT_COLS

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BenchError(f"--out {out_dir}: cannot create the folder ({exc.strerror})") from None
    s = result.series
    np.savez_compressed(out_dir / "series.npz", **s)
    arr = np.column_stack([s[k] for k in OUT_COLS]) if len(s["t_s"]) else np.zeros((0, len(OUT_COLS)))
    np.savetxt(out_dir / "series.csv", arr, delimiter=",", header=",".join(OUT_COLS),
               comments="", fmt="%.9g")
    (out_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    (out_dir / "summary.json").write_text(json.dumps(result.summary, indent=2,
                                                     default=float) + "\n")
    _plots(out_dir, s, result.summary, config)


def _config(args, epoch, engine) -> dict:
    """The resolved configuration written into the JSON and ``--out DIR/config.json``."""
    config = {
        "f107": args.f107, "ionosphere": args.ionosphere, "ne_scale": args.ne_scale,
        "ne_constant_m3": args.ne_constant_m3 if args.ionosphere == "constant" else None,
        "epoch": epoch.isoformat(), "igrf_degree": args.igrf_degree,
        "strands": args.strands, "cathode_drop_v": args.cathode_drop_v,
        "control": args.control, "alt_start_km": args.alt_start_km,
        "alt_end_km": args.alt_end_km, "inclination_deg": args.inclination_deg,
        "dt_s": args.dt_s if args.control == "passive" else 1.0,
        "decimate_s": args.decimate_s, "max_days": args.max_days,
        "configuration": "optimized (1 km Cu x strands + 1.4 km Kevlar)",
    }
    if args.control == "active":
        fsw = _fsw_config(args)
        config.update({"active_engine": engine, "fsw_step_s": fsw.step_s,
                       "fsw_estimator": fsw.estimator,
                       "v_tilde_threshold": fsw.v_tilde_threshold, "seed": args.seed,
                       "field_per_stage": bool(args.field_per_stage and engine == "compiled")})
    return config


def _setup(args, epoch):
    """(system, environment, initial state) of the run."""
    from bench.plant.parameters import Environment, InitialState, SystemParams

    env = Environment.build(epoch=epoch, f107=args.f107, ionosphere=args.ionosphere,
                            ne_scale=args.ne_scale, ne_m3=args.ne_constant_m3,
                            nmax=args.igrf_degree, progress=not args.no_progress)
    system = SystemParams.from_system(None, n_strands=args.strands,
                                      cathode_drop_v=args.cathode_drop_v)
    init = InitialState(alt_m=args.alt_start_km * 1e3, inc_rad=math.radians(args.inclination_deg))
    return system, env, init


def _warn(summary, config) -> None:
    if summary.get("tumble_day") is not None:
        print(f"warning: V~ reached 3 on day {summary['tumble_day']:.1f}: the tether can tumble "
              "(paper Sec. V)", file=sys.stderr)
    if not summary.get("step_resolves_libration", True):
        print(f"warning: the fastest tether rotation (max V~ {summary['max_v_tilde']:.3g}) is "
              f"not resolved by the {config['dt_s']:g} s step: the rigid-rod result after that "
              "is not converged (use a smaller --dt-s or treat the run as failed)",
              file=sys.stderr)


def run(args) -> int:
    from bench.studies.deorbit import run_deorbit

    epoch = _check(args)
    engine = "passive" if args.control == "passive" else args.active_engine
    config = _config(args, epoch, engine)
    fsw = _fsw_config(args) if args.control == "active" else None
    system, env, init = _setup(args, epoch)
    bar = _Progress(not args.no_progress)
    try:
        result = run_deorbit(engine, system, env, init, fsw=fsw, seed=args.seed,
                             dt_s=args.dt_s, alt_end_m=args.alt_end_km * 1e3,
                             decimate_s=args.decimate_s, max_days=args.max_days, progress=bar,
                             clock=time.perf_counter,
                             field_per_stage=args.field_per_stage and engine == "compiled")
    finally:
        bar.close()
    summary = dict(result.summary)
    summary["config"] = config
    _warn(summary, config)
    if args.out:
        _write_out(Path(args.out), result, config)
        summary["out_dir"] = str(Path(args.out))
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        _print_text(summary, args)
    return 0 if summary["reached"] else 1


def _print_text(summary, args) -> None:
    d = summary["deorbit_days"]
    print(f"deorbit {args.alt_start_km:g} -> {args.alt_end_km:g} km: "
          + (f"{d:.1f} days" if d is not None else
             f"not reached in {summary['simulated_days']:.0f} days"))
    if summary.get("first_below_end_days") is not None:
        print(f"  perigee    first below {args.alt_end_km:g} km on day "
              f"{summary['first_below_end_days']:.1f}; final eccentricity "
              f"{summary['eccentricity_end']:.4f}")
    print(f"  libration  max |alpha| {summary['max_abs_alpha_deg']:.2f} deg, "
          f"max |beta| {summary['max_abs_beta_deg']:.2f} deg, max V~ "
          f"{summary['max_v_tilde']:.3f}")
    print(f"  current    mean I_m {summary['mean_current_ma']:.1f} mA, mean I(0) "
          f"{summary['mean_cathode_current_ma']:.1f} mA, E_m <= 0 "
          f"{100 * summary['fraction_em_nonpositive']:.1f} % of the time")
    if summary["eq12_days_with_harmonic_current"]:
        print(f"  Eq. 12     {summary['eq12_days_with_harmonic_current']:.1f} days with the "
              f"harmonic-mean current {summary['harmonic_mean_current_ma']:.1f} mA")
    if args.control == "active":
        print(f"  control    switch open {100 * summary['switch_open_fraction']:.2f} % of "
              f"{summary['fsw_cycles']} cycles, {summary['fsw_filter_resets']} filter "
              f"resets, reasons {summary['fsw_reasons']} ({summary['engine']} engine)")
    print(f"  orbit      inclination {summary['inclination_start_deg']:.2f} -> "
          f"{summary['inclination_end_deg']:.2f} deg")
    print(f"  wall       {summary['wall_s']:.1f} s ({summary['sim_real_ratio']:.3g}x real "
          "time)")
    if args.out:
        print(f"  wrote      {args.out}/fig4_altitude.png, fig5_libration.png, series.*")
