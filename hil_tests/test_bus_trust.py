"""Trust on the bus, unit by unit: key files, the receive order (foreign, MAC and plausibility
before the counter), the SIM_TIME clock, the recorder's monitor, the plant's and edt-fsw's
plausibility rules, and the integrity verdict. The HIL attacks are in test_bus_attacks.py."""
from __future__ import annotations

import stat

import can
import pytest

from bench.loop.recorder import integrity
from bench.loop.recorder.bus_monitor import BusMonitor
from bench.loop.plant_node.checks import PlantChecks
from bench.loop.plant_node.records import StepRecords
from firmware_sim.shell import FswGuard
from protocols.codec import Codec
from protocols.plausibility import StepClock
from protocols.receiver import Receiver
from protocols.secoc import KeyFileError, full_step, load_key_file, new_key, write_key_file

KEY = new_key()


def enc(codec, name, **values):
    return codec.encode(name, **values)


def tam(codec, bx=20000.0, **kw):
    return codec.encode("TAM_SC", BX=bx, BY=0.0, BZ=0.0, STATUS=0, **kw)


def sim_time(codec, k, period_ms=1000, **kw):
    return codec.encode("SIM_TIME", SIM_TIME_MS=k * period_ms, STEP=k, **kw)


def cmd(codec, step, closed=1, **kw):
    return codec.encode("EDT_SWITCH_CMD", SWITCH_CMD=closed, REASON=0, STEP=step, **kw)


# ------------------------------------------------------------------------------ key files
def test_key_file_round_trip_is_private(tmp_path):
    path = tmp_path / "k"
    key = write_key_file(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and len(key) == 32
    assert load_key_file(path) == key
    with pytest.raises(FileExistsError):
        write_key_file(path)                       # never overwrites a key


@pytest.mark.parametrize("text, mode, match", [
    ("00" * 32, 0o640, "can be read by others"),
    ("00" * 31, 0o600, "64 hex digits"),
    ("zz" * 32, 0o600, "64 hex digits"),
])
def test_bad_key_files_are_refused_with_advice(tmp_path, text, mode, match):
    path = tmp_path / "k"
    path.write_text(text)
    path.chmod(mode)
    with pytest.raises(KeyFileError, match=match):
        load_key_file(path)
    with pytest.raises(KeyFileError, match="new-key"):
        load_key_file(tmp_path / "missing")


def test_full_step_is_the_nearest_at_or_before_the_reference():
    assert full_step(4464, 70000, 16) == 70000
    assert full_step(4465, 70000, 16) == 70001 - 65536     # "ahead" resolves to the past
    assert full_step(3, 41, 4) == 35 and full_step(9, 41, 4) == 41


# ------------------------------------------------------------------------------ receiver order
def test_frames_under_own_ids_are_foreign_whatever_they_carry():
    codec = Codec(key=KEY)
    rx = Receiver(codec, produces=("TAM_SC",))
    assert rx.feed(tam(Codec())) is None
    assert rx.feed(can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True,
                               dlc=8)) is None
    assert rx.rejects["foreign"] == 2 and rx.rejects_by_frame["TAM_SC"] == {"foreign": 2}
    assert rx.feed(sim_time(codec, 0)) is not None          # others' frames still pass


def test_a_forged_command_never_moves_the_counter():
    """The spoofer's frames (valid CRC, the next counter, a wrong MAC) are rejected before the
    counter check: the genuine sender's next frame is still in sequence."""
    fsw, spoofer = Codec(key=KEY), Codec()
    rx = Receiver(Codec(key=KEY))
    assert rx.feed(cmd(fsw, 1, COUNTER=10)) is not None
    forged = cmd(spoofer, 2, closed=0, COUNTER=11, MAC=0x123456)
    assert rx.feed(forged) is None and rx.rejects["bad_mac"] == 1
    assert rx.feed(cmd(fsw, 2, COUNTER=11)) is not None      # not a "counter_repeat"
    assert rx.rejects["counter_repeat"] == rx.rejects["counter_jump"] == 0


def test_authenticated_frames_without_a_key_are_not_trusted():
    rx = Receiver(Codec())
    assert rx.feed(cmd(Codec(key=KEY), 1)) is None and rx.rejects["bad_mac"] == 1


def test_freshness_comes_from_the_receiver():
    """A command replayed under its own (valid) MAC but checked against another step fails."""
    msg = cmd(Codec(key=KEY), 70000)
    assert Receiver(Codec(key=KEY), freshness=lambda f: 70000).feed(msg) is not None
    rx = Receiver(Codec(key=KEY), freshness=lambda f: 70000 + 65536)
    assert rx.feed(msg) is None and rx.rejects["bad_mac"] == 1


def test_implausible_frames_are_rejected_before_the_counter():
    codec = Codec()
    seen = []
    rx = Receiver(Codec(), check=lambda f: seen.append(f.counter) or (
        "no" if f.signals["BX"] > 30000 else None))
    assert rx.feed(tam(codec, COUNTER=3)) is not None
    assert rx.feed(tam(codec, bx=60000.0, COUNTER=4)) is None
    assert rx.rejects["implausible"] == 1
    assert rx.feed(tam(codec, COUNTER=4)) is not None       # the slot of 4 is still free
    assert seen == [3, 4, 4]


# ------------------------------------------------------------------------------ SIM_TIME clock
def test_step_clock_accepts_only_the_next_step():
    clock = StepClock(1000.0)
    for ms, step, lossy, ok in (
            (0, 0, False, True), (0, 0, False, True),          # the handshake repeats step 0
            (1000, 1, False, True), (0, 0, False, False),      # not back to 0 after step 1
            (3000, 3, False, False),                           # ahead, no evidence of a loss
            (3000, 3, True, True),                             # after a receive overflow
            (3000, 3, False, False),                           # a step again
            (900_000_000, 900_000 % 65536, True, False),       # far in the future
            (4000, 5, False, False),                           # time and step disagree
            (4000, 4, False, True)):
        why, k = clock.check(ms, step, lossy)
        assert (why is None) == ok, (ms, step, lossy, why)
        if ok:
            clock.commit(k)
    assert clock.step == 4 and clock.reanchors == 0


def test_a_forged_anchor_is_left_after_three_consistent_steps():
    clock = StepClock(1000.0)
    clock.commit(clock.check(5_000_000, 5000 % 65536)[1])   # a forged first SIM_TIME
    results = [clock.check(k * 1000, k)[0] is None for k in (0, 1, 2)]
    assert results == [False, False, True]                  # the third re-anchors
    clock.commit(2)
    assert clock.step == 2 and clock.reanchors == 1
    assert clock.check(3000, 3)[0] is None


# ------------------------------------------------------------------------------ edt-fsw guard
def fsw_rx(drops=lambda: None):
    codec = Codec(key=KEY)
    guard = FswGuard(1000.0, codec, drops=drops)
    return guard, Receiver(codec, check=guard.check, defer=guard.defer)


def feed_fsw(guard, rx, msg, pdu_step=None, plant=None):
    """The shell's path for one message (followed by its PLANT_AUTH of ``pdu_step``, made by
    ``plant``, if given): frames are held; an authenticated SIM_TIME brings (measurements,
    step)."""
    out = None
    msgs = [msg] if pdu_step is None else [msg, plant.crypto_pdu(msg, pdu_step)]
    for m in msgs:
        frame = rx.feed(m)
        if frame is None or not guard.defer(frame):
            continue
        sim = guard.take(frame, rx)
        if sim is not None:
            out = guard.step(sim, rx)
    return out


def test_fsw_uses_the_measurement_its_pdu_verifies():
    """A replayed or forged TAM_SC (valid CRC, the same counter) sent before the plant's own:
    the plant's, verified by its PLANT_AUTH, is used; the other is bad_mac, and it never
    took the counter."""
    plant, forger = Codec(key=KEY), Codec()
    guard, rx = fsw_rx()
    feed_fsw(guard, rx, tam(plant, COUNTER=0), 0, plant)
    assert feed_fsw(guard, rx, sim_time(plant, 0), 0, plant)[0][0].signals["BX"] == 20000.0
    feed_fsw(guard, rx, tam(forger, bx=-40000.0, COUNTER=1))
    feed_fsw(guard, rx, tam(plant, bx=21000.0, COUNTER=1), 1, plant)
    held, k = feed_fsw(guard, rx, sim_time(plant, 1), 1, plant)
    assert k == 1 and [f.signals["BX"] for f in held] == [21000.0]
    assert rx.rejects["bad_mac"] == 1 and rx.rejects["counter_repeat"] == 0
    feed_fsw(guard, rx, tam(plant, bx=22000.0, COUNTER=2), 2, plant)  # the sequence goes on
    assert [f.signals["BX"] for f in feed_fsw(guard, rx, sim_time(plant, 2), 2, plant)[0]] \
        == [22000.0]


def test_fsw_refuses_a_forged_clock_and_keeps_its_own():
    plant, forger = Codec(key=KEY), Codec()
    guard, rx = fsw_rx()
    feed_fsw(guard, rx, sim_time(plant, 0), 0, plant)
    assert feed_fsw(guard, rx, forger.encode("SIM_TIME", SIM_TIME_MS=9_000_000_000,
                                             STEP=9000, COUNTER=1)) is None
    assert feed_fsw(guard, rx, sim_time(plant, 1), 1, plant)[1] == 1
    assert rx.rejects["bad_mac"] == 1 and guard.clock.step == 1
    # the plant's own clock fault (an authenticated SIM_TIME a jump ahead): implausible
    assert feed_fsw(guard, rx, plant.encode("SIM_TIME", SIM_TIME_MS=3_602_000, STEP=2), 2,
                    plant) is None
    # (and its PLANT_AUTH with it: counted rejected, not received)
    assert rx.rejects_by_frame["SIM_TIME"] == {"bad_mac": 1, "implausible": 1}
    assert rx.rejects_by_frame["PLANT_AUTH"] == {"implausible": 1} and guard.clock.step == 1


def test_fsw_after_a_receive_overflow_keeps_the_newer_measurement():
    plant = Codec(key=KEY)
    drops = [0]
    guard, rx = fsw_rx(lambda: drops[0])
    feed_fsw(guard, rx, sim_time(plant, 0), 0, plant)
    feed_fsw(guard, rx, tam(plant, bx=1000.0), 1, plant)
    plant.encode("SIM_TIME", SIM_TIME_MS=1000, STEP=1)      # lost in a full receive queue
    drops[0] = 1
    feed_fsw(guard, rx, tam(plant, bx=2000.0), 2, plant)
    held, k = feed_fsw(guard, rx, sim_time(plant, 2), 2, plant)
    assert k == 2 and [f.signals["BX"] for f in held] == [2000.0]
    assert rx.rejects["implausible"] == 0 and guard.after_loss["TAM_SC"] == 1


# ------------------------------------------------------------------------------ plant rules
def plant_rx(n=10):
    codec = Codec(key=KEY)
    records = StepRecords(n, 100.0)
    checks = PlantChecks(codec, records)
    rx = Receiver(codec, produces=("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"),
                  check=checks.check, freshness=checks.freshness)
    return checks, records, rx


def test_plant_applies_answers_to_emitted_steps_once_and_never_an_older_one():
    checks, records, rx = plant_rx()
    fsw = Codec(key=KEY)
    for k in range(3):
        checks.emitted_step(k)
    # A step not emitted yet resolves to one 2**16 steps back: its MAC cannot match.
    assert rx.feed(cmd(fsw, 4)) is None and rx.rejects["bad_mac"] == 1
    f = rx.feed(cmd(fsw, 2))
    assert f is not None and checks.command(checks.accepted(f))
    assert rx.feed(cmd(fsw, 2)) is None                      # once per step
    f = rx.feed(cmd(fsw, 1))                                 # late, and older than 2: not
    assert f is not None and not checks.command(checks.accepted(f))   # applied, counted
    assert checks.late["EDT_SWITCH_CMD"] == 1
    assert rx.rejects["implausible"] == 1 and rx.rejects["bad_mac"] == 1


def test_plant_holds_an_authentic_command_for_the_next_step_until_it_emits_it():
    """edt-fsw fooled by a replayed SIM_TIME(k+1) answers before the plant emitted k+1: its
    command (MAC valid for k+1) is held, applied once k+1 is out, and counted as implausible
    in the verdict; a second one, or one without the key, is refused."""
    from bench.loop.results.summary import bus_integrity
    checks, records, rx = plant_rx()
    fsw, forger = Codec(key=KEY), Codec(key=bytes(32))
    for k in range(3):
        checks.emitted_step(k)
    assert rx.feed(forger.encode("EDT_SWITCH_CMD", SWITCH_CMD=0, REASON=0, STEP=3)) is None
    assert rx.rejects["bad_mac"] == 1                       # a wrong key: never held
    f = rx.feed(cmd(fsw, 3))
    assert f is not None and checks.hold(f, checks.accepted(f))
    assert rx.feed(cmd(fsw, 3)) is None and rx.rejects["implausible"] == 1
    checks.emitted_step(3)
    held = checks.take_held(3)
    assert held is not None and held[1] == 3 and checks.command(3)
    assert checks.take_held(3) is None                       # applied once
    assert checks.counts()["early"] == {"EDT_SWITCH_CMD": 1}
    stats = {"receiver": rx.stats(), "answers": checks.counts()}
    assert bus_integrity(stats, None, {})["implausible"]["EDT_SWITCH_CMD"] >= 2


def test_plant_voids_a_contested_estimate_row():
    checks, records, rx = plant_rx()
    fsw, forger = Codec(key=KEY), Codec()
    checks.emitted_step(0)
    checks.command(checks.accepted(rx.feed(cmd(fsw, 0))))
    ang = dict(ALPHA=0.01, BETA=0.02, STEP=0)
    f = rx.feed(fsw.encode("FSW_STATE_ANG", **ang))
    checks.accepted(f)
    assert checks.estimate(f.name, 0)
    records.estimate(f.name, 0, f.signals)
    assert rx.feed(forger.encode("FSW_STATE_ANG", ALPHA=-2.9, BETA=0.5, STEP=0, COUNTER=1)) \
        is None
    assert records.rows.get("est_alpha_rad", 0) != records.rows.get("est_alpha_rad", 0)  # NaN


def test_plant_withdraws_an_estimate_the_health_frame_disowns():
    checks, records, rx = plant_rx()
    fsw = Codec(key=KEY)
    checks.emitted_step(0)
    checks.command(checks.accepted(rx.feed(cmd(fsw, 0))))
    f = rx.feed(fsw.encode("FSW_STATE_ANG", ALPHA=-2.9, BETA=0.5, STEP=0))
    checks.accepted(f)
    assert checks.estimate(f.name, 0)
    records.estimate(f.name, 0, f.signals)
    checks.health(0, {"CONVERGED": 0})                       # edt-fsw: no estimate at step 0
    assert checks.withdrawn["FSW_STATE_ANG"] == 1
    assert records.rows.get("est_alpha_rad", 0) != records.rows.get("est_alpha_rad", 0)


# ------------------------------------------------------------------------------ recorder
@pytest.fixture
def recorder(tmp_path):
    from bench.loop.recorder.node import Recorder

    bus = can.Bus(interface="virtual", channel=f"rec-{tmp_path.name}")
    rec = Recorder(bus, tmp_path / "bus.log", channel="udp0", key=KEY)
    yield rec
    rec.stop()


def logged(path):
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


def test_recorder_records_only_what_passed(recorder):
    """Only frames a PDU verified (or with a MAC of their own) and plausible reach bus.log,
    each secured one with its PDU right after it; the rest go to bus_rejected.log."""
    plant, fsw, intruder = Codec(key=KEY), Codec(key=KEY), Codec()

    def sec(msg, k):
        return [msg, plant.crypto_pdu(msg, k)]
    genuine = [*sec(tam(plant), 0), *sec(sim_time(plant, 0), 0), cmd(fsw, 0),
               *sec(tam(plant, bx=1.0), 1)]
    forged = [tam(intruder, bx=-1.0, COUNTER=1),             # no PDU: bad_mac
              cmd(Codec(key=KEY), 0, COUNTER=1),             # a second answer to step 0
              cmd(Codec(), 1, MAC=1),                        # a bad MAC
              intruder.encode("SIM_TIME", SIM_TIME_MS=9_000_000, STEP=9000 % 65536)]
    last = sec(sim_time(plant, 1), 1)
    for msg in genuine[:5] + forged[:1] + genuine[5:] + forged[1:] + last:
        recorder._take(msg)
    stats = recorder.stop()
    # Two answers to step 0 with valid MACs: nothing tells which one is the FSW's, so neither
    # is recorded; the forged TAM_SC and SIM_TIME had no PDU.
    kept = genuine[:4] + genuine[5:] + last
    assert logged(recorder.log_path) == [(m.arbitration_id, bytes(m.data)) for m in kept]
    assert sorted(logged(recorder.rejected_path)) == sorted(
        (m.arbitration_id, bytes(m.data)) for m in forged + [genuine[4]])
    assert stats["rejects"]["implausible"] == 1 and stats["rejects"]["bad_mac"] == 3
    assert stats["too_fast"]["TAM_SC"] == 0 and stats["too_fast"]["EDT_SWITCH_CMD"] == 1
    counts = recorder.integrity()
    assert not counts["clean"] and counts["bad_mac"]["total"] == 3


def test_recorder_keeps_the_estimate_its_pdu_verifies(recorder):
    plant, fsw, forger = Codec(key=KEY), Codec(key=KEY), Codec()
    genuine = fsw.encode("FSW_STATE_ANG", ALPHA=0.01, BETA=0.02, STEP=0)
    forged = forger.encode("FSW_STATE_ANG", ALPHA=-2.9, BETA=0.5, STEP=0)
    s0, s1 = sim_time(plant, 0), sim_time(plant, 1)
    for msg in (s0, plant.crypto_pdu(s0, 0), cmd(fsw, 0), forged, genuine,
                fsw.crypto_pdu(genuine, 0), s1, plant.crypto_pdu(s1, 1)):
        recorder._take(msg)
    stats = recorder.stop()
    assert (0x200, bytes(genuine.data)) in logged(recorder.log_path)
    assert logged(recorder.rejected_path) == [(0x200, bytes(forged.data))]
    assert stats["rejects"]["bad_mac"] == 1 and stats["voided"]["FSW_STATE_ANG"] == 0


def test_monitor_counts_loss_not_a_second_producer():
    drops = [0]
    codec = Codec(key=KEY)
    mon = BusMonitor(codec, 1.0, drops=lambda: drops[0])
    rx = Receiver(codec, check=mon.check, freshness=mon.freshness)
    plant, fsw = Codec(), Codec(key=KEY)

    def observe(msg):
        frame = rx.feed(msg)
        if frame is not None and not mon.defer(frame):
            mon.commit(frame)
    observe(sim_time(plant, 0))
    plant.encode("SIM_TIME", SIM_TIME_MS=1000, STEP=1)        # dropped by the kernel
    drops[0] = 3
    observe(cmd(fsw, 1))                                      # answers the SIM_TIME it lost
    observe(sim_time(plant, 2))
    assert rx.rejects["implausible"] == 0 and rx.rejects["bad_mac"] == 0


# ------------------------------------------------------------------------------ the verdict
def test_integrity_merges_observers_by_the_largest_count_and_judges():
    names = Codec().names
    seen_by_all = {"rejects_by_frame": {"EDT_SWITCH_CMD": {"bad_mac": 5}},
                   "counter": {"lost_frames": {"SIM_TIME": 2}}}
    plant = {"rejects_by_frame": {"EDT_SWITCH_CMD": {"bad_mac": 5}, "?": {"unknown_id": 7}}}
    fsw = {"rejects_by_frame": {"EDT_SWITCH_CMD": {"foreign": 5}}}
    bi = integrity.merge(names, {"recorder": integrity.from_receiver(names, seen_by_all),
                                 "plant": integrity.from_receiver(names, plant),
                                 "edt_fsw": integrity.from_receiver(names, fsw)},
                         {"time_faults": 0, "filter_resets": 1})
    assert bi["bad_mac"]["EDT_SWITCH_CMD"] == 5 and bi["bad_mac"]["total"] == 5  # not 10
    assert bi["foreign_frames"]["EDT_SWITCH_CMD"] == 5 and bi["foreign_frames"]["unknown"] == 7
    assert bi["lost_frames"]["SIM_TIME"] == 2 and not bi["clean"]
    assert (bi["time_faults"], bi["filter_resets"]) == (0, 1)
    clean = integrity.merge(names, {"recorder": integrity.from_receiver(
        names, {"counter": {"lost_frames": {"SIM_TIME": 2}}})})
    assert clean["clean"]                                    # loss alone is not an attack


def test_estimates_belong_between_their_command_and_their_health():
    """edt-fsw sends EDT_SWITCH_CMD, FSW_STATE_*, FSW_HEALTH per cycle: an FSW_STATE_* for a
    step whose FSW_HEALTH came already (while not converged the FSW sends none) is forged."""
    checks, records, rx = plant_rx()
    fsw, forger = Codec(key=KEY), Codec()
    checks.emitted_step(0)
    checks.command(checks.accepted(rx.feed(cmd(fsw, 0))))
    health = fsw.encode("FSW_HEALTH", V_TILDE=0.0, NIS=0.0, DIVERGED=0, RESETS=0,
                        TAM_SC_MISSING=0, TAM_TET_MISSING=0, CONVERGED=0, STEP=0)
    checks.accepted(rx.feed(health))
    assert rx.feed(forger.encode("FSW_STATE_ANG", ALPHA=-2.9, BETA=0.5, STEP=0)) is None
    assert rx.rejects["implausible"] == 1


def test_the_gnd_node_counts_foreign_ground_commands_in_the_verdict():
    """A GND_CMD the GND node did not send (it never hears its own) makes the run not clean;
    the node's zero count adds nothing."""
    from bench.loop.results.summary import bus_integrity
    bi = bus_integrity({}, None, {}, {"foreign_frames": 3, "frames_sent": 1})
    assert bi["foreign_frames"]["GND_CMD"] == 3 and not bi["clean"]
    assert bi["by_observer"]["gnd"]["foreign_frames"]["total"] == 3
    assert bus_integrity({}, None, {}, {"foreign_frames": 0})["clean"]
    assert "gnd" not in bus_integrity({}, None, {})["by_observer"]       # the link off
