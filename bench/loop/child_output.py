"""A child's output: a pipe read by the supervisor, written to its log file, never blocking it.

The children of ``edt-bench run`` (the plant, edt-fsw) write their stdout and stderr into a
pipe; a thread of the supervisor copies it into ``plant.stderr`` / ``fsw.stderr`` in the run
folder and keeps the last lines in memory. When the run folder stops taking writes (a full
disk, fault ``disk_full``), the child notices nothing: its ``print`` still succeeds, the
supervisor stops writing the file, counts what it could not write (:attr:`LogPump.error`,
:attr:`LogPump.lost_bytes`) and still has the tail for a crash report.
"""
from __future__ import annotations

import os
import threading
from collections import deque
from pathlib import Path

#: Lines kept in memory for a crash report.
TAIL_LINES = 50


class LogPump:
    """Copies one child's output pipe into ``path`` (appending) until the child closes it.

    Attributes
    ----------
    fd : int
        The pipe's write end, for ``subprocess.Popen(stdout=fd, stderr=STDOUT)``; closed in
        the supervisor by :meth:`started` once the child holds it.
    error : str or None
        Why the file stopped taking writes, if it did.
    lost_bytes : int
        Output not written to the file after that.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.tail: deque[str] = deque(maxlen=TAIL_LINES)
        self.error: str | None = None
        self.lost_bytes = 0
        self._read_fd, self.fd = os.pipe()
        try:
            self._file = open(self.path, "ab", buffering=0)
        except OSError as exc:
            self._file = None
            self.error = exc.strerror or str(exc)
        self._thread = threading.Thread(target=self._run, name=f"log-{self.path.name}",
                                        daemon=True)
        self._thread.start()

    def started(self) -> None:
        """The child has the write end: close the supervisor's copy (EOF when it exits)."""
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def _run(self) -> None:
        with os.fdopen(self._read_fd, "rb", buffering=0) as pipe:
            pending = b""
            while True:
                chunk = pipe.read(65536)
                if not chunk:
                    break
                self._write(chunk)
                pending += chunk
                *lines, pending = pending.split(b"\n")
                self.tail.extend(ln.decode(errors="replace") for ln in lines)
            if pending:
                self.tail.append(pending.decode(errors="replace"))
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                self.error = self.error or (exc.strerror or str(exc))

    def _write(self, chunk: bytes) -> None:
        if self._file is not None and self.error is None:
            try:
                self._file.write(chunk)
                return
            except OSError as exc:
                self.error = exc.strerror or str(exc)
        self.lost_bytes += len(chunk)

    def close(self, timeout_s: float = 5.0) -> None:
        """Wait until the child's output is copied (the child has exited)."""
        self.started()
        self._thread.join(timeout=timeout_s)

    def last_lines(self, n: int = 12) -> str:
        return "\n".join(list(self.tail)[-n:])
