"""Make hil_tests/data/igrf_reference.csv: IGRF-14 field values computed by ppigrf 2.1.0.

An independent reference for hil_tests/test_igrf.py that keeps working if ppigrf changes or
is missing. Points: seeded random positions (uniform on the sphere) at 300-700 km above the
IGRF reference radius (6371.2 km), three dates in 2025-2029, degree 13 (full model) and 10
(the paper's truncation), plus two near-pole points.

Run:  .venv/bin/python hil_tests/data/make_igrf_reference.py
"""
from __future__ import annotations

import csv
from datetime import datetime
from pathlib import Path

import numpy as np
import ppigrf
from importlib.metadata import version

OUT = Path(__file__).with_name("igrf_reference.csv")
DATES = [datetime(2025, 6, 1), datetime(2026, 1, 1), datetime(2028, 9, 15, 12)]
N_PER_DATE = 20


def main() -> None:
    rng = np.random.default_rng(20260101)
    rows = []
    for d in DATES:
        theta = np.degrees(np.arccos(rng.uniform(-1.0, 1.0, N_PER_DATE)))
        theta = np.concatenate([theta, [0.01, 179.99]])
        phi = np.concatenate([rng.uniform(-180.0, 180.0, N_PER_DATE), [40.0, -120.0]])
        r_km = 6371.2 + np.concatenate([rng.uniform(300.0, 700.0, N_PER_DATE), [650.0, 650.0]])
        for nmax in (13, 10):
            br, bt, bp = ppigrf.igrf_gc(r_km, theta, phi, d, max_degree=nmax)
            for i in range(r_km.size):
                rows.append([d.isoformat(), nmax, f"{r_km[i]:.6f}", f"{theta[i]:.8f}",
                             f"{phi[i]:.8f}", f"{br[0, i]:.6f}", f"{bt[0, i]:.6f}",
                             f"{bp[0, i]:.6f}"])
    with open(OUT, "w", newline="") as fh:
        fh.write(f"# IGRF-14 by ppigrf {version('ppigrf')} igrf_gc (geocentric; nT); "
                 "made by make_igrf_reference.py\n")
        w = csv.writer(fh)
        w.writerow(["date", "nmax", "r_km", "theta_deg", "phi_deg", "br_nt", "btheta_nt",
                    "bphi_nt"])
        w.writerows(rows)
    print(f"wrote {len(rows)} rows to {OUT}")


if __name__ == "__main__":
    main()
