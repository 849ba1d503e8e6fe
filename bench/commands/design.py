"""Tether system design of the paper's Sec. II: lengths, masses, C_M, C_ED, Eq. 12, Eq. 14'.

Prints, for the basic (1 km single copper strand) or optimized (1 km double strand + Kevlar)
configuration: total / Kevlar length, masses, C_M and C_ED from the cathode (as fractions of
the copper length L), the ED-force arm, the dumbbell moment of inertia, the Eq. 14' Kevlar
length, the Eq. 12 deorbit estimate of the basic configuration, and the electrodynamics at
the paper's conditions (E_m = 60 V/km, B = 30 uT perpendicular to the tether): l = L/L*, L*,
I*, the mean current I_m of Eq. 6 (short tether) and of the exact OML solution, and the
force F_ED = I_m L B — at the paper's n_e = 5e11 m^-3 and at the realistic 650 km median
4e10 m^-3 (PyIRI, F10.7 = 150).

examples:
  edt-bench design                         optimized configuration, table
  edt-bench design --config basic --json   basic configuration, one JSON object
  edt-bench design --kevlar eq14p          Kevlar length from the Eq. 14' root (2.47 km)
  edt-bench design --cathode-drop-v 10     with a 10 V hollow-cathode drop
  edt-bench design --plot oml.png          current and bias profiles along the tether
"""
from __future__ import annotations

import json
import math

from bench import options as opt
from bench.errors import BenchError
from bench.plots import finish_figure

HELP = "paper Sec. II: C_M, C_ED, Kevlar length (Eq. 14'), Eq. 12, OML current and force"

NE_PAPER_M3 = opt.NE_PAPER_M3
NE_REALISTIC_M3 = 4e10
EQ12_BASIC = {"mass_kg": 31.0, "length_m": 1000.0, "current_a": 0.065, "inclination_deg": 65.0,
              "alt1_km": 650.0, "alt2_km": 200.0, "r_earth_km": 6378.0}


def add_arguments(parser) -> None:
    parser.add_argument("--config", choices=("basic", "optimized"), default="optimized",
                        help="basic: 1 km single strand, no Kevlar; optimized: 1 km double "
                        "strand + Kevlar (default optimized)")
    parser.add_argument("--kevlar", choices=("paper", "eq14p"), default="paper",
                        help="optimized only: 'paper' = the simulated 1.4 km (L' = 2.4 km), "
                        "'eq14p' = the Eq. 14' root (default paper)")
    parser.add_argument("--e-m-v-km", type=float, default=60.0, metavar="V_PER_KM",
                        help="motional field along the tether, V/km (default 60, Eq. 5)")
    parser.add_argument("--b-ut", type=float, default=30.0, metavar="UT",
                        help="magnetic field perpendicular to the tether for F_ED, uT "
                        "(default 30)")
    opt.add_density_argument(parser, "--ne-m3", "of the 'paper' case; the realistic 4e10 is "
                             "always shown too")
    opt.add_cathode_argument(parser)
    opt.add_plot_argument(parser, "the current profile I(x) (exact and Eq. 4) and the bias "
                          "profile at both densities")
    opt.add_json_argument(parser, "the design's figures")


def _electrodynamics(system, e_m_v_m, n_e_m3, b_t):
    from bench.plant import oml

    l_star, i_star = oml.characteristic_scales(e_m_v_m, n_e_m3, system.wire_radius_m,
                                               system.sigma_s_m)
    L = system.copper_length_m
    l = L / l_star
    i0_s, im_s, _ = oml.short_tether(l)
    n = system.n_strands
    i_cath, i_mean, c_ed, phi_a = system.current(e_m_v_m, n_e_m3)
    return {
        "n_e_m3": n_e_m3,
        "l": l,
        "L_star_km": l_star / 1e3,
        "I_star_a": i_star,
        "i0_short": i0_s,
        "I_m_short_a": n * im_s * i_star,
        "I_m_exact_a": i_mean,
        "I_cathode_exact_a": i_cath,
        "c_ed_exact_over_L": c_ed / L if i_mean > 0 else None,
        "phi_a": phi_a,
        "total_length_balanced_exact_km": (
            system.balanced_total_length_m(c_ed) / 1e3 if i_mean > 0 else None),
        "F_ED_short_mN": 1e3 * n * im_s * i_star * L * b_t,
        "F_ED_exact_mN": 1e3 * i_mean * L * b_t,
    }


def _system(args):
    """The TetherSystem of ``--config``/``--kevlar``/``--cathode-drop-v`` (checked inputs)."""
    from dataclasses import replace

    from bench.plant import design

    for name in ("e_m_v_km", "b_ut", "ne_m3"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise BenchError(f"--{name.replace('_', '-')} must be > 0 (got {v})")
    if not (math.isfinite(args.cathode_drop_v) and args.cathode_drop_v >= 0):
        raise BenchError(f"--cathode-drop-v must be >= 0 V (got {args.cathode_drop_v})")
    if args.config == "basic":
        system = design.TetherSystem.basic()
    else:
        system = design.TetherSystem.optimized(args.kevlar)
    return replace(system, cathode_drop_v=args.cathode_drop_v)


def _eq12_figures(system, paper_ed, real_ed) -> dict:
    """Eq. 12's deorbit days: the paper's basic system (two coefficients) and this one."""
    from bench.plant import design
    from bench.plant.constants import INCLINATION_RAD

    q = EQ12_BASIC
    re = q["r_earth_km"] * 1e3
    a1, a2 = re + q["alt1_km"] * 1e3, re + q["alt2_km"] * 1e3
    inc = math.radians(q["inclination_deg"])
    coeff_dip = design.eq12_coefficient_dipole()
    eq12_system = {}
    for key, ed in (("paper_ne", paper_ed), ("realistic_ne", real_ed)):
        im = ed["I_m_exact_a"]
        eq12_system[key] = (design.deorbit_days_eq12(system.total_mass_kg,
                                                     system.copper_length_m, im,
                                                     INCLINATION_RAD, a1, a2)
                            if im > 0 else None)
    return {
        "eq12_deorbit_days_basic": design.deorbit_days_eq12(
            q["mass_kg"], q["length_m"], q["current_a"], inc, a1, a2),
        "eq12_deorbit_days_basic_dipole_coeff": design.deorbit_days_eq12(
            q["mass_kg"], q["length_m"], q["current_a"], inc, a1, a2, coeff=coeff_dip),
        "eq12_coefficient_paper": design.EQ12_COEFF_PAPER,
        "eq12_coefficient_dipole": coeff_dip,
        "eq12_inputs_basic": q,
        "eq12_deorbit_days_this_config": eq12_system,
    }


def compute(args) -> dict:
    from bench.plant import design

    system = _system(args)
    e_m = args.e_m_v_km * 1e-3
    b_t = args.b_ut * 1e-6
    paper_ed = _electrodynamics(system, e_m, args.ne_m3, b_t)
    real_ed = _electrodynamics(system, e_m, NE_REALISTIC_M3, b_t)
    lp_paper = design.kevlar_length_eq14p(25.0, 3.5, 0.4e-3, design.paper_strand_mass_kg(),
                                          1000.0)
    return {
        "config": args.config,
        "kevlar_choice": args.kevlar if args.config == "optimized" else None,
        **system.summary(),
        "c_m_m": system.c_m_m,
        "c_ed_short_m": system.c_ed_short_m,
        "kevlar_length_eq14p_km": lp_paper / 1e3 - 1.0,
        "total_length_eq14p_km": lp_paper / 1e3,
        "total_length_eq14p_paper_printed_km": 2.4,
        **_eq12_figures(system, paper_ed, real_ed),
        "conditions": {"e_m_v_km": args.e_m_v_km, "b_ut": args.b_ut,
                       "cathode_drop_v": args.cathode_drop_v},
        "paper_ne": paper_ed,
        "realistic_ne": real_ed,
        # flat copies of the paper-condition figures
        **{k: paper_ed[k] for k in ("l", "L_star_km", "I_star_a", "I_m_short_a", "I_m_exact_a",
                                    "F_ED_short_mN", "F_ED_exact_mN")},
        "paper_values": {"l": 0.2, "I_m_a": 0.065, "F_ED_mN": 0.85, "c_m_over_L_basic": 0.15,
                         "total_length_eq14p_km": 2.4, "eq12_deorbit_months_basic": 4},
    }


def _table(out: dict) -> str:
    rows = [
        ("configuration", f"{out['config']}"
         + (f" (Kevlar: {out['kevlar_choice']})" if out["kevlar_choice"] else ""), ""),
        ("copper strands x length", f"{out['n_strands']} x {out['copper_length_km']:.3f}", "km"),
        ("Kevlar length", f"{out['kevlar_length_km']:.3f}", "km"),
        ("total length L'", f"{out['total_length_km']:.3f}", "km"),
        ("copper / Kevlar / total mass", f"{out['copper_mass_kg']:.3f} / "
         f"{out['kevlar_mass_kg']:.3f} / {out['total_mass_kg']:.3f}", "kg"),
        ("C_M / L (Eq. 11/13)", f"{out['c_m_over_L']:.4f}", "from cathode"),
        ("C_ED / L short tether (Eq. 10)", f"{out['c_ed_over_L']:.4f}", "5/14"),
        ("arm (C_ED - C_M) / L", f"{out['d_ed_over_L']:.4f}", ""),
        ("dumbbell J about C_M", f"{out['inertia_kg_m2']:.4g}", "kg m^2"),
        ("Eq. 14' root L' (paper masses)", f"{out['total_length_eq14p_km']:.3f}",
         "km (paper prints 2.4)"),
        ("Eq. 12 basic, coeff 5e-10", f"{out['eq12_deorbit_days_basic']:.1f}",
         "days (paper: ~4 months)"),
        ("Eq. 12 basic, dipole coeff", f"{out['eq12_deorbit_days_basic_dipole_coeff']:.1f}",
         f"days (coeff {out['eq12_coefficient_dipole']:.3e})"),
    ]
    for key, label in (("paper_ne", "paper"), ("realistic_ne", "realistic")):
        ed = out[key]
        rows += [
            (f"--- n_e = {ed['n_e_m3']:.2g} m^-3 ({label})", "", ""),
            ("l = L/L*", f"{ed['l']:.4f}",
             "paper prints 0.2 (Eq. 1 gives 0.44)" if key == "paper_ne" else ""),
            ("L*, I*", f"{ed['L_star_km']:.3f} km, {ed['I_star_a']:.4f} A", "per strand"),
            ("I_m short (Eq. 6) / exact", f"{1e3 * ed['I_m_short_a']:.2f} / "
             f"{1e3 * ed['I_m_exact_a']:.2f}", "mA, all strands"),
            ("I(0) exact", f"{1e3 * ed['I_cathode_exact_a']:.2f}", "mA"),
            ("C_ED / L exact", "-" if ed["c_ed_exact_over_L"] is None
             else f"{ed['c_ed_exact_over_L']:.4f}", ""),
            ("F_ED short / exact", f"{ed['F_ED_short_mN']:.3f} / {ed['F_ED_exact_mN']:.3f}",
             "mN"),
        ]
        d = out["eq12_deorbit_days_this_config"][key]
        rows.append(("Eq. 12 this config, exact I_m", "-" if d is None else f"{d:.1f}",
                     "days"))
        bl = ed["total_length_balanced_exact_km"]
        rows.append(("L' putting C_M on exact C_ED", "-" if bl is None else f"{bl:.3f}", "km"))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    c = out["conditions"]
    head = (f"E_m = {c['e_m_v_km']:g} V/km, B = {c['b_ut']:g} uT, cathode drop "
            f"{c['cathode_drop_v']:g} V")
    return "\n".join([head] + [f"{a:<{w0}}  {b:>{w1}}  {u}" for a, b, u in rows])


def _plot(path, args, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from bench.plant import oml

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 7.5), sharex=True)
    drop = args.cathode_drop_v
    for key, color in (("paper_ne", "C0"), ("realistic_ne", "C1")):
        ed = out[key]
        l = ed["l"]
        l_star_m = ed["L_star_km"] * 1e3
        phi_c = -drop / (args.e_m_v_km * 1e-3 * l_star_m)
        xi, i, phi = oml.current_profile(l, phi_c)
        n = out["n_strands"]
        x_km = xi * l_star_m / 1e3
        lab = f"n_e = {ed['n_e_m3']:.2g} m^-3 (l = {l:.3f})"
        ax1.plot(x_km, 1e3 * n * ed["I_star_a"] * i, color=color, label=lab + ", exact")
        xs = np.linspace(0, l, 200)
        ax1.plot(xs * l_star_m / 1e3, 1e3 * n * ed["I_star_a"] * oml.short_tether_current(xs, l),
                 color=color, ls="--", label="Eq. 4 (short tether)")
        ax2.plot(x_km, phi * args.e_m_v_km * l_star_m / 1e3, color=color, label=lab)
        if ed["c_ed_exact_over_L"] is not None:
            ax1.axvline(ed["c_ed_exact_over_L"] * out["copper_length_km"], color=color, lw=0.8,
                        ls=":")
    ax1.axvline(out["c_m_over_L"] * out["copper_length_km"], color="k", lw=0.8,
                label="C_M (dotted: C_ED)")
    ax1.set_ylabel(f"current I(x) [mA], {out['n_strands']} strand(s)")
    ax1.set_title(f"bare-tether OML current, E_m = {args.e_m_v_km:g} V/km, "
                  f"cathode drop {drop:g} V")
    ax2.set_ylabel("bias Phi(x) [V]")
    ax2.set_xlabel("x from the cathode [km]")
    finish_figure(fig, (ax1, ax2), path, legend_fontsize=7)


def run(args) -> int:
    import sys

    try:
        out = compute(args)
    except ValueError as exc:
        raise BenchError(str(exc)) from None
    if args.plot:
        _plot(args.plot, args, out)
        out["plot"] = args.plot
        print(f"wrote {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps(out))
    else:
        print(_table(out))
    return 0
