"""Issue 19: the verdict stays true under load (the pure parts; the runs are in
test_verdict_runs.py).

* the loss horizon (:mod:`protocols.receiver`): within ``LOSS_HORIZON_STEPS`` steps of a change
  of the stamped drop count, a frame that would be ``bad_mac``, ``implausible`` or a counter
  anomaly is ``unjudged_after_loss`` (still refused), and afterwards it is judged again;
  frames judged by themselves alone (foreign, a bad CRC) stay what they are;
* the holding pen: a candidate whose PDU may be among the lost is ``unjudged_after_loss``, and
  so is a pair that fails after a loss until its producer verifies again;
* the recorder's monitor: an answer to a step whose SIM_TIME it lost, and a SIM_TIME ahead
  across a loss, are unjudged however late they come (not only within the horizon);
* the run's verdict: ``recording_incomplete`` (exit 5) when an observer lost frames and nothing
  was forged, and never in place of a forgery seen (exit 3);
* the lock-step gate (:mod:`bench.loop.backpressure`): the plant waits for the recorder, and
  a recorder that ends or stalls for good never hangs it;
* SocketCAN's per-frame drop count (:mod:`protocols.socketcan_rx`): the ancillary data parsed.
"""
from __future__ import annotations

import os
import socket
import struct
import threading
import time
from contextlib import contextmanager

import pytest

from bench.commands.run import EXIT_BUS_NOT_CLEAN, EXIT_RECORDING_INCOMPLETE, exit_code
from bench.loop.recorder import integrity
from bench.loop.backpressure import ObserverGate, StepReporter
from protocols.codec import UNJUDGED, Codec
from protocols.receiver import LOSS_HORIZON_STEPS, Receiver, Unjudged
from protocols.secoc import new_key
from protocols.secured import HoldingPen

B = dict(BX=20000.0, BY=1000.0, BZ=-20000.0, STATUS=0)


def _receiver(drops):
    codec = Codec(key=new_key())
    return codec, Receiver(codec, drops=lambda: drops[0])


def _forged_cmd(step: int):
    return Codec(key=new_key()).encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=step)


def test_within_the_loss_horizon_a_bad_mac_is_unjudged_and_judged_again_after():
    drops = [0]
    _codec, rx = _receiver(drops)
    assert rx.feed(_forged_cmd(1)) is None
    assert rx.rejects["bad_mac"] == 1 and rx.rejects[UNJUDGED] == 0     # no loss: forged
    drops[0] = 3                                  # the kernel dropped three frames
    assert rx.feed(_forged_cmd(2)) is None        # refused all the same: never used
    assert rx.rejects["bad_mac"] == 1 and rx.rejects[UNJUDGED] == 1
    assert rx.unjudged_as["bad_mac"] == 1
    for _ in range(LOSS_HORIZON_STEPS - 1):
        rx.tick()
    assert rx.feed(_forged_cmd(3)) is None        # still within the horizon
    assert rx.rejects[UNJUDGED] == 2
    rx.tick()                                     # the horizon has passed
    assert rx.feed(_forged_cmd(4)) is None
    assert rx.rejects["bad_mac"] == 2 and rx.rejects[UNJUDGED] == 2


def test_a_loss_seen_first_at_a_tick_starts_the_horizon_there():
    drops = [0]
    _codec, rx = _receiver(drops)
    rx.tick()
    drops[0] = 1
    rx.tick()                                     # the loss is noted at this step
    for _ in range(LOSS_HORIZON_STEPS - 2):
        rx.tick()
    rx.refuse(Codec().decode(Codec().encode("TAM_SC", **B)), "implausible", "a test")
    assert rx.rejects[UNJUDGED] == 1 and rx.rejects["implausible"] == 0
    rx.tick()
    rx.tick()
    rx.refuse(Codec().decode(Codec().encode("TAM_SC", **B)), "implausible", "a test")
    assert rx.rejects["implausible"] == 1


def test_frames_judged_by_themselves_stay_what_they_are_after_a_loss():
    drops = [0]
    codec = Codec(key=new_key())
    rx = Receiver(codec, produces=("EDT_SWITCH_CMD",), drops=lambda: drops[0])
    drops[0] = 5
    foreign = codec.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=1)
    bad_crc = Codec().encode("TAM_SC", **B)
    bad_crc.data = bytearray(bad_crc.data)
    bad_crc.data[0] ^= 0xFF
    assert rx.feed(foreign) is None and rx.feed(bad_crc) is None
    assert rx.rejects["foreign"] == 1 and rx.rejects["bad_crc"] == 1
    assert rx.rejects[UNJUDGED] == 0


def test_a_counter_across_a_loss_is_reanchored_not_an_anomaly():
    drops = [0]
    codec, rx = _receiver(drops)
    first = codec.encode("TAM_SC", **B, COUNTER=3)
    assert rx.feed(first) is not None
    drops[0] = 40                                 # a repeat, or 16 frames lost: cannot tell
    assert rx.feed(codec.encode("TAM_SC", **B, COUNTER=3)) is not None
    assert rx.rejects["counter_repeat"] == 0 and rx.reanchored_after_loss["TAM_SC"] == 1
    assert rx.lost_frames["TAM_SC"] == 15         # the fewest a repeat allows: a whole turn
    assert rx.feed(codec.encode("TAM_SC", **B, COUNTER=3)) is None   # no loss since: a repeat
    assert rx.rejects[UNJUDGED] == 1 and rx.unjudged_as["counter_repeat"] == 1


def test_the_pen_counts_a_candidate_whose_pdu_may_be_lost_as_unjudged():
    """The pen's own rule (since the candidate arrived), with a receiver without a horizon."""
    drops = [0]
    key = new_key()
    codec = Codec(key=key)
    rx = Receiver(codec)
    pen = HoldingPen(codec, lambda: drops[0])
    pen.hold(codec.decode(Codec(key=key).encode("TAM_SC", **B)), rx)
    drops[0] = 2
    pen.new_step(rx, grace=0)
    assert rx.rejects_by_frame == {"TAM_SC": {UNJUDGED: 1}}
    assert rx.lost_frames["PLANT_AUTH"] == 1 and pen.after_loss == {"TAM_SC": 1}


def test_an_answer_to_a_step_whose_sim_time_was_lost_is_unjudged_long_after_the_loss():
    """The recorder lost SIM_TIME 4..8 (its clock jumped 3 -> 9 across the loss): edt-fsw's
    late answers to those steps are unjudged however many steps later they come (a backlog);
    an answer to a step far ahead, with nothing lost since, is implausible as before."""
    from bench.loop.recorder.bus_monitor import BusMonitor

    drops = [0]
    key = new_key()
    codec, plant, fsw = Codec(key=key), Codec(), Codec(key=key)
    mon = BusMonitor(codec, 1.0, drops=lambda: drops[0])
    rx = Receiver(codec, check=mon.check, freshness=mon.freshness, drops=lambda: drops[0])

    def observe(msg):
        frame = rx.feed(msg)
        if frame is not None:
            mon.commit(frame)
            if frame.name == "SIM_TIME":
                rx.tick()

    def sim_time(k):
        return plant.encode("SIM_TIME", SIM_TIME_MS=k * 1000, STEP=k)

    def cmd(k):
        return fsw.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=k)

    for k in range(4):
        observe(sim_time(k))
    for k in range(4, 9):
        sim_time(k)                                # dropped by the kernel
    drops[0] = 5
    for k in range(9, 9 + 3 * LOSS_HORIZON_STEPS):
        observe(sim_time(k))
    assert mon.step == 8 + 3 * LOSS_HORIZON_STEPS and not rx.after_loss()
    assert mon.in_hole(6) and not mon.in_hole(3) and not mon.in_hole(9)
    observe(cmd(6))                                # long after the horizon
    assert rx.rejects[UNJUDGED] == 1 and rx.unjudged_as["implausible"] == 1
    assert rx.rejects["implausible"] == 0
    observe(cmd(mon.step + 20))                    # ahead, nothing lost since: judged
    assert rx.rejects["implausible"] == 1 and rx.rejects[UNJUDGED] == 1


def test_a_sim_time_far_ahead_across_a_loss_is_unjudged_and_without_a_loss_implausible():
    from bench.loop.recorder.bus_monitor import BusMonitor

    drops = [0]
    codec = Codec()
    mon = BusMonitor(codec, 1.0, drops=lambda: drops[0])
    plant = Codec()

    def frame(k):
        return codec.decode(plant.encode("SIM_TIME", SIM_TIME_MS=k * 1000, STEP=k))
    mon.commit(frame(0))
    mon.commit(frame(1))
    why = mon.check(frame(30))                     # no loss: a clock pulled ahead
    assert why is not None and not isinstance(why, Unjudged)
    drops[0] = 1
    assert isinstance(mon.check(frame(31)), Unjudged)


def test_a_producer_is_not_judged_by_its_pdus_until_one_verifies_after_a_loss():
    """A PDU that verifies no held candidate right after a loss (what its freshness is
    resolved against may have holes) is unjudged, also after a step marked the drop count,
    until a pair of that producer verifies again; then it is bad_mac."""
    drops = [0]
    key = new_key()
    codec, plant, forger = Codec(key=key), Codec(key=key), Codec(key=new_key())
    rx = Receiver(codec, loss_horizon=0)           # the pen's own rule only
    pen = HoldingPen(codec, lambda: drops[0])

    def hold_and_pair(pdu_codec, step=3):
        msg = plant.encode("TAM_SC", **B)
        pen.hold(codec.decode(msg), rx)
        return pen.pair(codec.decode(pdu_codec.crypto_pdu(msg, step)), lambda _f: step, rx)
    assert hold_and_pair(plant).frame is not None
    drops[0] = 7
    pen.new_step(rx)                               # the step marks the new count
    assert hold_and_pair(forger).frame is None     # the candidate stays held
    assert rx.rejects_by_frame == {"PLANT_AUTH": {UNJUDGED: 1}}
    assert pen.pairing.holding("TAM_SC") == 1
    pen.new_step(rx, grace=0)                      # settled: its PDU may be among the lost
    assert rx.rejects_by_frame["TAM_SC"] == {UNJUDGED: 1}
    assert hold_and_pair(plant).frame is not None  # the producer verified: judged again
    assert hold_and_pair(forger).frame is None
    assert rx.rejects_by_frame["PLANT_AUTH"] == {UNJUDGED: 1, "bad_mac": 1}


def _summary(observers: dict, completed: bool = True) -> dict:
    names = Codec().names
    bi = integrity.merge(names, observers)
    return {"completed": completed, "ok": completed and bi["clean"] and
            not bi["recording_incomplete"], "faults": [], "not_recorded": {},
            "bus_integrity": bi}


def test_an_observer_that_lost_frames_is_recording_incomplete_not_an_attack():
    names = Codec().names
    stats = {"rejects_by_frame": {"TAM_SC": {UNJUDGED: 4}}}
    s = _summary({"recorder": integrity.from_receiver(names, stats, os_drops=120),
                  "plant": integrity.from_receiver(names, {}, os_drops=0)})
    bi = s["bus_integrity"]
    assert bi["clean"] and bi["recording_incomplete"] and not s["ok"]
    assert bi["unjudged_after_loss"]["TAM_SC"] == 4
    assert bi["bad_mac"]["total"] == bi["implausible"]["total"] == 0
    assert exit_code(s) == EXIT_RECORDING_INCOMPLETE == 5
    # drops alone (nothing left unjudged) are recording_incomplete too
    s = _summary({"recorder": integrity.from_receiver(names, {}, os_drops=1)})
    assert exit_code(s) == EXIT_RECORDING_INCOMPLETE


def test_the_ground_nodes_kernel_drops_make_the_recording_incomplete():
    """The GND node observes the bus too (GND_CMD's ID, the FSW_PARAMS reports): frames the
    kernel dropped from its queue are counted nowhere else, so they are reported
    (os_drops.gnd) and the recording is incomplete, not clean-and-ok."""
    from bench.loop.results.summary import bus_integrity

    recorder = {"receiver": {}, "os_drops": 0}
    quiet = bus_integrity({"receiver": {}, "os_drops": 0}, None, recorder,
                          {"foreign_frames": 0, "os_drops": 0})
    assert quiet["clean"] and not quiet["recording_incomplete"]
    lossy = bus_integrity({"receiver": {}, "os_drops": 0}, None, recorder,
                          {"foreign_frames": 0, "os_drops": 17})
    assert lossy["os_drops"]["gnd"] == 17 and lossy["recording_incomplete"] and lossy["clean"]


def test_a_forgery_seen_while_an_observer_was_overloaded_is_still_exit_3():
    names = Codec().names
    forged = {"rejects_by_frame": {"EDT_SWITCH_CMD": {"bad_mac": 1}}}
    s = _summary({"recorder": integrity.from_receiver(names, {}, os_drops=50),
                  "plant": integrity.from_receiver(names, forged, os_drops=0)})
    assert s["bus_integrity"]["recording_incomplete"] and not s["bus_integrity"]["clean"]
    assert exit_code(s) == EXIT_BUS_NOT_CLEAN
    clean = _summary({"recorder": integrity.from_receiver(names, {}, os_drops=0)})
    assert not clean["bus_integrity"]["recording_incomplete"] and exit_code(clean) == 0


def _gate(**kw):
    r, w = os.pipe()
    return ObserverGate(r, **kw), StepReporter(w), r


@contextmanager
def gate_and_reporter(**kw):
    """(gate, reporter) on the two ends of a fresh pipe (ObserverGate options ``kw``), both
    ends closed after."""
    gate, rep, r = _gate(**kw)
    try:
        yield gate, rep
    finally:
        rep.close()
        os.close(r)


def test_the_gate_waits_for_the_recorder_and_not_longer():
    with gate_and_reporter() as (gate, rep):
        rep.report(4)
        t0 = time.monotonic()
        gate.wait_for(3)
        gate.wait_for(4)
        assert gate.waits == 0 and time.monotonic() - t0 < 0.5
        threading.Timer(0.3, rep.report, args=(5,)).start()
        gate.wait_for(5)
        waited = time.monotonic() - t0
        assert gate.waits == 1 and 0.25 <= waited < 5.0 and gate.timeouts == 0
        assert gate.has_seen(-1)                  # before the first SIM_TIME: nothing to wait


def test_the_gate_reads_the_16_bit_step_across_its_wrap():
    with gate_and_reporter() as (gate, rep):
        rep.report(65535)
        gate.wait_for(65535)
        assert gate.has_seen(65534) and not gate.has_seen(65536)
        rep.report(65536)                          # STEP 0 again: step 65536
        gate.wait_for(65536)
        assert gate.has_seen(65536) and gate.waits == 0


def test_a_recorder_that_ends_or_stalls_never_hangs_the_plant():
    gate, rep, r = _gate()
    threading.Timer(0.2, rep.close).start()
    t0 = time.monotonic()
    gate.wait_for(10)                              # the recorder closes its end: open for good
    assert gate.closed and gate.open and time.monotonic() - t0 < 5.0
    gate.wait_for(1000)
    assert gate.waits == 1
    os.close(r)

    with gate_and_reporter(wait_max_s=0.3) as (gate, rep):
        t0 = time.monotonic()
        gate.wait_for(10)                          # alive, but never gets there
        assert gate.timeouts == 1 and gate.open and 0.25 <= time.monotonic() - t0 < 5.0
        gate.wait_for(11)                          # no second wait
        assert gate.waits == 1


def test_a_reporter_never_blocks_on_a_full_pipe():
    with gate_and_reporter() as (gate, rep):
        t0 = time.monotonic()
        for k in range(40000):                     # 160 kB: more than a pipe holds
            rep.report(k)
        assert rep.full > 0 and time.monotonic() - t0 < 10.0
        gate.wait_for(0)


def test_socketcan_ancillary_data_gives_the_drop_count_per_frame():
    pytest.importorskip("can.interfaces.socketcan")
    from protocols.socketcan_rx import parse_ancillary
    from protocols.udp_host import SO_RXQ_OVFL

    from can.interfaces.socketcan import constants

    ts = struct.pack("@ll", 12, 500_000_000)
    assert parse_ancillary([(socket.SOL_SOCKET, constants.SO_TIMESTAMPNS, ts)]) == (12.5, None)
    both = [(socket.SOL_SOCKET, constants.SO_TIMESTAMPNS, ts),
            (socket.SOL_SOCKET, SO_RXQ_OVFL, struct.pack("@I", 17))]
    assert parse_ancillary(both) == (12.5, 17)
