"""Rerun telemetry of the flight software, off the control path.

The FSW process makes one call at start and one per cycle::

    telemetry = rerun_log.start(args.rerun, args.rerun_recording_id)   # None when "off"
    telemetry.log_cycle(t_s, step, result)      # never blocks; drops (and counts) when full
    telemetry.close()                           # at exit: flushes the sink

``log_cycle`` only puts a small tuple on a bounded queue; a daemon thread turns it into Rerun
calls. When the queue is full the sample is dropped and ``telemetry.dropped`` counts it, so a
slow viewer or disk never delays a switch command.

Modes (the ``--rerun`` value; ``edt-bench run`` picks them):

- ``off``: nothing.
- ``save:FILE.rrd``: this process writes its own part of the recording to ``FILE.rrd``. Two
  processes cannot write one file, so each saves its part under the *same* recording id and
  ``edt-bench run`` merges the parts with ``rerun rrd merge`` into one recording.
- ``connect`` or ``connect:URL``: stream to a running viewer or gRPC proxy (default
  ``rerun+http://127.0.0.1:9876/proxy``); the viewer merges both processes' streams because
  they share the application and recording id.
- ``spawn``: start a local viewer (for running ``edt-fsw`` alone) and stream to it.

Entities (all under ``/fsw``): ``estimate/{alpha,beta}_deg``, ``estimate/{alpha,beta}_rate_deg_s``,
``v_tilde``, ``nis``, ``switch_cmd``, ``reason``, ``diverged``; timelines ``sim_time`` (duration)
and ``wall_time`` (timestamp), the same as the plant's.

This module may import rerun and protocols, never bench.
"""
from __future__ import annotations

import math
import queue
import sys
import threading
import time
from typing import Any, Callable

APP_ID = "micro-edoard-bench"
DEFAULT_GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"
QUEUE_SIZE = 1024


def parse_mode(mode: str | None) -> tuple[str, str | None]:
    """``'save:x.rrd'`` -> ``('save', 'x.rrd')``; ``'connect'`` -> ``('connect', DEFAULT)``.

    Raises
    ------
    ValueError
        For a mode this module does not know (the message lists the valid ones).
    """
    m = (mode or "off").strip()
    kind, _, arg = m.partition(":")
    kind = kind.lower()
    if kind == "off":
        return "off", None
    if kind == "save":
        if not arg:
            raise ValueError("--rerun save needs a file: save:FILE.rrd")
        return "save", arg
    if kind == "connect":
        return "connect", arg or DEFAULT_GRPC_URL
    if kind == "spawn":
        return "spawn", None
    raise ValueError(f"unknown Rerun mode {mode!r}: use off, save:FILE.rrd, connect[:URL] "
                     f"or spawn")


class TelemetryWorker:
    """A Rerun recording stream fed by one background thread through a bounded queue.

    Parameters
    ----------
    mode : str
        See :func:`parse_mode`.
    recording_id : str or None
        Shared recording id (None: a fresh one).
    handler : callable
        ``handler(rec, item)`` turns one queued item into Rerun calls on ``rec``.
    """

    def __init__(self, mode: str, recording_id: str | None, handler: Callable[[Any, Any], None],
                 app_id: str = APP_ID, queue_size: int = QUEUE_SIZE, blueprint=None):
        import rerun as rr

        self.kind, self.arg = parse_mode(mode)
        self.rec = rr.RecordingStream(app_id, recording_id=recording_id)
        if self.kind == "save":
            self.rec.save(self.arg, default_blueprint=blueprint)
        elif self.kind == "connect":
            self.rec.connect_grpc(self.arg, default_blueprint=blueprint)
        elif self.kind == "spawn":
            self.rec.spawn(default_blueprint=blueprint)
        self.handler = handler
        self.q: queue.Queue = queue.Queue(maxsize=queue_size)
        self.dropped = 0
        self.logged = 0
        self.errors = 0
        self.last_error: str | None = None
        self._thread = threading.Thread(target=self._run, name="rerun-telemetry", daemon=True)
        self._thread.start()

    def submit(self, item) -> bool:
        """Queue one item; never blocks. False (and a counted drop) when the queue is full."""
        try:
            self.q.put_nowait(item)
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def _run(self) -> None:
        while True:
            item = self.q.get()
            if item is None:
                return
            try:
                self.handler(self.rec, item)
                self.logged += 1
            except Exception as exc:  # noqa: BLE001 - telemetry must never stop the process
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                if self.errors <= 3:
                    print(f"rerun telemetry: {self.last_error}", file=sys.stderr, flush=True)

    def close(self, timeout_s: float = 10.0) -> None:
        """Drain the queue, flush the sink and stop the thread (bounded wait)."""
        try:
            self.q.put(None, timeout=timeout_s)
        except queue.Full:
            pass
        self._thread.join(timeout=timeout_s)
        try:
            self.rec.flush(timeout_sec=timeout_s)
        except Exception:  # noqa: BLE001
            pass
        try:
            self.rec.disconnect()
        except Exception:  # noqa: BLE001
            pass


def set_times(rec, t_s: float, wall_ns: int) -> None:
    """The two timelines every bench process logs on."""
    rec.set_time("sim_time", duration=float(t_s))
    rec.set_time("wall_time", timestamp=wall_ns * 1e-9)


def _log_fsw(rec, item) -> None:
    import rerun as rr

    t_s, wall_ns, step, x, v_tilde, nis, closed, reason, diverged = item
    set_times(rec, t_s, wall_ns)
    rec.set_time("step", sequence=int(step))
    deg = 180.0 / math.pi
    for name, value in (("alpha_deg", x[0] * deg), ("beta_deg", x[1] * deg),
                        ("alpha_rate_deg_s", x[2] * deg), ("beta_rate_deg_s", x[3] * deg)):
        if math.isfinite(value):
            rec.log(f"fsw/estimate/{name}", rr.Scalars(value))
    if math.isfinite(v_tilde):
        rec.log("fsw/v_tilde", rr.Scalars(v_tilde))
    if math.isfinite(nis):
        rec.log("fsw/nis", rr.Scalars(nis))
    rec.log("fsw/switch_cmd", rr.Scalars(float(closed)))
    rec.log("fsw/reason", rr.Scalars(float(reason)))
    rec.log("fsw/diverged", rr.Scalars(float(diverged)))


class RerunTelemetry:
    """The FSW's telemetry: :meth:`log_cycle` per cycle, :meth:`close` at exit."""

    def __init__(self, mode: str, recording_id: str | None = None,
                 queue_size: int = QUEUE_SIZE):
        self.worker = TelemetryWorker(mode, recording_id, _log_fsw, queue_size=queue_size)

    @property
    def dropped(self) -> int:
        return self.worker.dropped

    def log_cycle(self, t_s: float, step: int, result) -> None:
        """Queue one cycle (``firmware_sim.cycle`` result: x_hat, v_tilde, nis, ...)."""
        x = [float(v) for v in getattr(result, "x_hat", (math.nan,) * 4)]
        self.worker.submit((float(t_s), time.time_ns(), int(step), x,
                            float(getattr(result, "v_tilde", math.nan)),
                            float(getattr(result, "nis", math.nan)),
                            int(bool(getattr(result, "switch_closed", True))),
                            int(getattr(result, "reason", -1)),
                            int(bool(getattr(result, "diverged", False)))))

    def close(self) -> None:
        self.worker.close()


def start(mode: str | None, recording_id: str | None = None) -> RerunTelemetry | None:
    """The one call ``edt-fsw`` makes: None for ``off``, else a running :class:`RerunTelemetry`.

    Raises
    ------
    ValueError
        For an unknown mode (edt-fsw reports it and exits 2).
    """
    kind, _ = parse_mode(mode)
    if kind == "off":
        return None
    return RerunTelemetry(mode, recording_id)
