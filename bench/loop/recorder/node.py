"""Passive recorder and monitor of the bench bus: the recording, and the bus's integrity.

It opens its own bus connection and never sends. Every frame goes through a
:class:`protocols.receiver.Receiver` judged by :class:`bench.loop.recorder.bus_monitor.BusMonitor`
(MAC with the run's key, plausibility, counter); a frame that a cryptographic PDU authenticates
(``SIM_TIME``, the measurements, the estimates: :mod:`protocols.secured`) is judged only once
its PDU verified it (:class:`bench.loop.recorder.bus_monitor.FrameAuth`), and is recorded with that PDU
right after it -- a frame no PDU verified is never recorded, whatever its CRC and counter. Frames that passed go to ``bus.log``, the
recording, in the ``candump -L`` text format (``(t) channel ID#DATA``, read by python-can's
``can.LogReader`` and can-utils' ``canplayer``/``log2asc``); frames that did not go to
``bus_rejected.log`` in the same format, for forensics, so that no forged or replayed value
ends up in the recording. Accepted frames are held until the next accepted ``SIM_TIME`` (a
slot is final then) and written in their order of arrival. Of several plant measurement
frames of one kind in one step the last one that passes the counter check is kept (the plant
sends them right before their ``SIM_TIME``); a flight-software frame whose slot a second
frame contested (nothing tells which of the two is forged) goes to ``bus_rejected.log`` with
its rival. The run summary gets a third, independent count of every frame next
to the producer's and the consumer's, and :meth:`Recorder.integrity` the live integrity
counters (:mod:`bench.loop.recorder.integrity`). The last ``SIM_TIME`` accepted tells the supervisor
how far the run is (progress, fault injection at a simulation time).
"""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import can

from protocols.bus import RCVBUF_BYTES, enlarge_rcvbuf, os_drops, rx_drops

REJECTED_LOG = "bus_rejected.log"
#: Pause after a failed receive [s], so that a dead interface does not spin the thread.
RECV_ERROR_PAUSE_S = 0.01


class Recorder:
    """Records and judges the bus in a background thread until :meth:`stop`.

    Parameters
    ----------
    bus : can.BusABC
        A bus connection of its own (the recorder closes it on stop).
    log_path : Path
        The candump ``.log`` file of the frames that passed; the rejected ones go to
        ``bus_rejected.log`` beside it.
    channel : str
        Channel name written in the log lines (``vcan0`` for SocketCAN, ``udp0`` else).
    mavlink : MavlinkLink, optional
        Ground link fed with the accepted frames at each SIM_TIME.
    key : bytes, optional
        The run's key, to check the MACs of authenticated frames.
    step_s : float
        The plant's simulation step [s] (SIM_TIME plausibility).
    reporter : bench.loop.backpressure.StepReporter, optional
        Lock-step: told the STEP of every SIM_TIME read, so that the plant never runs ahead
        of this recorder (closed on :meth:`stop`).
    rcvbuf_bytes : int
        The receive buffer asked for (:func:`protocols.bus.enlarge_rcvbuf`).
    """

    def __init__(self, bus, log_path: Path, channel: str = "can0", mavlink=None,
                 key: bytes | None = None, step_s: float = 1.0, reporter=None,
                 rcvbuf_bytes: int = RCVBUF_BYTES):
        from bench.loop.recorder.bus_monitor import BusMonitor, FrameAuth
        from protocols.codec import Codec
        from protocols.receiver import Receiver

        self.bus = bus
        self.rcvbuf_bytes = enlarge_rcvbuf(bus, rcvbuf_bytes)
        self.log_path = Path(log_path)
        self.rejected_path = self.log_path.with_name(REJECTED_LOG)
        self.writer = can.CanutilsLogWriter(self.log_path, channel=channel)
        self.rejected_writer = can.CanutilsLogWriter(self.rejected_path, channel=channel)
        codec = Codec(key=key)
        self.reporter = reporter
        self._sim_time_id = codec.frame_id("SIM_TIME")
        # Loss is judged by the drop count stamped on the last frame read, not the kernel's
        # count now (protocols.bus.rx_drops): this reader may be behind its queue.
        self.monitor = BusMonitor(codec, step_s, drops=lambda: rx_drops(bus))
        self.auth = FrameAuth(codec, self.monitor, drops=lambda: rx_drops(bus))
        self.receiver = Receiver(codec, check=self.auth.check,
                                 freshness=self.monitor.freshness, defer=self.auth.defer,
                                 drops=lambda: rx_drops(bus))
        self.sim_time_s = -1.0
        self.last_step = -1
        self.frames = 0           # written to bus.log
        self.frames_seen = 0      # everything received
        self.voided = dict.fromkeys(codec.names, 0)   # accepted, then contested
        self._held: list = []     # (msg, frame, slot) since the last SIM_TIME
        self.mavlink = mavlink
        self.latest: dict[str, dict] = {}
        self._stop = threading.Event()
        # integrity() runs in another thread (the dashboard's watcher): it reads the counters
        # under this lock, so that it never sees a dict changing size.
        self._lock = threading.Lock()
        self._stopped: int | None = None  # the OS drop count at stop()
        self._thread = threading.Thread(target=self._run, name="bus-recorder", daemon=True)
        self.error: str | None = None      # why the recorder stopped listening (None: it did not)
        self.error_at_s: float | None = None
        self.recv_errors = 0               # failed receives it listened past (a link down)
        self.log_error: str | None = None   # why bus.log stopped taking frames
        self.log_error_at_s: float | None = None
        self.frames_not_logged = 0

    def start(self) -> "Recorder":
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self._recv()
                if msg is not None:
                    with self._lock:
                        self._take(msg)
        except Exception as exc:  # noqa: BLE001 - reported in the summary, never a hang
            self.error = f"{type(exc).__name__}: {exc}"
            self.error_at_s = self.sim_time_s
            if self.reporter is not None:
                self.reporter.close()          # nobody reads for the plant to wait for

    def _recv(self):
        """One receive; a bus error (the interface went down: SocketCAN reports ENETDOWN once
        to every open socket) is counted and the recorder keeps listening (fault bus_down)."""
        try:
            return self.bus.recv(timeout=0.1)
        except (can.CanError, OSError) as exc:
            self.recv_errors += 1
            if self.recv_errors == 1:
                print(f"edt-bench run: warning: the recorder's receive failed at sim t = "
                      f"{self.sim_time_s:g} s: {exc} (it keeps listening)", file=sys.stderr,
                      flush=True)
            time.sleep(RECV_ERROR_PAUSE_S)
            return None

    def _take(self, msg) -> None:
        if not msg.timestamp:
            msg.timestamp = time.time()
        self.frames_seen += 1
        frame = self.receiver.feed(msg)
        if self.reporter is not None and msg.arbitration_id == self._sim_time_id:
            self._report(msg, frame)
        if frame is not None and self.auth.defer(frame):
            # a secured frame or its PDU: on to the checks below only once verified
            verified = self.auth.take(frame, msg, self.receiver)
            for rejected in self.auth.rejected():
                self._log(self.rejected_writer, rejected)
            if verified is None:
                return
            msg, frame, pdu = verified
            if self.monitor.defer(frame):             # a measurement: chosen at its SIM_TIME
                self._held.append((msg, frame, self.monitor.slot(frame), pdu))
                return
            if self.receiver.settle(frame) is None:
                self._log(self.rejected_writer, msg)
                self._log(self.rejected_writer, pdu)
                return
        else:
            pdu = None
            if frame is None:
                self._log(self.rejected_writer, msg)
                return
        self._accept(msg, frame, pdu)

    def _report(self, msg, frame) -> None:
        """Tell the plant (lock-step) the STEP of a SIM_TIME read, whatever its verdict: the
        gate is about how far this recorder has read, not what it believed."""
        if frame is None:
            try:
                frame = self.receiver.codec.decode(msg)
            except Exception:  # noqa: BLE001 - not a SIM_TIME that says its step
                return
        self.reporter.report(int(frame.signals["STEP"]))

    def _accept(self, msg, frame, pdu) -> None:
        """An accepted frame (with the PDU that verified it): into the slot's held frames."""
        slot = self.monitor.slot(frame)
        if frame.name == "SIM_TIME":
            lossy = self.monitor.lossy()
            self.monitor.commit(frame)
            self._flush(lossy)
            self.auth.new_step(self.receiver)
            for rejected in self.auth.rejected():
                self._log(self.rejected_writer, rejected)
        else:
            self.monitor.commit(frame)
        self._held.append((msg, frame, slot, pdu))
        if frame.name == "SIM_TIME":
            self.sim_time_s = float(frame.signals["SIM_TIME_MS"]) / 1000.0
            self.last_step = self.monitor.step
            if self.mavlink is not None:
                self.mavlink.update(self.sim_time_s, self.latest)

    def _flush(self, lossy: bool = False) -> None:
        """Write the held frames: the chosen candidates and the uncontested frames to bus.log,
        the others to the rejects."""
        kept = self._choose(lossy)
        for msg, frame, slot, pdu in self._held:
            writer = self.writer
            if self.monitor.defer(frame):
                if id(frame) not in kept:
                    writer = self.rejected_writer
            elif self.monitor.contested(slot):
                self.voided[frame.name] += 1
                writer = self.rejected_writer
            for m in (msg, pdu):
                if m is not None:
                    self._log(writer, m)
            if writer is self.writer:
                self.frames += 1 + (pdu is not None)
                self.latest[frame.name] = frame.signals
        self._held = []

    def _choose(self, lossy: bool) -> set[int]:
        """ids of the measurement candidates kept: per kind the last that passes the counter
        check (all of them in order after a receive-queue overflow: a SIM_TIME was lost)."""
        by_name: dict[str, list] = {}
        for _msg, frame, _slot, _pdu in self._held:
            if self.monitor.defer(frame):
                by_name.setdefault(frame.name, []).append(frame)
        kept: set[int] = set()
        for name, cands in by_name.items():
            if lossy or len(cands) == 1:
                kept |= {id(f) for f in cands if self.receiver.settle(f) is not None}
                continue
            pick = None
            for frame in reversed(cands):
                if pick is None and self.receiver.settle(frame) is not None:
                    pick = frame
                    kept.add(id(frame))
                elif frame is not pick:
                    self.monitor.refused_candidate(name)
                    self.receiver.refuse(frame, "implausible", f"a second {name} in one step")
        return kept

    def _log(self, writer, msg) -> None:
        """Write one frame to a log; once the run folder takes no more (a full disk), keep
        monitoring and count what is not logged (the summary's not_recorded)."""
        if self.log_error is None:
            try:
                writer.on_message_received(msg)
                return
            except OSError as exc:
                self.log_error = exc.strerror or str(exc)
                self.log_error_at_s = self.sim_time_s
                print(f"edt-bench run: warning: bus.log stops at sim t = {self.sim_time_s:g} s: "
                      f"{self.log_error} (the run goes on; the summary's not_recorded counts "
                      f"the frames not logged)", file=sys.stderr, flush=True)
        self.frames_not_logged += 1

    def integrity(self) -> dict:
        """The recorder's live integrity counters: the keys of ``summary.json``'s
        ``bus_integrity`` (:mod:`bench.loop.recorder.integrity`), as this one observer sees them."""
        from bench.loop.recorder import integrity

        with self._lock:
            stats, too_fast = self.receiver.stats(), dict(self.monitor.too_fast)
            withdrawn = dict(self.monitor.withdrawn)
        counts = integrity.from_receiver(self.receiver.codec.names, stats, too_fast,
                                         os_drops(self.bus), withdrawn)
        return integrity.merge(self.receiver.codec.names, {"recorder": counts})

    def stop(self) -> dict:
        """Stop, flush the logs, close the bus; return the counts (again, if stopped already)."""
        if self._stopped is not None:
            return self.stats(self._stopped)
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout=2.0)
        drops = self._stopped = os_drops(self.bus) or 0
        if self.reporter is not None:
            self.reporter.close()              # the plant's gate opens
        with self._lock:
            self._flush()
            self.auth.new_step(self.receiver, everything=True)
            for rejected in self.auth.rejected():
                self._log(self.rejected_writer, rejected)
        try:
            for writer in (self.writer, self.rejected_writer):
                try:
                    writer.stop()
                except OSError as exc:         # the last lines did not fit (a full disk)
                    self.log_error = self.log_error or (exc.strerror or str(exc))
            if self.log_error:
                from bench.faults.storage import trim_to_last_line
                for path in (self.log_path, self.rejected_path):
                    trim_to_last_line(path)   # half a line at the end would not parse
        finally:
            try:
                self.bus.shutdown()
            except Exception:  # noqa: BLE001
                pass
        return self.stats(drops)

    def stats(self, drops: int | None = None) -> dict:
        st = self.receiver.stats()
        # "accepted" = in the recording: contested frames were accepted, then taken out.
        st["accepted"] = {n: v - self.voided.get(n, 0) for n, v in st["accepted"].items()}
        st["voided"] = dict(self.voided)
        st["withdrawn"] = dict(self.monitor.withdrawn)
        st["crypto_pdus"] = self.auth.counts()
        st["frames_logged"] = self.frames
        st["frames_seen"] = self.frames_seen
        st["rcvbuf_bytes"] = self.rcvbuf_bytes
        st["log"] = str(self.log_path)
        st["rejected_log"] = str(self.rejected_path)
        st["error"] = self.error
        st["error_at_s"] = self.error_at_s
        st["recv_errors"] = self.recv_errors
        st["last_step"] = self.last_step
        st["log_error"] = self.log_error
        st["log_error_at_s"] = self.log_error_at_s
        st["frames_not_logged"] = self.frames_not_logged
        st["too_fast"] = dict(self.monitor.too_fast)
        st["reanchors"] = self.monitor.clock.reanchors
        st["os_drops"] = drops if drops is not None else os_drops(self.bus)
        rej = st.get("rejects", {})
        gaps = sum((st.get("counter", {}).get("gaps") or {}).values())
        st["counters_continuous"] = not (rej.get("counter_jump", 0) or
                                         rej.get("counter_repeat", 0) or gaps)
        return st
