"""``disk_full``: the run folder on a small file system that fills up, and what was lost.

:meth:`SmallDisk.mount` (before anything is written to the run folder) moves ``edt-bench run``
into a mount namespace of its own (``unshare(CLONE_NEWNS)``, propagation private: nothing is
seen by, or left behind on, the machine) and mounts a small tmpfs on the run folder; the
children inherit it. :meth:`SmallDisk.fill` writes a filler file until the kernel answers
ENOSPC, so from then on every write into the run folder fails as on a full disk.
:meth:`SmallDisk.release` (after the children have exited) removes the filler, copies what the
tmpfs holds into the real run folder underneath (through a descriptor opened before the mount)
and unmounts it.

:func:`not_recorded` says, for the summary, what the run folder lacks: files that were never
written, the frames the recorder could not log, log lines the supervisor could not write.
"""
from __future__ import annotations

import ctypes
import errno
import os
import shutil
import subprocess
from pathlib import Path

from bench.errors import BenchError

CLONE_NEWNS = 0x00020000
#: Size of the tmpfs [bytes]: room for the start of any run (config, logs); filled anyway.
SIZE_BYTES = 16 * 1024 * 1024
FILLER = ".disk_full.filler"
#: What the run folder holds once each producer exited normally (docs/operator.md "Run
#: folders"): producer -> files. A file missing because its producer crashed or was killed is
#: the crash's story (``crash``, ``exit_codes``), not a recording failure.
EXPECTED = {"supervisor": ("config.json", "bus.log"), "plant": ("truth.npz", "plant_stats.json"),
            "fsw": ("fsw_stats.json",)}

def _run(cmd: list[str]) -> None:
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise BenchError(f"fault disk_full: {' '.join(cmd)}: {res.stderr.strip()}")


class SmallDisk:
    """The run folder as a small tmpfs in a private mount namespace (module docstring)."""

    def __init__(self, out: Path, under_fd: int):
        self.out = Path(out)
        self.under_fd = under_fd
        self.filled = False
        self.released = False

    @classmethod
    def mount(cls, out: Path) -> "SmallDisk":
        if os.geteuid() != 0:
            raise BenchError("fault disk_full: mounting a small file system on the run folder "
                             "needs root (CAP_SYS_ADMIN)")
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        if any(out.iterdir()):
            raise BenchError(f"fault disk_full: the run folder {out} must be empty")
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.unshare(CLONE_NEWNS) != 0:
            err = ctypes.get_errno()
            raise BenchError(f"fault disk_full: unshare(CLONE_NEWNS): {os.strerror(err)}")
        _run(["mount", "--make-rprivate", "/"])
        fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
        _run(["mount", "-t", "tmpfs", "-o", f"size={SIZE_BYTES},mode=0755", "edt-disk-full",
              str(out)])
        return cls(out, fd)

    def fill(self) -> None:
        """Write the filler until the file system is full (ENOSPC)."""
        chunk = b"\0" * 65536
        with open(self.out / FILLER, "wb", buffering=0) as fh:
            for size in (65536, 4096, 1):
                try:
                    while True:
                        fh.write(chunk[:size])
                except OSError as exc:
                    if exc.errno != errno.ENOSPC:
                        raise
        self.filled = True

    def release(self) -> None:
        """Filler out, contents copied to the real run folder, tmpfs unmounted."""
        if self.released:
            return
        self.released = True
        try:
            (self.out / FILLER).unlink(missing_ok=True)
            for path in sorted(self.out.rglob("*")):
                rel = path.relative_to(self.out)
                if path.is_dir():
                    os.mkdir(str(rel), dir_fd=self.under_fd)
                elif path.is_file():
                    fd = os.open(str(rel), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644,
                                 dir_fd=self.under_fd)
                    with open(fd, "wb") as dst, open(path, "rb") as src:
                        shutil.copyfileobj(src, dst)
        finally:
            _run(["umount", "-l", str(self.out)])
            os.close(self.under_fd)


def trim_to_last_line(path: Path) -> int:
    """Cut a text log that a full disk left with half a line back to its last whole line (a
    truncation needs no space); returns the bytes cut. Keeps bus.log readable by candump
    readers."""
    try:
        with open(path, "rb+") as fh:
            end = fh.seek(0, os.SEEK_END)
            fh.seek(max(0, end - 65536))
            tail = fh.read()
            cut = len(tail) - (tail.rfind(b"\n") + 1)
            if cut:
                fh.truncate(end - cut)
            return cut
    except OSError:
        return 0


def not_recorded(out: Path, recorder: dict, logs: dict, exit_codes: dict) -> dict:
    """What the run folder lacks: ``{file: why}`` (empty when everything was recorded).

    Parameters
    ----------
    out : Path
        The run folder (after :meth:`SmallDisk.release`, if any).
    recorder : dict
        The recorder's stats (``error``/``error_at_s``: it stopped listening; ``log_error``,
        ``frames_not_logged``, ``log_error_at_s``: bus.log stopped taking frames).
    logs : dict
        ``{file name: error or None}`` of the children's logs the supervisor writes.
    exit_codes : dict
        The children's exit codes (``plant``, ``fsw``): only a producer that exited normally
        (0, or 130 when interrupted) owes its files.
    """
    missing: dict[str, str] = {}
    for producer, names in EXPECTED.items():
        if producer != "supervisor" and exit_codes.get(producer) not in (0, 130):
            continue
        for name in names:
            if not (Path(out) / name).is_file():
                missing[name] = "not written"
    if recorder.get("error"):
        at = recorder.get("error_at_s")
        missing["bus.log"] = (f"the recorder stopped listening"
                              f"{'' if at is None else f' at sim t = {at:g} s'} "
                              f"({recorder['error']})")
    elif recorder.get("log_error"):
        at = recorder.get("log_error_at_s")
        missing["bus.log"] = (f"{recorder.get('frames_not_logged', 0)} frames not logged"
                              f"{'' if at is None else f' from sim t = {at:g} s'} "
                              f"({recorder['log_error']})")
    for name, err in logs.items():
        if err:
            missing[name] = f"incomplete ({err})"
    return missing
