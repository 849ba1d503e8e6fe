"""Make hil_tests/data/pyiri_reference.csv: PyIRI n_e at a few grid nodes, called directly.

A pinned reference for hil_tests/test_ionosphere.py: if a PyIRI upgrade changes the model, the
test says so (instead of silently moving the bench's densities). The points are nodes of the
tests' tiny grid (UT step 6 h, lat 30°, lon 90°, alt 150-800 km step 130 km), two F10.7 values.

Run:  .venv/bin/python hil_tests/data/make_pyiri_reference.py
"""
from __future__ import annotations

import csv
from importlib.metadata import version
from pathlib import Path

import numpy as np
import PyIRI
import PyIRI.main_library as ml

OUT = Path(__file__).with_name("pyiri_reference.csv")
DAY = (2026, 1, 1)
UT_H = np.array([0.0, 6.0, 12.0, 18.0])
LAT_DEG = np.array([-60.0, -30.0, 0.0, 30.0, 60.0])
LON_DEG = np.array([-180.0, -90.0, 0.0, 90.0])
ALT_KM = np.array([280.0, 410.0, 670.0])


def main() -> None:
    lon2, lat2 = np.meshgrid(LON_DEG, LAT_DEG)
    rows = []
    for f107 in (78.0, 150.0):
        edp = ml.IRI_density_1day(*DAY, UT_H, lon2.ravel(), lat2.ravel(), ALT_KM, f107,
                                  PyIRI.coeff_dir)[-1]
        for i, ut in enumerate(UT_H):
            for k, alt in enumerate(ALT_KM):
                for g, (la, lo) in enumerate(zip(lat2.ravel(), lon2.ravel())):
                    if (i + k + g) % 3:  # a third of the nodes keeps the file small
                        continue
                    rows.append([f107, ut, la, lo, alt, f"{edp[i, k, g]:.10e}"])
    with open(OUT, "w", newline="") as fh:
        fh.write(f"# PyIRI {version('PyIRI')} IRI_density_1day, {DAY[0]}-{DAY[1]:02d}-{DAY[2]:02d};"
                 " n_e in m^-3; made by make_pyiri_reference.py\n")
        w = csv.writer(fh)
        w.writerow(["f107", "ut_h", "lat_deg", "lon_deg", "alt_km", "ne_m3"])
        w.writerows(rows)
    print(f"wrote {len(rows)} rows to {OUT}")


if __name__ == "__main__":
    main()
