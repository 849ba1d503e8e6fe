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
QUEUE_SIZE = 4096
# The worker wakes at most this often and logs everything queued since as one batch of
# columns (``send_columns``): a per-sample ``log`` call holds the GIL long enough to add
# milliseconds to the control loop (measured: lock-step p50 latency 1.5 -> 4.6 ms).
BATCH_PERIOD_S = 0.2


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
        ``handler(rec, items)`` turns a batch (list) of queued items into Rerun calls on
        ``rec``.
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
        done = False
        while not done:
            batch = []
            item = self.q.get()
            t_first = time.monotonic()
            while True:
                if item is None:
                    done = True
                    break
                batch.append(item)
                try:
                    item = self.q.get_nowait()
                except queue.Empty:
                    break
            if batch:
                try:
                    self.handler(self.rec, batch)
                    self.logged += len(batch)
                except Exception as exc:  # noqa: BLE001 - telemetry must never stop the process
                    self.errors += 1
                    self.last_error = f"{type(exc).__name__}: {exc}"
                    if self.errors <= 3:
                        print(f"rerun telemetry: {self.last_error}", file=sys.stderr,
                              flush=True)
            if not done:
                time.sleep(max(0.0, BATCH_PERIOD_S - (time.monotonic() - t_first)))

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


def send_scalars(rec, path: str, t_s, wall_ns, steps, values) -> None:
    """One entity's batch of scalar samples on the three timelines (NaNs left out)."""
    import numpy as np
    import rerun as rr

    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    if not ok.any():
        return
    rec.send_columns(path, indexes=[rr.TimeColumn("sim_time", duration=np.asarray(t_s)[ok]),
                                    rr.TimeColumn("wall_time",
                                                  timestamp=np.asarray(wall_ns)[ok] * 1e-9),
                                    rr.TimeColumn("step", sequence=np.asarray(steps)[ok])],
                     columns=rr.Scalars.columns(scalars=v[ok]))


def _log_fsw(rec, items) -> None:
    cols = list(zip(*items))
    t_s, wall_ns, steps, x = cols[0], cols[1], cols[2], cols[3]
    deg = 180.0 / math.pi
    for i, name in enumerate(("alpha_deg", "beta_deg", "alpha_rate_deg_s", "beta_rate_deg_s")):
        send_scalars(rec, f"fsw/estimate/{name}", t_s, wall_ns, steps,
                     [xi[i] * deg for xi in x])
    for j, name in ((4, "v_tilde"), (5, "nis"), (6, "switch_cmd"), (7, "reason"),
                    (8, "diverged")):
        send_scalars(rec, f"fsw/{name}", t_s, wall_ns, steps, cols[j])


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
