"""Build and load the C flight software (firmware_sim/c) for the tests.

:func:`build` runs ``make -C firmware_sim/c`` (a no-op when it is current; ``make test`` has
built it already) with this interpreter as the Python that has cantools; :func:`library`
loads the test library ``.build/libedt-fsw-c-test.so`` (firmware_sim/c/test/harness.c) with
ctypes.
"""
from __future__ import annotations

import ctypes
import fcntl
import shutil
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / ".build"
BINARY = BUILD / "edt-fsw-c"
LIBRARY = BUILD / "libedt-fsw-c-test.so"


def build(target: str) -> None:
    """``make`` one target of firmware_sim/c/Makefile (``fsw-c`` or ``test-lib``)."""
    if shutil.which("gcc") is None:
        raise RuntimeError("gcc is missing: 'make fsw-c' installs it (Debian's gcc)")
    BUILD.mkdir(exist_ok=True)
    with open(BUILD / ".make.lock", "w") as lock:      # pytest-xdist workers build once
        fcntl.flock(lock, fcntl.LOCK_EX)
        out = subprocess.run(["make", "-s", "-C", str(ROOT / "firmware_sim" / "c"), target,
                              f"BUILD={BUILD}", f"PY={sys.executable}"],
                             capture_output=True, text=True, timeout=300)
    if out.returncode != 0:
        raise RuntimeError(f"make {target} failed:\n{out.stdout}\n{out.stderr}")


@lru_cache(maxsize=1)
def library() -> ctypes.CDLL:
    """The test library, built if needed, with the argument types of its entry points."""
    build("test-lib")
    lib = ctypes.CDLL(str(LIBRARY))
    u8p, dp, ip = ctypes.c_char_p, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    sig = {
        "h_nsig": (ctypes.c_int, [ctypes.c_uint32]),
        "h_signal_name": (ctypes.c_char_p, [ctypes.c_uint32, ctypes.c_int]),
        "h_encode": (ctypes.c_int, [ctypes.c_uint32, dp, ctypes.c_void_p]),
        "h_encode_cantools": (ctypes.c_int, [ctypes.c_uint32, dp, ctypes.c_void_p]),
        "h_decode": (ctypes.c_int, [ctypes.c_uint32, u8p, dp]),
        "h_encode_many": (None, [ctypes.c_uint32, ctypes.c_int, ctypes.c_void_p,
                                 ctypes.c_void_p, ctypes.c_void_p]),
        "h_decode_many": (None, [ctypes.c_uint32, ctypes.c_int, ctypes.c_void_p,
                                 ctypes.c_void_p, ctypes.c_void_p]),
        "h_frame_crc": (ctypes.c_uint8, [ctypes.c_uint32, u8p]),
        "h_crc8": (ctypes.c_uint8, [u8p, ctypes.c_int]),
        "h_sha256": (None, [u8p, ctypes.c_int, ctypes.c_void_p]),
        "h_hmac": (None, [u8p, ctypes.c_int, u8p, ctypes.c_int, ctypes.c_void_p]),
        "h_mac": (ctypes.c_uint64, [u8p, ctypes.c_uint32, u8p, ctypes.c_uint64, ctypes.c_uint]),
        "h_pdu_mac": (ctypes.c_uint64, [u8p, ctypes.c_uint32, u8p, ctypes.c_uint,
                                        ctypes.c_uint64, ctypes.c_uint]),
        "h_load_key": (ctypes.c_int, [ctypes.c_char_p, ctypes.c_void_p, ctypes.c_void_p,
                                      ctypes.c_int]),
        "h_full_step": (ctypes.c_int64, [ctypes.c_uint64, ctypes.c_int64, ctypes.c_uint]),
        "h_counter_seq": (None, [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint, ip]),
    }
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib
