"""One ``edt-fsw`` process on a test's bus (the bus tests of edt-fsw and its restart share it)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from hil_tests.conftest import bus_config_to_cli

ROOT = Path(__file__).resolve().parents[1]


class FswProc:
    """``python -m firmware_sim.process`` on ``bus_config`` with the run's key, writing its
    report to ``stats_file``; ``extra`` CLI options come last (they win). ``ready`` is set once
    edt-fsw has opened its bus; ``lines`` collects its stderr."""

    def __init__(self, bus_config: dict, key_file, stats_file, *extra: str):
        self.stats = Path(stats_file)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG"):
            env.pop(k, None)
        self.p = subprocess.Popen(
            [sys.executable, "-m", "firmware_sim.process", *bus_config_to_cli(bus_config),
             "--key-file", str(key_file), "--stats-file", str(self.stats),
             "--exit-after-idle", "30", *extra],
            cwd=ROOT, env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        self.lines: list[str] = []
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stderr:
            self.lines.append(line)
            if line.startswith("edt-fsw: bus:"):
                self.ready.set()

    def stop(self, sig=signal.SIGTERM, timeout=20):
        if self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            raise


def send_secured(bus, codec, msg, step: int) -> None:
    """Send a plant frame and its PLANT_AUTH, as the plant does (edt-fsw uses only frames
    their cryptographic PDU verified)."""
    bus.send(msg)
    bus.send(codec.crypto_pdu(msg, step))
