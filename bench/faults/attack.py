"""The attack faults: a third node on the bus, ``edt-bench inject`` started by the supervisor.

``spoof`` (a frame of the DBC with chosen signals, a valid CRC, the genuine producer's counter
and a MAC it cannot compute), ``replay`` (the frames this run's recorder logged so far, sent
again with their spacing) and ``babble`` (one high-priority ID as fast as the bus takes it) are
the modes of :mod:`bench.commands.inject` (the bus-trust work); :class:`Attack` runs one as a
child process on the run's bus for ``duration_s`` of wall time from ``at_s`` and keeps its
JSON report (what it sent) for the verdict.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

from bench.faults.action import Action

NAMES = ("spoof", "replay", "babble")


def inject_args(inj, out) -> list[str]:
    """The ``edt-bench inject`` arguments of one attack injection (run folder ``out``)."""
    p = inj.params
    dur = ["--duration", f"{inj.duration_s:g}"]
    if inj.name == "spoof":
        return ["spoof", p["frame"], *p["signals"].split(), "--rate", f"{p['rate_hz']:g}", *dur]
    if inj.name == "babble":
        return ["babble", "--id", p["id"], "--rate", p["rate"], *dur]
    source = out / "replay_source.log"
    return ["replay", str(source), *dur]


class Attack(Action):
    """One ``edt-bench inject`` child (see the module docstring)."""

    wall_duration = True

    def start(self, t_s):
        out = self.r.children.run_dir
        if self.inj.name == "replay":
            # what the recorder has logged up to now: the frames of this very run
            shutil.copyfile(out / "bus.log", out / "replay_source.log")
        cmd = [sys.executable, "-m", "bench.commands.inject", *inject_args(self.inj, out),
               "--log", str(out / f"inject_{self.inj.name}.log")]
        self.stdout = open(out / f"inject_{self.inj.name}.json", "w+")
        self.proc = subprocess.Popen(cmd, stdout=self.stdout, stderr=subprocess.DEVNULL,
                                     env=dict(self.r.children.env), start_new_session=True)
        self.r.event(f"fault {self.inj.name}: edt-bench inject {self.inj.name} started at sim "
                     f"t = {t_s:g} s (pid {self.proc.pid})")

    def due(self, t_s, wall):
        """The injector ends by itself after its duration (30 s of grace, then it is killed)."""
        return self.proc.poll() is not None or wall - self._t_wall >= self.inj.duration_s + 30

    def stop(self, t_s):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self.stdout.seek(0)
        try:
            sent = json.loads(self.stdout.read() or "{}")
        except json.JSONDecodeError:
            sent = {}
        self.stdout.close()
        self.report["counts"] = {"sent": sent.get("sent", {}), "send_errors":
                                 sent.get("send_errors", sent.get("errors", 0))}
        self.r.event(f"fault {self.inj.name}: edt-bench inject ended (exit "
                     f"{self.proc.returncode}), sent {sum(self.report['counts']['sent'].values())} "
                     f"frames")
