"""Passive tether deployment of the paper's Sec. III (Eq. 15, Figs. 2-3).

The ballast (with the spool) is spring-ejected from the spacecraft along +r at v0 on a
circular orbit (300 km by default); both masses move under the Clohessy-Wiltshire gravity
gradient and Coriolis forces; the massless tether pays out freely for the first 100 m and
then against the spool friction f = 0.05 kg/s x deployment rate (Eq. 15), until the full
length (2.4 km, the optimized system's L') is out. RK4, fixed step.

Reports the deployment time (ejection to full length), the final and maximum deployment
rate, the in-plane libration angle at the end (alpha > 0 leads along the velocity), and a
sweep over the paper's v0 = 1.5, 2, 2.5, 3 m/s. The paper claims 105-135 min and a final rate
< 0.5 m/s; this model gives longer times (see docs/physics_electrodynamics.md for why).

examples:
  edt-bench deploy                              v0 = 2 m/s, table
  edt-bench deploy --v0 2.0 --json              one JSON object
  edt-bench deploy --plot deploy.png            Figs. 2-3 for v0 = 1.5, 2, 2.5, 3 m/s
  edt-bench deploy --v0 3 --plot d.png          the figures for the given v0 only
  edt-bench deploy --ballast-kg 9.13            ejected body = ballast + whole tether
"""
from __future__ import annotations

import json
import math
import sys

from bench import options as opt
from bench.errors import BenchError
from bench.plots import finish_figure

HELP = "paper Sec. III: passive deployment time and rate (Eq. 15, Figs. 2-3)"


def add_arguments(parser) -> None:
    from bench.plant import deployment as dep
    from bench.plant.constants import M_BALLAST_KG, M_SPACECRAFT_KG

    parser.add_argument("--v0", type=float, default=None, metavar="M_S",
                        help="spring ejection speed along +r, m/s (default 2.0; with --plot "
                        "and no --v0 the paper's 1.5, 2, 2.5, 3 are plotted)")
    parser.add_argument("--altitude-km", type=float, default=dep.ALTITUDE_M / 1e3,
                        metavar="KM", help="circular orbit altitude, km (default 300)")
    parser.add_argument("--length-km", type=float, default=dep.FULL_LENGTH_M / 1e3,
                        metavar="KM", help="full tether length, km (default 2.4 = L' of the "
                        "optimized system)")
    parser.add_argument("--spacecraft-kg", type=float, default=M_SPACECRAFT_KG, metavar="KG",
                        help=f"spacecraft mass, kg (default {M_SPACECRAFT_KG:g})")
    parser.add_argument("--ballast-kg", type=float, default=M_BALLAST_KG, metavar="KG",
                        help=f"ejected ballast+spool mass, kg (default {M_BALLAST_KG:g}; the "
                        "tether itself is massless in this model)")
    parser.add_argument("--friction-kg-s", type=float, default=dep.FRICTION_KG_S,
                        metavar="KG_S", help="spool friction coefficient of Eq. 15, kg/s "
                        "(default 0.05)")
    parser.add_argument("--free-length-m", type=float, default=dep.FREE_LENGTH_M,
                        metavar="M", help="friction-free initial length, m (default 100)")
    opt.add_rk4_step_argument(parser, default_s=0.25, max_s=10.0,
                              why="the spool friction acts on a ~60 s time scale")
    parser.add_argument("--t-max-h", type=float, default=6.0, metavar="H",
                        help="give up after this simulated time, h (default 6)")
    opt.add_plot_argument(parser, "the paper's Fig. 2 (length vs time) and Fig. 3 (rate vs "
                          "time)")
    opt.add_json_argument(parser, "the deployment's figures")


def _run_one(args, v0):
    from bench.plant import deployment as dep

    try:
        return dep.simulate_deployment(
            v0_m_s=v0, altitude_m=args.altitude_km * 1e3, length_m=args.length_km * 1e3,
            m_s_kg=args.spacecraft_kg, m_b_kg=args.ballast_kg,
            friction_kg_s=args.friction_kg_s, free_length_m=args.free_length_m,
            dt_s=args.dt_s, t_max_s=args.t_max_h * 3600.0)
    except ValueError as exc:
        raise BenchError(f"deploy: {exc}") from None


def _plot(path, results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 7.5), sharex=True)
    for r in results:
        lab = f"v0 = {r.v0_m_s:g} m/s"
        ax1.plot(r.t_s / 60.0, r.length_m / 1e3, label=lab)
        ax2.plot(r.t_s / 60.0, r.rate_m_s, label=lab)
    ax1.set_ylabel("deployed length d_t [km]")
    ax1.set_title("Fig. 2: tether length vs time (Sec. III model)")
    ax2.set_ylabel("deployment rate d_t' [m/s]")
    ax2.set_xlabel("time since ejection [min]")
    ax2.set_title("Fig. 3: deployment rate vs time")
    ax2.axhline(0.5, color="k", lw=0.8, ls="--", label="0.5 m/s limit")
    finish_figure(fig, (ax1, ax2), path, legend_fontsize=8)


def run(args) -> int:
    from bench.plant import deployment as dep

    for name in ("altitude_km", "t_max_h"):
        if not math.isfinite(getattr(args, name)):
            raise BenchError(f"--{name.replace('_', '-')} must be a finite number")
    if args.v0 is not None and not (math.isfinite(args.v0) and 0 < args.v0 <= 50):
        raise BenchError(f"--v0 must be in (0, 50] m/s (got {args.v0})")
    v0 = 2.0 if args.v0 is None else args.v0
    main = _run_one(args, v0)
    sweep = [main if v == v0 else _run_one(args, v) for v in dep.PAPER_V0_M_S]
    steady = dep.steady_rate_estimate_m_s(args.length_km * 1e3, args.altitude_km * 1e3,
                                          args.spacecraft_kg, args.ballast_kg,
                                          args.friction_kg_s)
    out = {
        **main.summary(),
        "omega0_rad_s": main.omega0_rad_s,
        "inputs": {"altitude_km": args.altitude_km, "length_km": args.length_km,
                   "spacecraft_kg": args.spacecraft_kg, "ballast_kg": args.ballast_kg,
                   "friction_kg_s": args.friction_kg_s, "free_length_m": args.free_length_m,
                   "dt_s": args.dt_s},
        "quasi_static_final_rate_m_s": steady,
        "sweep": [r.summary() for r in sweep],
        "paper": {"deploy_time_min": [105, 135], "final_rate_max_m_s": 0.5},
    }
    if args.plot:
        _plot(args.plot, [main] if args.v0 is not None else sweep)
        out["plot"] = args.plot
        print(f"wrote {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"orbit {args.altitude_km:g} km (omega0 = {main.omega0_rad_s:.4e} rad/s), "
          f"L = {args.length_km:g} km, m_s = {args.spacecraft_kg:g} kg, "
          f"m_b = {args.ballast_kg:g} kg, friction {args.friction_kg_s:g} kg/s after "
          f"{args.free_length_m:g} m")
    print(f"{'v0 [m/s]':>9} {'time [min]':>11} {'final rate':>11} {'max rate':>9} "
          f"{'min rate':>9} {'alpha_end':>10}")
    for r in sweep if v0 in dep.PAPER_V0_M_S else [main] + sweep:
        s = r.summary()
        t = f"{s['deploy_time_min']:.1f}" if r.deployed else "not done"
        print(f"{s['v0_m_s']:>9g} {t:>11} {s['final_rate_m_s']:>9.3f}   "
              f"{s['max_rate_m_s']:>9.3f} {s['min_rate_after_free_m_s']:>9.3f} "
              f"{s['final_alpha_deg']:>8.2f} deg")
    print(f"quasi-static final rate 3 w0^2 m_red L / c = {steady:.3f} m/s; "
          "paper: 105-135 min, final rate < 0.5 m/s")
    return 0
