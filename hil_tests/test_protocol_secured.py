"""Cryptographic PDUs (protocols/secured.py) and the receivers that pair them: edt-fsw's guard,
the plant's estimate pen, the recorder's monitor. No processes, no bus: frames in, verdicts out.

Each case is one of what a receiver meets on the bus: a forged candidate among genuine ones,
a PDU lost (or its frame lost), a replay recorded under another run's key, a frame of this run
replayed at a later step."""
from __future__ import annotations

import can

from bench.loop.recorder.bus_monitor import BusMonitor, FrameAuth
from firmware_sim.rx_guard import FswGuard
from protocols.codec import Codec
from protocols.receiver import Receiver
from protocols.secoc import new_key
from protocols.secured import Pairing

from plant_receive import plant_receive_path

B = dict(BX=20000.0, BY=1000.0, BZ=-20000.0, STATUS=0)


def secured(codec: Codec, msg: can.Message, step: int) -> list[can.Message]:
    """A secured frame and its PDU, as the producer sends them."""
    return [msg, codec.crypto_pdu(msg, step)]


def plant_step(codec: Codec, k: int, bx: float = 20000.0) -> list[can.Message]:
    """The plant's frames of step k, in its order (each followed by its PLANT_AUTH)."""
    out = secured(codec, codec.encode("TAM_SC", **dict(B, BX=bx)), k)
    out += secured(codec, codec.encode("TAM_TETHER", **B), k)
    out += secured(codec, codec.encode("EDT_HK", CURRENT=50.0, SWITCH_STATE=1, WATCHDOG=0,
                                       CATHODE=1, DEPLOYED_LEN=100.0), k)
    return out + secured(codec, codec.encode("SIM_TIME", SIM_TIME_MS=1000 * k, STEP=k), k)


class Fsw:
    """edt-fsw's receive path (receiver + guard, as firmware_sim.shell wires them)."""

    def __init__(self, key: bytes, drops=lambda: None):
        self.codec = Codec(key=key)
        self.guard = FswGuard(1000.0, self.codec, drops=drops)
        self.rx = Receiver(self.codec, check=self.guard.check, defer=self.guard.defer,
                           freshness=self.guard.freshness)
        self.cycles: list[tuple[int, dict]] = []     # (step, {measurement: BX or CURRENT})

    def feed(self, msgs) -> None:
        for msg in msgs:
            frame = self.rx.feed(msg)
            if frame is None or not self.guard.defer(frame):
                continue
            sim = self.guard.take(frame, self.rx)
            if sim is not None:
                held, k = self.guard.step(sim, self.rx)
                self.cycles.append((k, {f.name: f.signals.get("BX", f.signals.get("CURRENT"))
                                        for f in held}))


def test_pairing_verifies_the_genuine_candidate_and_drops_those_before_it():
    key = new_key()
    plant, forger = Codec(key=key), Codec(key=new_key())
    pen = Pairing(Codec(key=key))
    rx = Codec(key=key)
    forged = rx.decode(forger.encode("TAM_SC", **dict(B, BX=-40000.0)))
    genuine_msg = plant.encode("TAM_SC", **B)
    pen.hold(forged, "forged")
    pen.hold(rx.decode(genuine_msg), "genuine")
    match = pen.pair(rx.decode(plant.crypto_pdu(genuine_msg, 7)), lambda _f: 7)
    assert match.tag == "genuine" and match.step == 7
    assert [t for _f, t in match.earlier] == ["forged"] and pen.holding("TAM_SC") == 0
    # a PDU with nothing held: its frame was lost -- unlinked, not a forgery
    assert pen.pair(rx.decode(plant.crypto_pdu(genuine_msg, 7)), lambda _f: 7).frame is None
    assert pen.counts() == {"verified": {"TAM_SC": 1}, "unlinked": {"TAM_SC": 1}}


def test_pairing_memory_is_bounded():
    codec = Codec(key=new_key())
    pen = Pairing(codec, max_held=4)
    pushed = [pen.hold(codec.decode(codec.encode("EDT_HK", CURRENT=float(i), SWITCH_STATE=1,
                                                 WATCHDOG=0, CATHODE=1, DEPLOYED_LEN=1.0)), i)
              for i in range(6)]
    assert [t for out in pushed for _f, t in out] == [0, 1] and pen.holding("EDT_HK") == 4


def test_fsw_runs_a_cycle_only_on_an_authenticated_sim_time():
    key = new_key()
    fsw, plant = Fsw(key), Codec(key=key)
    fsw.feed(plant_step(plant, 0) + plant_step(plant, 1))
    assert [k for k, _m in fsw.cycles] == [0, 1]
    assert set(fsw.cycles[1][1]) == {"TAM_SC", "TAM_TETHER", "EDT_HK"}
    assert sum(fsw.rx.rejects.values()) == 0
    assert fsw.rx.accepted["PLANT_AUTH"] == 8


def test_a_forged_measurement_among_genuine_ones_is_never_used():
    """A TAM_SC with a valid CRC and the live counter, before and after the plant's own:
    the plant's is used, both forged ones are bad_mac and never took the counter."""
    key = new_key()
    fsw, plant, forger = Fsw(key), Codec(key=key), Codec()
    fsw.feed(plant_step(plant, 0))
    before = forger.encode("TAM_SC", **dict(B, BX=-40000.0), COUNTER=1)
    frames = plant_step(plant, 1, bx=21000.0)
    after = forger.encode("TAM_SC", **dict(B, BX=-42000.0), COUNTER=2)
    fsw.feed([before] + frames[:2] + [after] + frames[2:])
    assert fsw.cycles[-1] == (1, {"TAM_SC": 21000.0, "TAM_TETHER": 20000.0, "EDT_HK": 50.0})
    assert fsw.rx.rejects["bad_mac"] == 2 and fsw.rx.rejects["counter_repeat"] == 0
    fsw.feed(plant_step(plant, 2, bx=22000.0))                 # the plant's counter goes on
    assert fsw.cycles[-1][1]["TAM_SC"] == 22000.0 and fsw.rx.rejects["counter_jump"] == 0


def test_a_lost_crypto_pdu_loses_its_frame_only():
    key = new_key()
    fsw, plant = Fsw(key), Codec(key=key)
    fsw.feed(plant_step(plant, 0))
    frames = plant_step(plant, 1)
    del frames[3]                                   # TAM_TETHER's PLANT_AUTH lost
    fsw.feed(frames)
    assert fsw.cycles[-1][0] == 1 and set(fsw.cycles[-1][1]) == {"TAM_SC", "EDT_HK"}
    assert fsw.rx.rejects["bad_mac"] == 1           # a frame no PDU vouched for
    frames = plant_step(plant, 2)
    del frames[2]                                   # TAM_TETHER itself lost: its PDU unlinked
    fsw.feed(frames)
    assert set(fsw.cycles[-1][1]) == {"TAM_SC", "EDT_HK"} and fsw.rx.rejects["bad_mac"] == 1
    assert fsw.guard.pairing.unlinked == {"TAM_TETHER": 1}


def test_a_lost_pdu_after_a_receive_overflow_is_loss_not_forgery():
    key = new_key()
    drops = [0]
    fsw, plant = Fsw(key, drops=lambda: drops[0]), Codec(key=key)
    fsw.feed(plant_step(plant, 0))
    frames = plant_step(plant, 1)
    del frames[1]                                   # TAM_SC's PDU dropped by the kernel
    drops[0] = 3
    fsw.feed(frames)
    assert set(fsw.cycles[-1][1]) == {"TAM_TETHER", "EDT_HK"}
    assert fsw.rx.rejects["bad_mac"] == 0 and fsw.guard.after_loss["TAM_SC"] == 1


def test_a_replay_under_another_key_never_moves_the_clock():
    """An in-phase replay: a recording of another run of the same scenario (byte-identical
    frames but for the key) sent next to the live plant -- the replayed SIM_TIME of the next
    step arrives first. It is never adopted, the plant's own step runs, nothing is lost."""
    fsw, plant, other_run = Fsw(new_key()), Codec(key=new_key()), Codec(key=new_key())
    fsw.guard.clock.step = None
    live = Codec(key=fsw.codec._key)
    fsw.feed(plant_step(live, 0))
    for k in (1, 2, 3):
        fsw.feed(plant_step(other_run, k) + plant_step(live, k))
    assert [k for k, _m in fsw.cycles] == [0, 1, 2, 3]
    assert all(set(m) == {"TAM_SC", "TAM_TETHER", "EDT_HK"} for _k, m in fsw.cycles)
    rej = fsw.rx.rejects
    assert rej["counter_jump"] == 0 and rej["counter_repeat"] == 0 and rej["implausible"] == 0
    assert rej["bad_mac"] == 3 * 8                 # every replayed frame and PDU
    assert plant is not None


def _three_steps_flown():
    """edt-fsw's receive path after the plant's steps 0-2; with the plant's codec and step 0's
    frames (to replay)."""
    key = new_key()
    fsw, plant = Fsw(key), Codec(key=key)
    old = plant_step(plant, 0)
    fsw.feed(old)
    for k in (1, 2):
        fsw.feed(plant_step(plant, k))
    return fsw, plant, old


def test_a_frame_of_this_run_replayed_at_a_later_step_is_refused():
    fsw, plant, old = _three_steps_flown()
    fsw.feed(old[6:8])                              # step 0's SIM_TIME and PDU again
    fsw.feed(plant_step(plant, 3))
    assert [k for k, _m in fsw.cycles] == [0, 1, 2, 3]
    # the PDU verifies it as the plant's step 0 (its freshness): authentic, but not the next
    # step, so refused before its counter check -- the clock and counter never moved
    rej = fsw.rx.rejects
    assert fsw.rx.rejects_by_frame == {"SIM_TIME": {"implausible": 1},
                                       "PLANT_AUTH": {"implausible": 1}}
    assert rej["counter_jump"] == 0
    assert fsw.guard.clock.step == 3


def test_a_replayed_pair_between_a_sim_time_and_its_pdu_does_not_cost_the_step():
    """verify's SEC-05 attack as it can land: step 0's SIM_TIME and its PDU sent again between
    step 3's SIM_TIME and step 3's PDU. The replayed pair verifies (this run's key, step 0's
    freshness) and is refused as an old step; step 3's SIM_TIME, held before it, must stay
    held for its own PDU. Before, the verified replay condemned it as "not followed by its
    PLANT_AUTH" (bad_mac) and edt-fsw skipped step 3 (the whole campaign failed TIM-01 and
    SEC-05, 5 true steps unanswered, in 1 of 4 runs)."""
    fsw, plant, old = _three_steps_flown()
    step3 = plant_step(plant, 3)
    fsw.feed(step3[:7] + old[6:8] + step3[7:])     # ... SIM_TIME(3), SIM_TIME(0), PDU(0), PDU(3)
    fsw.feed(plant_step(plant, 4))
    assert [k for k, _m in fsw.cycles] == [0, 1, 2, 3, 4]
    assert fsw.rx.rejects_by_frame == {"SIM_TIME": {"implausible": 1},
                                       "PLANT_AUTH": {"implausible": 1}}
    assert fsw.guard.clock.step == 4


def test_a_replayed_measurement_pair_between_a_tam_and_its_pdu_does_not_cost_the_tam():
    """The same attack on a measurement: step 0's TAM_SC and its PDU sent again between step
    3's TAM_SC and its PDU. The replay verifies at step 0 and is refused (another step);
    step 3's TAM_SC, held before it, stays held for its own PDU and is used (ICD 7.3).
    Before, the verified replay condemned it (bad_mac) and step 3 flew without a TAM_SC."""
    fsw, plant, old = _three_steps_flown()
    step3 = plant_step(plant, 3, bx=23000.0)
    fsw.feed(step3[:1] + old[0:2] + step3[1:])     # TAM_SC(3), TAM_SC(0), PDU(0), PDU(3) ...
    assert [k for k, _m in fsw.cycles] == [0, 1, 2, 3]
    assert fsw.cycles[3][1]["TAM_SC"] == 23000.0
    assert fsw.rx.rejects_by_frame == {"TAM_SC": {"implausible": 1},
                                       "PLANT_AUTH": {"implausible": 1}}


def test_the_recorder_keeps_a_genuine_frame_past_a_replayed_pair():
    """The recorder (an observer) follows the same rule: step 1's SIM_TIME pair replayed
    between step 3's SIM_TIME and its PDU is refused as implausible, and step 3's SIM_TIME is
    still verified and recorded (before: condemned as bad_mac, a genuine step missing from
    bus.log and blamed on the plant). (Not step 0: a repeat of step 0 is the handshake's.)"""
    key = new_key()
    plant = Codec(key=key)
    steps = [plant_step(plant, k) for k in range(4)]
    verified, rx, auth = recorder_verifies(Codec(key=key), steps[0] + steps[1] + steps[2]
                                           + steps[3][:7] + steps[1][6:8] + steps[3][7:])
    assert verified == ["TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"] * 4
    assert rx.rejects["bad_mac"] == 0 and rx.rejects["implausible"] == 2
    assert len(auth.rejected()) == 2                 # the replayed pair, in bus_rejected.log


def test_a_forged_sim_time_before_the_genuine_one_is_still_refused():
    """The other order: a forged SIM_TIME held before the genuine one is condemned once the
    genuine one is admitted (bad_mac), as before."""
    key = new_key()
    fsw, plant, forger = Fsw(key), Codec(key=key), Codec(key=new_key())
    for k in (0, 1):
        fsw.feed(plant_step(plant, k))
    fsw.feed([forger.encode("SIM_TIME", SIM_TIME_MS=2000, STEP=2)] + plant_step(plant, 2))
    assert [k for k, _m in fsw.cycles] == [0, 1, 2]
    assert fsw.rx.rejects_by_frame == {"SIM_TIME": {"bad_mac": 1}}


def test_a_delayed_measurement_is_authentic_but_of_an_old_step():
    key = new_key()
    fsw, plant = Fsw(key), Codec(key=key)
    fsw.feed(plant_step(plant, 0))
    step1 = plant_step(plant, 1, bx=21000.0)
    fsw.feed(step1[2:])                             # TAM_SC of step 1 held back
    fsw.feed(step1[:2] + plant_step(plant, 2, bx=22000.0))
    assert fsw.cycles[1] == (1, {"TAM_TETHER": 20000.0, "EDT_HK": 50.0})
    assert fsw.cycles[2][1]["TAM_SC"] == 22000.0    # the step's own, not the late one
    assert fsw.rx.rejects_by_frame == {"TAM_SC": {"implausible": 1},
                                       "PLANT_AUTH": {"implausible": 1}}


# ------------------------------------------------------------------------------ the plant
def test_plant_stores_only_estimates_their_fsw_auth_verifies():
    key = new_key()
    fsw, forger = Codec(key=key), Codec()
    checks, auth, rx, feed, kept = plant_receive_path(key)

    checks.emitted_step(0)
    auth.new_step(rx)
    feed(fsw.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=0, STEP=0))
    feed(forger.encode("FSW_STATE_ANG", ALPHA=-2.9, BETA=0.5, STEP=0))
    for msg in secured(fsw, fsw.encode("FSW_STATE_ANG", ALPHA=0.1, BETA=0.2, STEP=0), 0):
        feed(msg)
    feed(forger.encode("FSW_STATE_ANG", ALPHA=-2.9, BETA=0.5, STEP=0, COUNTER=1))
    assert [n for n, _k, _s in kept] == ["EDT_SWITCH_CMD", "FSW_STATE_ANG"]
    assert abs(kept[1][2]["ALPHA"] - 0.1) < 1e-6           # the LSB is 1e-6 rad
    assert rx.rejects["bad_mac"] == 1               # the forged one before the genuine
    checks.emitted_step(1)
    auth.new_step(rx)                               # the one after: held a step, unverified,
    auth.new_step(rx)                               # dropped as lost (edt-fsw may have died
    assert auth.timed_out["FSW_STATE_ANG"] == 1     # between a frame and its PDU), never used
    assert rx.rejects["bad_mac"] == 1 and rx.rejects["implausible"] == 0
    assert [n for n, _k, _s in kept] == ["EDT_SWITCH_CMD", "FSW_STATE_ANG"]


# ------------------------------------------------------------------------------ the recorder
def recorder_verifies(codec, msgs):
    """Feed ``msgs`` to a recorder's monitor as the Recorder does: the names of the frames its
    PDUs verified, its receiver and its FrameAuth."""
    monitor = BusMonitor(codec, 1.0)
    auth = FrameAuth(codec, monitor)
    rx = Receiver(codec, check=auth.check, defer=auth.defer, freshness=monitor.freshness)
    verified = []
    for msg in msgs:
        frame = rx.feed(msg)
        if frame is None or not auth.defer(frame):
            continue
        out = auth.take(frame, msg, rx)
        if out is not None:
            verified.append(out[1].name)
            if out[1].name == "SIM_TIME" and rx.settle(out[1]) is not None:
                monitor.commit(out[1])
                auth.new_step(rx)
    return verified, rx, auth


def test_recorder_monitor_keeps_only_verified_frames():
    key = new_key()
    plant, forger = Codec(key=key), Codec()
    verified, rx, auth = recorder_verifies(
        Codec(key=key), plant_step(plant, 0)[:6] + [forger.encode("TAM_SC", **B, COUNTER=1)] +
        plant_step(plant, 0)[6:])
    assert verified == ["TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"]
    auth.new_step(rx, everything=True)
    assert rx.rejects["bad_mac"] == 1 and len(auth.rejected()) == 1


def test_recorder_takes_the_handshake_repeats_of_step_0():
    """The plant repeats step 0 until edt-fsw answers: each repeat's measurements are of step
    0 again, not implausible."""
    key = new_key()
    plant = Codec(key=key)
    verified, rx, _auth = recorder_verifies(
        Codec(key=key), plant_step(plant, 0) + plant_step(plant, 0) + plant_step(plant, 1))
    assert verified == ["TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"] * 3
    assert rx.rejected_total == 0
