"""Golden logs: a replay's inputs and answers, written so that the same answers make the same
bytes.

A golden log is a candump log like ``bus.log``, so that it is itself replayable: per step,
the frames fed (as recorded, one burst per step) and then the flight software's answers, in
their order of arrival, each with its MAC zeroed and its counter renumbered (the MAC is of the
replay's key, new every time; the counters depend on how many of the start-up handshake's
bursts the flight software answered, which is wall-clock timing): every output signal as
sent. The cryptographic PDUs are left out (a replay makes its own under a
fresh key; the frames the recorder refused are kept, on the channel ``refused``, and fed as
recorded: :mod:`bench.replay.log`) and the timestamps are the simulation time (step x period, plus 1 µs per frame
within the step), not the wall clock: a replay that gives the same answers writes the same
file, byte for byte (``cmp`` is a determinism check). A name ending in ``.gz`` is written
gzip-compressed (no timestamp in the gzip header, for the same reason).

Written to a temporary file beside the target and renamed over it: a golden log is never
half-written.
"""
from __future__ import annotations

import gzip
import io
import os
import tempfile
from pathlib import Path

from bench.replay.log import REFUSED_CHANNEL
from protocols.e2e import frame_crc

#: Spacing of the frames of one step in a golden log's timestamps [s].
FRAME_SPACING_S = 1e-6


def lines(log, answers: dict, codec, channel: str = "golden") -> list[str]:
    """The golden log's lines for a cut log and the replay's ``{step: [Frame]}``."""
    out = []
    period_s = log.period_ms / 1000.0
    sent: dict[int, int] = {}
    for step in log.steps:
        frames = [(r.raw, REFUSED_CHANNEL) if r.refused else (r.frame, channel)
                  for r in step.inputs]
        for f in answers.get(step.k, ()):
            n = sent[f.arbitration_id] = sent.get(f.arbitration_id, -1) + 1
            frames.append((_Answer(f.arbitration_id, normalised(codec, f, n)), channel))
        for i, (frame, chan) in enumerate(frames):
            t = step.k * period_s + i * FRAME_SPACING_S
            fid = (f"{frame.arbitration_id:08X}" if getattr(frame, "is_extended_id", False)
                   else f"{frame.arbitration_id:03X}")
            out.append(f"({t:.6f}) {chan} {fid}#{bytes(frame.data).hex().upper()}\n")
    return out


class _Answer:
    __slots__ = ("arbitration_id", "data")

    def __init__(self, arbitration_id: int, data: bytes):
        self.arbitration_id, self.data = arbitration_id, data


def normalised(codec, frame, n: int) -> bytes:
    """An answer's bytes as a golden log keeps them: its MAC (of the replay's key) zeroed, its
    counter renumbered ``n`` (the n-th of its ID in the golden log), its CRC made again; every
    output signal as the flight software sent it."""
    spec = codec.spec_by_id(frame.arbitration_id)
    bits = int.from_bytes(bytes(frame.data), "little")
    if spec.mac_field is not None:
        start, length = spec.mac_field
        bits &= ~(((1 << length) - 1) << start)
    sig = spec.message.get_signal_by_name("COUNTER")
    bits &= ~(((1 << sig.length) - 1) << sig.start)
    bits |= (n % (1 << sig.length)) << sig.start
    data = bytearray(bits.to_bytes(8, "little"))
    data[7] = frame_crc(spec.frame_id, data)
    return bytes(data)


def encoded(path: str | Path, text_lines: list[str]) -> bytes:
    """The bytes :func:`write` writes to ``path`` (gzip, without a timestamp, for ``.gz``)."""
    data = "".join(text_lines).encode("ascii")
    if Path(path).suffix == ".gz":
        buf = io.BytesIO()
        with gzip.GzipFile(filename="", mode="wb", fileobj=buf, mtime=0) as gz:
            gz.write(data)
        data = buf.getvalue()
    return data


def write(path: str | Path, text_lines: list[str]) -> None:
    """Write a golden log atomically (gzip for ``.gz``)."""
    path = Path(path)
    data = encoded(path, text_lines)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
