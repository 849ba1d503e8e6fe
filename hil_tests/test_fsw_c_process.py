"""The C flight software as a program: ``.build/edt-fsw-c`` on the test bus.

(Its command line: hil_tests/test_fsw_c_cli.py; the closed loop under edt-bench run --fsw:
hil_tests/test_fsw_c_loop.py.)

* The process-level cross-check (issue 18, item 4): fed the same frames -- the recorded
  closed-loop inputs of ``hil_tests/data/fsw_c_inputs.csv`` (run "active", steps 0..559:
  a silent TAM_SC, a saturated TAM_TETHER, a lost current, ground overrides, mode and
  threshold changes as GND_CMD frames), encoded and signed as the plant and the GND node
  do -- ``edt-fsw`` and ``edt-fsw-c`` answer every step with the same command and reason,
  the same health and estimates within 1e-6 rad (1e-8 rad/s: the frames' LSBs), and every
  frame they send verifies with the run's key.
* Robustness: garbage, malformed, forged and replayed frames in the middle of the
  protocol change nothing of what it answers, and are counted as rejects.
* It flies ``edt-bench plant``: every command applied, none refused, and the plant stores
  its estimates (the same as edt-fsw's on the same run: the plant is deterministic in
  lock-step, the two flight software give the same commands).
"""
from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from protocols.codec import Codec, FrameError
from protocols.e2e import frame_crc
from protocols.ground_cmd import BY_ID

import wallclock
from hil_tests.conftest import bus_config_to_cli
from hil_tests.fsw_c_build import BINARY, build
from hil_tests.fsw_proc import FswProc

ROOT = Path(__file__).resolve().parents[1]
INPUTS = ROOT / "hil_tests" / "data" / "fsw_c_inputs.csv"
# edt-fsw's start-up (numba cache load): ~1-10 s on a loaded host; both bounds times the vcan
# stage's measured slowdown (wallclock.py)
STARTUP_S = wallclock.budget_s(90.0, "startup")
ANSWER_S = wallclock.budget_s(10.0, "roundtrip")
OWN = ("EDT_SWITCH_CMD", "FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_PARAMS", "FSW_HEALTH")


@pytest.fixture(scope="module")
def binary() -> Path:
    build("fsw-c")
    return BINARY


# ---- a plant and GND node played by the test --------------------------------------------
class CProc:
    """edt-fsw-c on ``bus_config`` with the run's key; stderr collected, ready once its
    bus is open."""

    def __init__(self, binary, bus_config, key_file, stats_file, *extra, idle_s=60):
        env = {k: v for k, v in os.environ.items() if not k.startswith(("EDT_", "CAN_"))}
        self.stats = Path(stats_file)
        self.p = subprocess.Popen(
            [str(binary), *bus_config_to_cli(bus_config), "--key-file", str(key_file),
             "--stats-file", str(stats_file), "--exit-after-idle", str(idle_s), *extra],
            env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        self.lines = [self.p.stderr.readline()]
        self.ready = self.lines[0].startswith("edt-fsw-c: bus:")

    def stop(self):
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        rc = self.p.wait(20)
        self.lines += self.p.stderr.readlines()
        return rc


class Feeder:
    """Sends the plant's frames of one step (each followed by its PLANT_AUTH) and the GND
    node's GND_CMD, and collects the flight software's answer of each step."""

    def __init__(self, bus_config, run_key):
        self.codec = Codec(key=run_key)
        self.check = Codec(key=run_key)
        self.bus = can.Bus(**bus_config)
        self.answers: dict[int, dict] = {}
        self.bad_auth = 0
        self.last_sim = None

    def secured(self, name, step, **signals):
        msg = self.codec.encode(name, saturate=True, **signals)
        pdu = self.codec.crypto_pdu(msg, step)
        self.bus.send(msg)
        self.bus.send(pdu)
        if name == "SIM_TIME":
            self.last_sim = (msg, pdu)

    def ground(self, label, value, step_seen):
        self.bus.send(self.codec.encode("GND_CMD", PARAM=BY_ID[label].code, VALUE=value,
                                        STEP=step_seen))

    def step(self, k, row):
        if row["sc_present"] == "1":
            self.secured("TAM_SC", k, BX=float(row["sc_x_nt"]), BY=float(row["sc_y_nt"]),
                         BZ=float(row["sc_z_nt"]), STATUS=int(row["sc_status"]))
        if row["tet_present"] == "1":
            self.secured("TAM_TETHER", k, BX=float(row["tet_x_nt"]), BY=float(row["tet_y_nt"]),
                         BZ=float(row["tet_z_nt"]), STATUS=int(row["tet_status"]))
        if row["current_ma"] not in ("", "nan"):
            self.secured("EDT_HK", k, CURRENT=float(row["current_ma"]), SWITCH_STATE=1,
                         WATCHDOG=0, CATHODE=1, DEPLOYED_LEN=1000.0)
        self.secured("SIM_TIME", k, SIM_TIME_MS=1000 * k, STEP=k)

    def collect(self, k, deadline_s=ANSWER_S):
        """Read until the FSW_AUTH of FSW_HEALTH of step k (the cycle's last frame), every
        secured frame checked against its MAC or PDU at freshness k."""
        end = time.monotonic() + deadline_s
        frames, pending = self.answers.setdefault(k, {}), {}
        while time.monotonic() < end:
            msg = self.bus.recv(0.5)
            if msg is None:
                continue
            try:
                f = self.check.decode(msg)
            except FrameError:
                continue                    # another node's garbage (the robustness test)
            if f.name not in OWN and f.name != "FSW_AUTH":
                continue
            if f.name == "FSW_AUTH":
                name = self.check.link_of(f)
                if not (name in pending and self.check.verify_pdu(f, pending.pop(name), k)):
                    self.bad_auth += 1
                elif name == "FSW_HEALTH":
                    return frames
                continue
            if f.name == "EDT_SWITCH_CMD" and not self.check.verify(f, k):
                self.bad_auth += 1
            frames[f.name] = f.signals
            pending[f.name] = f
        raise AssertionError(f"no answer to step {k}")


def rows_active(n=560):
    rows = [r for r in csv.DictReader(INPUTS.open()) if r["run"] == "active"]
    assert [float(r["t_s"]) for r in rows[:n]] == [float(k) for k in range(n)]
    return rows[:n]


def ground_commands(rows):
    """The GND_CMD frames the rows imply, per step: (label, value) before that step."""
    out, prev = {}, -1
    for k, r in enumerate(rows):
        cmds = []
        if int(r["ground"]) != prev:
            cmds.append(("EDT_GND_OVR", float(r["ground"])))
            prev = int(r["ground"])
        if r["mode"]:
            cmds.append(("EDT_MODE", float(("passive", "active", "open").index(r["mode"]))))
        if r["v_tilde_threshold"]:
            cmds.append(("EDT_VT_TH", float(r["v_tilde_threshold"])))
        if r["power_threshold_w"]:
            cmds.append(("EDT_P_TH", float(r["power_threshold_w"])))
        if cmds:
            out[k] = cmds
    return out


def fly(feeder, rows, garbage=None):
    cmds = ground_commands(rows)
    for k, row in enumerate(rows):
        for j, (label, value) in enumerate(cmds.get(k, ())):
            feeder.ground(label, value, k - 1 - j)   # one per step seen: k-1, k-2
        if garbage is not None:
            garbage(k)
        feeder.step(k, row)
        feeder.collect(k)
    return feeder.answers


def compare(py: dict, c: dict) -> dict:
    """Per step: the same frames, command, reason, health; estimates within the LSBs."""
    assert py.keys() == c.keys()
    worst = {"angle_rad": 0.0, "rate_rad_s": 0.0}
    for k in py:
        assert py[k].keys() == c[k].keys(), (k, py[k].keys(), c[k].keys())
        for name in ("EDT_SWITCH_CMD", "FSW_PARAMS", "FSW_HEALTH"):
            for sig, v in py[k][name].items():
                assert c[k][name][sig] == pytest.approx(v, abs=1e-9), (k, name, sig)
        if "FSW_STATE_ANG" in py[k]:
            for sig in ("ALPHA", "BETA"):
                worst["angle_rad"] = max(worst["angle_rad"], abs(
                    py[k]["FSW_STATE_ANG"][sig] - c[k]["FSW_STATE_ANG"][sig]))
            for sig in ("ALPHA_RATE", "BETA_RATE"):
                worst["rate_rad_s"] = max(worst["rate_rad_s"], abs(
                    py[k]["FSW_STATE_RATE"][sig] - c[k]["FSW_STATE_RATE"][sig]))
    return worst


@pytest.mark.bus
def test_c_and_python_flight_software_agree_on_the_same_recorded_frames(
        binary, bus_config_factory, tmp_path, key_file, run_key):
    rows = rows_active()
    answers = {}
    for who in ("edt-fsw", "edt-fsw-c"):
        cfg = bus_config_factory()
        stats = tmp_path / f"{who}.json"
        proc = (FswProc(cfg, key_file, stats) if who == "edt-fsw"
                else CProc(binary, cfg, key_file, stats))
        try:
            if who == "edt-fsw":
                assert proc.ready.wait(STARTUP_S), "".join(proc.lines)
            else:
                assert proc.ready, proc.lines
            feeder = Feeder(cfg, run_key)
            time.sleep(0.3)        # udp_host: let the group joins settle
            answers[who] = fly(feeder, rows)
            assert feeder.bad_auth == 0, f"{who}: frames that do not verify"
            feeder.bus.shutdown()
        finally:
            assert proc.stop() == 0, (who, proc.lines[-5:])
        report = json.loads(stats.read_text())
        assert report["cycles"] == len(rows)
        if who == "edt-fsw-c":
            rej = report["receiver"]["rejects"]
            assert sum(rej.values()) == 0, rej
            assert report["ground"]["applied"] == {"GND_OVR": 3, "MODE": 3, "VT_TH": 2,
                                                   "P_TH": 2}
    py, c = answers["edt-fsw"], answers["edt-fsw-c"]
    worst = compare(py, c)
    # bit-identical estimates give identical frames; the bound is 1e-6 rad
    assert worst["angle_rad"] <= 1e-6 and worst["rate_rad_s"] <= 1e-8, worst
    converged = [k for k in c if "FSW_STATE_ANG" in c[k]]
    assert len(converged) >= 200, "the run must exercise the estimate frames"  # 262 steps
    reasons = {c[k]["EDT_SWITCH_CMD"]["REASON"] for k in c}
    # REASON (VAL_ 64): 0 MODE, 1..3 the Sec. V law, 5 GROUND, 6 ACQUIRING
    assert {0, 5, 6} <= reasons and reasons & {1, 2, 3}, reasons


class Garbage:
    """Per step, frames a bus may carry that must change nothing: malformed, foreign,
    forged, replayed; on udp_host also datagrams that are not in the bus's format."""

    def __init__(self, bus_config, feeder, seed=18):
        self.rng = np.random.default_rng(seed)
        self.feeder = feeder
        self.bus = can.Bus(**bus_config)
        self.forger = Codec()                         # no key, its own counters
        self.udp = None
        if bus_config["interface"] == "udp_host":
            self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.udp.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            self.udp.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                                socket.inet_aton("127.0.0.1"))
            self.to = (bus_config["channel"], bus_config["port"])

    def raw(self, arbitration_id, data, **kw):
        kw.setdefault("is_extended_id", False)      # python-can's default is extended
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, **kw))

    def __call__(self, k):
        r = self.rng
        junk = bytes(r.integers(0, 256, 8, dtype=np.uint8))
        self.raw(0x101, junk)                                         # bad CRC
        self.raw(0x080, junk[:3], dlc=3)                              # bad DLC
        self.raw(0x7FF, junk)                                         # unknown ID
        self.raw(0x101, junk, is_extended_id=True)                    # extended ID
        self.raw(0x080, b"", is_remote_frame=True, dlc=8)             # remote frame
        bad = junk[:7] + bytes([frame_crc(0x040, junk) ^ 0xFF])       # never decodes
        self.raw(0x040, bad)                                          # foreign (own ID)
        f = self.forger
        self.bus.send(f.encode("TAM_SC", BX=60000.0, BY=0.0, BZ=0.0, STATUS=0))  # no PDU
        self.bus.send(f.encode("PLANT_AUTH", LINK=1, STEP=k % 256,
                               AUTHENTICATOR=int(r.integers(0, 1 << 40))))      # forged
        self.bus.send(f.encode("GND_CMD", PARAM=0, VALUE=1.0, STEP=k % 256,
                               MAC=int(r.integers(0, 1 << 24))))                 # bad MAC
        self.bus.send(f.encode("SIM_TIME", SIM_TIME_MS=1000 * (k + 5), STEP=k + 5))
        if self.feeder.last_sim is not None:     # the genuine clock of step k-1 replayed
            for msg in self.feeder.last_sim:
                self.bus.send(msg)
        if self.udp is not None:
            for d in (b"", b"EDT1", b"EDT0" + bytes(14), b"EDT1\x00\x08" + bytes(70),
                      bytes(r.integers(0, 256, int(r.integers(1, 80)), dtype=np.uint8))):
                self.udp.sendto(d, self.to)


@pytest.mark.bus
def test_garbage_and_forgeries_change_nothing_it_answers(binary, bus_config_factory,
                                                         tmp_path, key_file, run_key):
    rows = rows_active(120)
    answers, reports = {}, {}
    for label in ("clean", "garbage"):
        cfg = bus_config_factory()
        proc = CProc(binary, cfg, key_file, tmp_path / f"{label}.json")
        try:
            assert proc.ready, proc.lines
            feeder = Feeder(cfg, run_key)
            time.sleep(0.3)
            answers[label] = fly(feeder, rows, Garbage(cfg, feeder) if label == "garbage"
                                 else None)
            assert feeder.bad_auth == 0
        finally:
            assert proc.stop() == 0, proc.lines[-5:]
        reports[label] = json.loads((tmp_path / f"{label}.json").read_text())
    assert answers["garbage"] == answers["clean"]
    rej = reports["garbage"]["receiver"]["rejects"]
    n = len(rows)
    for reason in ("bad_crc", "bad_dlc", "unknown_id", "extended_id", "remote_or_error_frame",
                   "foreign"):
        assert rej[reason] >= n, (reason, rej)
    assert rej["bad_mac"] >= 2 * n, rej        # the TAM without a PDU, the forged PDU, GND_CMD
    # the replayed clock and its PDU from step 2 on (step 0 again at step 1 is the start-up
    # handshake's repeat, and its counter is the original's: counter_repeat)
    assert rej["implausible"] >= 2 * (n - 2) and rej["counter_repeat"] >= 1, rej
    assert reports["garbage"]["cycles"] == n
    if cfg["interface"] == "udp_host":
        assert reports["garbage"]["bus"]["malformed_datagrams"] >= 3 * n


def _first_difference(key: str, same: np.ndarray, tmp_path: Path) -> str:
    """Where the two runs' ``key`` first differ, and whether their inputs did: the truth
    columns that differ by then (the plant's determinism), the steps either flight software
    flew without a TAM, and both flight software's receive counts."""
    k = int(np.argmin(same))
    runs = {}
    for who in ("edt-fsw", "edt-fsw-c"):
        with np.load(tmp_path / who / "truth.npz") as z:
            runs[who] = {name: z[name] for name in z.files}
    a, b = runs["edt-fsw"], runs["edt-fsw-c"]
    truth = [name for name in a if not name.startswith(("est_", "fsw_")) and name in b
             and a[name].dtype.kind == "f"
             and not np.array_equal(a[name][:k + 1], b[name][:k + 1], equal_nan=True)]
    missing = {who: [int(s) for col in ("fsw_tam_sc_missing", "fsw_tam_tet_missing")
                     for s in np.flatnonzero(r.get(col, np.zeros(1)) == 1)]
               for who, r in runs.items()}
    rx = {who: json.loads((tmp_path / f"{who}.json").read_text()).get("receiver", {})
          for who in runs}
    return (f"{key} differs first at step {k} ({a.get(key)[k]!r} vs {b.get(key)[k]!r}); "
            f"truth columns differing by then: {truth}; steps flown without a TAM: {missing}; "
            f"accepted: {[(w, r.get('accepted')) for w, r in rx.items()]}; rejects: "
            f"{[(w, {n: c for n, c in r.get('rejects', {}).items() if c}) for w, r in rx.items()]}")


@pytest.mark.bus
@pytest.mark.parametrize("replayed", ["SIM_TIME", "TAM_SC"])
def test_a_replayed_pair_between_a_frame_and_its_pdu_costs_nothing(
        binary, bus_config_factory, tmp_path, key_file, run_key, replayed):
    """verify's SEC-05 attack as it can land (ICD 7.3): step 2's SIM_TIME (or TAM_SC) and its
    PDU sent again between step k's and step k's PDU (k = 5..7). The replay is refused (an
    old step), and step k is still answered with its TAM_SC (FSW_HEALTH TAM_SC_MISSING 0):
    the genuine frame, held before the replay, waits for its own PDU. Before, the replay's
    verified PDU condemned it as bad_mac: a SIM_TIME's step went unanswered (1 run of the
    whole campaign in 4), a TAM_SC's step flew without it."""
    cfg = bus_config_factory()
    proc = CProc(binary, cfg, key_file, tmp_path / "c.json")
    tam = dict(BX=2e4, BY=1e3, BZ=-2e4, STATUS=0)
    try:
        assert proc.ready, proc.lines
        feeder = Feeder(cfg, run_key)
        time.sleep(0.3)
        replay, missing = None, {}
        for k in range(10):
            for name, signals in (("TAM_SC", tam), ("TAM_TETHER", tam),
                                  ("SIM_TIME", dict(SIM_TIME_MS=1000 * k, STEP=k))):
                msg = feeder.codec.encode(name, **signals)
                pdu = feeder.codec.crypto_pdu(msg, k)
                feeder.bus.send(msg)
                if name == replayed and 5 <= k <= 7:
                    for old in replay:
                        feeder.bus.send(old)
                feeder.bus.send(pdu)
                if name == replayed and k == 2:
                    replay = (msg, pdu)
            answer = feeder.collect(k)
            assert "EDT_SWITCH_CMD" in answer, k
            missing[k] = answer["FSW_HEALTH"]["TAM_SC_MISSING"]
    finally:
        assert proc.stop() == 0, proc.lines[-5:]
    assert missing == dict.fromkeys(range(10), 0), missing
    report = json.loads((tmp_path / "c.json").read_text())
    rej = report["receiver"]["rejects"]
    assert report["cycles"] == 10 and rej["implausible"] == 6 and rej["bad_mac"] == 0, rej


@pytest.mark.bus
def test_it_flies_the_plant_like_edt_fsw(binary, bus_config_factory, tmp_path, key_file):
    """edt-bench plant in lock-step with each flight software: every command applied, and
    -- the plant being deterministic in lock-step -- the same estimates stored."""
    seconds = 300
    est = {}
    for who in ("edt-fsw", "edt-fsw-c"):
        cfg = bus_config_factory()
        out = tmp_path / who
        stats = tmp_path / f"{who}.json"
        # the plant's start-up (its ionosphere grid) takes ~100 s on a loaded host: no idle
        # exit before it
        fsw = (FswProc(cfg, key_file, stats, "--exit-after-idle", "900") if who == "edt-fsw"
               else CProc(binary, cfg, key_file, stats, idle_s=900))
        try:
            plant = subprocess.run(
                [sys.executable, "-m", "bench.commands.plant", *bus_config_to_cli(cfg),
                 "--scenario", "active", "--duration", str(seconds), "--speed", "lockstep",
                 "--key-file", str(key_file), "--out", str(out), "--json"],
                cwd=ROOT, capture_output=True, text=True, timeout=600)
        finally:
            assert fsw.stop() == 0
        assert plant.returncode == 0, plant.stderr[-3000:]
        s = json.loads(plant.stdout)
        with np.load(out / "truth.npz") as z:
            est[who] = {k: z[k] for k in z.files if k.startswith(("est_", "switch"))}
        assert s["steps_done"] == s["steps_planned"] == seconds, s
        assert s["lockstep_timeouts"] == 0 and s["watchdog_trips"] == 0, s
        assert s["receiver"]["rejects"]["bad_mac"] == 0, s["receiver"]
        assert s["receiver"]["rejects"]["implausible"] == 0, s["receiver"]
    a, b = est["edt-fsw"], est["edt-fsw-c"]
    assert a.keys() == b.keys()
    for key in a:
        same = np.isclose(a[key], b[key], atol=1e-6, equal_nan=True)
        assert same.all(), _first_difference(key, same, tmp_path)
    # the cold start converges after ~230 s: the estimate frames are flown and stored
    assert np.isfinite(b["est_alpha_rad"]).sum() > 30
