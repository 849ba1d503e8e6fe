"""Rerun telemetry of the flight software, off the control path.

The FSW process makes one call at start and one per cycle::

    telemetry = rerun_log.start(args.rerun, args.rerun_recording_id)   # None when "off"
    telemetry.log_cycle(t_s, step, result)      # never blocks; drops (and counts) when full
    telemetry.close()                           # at exit: flushes the sinks

The plumbing (modes, bounded queue, batching into columns) is :mod:`telemetry.rerun_stream`,
shared with the plant; this module only says what the FSW logs. Modes: ``off``,
``save:FILE.rrd``, ``connect[:URL]``, ``spawn`` (a viewer of its own, bound to 127.0.0.1), or
several joined by commas (``edt-bench run`` passes ``connect:URL,save:fsw.rrd`` when it
streams).

Entities (all under ``/fsw``), the FSW's own view of its cycle:

- ``estimate/{alpha,beta}_deg``, ``estimate/{alpha,beta}_rate_deg_s``: the estimate, *only
  while it is valid* (``converged`` when the cycle result has it, else ``healthy``); NaN
  otherwise, so the plot has a gap instead of a diverged value.
- ``v_tilde``, ``ed_power_w`` (functions of the estimate: gated like it), ``nis``,
  ``switch_cmd``, ``reason``, ``resets``.
- ``health/{valid,diverged,tam_sc_missing,tam_tet_missing}``: states drawn as lanes of one
  timeline: each is the lane's height (3, 2, 1, 0) while its state holds, NaN (a gap) while
  it does not, and appears once its state first holds (:class:`telemetry.rerun_stream.Lanes`).

Names and colours are logged once as static ``SeriesLines`` (:data:`STYLES`).
Timelines ``sim_time`` and ``wall_time``, the same as the plant's.
This module may import telemetry, rerun and protocols, never bench.
"""
from __future__ import annotations

import math
import time

from telemetry.rerun_stream import (ESTIMATE, GREEN, LIMIT, PINK, QUEUE_SIZE, YELLOW, Lanes,
                                    TelemetryWorker, Times, parse_mode, send_scalars,
                                    send_styles, style)

DEG = 180.0 / math.pi
ESTIMATE_NAMES = ("alpha_deg", "beta_deg", "alpha_rate_deg_s", "beta_rate_deg_s")
SCALARS = ("v_tilde", "ed_power_w", "nis", "switch_cmd", "reason", "resets")
GATED = ("v_tilde", "ed_power_w")   # functions of the estimate: shown only while it is valid
HEALTH = ("valid", "diverged", "tam_sc_missing", "tam_tet_missing")
LANE = {"valid": 3.0, "diverged": 2.0, "tam_sc_missing": 1.0, "tam_tet_missing": 0.0}
STYLES = {
    **{f"fsw/estimate/{n}": style(("estimated", ESTIMATE, 3.0)) for n in ESTIMATE_NAMES},
    "fsw/v_tilde": style(("estimated", ESTIMATE, 1.5)),
    "fsw/ed_power_w": style(("P_ED", GREEN, 1.5)),
    "fsw/nis": style(("NIS", YELLOW, 1.5)),
    **{f"fsw/health/{name}": style((label, color, 3.0), step=True)
       for name, label, color in (("valid", "3 estimate valid", GREEN),
                                  ("diverged", "2 diverged", LIMIT),
                                  ("tam_sc_missing", "1 TAM_SC missing", YELLOW),
                                  ("tam_tet_missing", "0 TAM_TETHER missing", PINK))},
}


def estimate_valid(result) -> bool:
    """Is the estimate usable? ``converged`` when the FSW reports it, else ``healthy``."""
    conv = getattr(result, "converged", None)
    if conv is not None:
        return bool(conv)
    return bool(getattr(result, "healthy", False)) and not bool(getattr(result, "diverged",
                                                                         False))


def _sample(t_s: float, step: int, result) -> tuple:
    x = [float(v) for v in getattr(result, "x_hat", (math.nan,) * 4)]
    g = lambda name, default=math.nan: float(getattr(result, name, default))  # noqa: E731
    return (float(t_s), time.time_ns(), int(step), x,
            (g("v_tilde"), g("ed_power"), g("nis"),
             float(bool(getattr(result, "switch_closed", True))), g("reason", -1), g("resets")),
            (float(estimate_valid(result)), float(bool(getattr(result, "diverged", False))),
             float(bool(getattr(result, "tam_sc_missing", False))),
             float(bool(getattr(result, "tam_tet_missing", False)))))


class _FswHandler:
    """Turns a batch of queued cycles into columns; the styles go out with the first batch."""

    def __init__(self):
        self.styled = False
        self.lanes = Lanes()

    def __call__(self, rec, items) -> None:
        if not self.styled:
            send_styles(rec, STYLES)
            self.styled = True
        _log_fsw(rec, items, self.lanes)


def _log_fsw(rec, items, lanes: Lanes) -> None:
    t_s, wall_ns, steps, xs, scalars, health = zip(*items)
    times = Times(t_s, wall_ns, steps)
    valid = [h[0] > 0.5 for h in health]
    for i, name in enumerate(ESTIMATE_NAMES):
        send_scalars(rec, f"fsw/estimate/{name}", times,
                     [x[i] * DEG if ok else math.nan for x, ok in zip(xs, valid)],
                     keep_nan=True)
    for i, name in enumerate(SCALARS):
        # NaN kept: a gap where there is no value (NIS of a cycle without an update, a gated
        # value), not a line drawn across it
        gated = name in GATED
        send_scalars(rec, f"fsw/{name}", times,
                     [s[i] if ok or not gated else math.nan for s, ok in zip(scalars, valid)],
                     keep_nan=True)
    for i, name in enumerate(HEALTH):
        lanes.send(rec, f"fsw/health/{name}", times,
                   [LANE[name] if h[i] > 0.5 else math.nan for h in health])


class RerunTelemetry:
    """The FSW's telemetry: :meth:`log_cycle` per cycle, :meth:`close` at exit."""

    def __init__(self, mode: str, recording_id: str | None = None,
                 queue_size: int = QUEUE_SIZE):
        self.worker = TelemetryWorker(mode, recording_id, _FswHandler(),
                                      queue_size=queue_size)

    @property
    def dropped(self) -> int:
        return self.worker.dropped

    def log_cycle(self, t_s: float, step: int, result) -> None:
        """Queue one cycle (``firmware_sim.cycle.CycleResult``: x_hat, v_tilde, nis, ...)."""
        self.worker.submit(_sample(t_s, step, result))

    def close(self) -> None:
        self.worker.close()


def start(mode: str | None, recording_id: str | None = None) -> RerunTelemetry | None:
    """The one call ``edt-fsw`` makes: None for ``off``, else a running :class:`RerunTelemetry`.

    Raises
    ------
    ValueError
        For an unknown mode (edt-fsw reports it and exits 2).
    """
    if not parse_mode(mode):
        return None
    return RerunTelemetry(mode, recording_id)
