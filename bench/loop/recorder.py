"""Passive recorder of the bench bus: a candump ``.log`` file plus independent frame counts.

It opens its own bus connection and never sends. Every frame goes to a
:class:`can.CanutilsLogWriter` (the ``candump -L`` text format, ``(t) channel ID#DATA``, read by
python-can's ``can.LogReader`` and by can-utils' ``canplayer``/``log2asc``), and through a
:class:`protocols.receiver.Receiver`, so the run summary has a third, independent count of
every frame next to the producer's and the consumer's. The last ``SIM_TIME`` seen tells the
supervisor how far the run is (progress, fault injection at a simulation time).
"""
from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import can

RCVBUF_BYTES = 4 * 1024 * 1024


def enlarge_rcvbuf(bus, size: int = RCVBUF_BYTES) -> int | None:
    """Ask the kernel for a larger receive buffer on the bus's socket; returns what it gave.

    A passive reader that is descheduled for a moment on a loaded host must not lose frames:
    the default buffer (~200 kB, a few hundred datagrams with their kernel overhead) fills
    in ~0.2 s of lock-step traffic. Capped by ``net.core.rmem_max``; None if the bus has no
    socket (virtual bus).
    """
    try:
        fd = bus.fileno()
    except (AttributeError, NotImplementedError, OSError):
        return None
    if not isinstance(fd, int) or fd < 0:
        return None
    try:
        dup = socket.socket(fileno=socket.dup(fd))
    except OSError:
        return None
    try:
        dup.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        return dup.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return None
    finally:
        dup.close()


class Recorder:
    """Records the bus in a background thread until :meth:`stop`.

    Parameters
    ----------
    bus : can.BusABC
        A bus connection of its own (the recorder closes it on stop).
    log_path : Path
        The candump ``.log`` file to write.
    channel : str
        Channel name written in the log lines (``vcan0`` for SocketCAN, ``udp0`` else).
    """

    def __init__(self, bus, log_path: Path, channel: str = "can0", mavlink=None):
        from protocols.codec import Codec
        from protocols.receiver import Receiver

        self.bus = bus
        self.rcvbuf_bytes = enlarge_rcvbuf(bus)
        self.log_path = Path(log_path)
        self.writer = can.CanutilsLogWriter(self.log_path, channel=channel)
        self.receiver = Receiver(Codec())
        self.sim_time_s = -1.0
        self.last_step = -1
        self.frames = 0
        self.mavlink = mavlink
        self.latest: dict[str, dict] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bus-recorder", daemon=True)
        self.error: str | None = None

    def start(self) -> "Recorder":
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=0.1)
                if msg is None:
                    continue
                if not msg.timestamp:
                    msg.timestamp = time.time()
                self.writer.on_message_received(msg)
                self.frames += 1
                frame = self.receiver.feed(msg)
                if frame is None:
                    continue
                self.latest[frame.name] = frame.signals
                if frame.name == "SIM_TIME":
                    self.sim_time_s = float(frame.signals["SIM_TIME_MS"]) / 1000.0
                    self.last_step = int(frame.signals["STEP"])
                    if self.mavlink is not None:
                        self.mavlink.update(self.sim_time_s, self.latest)
        except Exception as exc:  # noqa: BLE001 - reported in the summary, never a hang
            self.error = f"{type(exc).__name__}: {exc}"

    def stop(self) -> dict:
        """Stop, flush the log, close the bus; return the counts."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            self.writer.stop()
        finally:
            try:
                self.bus.shutdown()
            except Exception:  # noqa: BLE001
                pass
        return self.stats()

    def stats(self) -> dict:
        st = self.receiver.stats()
        st["frames_logged"] = self.frames
        st["rcvbuf_bytes"] = self.rcvbuf_bytes
        st["log"] = str(self.log_path)
        st["error"] = self.error
        rej = st.get("rejects", {})
        gaps = sum((st.get("counter", {}).get("gaps") or {}).values())
        st["counters_continuous"] = not (rej.get("counter_jump", 0) or
                                         rej.get("counter_repeat", 0) or gaps)
        return st
