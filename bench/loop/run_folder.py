"""The run folder of ``edt-bench run`` and what the supervisor hands its children.

The run folder (``runs/<UTC timestamp>/``, ``EDT_RUNS_DIR`` or ``--out`` elsewhere) gets:

=====================  ===================================================================
``config.json``        the resolved configuration (scenario + env + flags, with sources)
``fsw.toml``           the ``[fsw]`` table handed to ``edt-fsw --config``
``bus.log``            every frame on the bus that passed the recorder's checks, candump
                       ``-L`` format (passive recorder and monitor)
``bus_rejected.log``   the frames it refused (foreign, forged, implausible, bad CRC ...)
``truth.npz``          per step: truth, the FSW's estimate, command times, latency, lateness
``plant_stats.json``   frames sent, plant receiver stats, misses, watchdog, faults
``fsw_stats.json``     edt-fsw's own report (per-stage latency, its receiver stats)
``plant.stderr``,      each process's log
``fsw.stderr``
``plant.ready``,       written by each process once its numba kernels are in (the kernels
``fsw.ready``          at that mark): the supervisor's wall-time limit and the plant's
                       start-up timeout count from then on (edt-fsw's only when it flies)
``summary.json``       what ``--json`` prints
``*.rrd``              Rerun parts and the merged recording (``--rerun save``)
=====================  ===================================================================
"""
from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path

from bench.loop.plant_node.pacing import parse_speed

PROJECT_ROOT = Path(__file__).resolve().parents[2]


def runs_dir(out: str | None = None, environ=None) -> Path:
    """The run folder: ``--out`` if given, else ``$EDT_RUNS_DIR/<ts>`` or ``runs/<ts>``."""
    environ = os.environ if environ is None else environ
    if out:
        return Path(out)
    base = Path(environ.get("EDT_RUNS_DIR") or (PROJECT_ROOT / "runs"))
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")[:-4] + "Z"
    return base / stamp


def fsw_table(cfg: dict) -> str:
    """The ``[fsw]`` table for ``edt-fsw --config`` (firmware_sim.config.FSWConfig fields)."""
    c, s, o = cfg["control"], cfg["sensors"], cfg["orbit"]
    lines = ["# written by edt-bench run from the resolved scenario", "[fsw]",
             f'mode = "{c["mode"]}"',
             f"v_tilde_threshold = {float(c['v_tilde_threshold'])!r}",
             f"power_threshold_w = {float(c['power_threshold_w'])!r}",
             f"orbit_alt_m = {float(o['altitude_km']) * 1e3!r}",
             f"sigma_tam_sc_nt = {max(float(s['tam_noise_nt']), 1.0)!r}",
             f"sigma_tam_tet_nt = {max(float(s['tam_noise_nt']), 1.0)!r}"]
    return "\n".join(lines) + "\n"


def wall_limit_s(cfg: dict) -> float:
    """A generous upper bound of the run's wall time; beyond it the run is declared hung."""
    run = cfg["run"]
    n = run["duration_s"] / run["step_s"]
    speed = parse_speed(run["speed"])
    startup = run["startup_timeout_s"] + 30.0  # + process start-up (imports, numba cache)
    if speed is None:
        # Lock-step: normally a few ms per step; the bound allows every step to time out.
        per_step = run["lockstep_timeout_s"] + 0.3
        return startup + n * per_step
    return startup + 1.5 * run["duration_s"] / speed + 30.0
