"""The candump recording of the vcan bus-test run, decoded with the DBC.

``tools/vcan_vm/bus_run.sh`` runs ``pytest -m bus`` on a real SocketCAN ``vcan0`` while
``candump -L`` (can-utils, an independent peer) records the bus, then runs this module's
``vm`` test with ``EDT_CANDUMP_LOG`` pointing at the recording. The test proves that what
crossed the kernel's CAN stack was the flight format: every frame has an ID of ``edt.dbc``,
DLC 8, decodes with the DBC (plain cantools *and* ``protocols.codec``), has a valid CRC, and
the rolling counter of each frame name steps by exactly one inside each recorded stream
(a stream = one frame name inside one bus test's window, from ``EDT_CANDUMP_WINDOWS``,
written by ``tools/vcan_vm/candump_windows.py``; each test starts its senders afresh).

On vcan nothing is lost (the kernel delivers every frame to every raw socket), so a counter
gap is a real error, not noise.

The checker itself (:func:`check_recording`) is unit-tested below on synthetic recordings,
so it can be seen to fail; those tests run on the host in ``make test-unit``.
"""
from __future__ import annotations

import json
import os
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools
import pytest

from protocols.codec import DBC_PATH, Codec, FrameError

#: Bus tests that put deliberately broken frames on the bus, and the decode rejects allowed in
#: their window (nodeid -> reasons). Everything else must be clean. A renamed or new fault test
#: shows up as a failure naming its window; add it here with the reason it injects.
EXPECTED_FAULTS: dict[str, frozenset[str]] = {
    # frame k = 40 of TAM_TETHER has its CRC byte flipped to test the FSW's reject path.
    "hil_tests/test_fsw_process.py::test_edt_fsw_answers_every_step_and_estimates_the_attitude":
        frozenset({"bad_crc"}),
    # the frame faults of the catalogue (docs/faults.md), one run for the whole module: flipped
    # bits (bad CRC; a flipped counter bit breaks the sequence too), a counter that repeats and
    # jumps, a frame held back, a frame sent twice ("counter": the sequence may break there).
    "hil_tests/test_faults_frames.py::": frozenset({"bad_crc", "counter"}),
    # bus_down: the plant's sends fail while vcan0 is down, its counters go on (a gap); a third
    # node spoofs (valid CRC, a random MAC, the genuine counter: a repeat), replays the run's
    # own frames (old counters) and babbles on ID 0x000 (not in the DBC).
    "hil_tests/test_faults_bus.py::": frozenset({"counter", "bad_mac", "unknown_id"}),
    # two flight software (edt-fsw, then edt-fsw-c) answer the same recorded frames one after
    # the other in one test, and two plants fly one after the other: each new sender counts
    # from 0 ("counter"); the frames themselves must be clean.
    "hil_tests/test_fsw_c_process.py::": frozenset({"counter"}),
    # a flight software killed and started again (the demo's crash-restart, the restart fault
    # of an external command): the new process's counters start from 0
    "hil_tests/test_demo.py::": frozenset({"counter"}),
    "hil_tests/test_fsw_any.py::test_restart_fault_restarts_the_same_command":
        frozenset({"counter"}),
    "hil_tests/test_fsw_restart.py::": frozenset({"counter"}),
    # edt-bench replay sends a golden log's steps again, each step's frames repeated until
    # the flight software answers (counters repeat: "5 -> 5")
    "hil_tests/test_replay.py::": frozenset({"counter"}),
    # the same replay, of the golden log across a restart, into edt-fsw-c (repeats, and the
    # log's own restart: "0 -> 0", "6 -> 9", the flight software's counters from 0 again)
    "hil_tests/test_fsw_c_loop.py::test_replayed_across_a_restart_it_differs_from_edt_fsw_only_by_its_cold_start":
        frozenset({"counter"}),
    # edt-bench verify's scripted node: step 5's SIM_TIME and PLANT_AUTH again at steps 40-44
    # and the genuine GND_CMD of step 60 again (old counters: "7 -> 0", "5 -> 4"), a SIM_TIME
    # and a GND_CMD under another key's MAC; the broken doubles (wrong_key signs with another
    # key) and the restart (FLT-04: the new process's counters from 0). Measured: the C
    # flight software's lock-step groups on vcan0 in the UML guest passed, and the recording
    # check then failed on 26 such counter breaks only.
    "hil_tests/test_verify_fsw.py::": frozenset({"counter", "bad_mac"}),
}
#: Tests that attack the bus on purpose (edt-bench inject): their windows carry frames of every
#: kind no bench node sends (unknown and extended IDs, remote frames, bad CRCs, counters out of
#: sequence); they are counted here, not checked: the test itself checks them against what the
#: injector logged and what the bench counted.
ATTACKED = frozenset({
    "hil_tests/test_bus_attacks.py::test_random_and_forged_frames_are_refused_and_counted",
    "hil_tests/test_bus_attacks.py::test_spoofed_switch_command_is_refused_and_counted",
    "hil_tests/test_bus_attacks.py::test_replayed_bus_log_is_refused_and_counted",
    "hil_tests/test_bus_attacks.py::test_flood_losses_are_accounted",
    # garbage, malformed, forged and replayed frames between the steps of a recorded flight
    # (the test checks the C flight software's reject counts and unchanged answers)
    "hil_tests/test_fsw_c_process.py::test_garbage_and_forgeries_change_nothing_it_answers",
})

OUTSIDE = "(between tests)"


@dataclass
class RecordingReport:
    """What :func:`check_recording` found; ``problems`` empty means the recording is clean."""

    frames: int = 0
    per_name: Counter = field(default_factory=Counter)
    per_window: Counter = field(default_factory=Counter)
    tolerated: Counter = field(default_factory=Counter)
    problems: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        return {"frames": self.frames, "per_name": dict(self.per_name),
                "per_window": dict(self.per_window), "tolerated_faults": dict(self.tolerated),
                "problems": len(self.problems)}


def read_candump(path: str | Path) -> list[can.Message]:
    """Frames of a ``candump -L`` log, via python-can's reader (not the bench's code)."""
    path = Path(path)
    if path.suffix != ".log":
        raise ValueError(f"{path}: expected a candump -L '.log' file")
    return list(can.LogReader(str(path)))


def load_windows(path: str | Path | None) -> list[tuple[float, float, str]]:
    """``[(start_s, end_s, nodeid)]`` from the window plugin's JSON; ``[]`` when not given."""
    if not path:
        return []
    return sorted((w["start_s"], w["end_s"], w["nodeid"])
                  for w in json.loads(Path(path).read_text(encoding="utf-8")))


def _window_of(t_s: float, windows: list[tuple[float, float, str]]) -> str:
    for start_s, end_s, nodeid in windows:
        if start_s <= t_s <= end_s:
            return nodeid
    return OUTSIDE if windows else "(whole recording)"


def check_recording(messages: list[can.Message], windows: list[tuple[float, float, str]],
                    expected_faults: dict[str, frozenset[str]] | None = None,
                    max_problems: int = 30, attacked: frozenset[str] | None = None
                    ) -> RecordingReport:
    """Check every recorded frame against the DBC and the E2E rules.

    Parameters
    ----------
    messages : list of can.Message
        The recording, in bus order.
    windows : list of (start_s, end_s, nodeid)
        Wall-clock window of each test (``time.time()`` seconds, the clock candump stamps
        with). Empty: the whole recording is one window.
    expected_faults : dict, optional
        nodeid (or ``module.py::`` for every test of a module) -> decode reject reasons a test
        injects on purpose (default :data:`EXPECTED_FAULTS`). Frames rejected for such a reason
        are counted, not failed; their counter still has to be in sequence (they are corrupted
        copies of real frames) unless the reasons include ``"counter"``.
    attacked : frozenset of str, optional
        nodeids whose windows carry injected frames (default :data:`ATTACKED`): counted only.
    """
    faults = EXPECTED_FAULTS if expected_faults is None else expected_faults
    attacked = ATTACKED if attacked is None else attacked

    def tolerated(where: str) -> frozenset[str]:
        """The window's reasons: its nodeid's, and those of a ``module.py::`` key it is in."""
        return frozenset().union(faults.get(where, frozenset()),
                                 *(v for k, v in faults.items()
                                   if k.endswith("::") and where.startswith(k)))
    db = cantools.database.load_file(str(DBC_PATH))
    codec = Codec()
    report = RecordingReport()
    last_counter: dict[tuple[str, str], tuple[int, float]] = {}

    def problem(text: str) -> None:
        if len(report.problems) < max_problems:
            report.problems.append(text)
        elif len(report.problems) == max_problems:
            report.problems.append("... (more problems not listed)")

    for i, msg in enumerate(messages):
        report.frames += 1
        where = _window_of(msg.timestamp, windows)
        report.per_window[where] += 1
        label = f"frame {i} (t={msg.timestamp:.6f}, id=0x{msg.arbitration_id:03X}, in {where})"
        if where in attacked:
            report.tolerated[f"{where}: attack"] += 1
            continue
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            problem(f"{label}: not a classical data frame with an 11-bit ID")
            continue
        try:
            spec = db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            if "unknown_id" in tolerated(where):
                report.tolerated[f"{where}: unknown_id"] += 1
            else:
                problem(f"{label}: ID not in edt.dbc")
            continue
        if msg.dlc != spec.length or len(msg.data) != spec.length:
            problem(f"{label}: DLC {msg.dlc} / {len(msg.data)} bytes, {spec.name} has {spec.length}")
            continue
        report.per_name[spec.name] += 1
        try:
            raw = spec.decode(bytes(msg.data), decode_choices=False, scaling=False)
        except Exception as exc:  # cantools' own decoder is the independent reference here
            problem(f"{label}: cantools cannot decode {spec.name}: {exc}")
            continue
        try:
            frame = codec.decode(msg)
            if frame.name != spec.name or frame.counter != raw["COUNTER"]:
                problem(f"{label}: protocols.codec says {frame.name}/counter {frame.counter}, "
                        f"cantools says {spec.name}/counter {raw['COUNTER']}")
        except FrameError as exc:
            if exc.reason in tolerated(where):
                report.tolerated[f"{where}: {exc.reason}"] += 1
            else:
                problem(f"{label}: rejected by protocols.codec: {exc}")
                continue
        modulus = 1 << spec.get_signal_by_name("COUNTER").length
        key = (where, spec.name)
        counter = raw["COUNTER"]
        if key in last_counter:
            prev, prev_t = last_counter[key]
            if counter != (prev + 1) % modulus and "counter" in tolerated(where):
                report.tolerated[f"{where}: counter"] += 1
            elif counter != (prev + 1) % modulus:
                problem(f"{label}: {spec.name} counter {prev} -> {counter} "
                        f"(frame before at t={prev_t:.6f}); expected {(prev + 1) % modulus}")
        last_counter[key] = (counter, msg.timestamp)
    return report


# ---- the recording of the vcan run (inside the micro-VM, or natively) ---------------------------

@pytest.mark.vm
def test_candump_recording_is_flight_format():
    log = os.environ.get("EDT_CANDUMP_LOG")
    if not log:
        pytest.skip("EDT_CANDUMP_LOG is not set: this check runs after the bus tests on vcan0 "
                    "(make test-vcan / tools/vcan_vm/test_vcan.sh)")
    assert Path(log).is_file(), f"EDT_CANDUMP_LOG={log} does not exist"
    messages = read_candump(log)
    assert messages, f"{log} is empty: candump recorded no frame during the bus tests"
    windows = load_windows(os.environ.get("EDT_CANDUMP_WINDOWS"))
    report = check_recording(messages, windows)
    print(json.dumps(report.summary(), indent=1))
    assert not report.problems, "\n".join(report.problems)
    # The stream and loop tests all send both TAM frames; none recorded means a test ran on
    # another bus than the one candump watched.
    assert report.per_name["TAM_SC"] > 0 and report.per_name["TAM_TETHER"] > 0


# ---- unit tests of the checker (host, no bus) ------------------------------------------------

def _write_log(path: Path, messages: list[can.Message]) -> Path:
    with can.Logger(str(path)) as writer:   # python-can's canutils writer = candump -L format
        for m in messages:
            m.channel = "vcan0"
            writer.on_message_received(m)
    return path


def _stream(codec: Codec, n: int, t0: float = 1000.0) -> list[can.Message]:
    out = []
    for k in range(n):
        for msg in (codec.encode("TAM_SC", BX=100.0 * k, BY=-4.0, BZ=2.0, STATUS="VALID"),
                    codec.encode("SIM_TIME", SIM_TIME_MS=1000 * k, STEP=k)):
            msg.timestamp = t0 + 0.01 * len(out)
            out.append(msg)
    return out


def test_checker_passes_a_clean_recording_read_back_from_candump_format(tmp_path):
    msgs = _stream(Codec(), 40)   # 40 > 16: the 4-bit TAM counter wraps twice
    back = read_candump(_write_log(tmp_path / "c.log", msgs))
    assert [m.data for m in back] == [m.data for m in msgs]
    report = check_recording(back, [])
    assert report.problems == []
    assert report.per_name == {"TAM_SC": 40, "SIM_TIME": 40}


def test_checker_reads_a_real_candump_line():
    # A line as candump -L prints it (can-utils 2020.11): "(sec.usec) iface ID#HEXDATA".
    codec = Codec()
    msg = codec.encode("TAM_SC", BX=0.0, BY=0.0, BZ=0.0, STATUS="VALID")
    line = f"(1765670400.123456) vcan0 101#{bytes(msg.data).hex().upper()}\n"
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"edt-candump-{os.getpid()}.log"
    path.write_text(line)
    try:
        (back,) = read_candump(path)
    finally:
        path.unlink()
    assert back.arbitration_id == 0x101 and back.timestamp == pytest.approx(1765670400.123456)
    assert check_recording([back], []).problems == []


@pytest.mark.parametrize("breakage, expect", [
    ("crc", "bad_crc"), ("dlc", "DLC"), ("id", "ID not in edt.dbc"), ("gap", "counter"),
    ("repeat", "counter"), ("extended", "11-bit"),
])
def test_checker_names_each_kind_of_bad_frame(breakage, expect):
    msgs = _stream(Codec(), 10)
    victim = msgs[7]
    if breakage == "crc":
        victim.data[7] ^= 0x01
    elif breakage == "dlc":
        victim.dlc = 7
        victim.data = victim.data[:7]
    elif breakage == "id":
        victim.arbitration_id = 0x7FF
    elif breakage == "gap":
        del msgs[8]           # msgs alternate TAM_SC, SIM_TIME: TAM_SC counter 3 -> 5
    elif breakage == "repeat":
        msgs.insert(8, msgs[6])
    elif breakage == "extended":
        victim.is_extended_id = True
    report = check_recording(msgs, [])
    assert len(report.problems) >= 1 and any(expect in p for p in report.problems), report.problems


def test_checker_splits_streams_by_test_window_and_tolerates_declared_faults():
    first = _stream(Codec(), 5, t0=100.0)
    second = _stream(Codec(), 5, t0=200.0)        # a new test: counters restart at 0
    second[3].data[7] ^= 0xFF                      # an injected bad CRC in the second test
    windows = [(99.0, 101.0, "t::a"), (199.0, 201.0, "t::b")]
    assert check_recording(first + second, windows, {"t::b": frozenset({"bad_crc"})}).problems == []
    # Without the windows the restart is a counter jump; without the declaration, a bad CRC.
    assert any("counter" in p for p in check_recording(first + second, [], {}).problems)
    assert any("bad_crc" in p for p in check_recording(first + second, windows, {}).problems)


def test_checker_counts_but_does_not_check_the_windows_of_attack_tests():
    msgs = _stream(Codec(), 4)
    junk = can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=bytes(8),
                       timestamp=msgs[3].timestamp + 0.001)
    recording = msgs[:4] + [junk] + msgs[4:]
    windows = [(msgs[0].timestamp - 1, msgs[-1].timestamp + 1, "t::attack")]
    assert check_recording(recording, windows, attacked=frozenset({"t::attack"})).problems == []
    assert check_recording(recording, windows, attacked=frozenset()).problems


def test_checker_tolerates_counter_faults_declared_for_a_module():
    """A ``module.py::`` key covers every test of the module; ``"counter"`` lets the sequence
    break there (a repeated, jumped or late frame), and nowhere else."""
    codec = Codec()
    stream = _stream(codec, 6, t0=300.0)
    stream.insert(5, stream[4])                    # TAM_SC of step 2 again: a repeat
    windows = [(299.0, 301.0, "hil_tests/m.py::test_x")]
    assert check_recording(stream, windows, {"hil_tests/m.py::": frozenset({"counter"})}) \
        .problems == []
    assert any("counter" in p for p in check_recording(
        stream, windows, {"hil_tests/other.py::": frozenset({"counter"})}).problems)
