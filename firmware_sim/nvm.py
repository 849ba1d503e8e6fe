"""The flight software's non-volatile memory: a checkpoint of the step's state, every cycle.

File format (little endian)::

    MAGIC (8 bytes) | header length (u32) | state length (u32) | header (JSON, UTF-8)
    | state (the STATE_DTYPE record's bytes) | SHA-256 of everything before (32 bytes)

The header carries the format version, the configuration fingerprint (:func:`fingerprint`:
the compiled configuration record and the state's layout), the sample time and STEP of the
cycle, a sequence number and the writer's pid.

**Atomic.** :func:`save` writes a temporary file beside the checkpoint, flushes it to the
disk (``fsync``) and renames it over the old one (``os.replace``): a process killed at any
instant (SIGKILL included) leaves the old file or the new one, never a torn one, and the
data are on the disk before the name points at them (a power cut between the two cannot
leave a renamed empty file).  A leftover temporary file is never read and is removed at the
next start.  Anything that is not a whole checkpoint (wrong magic, length, checksum, layout)
reads as corrupt.

:class:`Checkpointer` is what the shell of ``edt-fsw`` holds: at the first SIM_TIME it loads
the checkpoint and lets :func:`firmware_sim.restart.decide` choose warm or cold; after every
cycle it writes the new state.  Write failures (a full disk) are counted, never fatal.

**Off the cycle.** ``edt-fsw`` runs the checkpoint's file work in a writer thread of its own
(``background=True``): the cycle hands over a copy of its state; the thread encodes it,
writes, ``fsync``s and renames. An ``fsync`` waits for the file system's journal,
and on ext4 (``data=ordered``) for the dirty data of every other file in the transaction too
(the run's recordings): measured 15 ms p50 / 110 ms p99 on a loaded host (issue 23), against a
16.7 ms cycle at 60x, so in the cycle it made edt-fsw miss deadlines and, on a spike, fall
silent. A checkpoint handed over while the previous one is still being written replaces the
one waiting (``superseded``): the file is at most one write behind the last cycle, and a
restart coasts over that cycle or two like over the rest of the outage. The thread writes at
most once per :data:`MIN_INTERVAL_S` of wall time (every cycle up to 100x real time; in
lock-step, where a cycle takes about a millisecond, about every tenth, so that the disk
writes and their ``fsync``s do not take a core from the loop; a restart then coasts over
those few more steps).
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import struct
import threading
import time

import numpy as np

from firmware_sim import restart, step
from firmware_sim.records import STATE_DTYPE

MAGIC = b"EDTNVM\r\n"
VERSION = 1
_LENGTHS = struct.Struct("<II")
_DIGEST = 32
#: The background writer's shortest interval between two writes [s wall] (module docstring).
MIN_INTERVAL_S = 0.01


class CheckpointError(ValueError):
    """The file is not a usable checkpoint; the message is the reason (``corrupt: ...``)."""


def fingerprint(cfg: np.ndarray) -> str:
    """Identity of what a checkpoint may be loaded into: the compiled configuration record
    (:func:`firmware_sim.records.make_config`) and the state's layout."""
    h = hashlib.sha256()
    h.update(f"edt-nvm {VERSION} {STATE_DTYPE.descr!r}".encode())
    h.update(np.ascontiguousarray(cfg).tobytes())
    return h.hexdigest()[:32]


def encode(state: np.ndarray, fp: str, t_s: float, step: int, seq: int) -> bytes:
    """The checkpoint bytes of the state record ``state`` (1,)."""
    header = json.dumps({"version": VERSION, "fingerprint": fp, "t_s": t_s, "step": step,
                         "seq": seq, "pid": os.getpid()}).encode()
    payload = np.ascontiguousarray(state, dtype=STATE_DTYPE).tobytes()
    body = MAGIC + _LENGTHS.pack(len(header), len(payload)) + header + payload
    return body + hashlib.sha256(body).digest()


def decode(blob: bytes, fp: str) -> tuple[np.ndarray, dict]:
    """(state record (1,), header) of checkpoint bytes; :class:`CheckpointError` with the
    reason when they are not a whole checkpoint or not for configuration ``fp``."""
    head = len(MAGIC) + _LENGTHS.size
    if len(blob) < head + _DIGEST or blob[:len(MAGIC)] != MAGIC:
        raise CheckpointError("corrupt: not a checkpoint (magic or length)")
    n_header, n_state = _LENGTHS.unpack_from(blob, len(MAGIC))
    if len(blob) != head + n_header + n_state + _DIGEST:
        raise CheckpointError("corrupt: truncated or padded")
    if hashlib.sha256(blob[:-_DIGEST]).digest() != blob[-_DIGEST:]:
        raise CheckpointError("corrupt: checksum mismatch")
    try:
        header = json.loads(blob[head:head + n_header])
    except ValueError:
        raise CheckpointError("corrupt: header is not JSON") from None
    if header.get("version") != VERSION or n_state != STATE_DTYPE.itemsize:
        raise CheckpointError("corrupt: another format version or state layout")
    if header.get("fingerprint") != fp:
        raise CheckpointError("config_mismatch: written with another configuration")
    state = np.frombuffer(blob, STATE_DTYPE, count=1, offset=head + n_header).copy()
    return state, header


def save(path: str, blob: bytes, fsync: bool = True) -> None:
    """Write ``blob`` to ``path`` atomically (module doc)."""
    tmp = f"{path}.tmp.{os.getpid()}"
    with open(tmp, "wb") as fh:
        fh.write(blob)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)


def load(path: str, fp: str) -> tuple[np.ndarray | None, dict | None, str]:
    """(state, header, "") of the checkpoint at ``path``, or (None, None, reason)."""
    try:
        with open(path, "rb") as fh:
            blob = fh.read()
    except FileNotFoundError:
        return None, None, "no_checkpoint"
    except OSError as exc:
        return None, None, f"corrupt: cannot read ({exc.strerror or exc})"
    try:
        state, header = decode(blob, fp)
    except CheckpointError as exc:
        return None, None, str(exc)
    return state, header, ""


class Checkpointer:
    """edt-fsw's checkpoint file: the restart decision at the first cycle, a write after each.

    Parameters
    ----------
    path : str
        The checkpoint file (``--nvm``).
    fsw : firmware_sim.cycle.FlightSoftware
        The flight software whose state is saved and, on a warm restart, replaced.
    fsync : bool
        Flush every write to the disk before the rename (default; tests that only kill the
        process may turn it off).
    background : bool
        Write in a thread of its own (module doc: off the cycle); :meth:`close` writes the
        last one handed over and stops it. Default: in :meth:`after_cycle`.
    """

    def __init__(self, path: str, fsw, fsync: bool = True, background: bool = False):
        self.path = str(path)
        self.fsw = fsw
        self.fsync = fsync
        self.fp = fingerprint(fsw.cfg)
        self.seq = 0
        self.writes = 0
        self.write_errors = 0
        self.last_error = ""
        self.info: restart.Restart | None = None
        self.superseded = 0
        self.write_ms: list[float] = []       # duration of each write (file, fsync, rename)
        self._pending: tuple | None = None    # (state copy, t_s, step, seq) to write
        self._cv = threading.Condition()
        self._closing = False
        self._thread = None
        if background:
            self._thread = threading.Thread(target=self._writer, name="nvm-writer",
                                            daemon=True)
            self._thread.start()
        for tmp in glob.glob(glob.escape(self.path) + ".tmp.*"):   # a writer killed mid-write
            try:
                os.remove(tmp)
            except OSError:
                pass
        self.saved, self.header, self.why_none = load(self.path, self.fp)
        if self.saved is not None:
            # compile (or load from the cache) the warm path's kernel now, before the bus loop:
            # a first warm restart must not spend seconds of its first cycle in numba
            step.coast(self.saved.copy(), fsw.cfg, float(self.saved[0]["t_prev"]))

    def before_cycle(self, t_s: float) -> None:
        """At the first cycle: warm or cold (:func:`firmware_sim.restart.decide`)."""
        if self.info is not None:
            return
        st, self.info = restart.decide(self.saved, self.why_none, self.fsw.cfg,
                                       self.fsw.config, t_s)
        if st is not None:
            self.fsw.state[:] = st
        if self.header is not None:
            self.seq = int(self.header.get("seq", 0))
        self.saved = None

    def after_cycle(self, t_s: float, step: int) -> None:
        """Follow the NIS gate; write the state of the cycle just run."""
        if self.info is not None:
            self.info.follow(self.fsw.state)
        self.seq += 1
        if self._thread is None:
            self._write(encode(self.fsw.state, self.fp, t_s, step, self.seq))
            return
        handed = (self.fsw.state.copy(), t_s, step, self.seq)   # encoded by the writer
        with self._cv:
            if self._pending is not None:
                self.superseded += 1
            self._pending = handed
            self._cv.notify()

    def _write(self, blob: bytes) -> None:
        t0 = time.perf_counter()
        try:
            save(self.path, blob, self.fsync)
            self.writes += 1
        except OSError as exc:
            self.write_errors += 1
            self.last_error = str(exc)
        self.write_ms.append(1e3 * (time.perf_counter() - t0))

    def _writer(self) -> None:
        last = -float("inf")
        while True:
            with self._cv:
                while self._pending is None and not self._closing:
                    self._cv.wait()
                # at most one write per MIN_INTERVAL_S: a newer cycle handed over meanwhile
                # supersedes this one (closing: at once)
                rest = last + MIN_INTERVAL_S - time.monotonic()
                if rest > 0 and not self._closing:
                    self._cv.wait_for(lambda: self._closing, timeout=rest)
                handed, self._pending = self._pending, None
                if handed is None:
                    return                         # closing, nothing left
            self._write(encode(handed[0], self.fp, *handed[1:]))
            last = time.monotonic()

    def close(self, timeout_s: float = 5.0) -> None:
        """Write the last checkpoint handed over and stop the writer (background only)."""
        if self._thread is None:
            return
        with self._cv:
            self._closing = True
            self._cv.notify()
        self._thread.join(timeout=timeout_s)

    def report(self) -> dict:
        """The ``restart`` entry of the report (with the checkpoint's write counts)."""
        info = self.info.as_dict() if self.info is not None else \
            restart.Restart("cold", "no cycle yet").as_dict()
        ms = np.sort(np.asarray(self.write_ms, float))
        timing = {"p50": float(ms[ms.size // 2]), "p99": float(ms[int(0.99 * (ms.size - 1))]),
                  "max": float(ms[-1])} if ms.size else {}
        return {**info, "file": self.path, "writes": self.writes, "write_errors": self.write_errors,
                "superseded": self.superseded, "background": self._thread is not None,
                "write_ms": {k: round(v, 3) for k, v in timing.items()},
                **({"last_write_error": self.last_error} if self.last_error else {})}


__all__ = ["Checkpointer", "CheckpointError", "fingerprint", "encode", "decode", "save", "load"]
