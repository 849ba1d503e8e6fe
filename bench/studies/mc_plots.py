"""Figs. 7-10 of the paper for its typical run (alpha = 2 deg, beta = 5 deg, rates 0)."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench.errors import BenchError
from bench.plots import save_figure

FIGURES = (  # file, title, columns, what
    ("fig07_angles.png", "Fig. 7: libration angles", (0, 1), "values", "deg"),
    ("fig08_angle_errors.png", "Fig. 8: angle estimation errors", (0, 1), "errors", "deg"),
    ("fig09_rates.png", "Fig. 9: libration rates", (2, 3), "values", "deg/s"),
    ("fig10_rate_errors.png", "Fig. 10: rate estimation errors", (2, 3), "errors", "deg/s"),
)
LABELS = ("alpha", "beta", "alpha rate", "beta rate")


def plot_typical_run(cfg, out_dir, seed: int = 0) -> list:
    """Figs. 7-10 (angles, angle errors, rates, rate errors vs time), one PNG each in
    ``out_dir``; ``cfg`` a MonteCarloConfig (its FSW and sensor noise are used)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bench.studies.montecarlo import MonteCarloConfig, paper_typical_run_inputs, simulate_runs

    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BenchError(f"montecarlo: cannot create the plot folder {out_dir}: {exc}") from None
    one = MonteCarloConfig(**{**asdict(cfg), "runs": 1, "fsw": cfg.fsw})
    out = simulate_runs(one, [0], parallel=False, inputs=[paper_typical_run_inputs(one, seed)])
    t = np.arange(one.n_samples)
    truth, est = np.degrees(out["truth"][0]), np.degrees(out["est"][0])
    err = est - truth
    k0 = int(one.skip_s)
    files = []
    for name, title, cols, what, unit in FIGURES:
        fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for ax, j in zip(axes, cols):
            if what == "errors":
                ax.plot(t, err[:, j], lw=0.8)
                lim = 5 * np.std(err[k0:, j]) if one.n_samples > k0 else 1
                ax.set_ylim(-lim, lim)
                ax.set_ylabel(f"{LABELS[j]} error, {unit}")
            else:
                ax.plot(t, truth[:, j], label="truth (plant)", lw=1.2)
                ax.plot(t, est[:, j], "--", label="EKF estimate", lw=1.0)
                ax.set_ylabel(f"{LABELS[j]}, {unit}")
                ax.legend(loc="best", fontsize=8)
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("time, s")
        fig.suptitle(f"{title} (alpha0 = 2 deg, beta0 = 5 deg, rates 0; TAMs "
                     f"{one.sigma_tam_nt:g} nT at 1 Hz; {one.fsw.estimator} estimator)",
                     fontsize=9)
        fig.tight_layout()
        path = out_dir / name
        save_figure(fig, path, dpi=110)
        files.append(path)
    return files
