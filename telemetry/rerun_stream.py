"""One process's Rerun recording stream, fed off the control path.

A bench process (the plant, ``edt-fsw``, the supervisor) makes one
:class:`TelemetryWorker` and calls :meth:`TelemetryWorker.submit` per cycle; ``submit`` only
puts the item on a bounded queue (a full queue drops and counts, it never waits). A daemon
thread wakes every ``batch_s`` and hands everything queued since to the process's handler,
which sends it as columns (:func:`send_scalars`, ``rec.send_columns``): one chunk per entity
and batch instead of one per sample. A per-sample ``log`` call holds the GIL long enough to
add milliseconds to the control loop (measured on this bench: lock-step p50 latency
1.5 -> 4.6 ms), and a recording of one chunk per sample loads slowly.

Sink modes (the ``--rerun`` value of ``edt-fsw`` and ``edt-bench plant``; ``edt-bench run``
chooses them): ``off``; ``save:FILE.rrd``; ``connect[:URL]`` (a running gRPC server, default
``rerun+http://127.0.0.1:9876/proxy``); ``spawn`` (start a native viewer bound to 127.0.0.1
on a free port, :class:`telemetry.rerun_server.RerunServer`, and stream to it); several at
once joined by commas, e.g. ``connect:URL,save:part.rrd`` (stream live *and* keep a part of
the recording).

Timelines, the same in every process: ``sim_time`` (duration, s) and ``wall_time``
(timestamp). Not ``step`` (it is ``sim_time / step_s``) nor the SDK's automatic ``log_time``
and ``log_tick``: every timeline is indexed for every chunk, and the web viewer loads the
same recording faster with fewer of them.
"""
from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from telemetry.rerun_server import DEFAULT_GRPC_PORT, LOCAL, RerunServer, grpc_url

APP_ID = "micro-edoard-bench"
DEFAULT_GRPC_URL = grpc_url(LOCAL, DEFAULT_GRPC_PORT)
QUEUE_SIZE = 8192
# How often the worker sends what is queued: a live viewer lags by at most LIVE_BATCH_S; a
# file-only stream batches longer (fewer, larger chunks; a SIGKILLed process loses at most
# that much of its own telemetry). `rerun rrd optimize` compacts the saved parts anyway.
LIVE_BATCH_S = 1.0
SAVE_BATCH_S = 2.0
MODES_HELP = "off, save:FILE.rrd, connect[:URL], spawn, or several joined by commas"
#: The URL schemes the SDK's gRPC sink accepts (rerun-sdk 0.41).
GRPC_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


def parse_mode(mode: str | None) -> list[tuple[str, str | None]]:
    """``'connect:URL,save:x.rrd'`` -> ``[('connect', URL), ('save', 'x.rrd')]``; off -> [].

    Raises
    ------
    ValueError
        For a sink this module does not know, ``save`` without a file, or a ``connect`` URL
        the SDK would refuse.
    """
    if (mode or "off").strip().lower() == "off":
        return []
    sinks: list[tuple[str, str | None]] = []
    for part in mode.split(","):
        kind, _, arg = part.strip().partition(":")
        kind = kind.lower()
        if kind == "save":
            if not arg:
                raise ValueError("--rerun save needs a file: save:FILE.rrd")
            sinks.append(("save", arg))
        elif kind == "connect":
            if arg and not arg.startswith(GRPC_SCHEMES):
                raise ValueError(f"--rerun connect:{arg}: the URL must start with "
                                 f"{', '.join(GRPC_SCHEMES)} (e.g. {DEFAULT_GRPC_URL})")
            sinks.append(("connect", arg or DEFAULT_GRPC_URL))
        elif kind == "spawn" and not arg:
            sinks.append(("spawn", None))
        else:
            raise ValueError(f"unknown Rerun mode {mode!r}: use {MODES_HELP}")
    kinds = [k for k, _ in sinks]
    if len(set(kinds)) != len(kinds):
        raise ValueError(f"Rerun mode {mode!r} names a sink twice")
    return sinks


def is_live(mode: str | None) -> bool:
    """True when the mode streams to a viewer (connect or spawn)."""
    return any(k in ("connect", "spawn") for k, _ in parse_mode(mode))


def preload() -> float:
    """Do the Rerun SDK's lazy work now: build (and drop, unlogged) one of each kind of data
    this bench logs. Returns the seconds it took.

    Why (issue 23): the first ``SeriesLines`` with colours makes pyarrow import pandas (~300
    modules: 0.5 s on a quiet host, 3.7 s measured on a loaded one), and an import holds the
    GIL throughout. Done by the first batch of a telemetry thread, that stalled the process's
    loop -- edt-fsw's and the plant's -- ~3.4 s of wall time after the thread started: at 60x
    an unplanned silence ~200 s into a run and ~200 s after a restart, with a switch-watchdog
    trip. Called by :class:`TelemetryWorker` before it returns, i.e. before step 0.
    """
    import rerun as rr

    t0 = time.perf_counter()
    rr.SeriesLines(names=["preload"], colors=[(1, 2, 3)], widths=[1.0],
                   interpolation_mode="StepAfter")
    rr.Scalars.columns(scalars=np.zeros(2))
    rr.TimeColumn("sim_time", duration=np.zeros(2))
    rr.TimeColumn("wall_time", timestamp=np.zeros(2))
    rr.TextLog("preload")
    return time.perf_counter() - t0


def open_stream(mode: str, recording_id: str | None, app_id: str = APP_ID, blueprint=None,
                log=None):
    """A ``RecordingStream`` with the sinks of ``mode``; returns ``(rec, viewer_or_None)``.

    ``spawn`` starts a native viewer (a :class:`RerunServer` child, detached: it is the
    operator's window) and is returned so the caller can report it.
    """
    import rerun as rr

    sinks = parse_mode(mode)
    rec = recording_stream(app_id, recording_id)
    viewer = None
    targets = []
    for kind, arg in sinks:
        if kind == "save":
            targets.append(rr.FileSink(arg))
        elif kind == "connect":
            targets.append(rr.GrpcSink(arg))
        elif kind == "spawn":
            viewer = RerunServer("viewer", detach=True).start()
            if log:
                log(f"Rerun viewer started (pid {viewer.proc.pid}), gRPC {viewer.grpc_url}")
            targets.append(rr.GrpcSink(viewer.grpc_url))
    if targets:
        rec.set_sinks(*targets, default_blueprint=blueprint)
    return rec, viewer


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
        ``rec`` (columns, see :func:`send_scalars`).
    batch_s : float or None
        Sending period (default: ``LIVE_BATCH_S`` when streaming, else ``SAVE_BATCH_S``).
    """

    def __init__(self, mode: str, recording_id: str | None, handler: Callable[[Any, Any], None],
                 app_id: str = APP_ID, queue_size: int = QUEUE_SIZE, blueprint=None,
                 batch_s: float | None = None):
        self.rec, self.viewer = open_stream(mode, recording_id, app_id, blueprint)
        self.preload_s = preload()      # the SDK's lazy imports: here, not in the loop
        self.batch_s = batch_s if batch_s is not None else (
            LIVE_BATCH_S if is_live(mode) else SAVE_BATCH_S)
        self.handler = handler
        self.q: queue.Queue = queue.Queue(maxsize=queue_size)
        self.dropped = 0
        self.logged = 0
        self.errors = 0
        self.last_error: str | None = None
        self._stop = threading.Event()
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

    def _drain(self) -> list:
        batch = []
        while True:
            try:
                batch.append(self.q.get_nowait())
            except queue.Empty:
                return batch

    def _run(self) -> None:
        while True:
            stopping = self._stop.wait(self.batch_s)
            batch = self._drain()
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
            if stopping:
                return

    def close(self, timeout_s: float = 10.0) -> None:
        """Send what is queued, flush the sinks and stop the thread (bounded wait)."""
        self._stop.set()
        self._thread.join(timeout=timeout_s)
        try:
            self.rec.flush(timeout_sec=timeout_s)
        except Exception:  # noqa: BLE001
            pass
        try:
            self.rec.disconnect()
        except Exception:  # noqa: BLE001
            pass


class Times:
    """The timelines of a batch of samples (``t_s`` s, ``wall_ns`` ns); ``steps`` are kept
    for the writers (e.g. to thin a series), not logged."""

    def __init__(self, t_s, wall_ns, steps):
        self.t_s = np.asarray(t_s, dtype=float)
        self.wall_ns = np.asarray(wall_ns, dtype=np.int64)
        self.steps = np.asarray(steps, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.t_s)

    def columns(self, mask=None) -> list:
        import rerun as rr

        m = slice(None) if mask is None else mask
        return [rr.TimeColumn("sim_time", duration=self.t_s[m]),
                rr.TimeColumn("wall_time", timestamp=self.wall_ns[m] * 1e-9)]


def send_scalars(rec, path: str, times: Times, values, keep_nan: bool = False) -> None:
    """One entity's batch of scalars on the timelines of ``times``.

    ``values`` has one value per sample, or a row of ``k`` values per sample: ``k`` series in
    one entity (one chunk per batch for all of them), named and coloured by the entity's
    :class:`Style`. Samples with no finite value are left out; NaN inside a row is sent
    (that series has a gap there), and with ``keep_nan`` all-NaN samples are sent too (an
    estimate that is not valid shows as a gap instead of a line drawn across it).
    """
    import rerun as rr

    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v) if v.ndim == 1 else np.isfinite(v).any(axis=1)
    if not ok.any():
        return
    rows = np.ones(len(v), bool) if keep_nan else ok
    sel = v[rows]
    cols = rr.Scalars.columns(scalars=sel.ravel())
    if v.ndim == 2:
        cols = cols.partition([v.shape[1]] * len(sel))
    rec.send_columns(path, indexes=times.columns(rows), columns=cols)


class Lanes:
    """State lanes as entities of their own that appear once their state first holds.

    A plot's legend lists only the entities with data in its window, so a lane that never
    held there takes no legend line. Once an entity has started it is sent with every batch,
    NaN included: a step line must see the sample where its state ended, or it would hold
    the last value across the batches left out.
    """

    def __init__(self):
        self.started: set[str] = set()

    def send(self, rec, path: str, times: Times, values) -> None:
        v = np.asarray(values, dtype=float)
        if path not in self.started:
            if not np.isfinite(v).any():
                return
            self.started.add(path)
        send_scalars(rec, path, times, v, keep_nan=True)


# The bench's colours (RGB), one meaning each, shared by every writer and the dashboard.
TRUTH = (80, 200, 255)
ESTIMATE = (255, 150, 40)
LIMIT = (240, 60, 80)
GREEN = (110, 220, 90)
VIOLET = (190, 120, 255)
YELLOW = (250, 220, 60)
PINK = (255, 105, 200)
TEAL = (60, 220, 190)
LANE_COLORS = (GREEN, YELLOW, PINK, VIOLET, LIMIT, TRUTH, ESTIMATE, TEAL)


@dataclass(frozen=True)
class Style:
    """How an entity's series are drawn: one name, colour and width [ui points] per series;
    ``step`` for states (a step line that holds the value until the next sample)."""

    names: tuple
    colors: tuple
    widths: tuple
    step: bool = False


def style(*series, step: bool = False) -> Style:
    """``style(("true", TRUTH, 1.5), ...)`` -> :class:`Style`."""
    names, colors, widths = zip(*series)
    return Style(tuple(names), tuple(colors), tuple(widths), step)


def send_styles(rec, styles: dict) -> None:
    """Log each entity's :class:`Style` once, as static ``SeriesLines`` data.

    In the data rather than in the blueprint: a blueprint override is several blueprint
    entities per series (the dashboard's blueprint had 234 chunks with them, 77 without),
    here it is one static row per entity, and the names and colours stay with the data
    whatever layout opens it.
    """
    import rerun as rr

    for path, st in styles.items():
        rec.log(path, rr.SeriesLines(names=list(st.names), colors=list(st.colors),
                                     widths=list(st.widths),
                                     interpolation_mode="StepAfter" if st.step else "Linear"),
                static=True)


def set_times(rec, t_s: float, wall_ns: int) -> None:
    """Set the timelines for the next ``rec.log`` calls (single samples)."""
    rec.set_time("sim_time", duration=float(t_s))
    rec.set_time("wall_time", timestamp=wall_ns * 1e-9)


def recording_stream(app_id: str, recording_id: str | None, **kw):
    """``rr.RecordingStream`` without the automatic ``log_time``/``log_tick`` timelines."""
    import rerun as rr

    rec = rr.RecordingStream(app_id, recording_id=recording_id, **kw)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec
