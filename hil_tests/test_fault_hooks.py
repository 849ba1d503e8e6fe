"""The catalogue's send hooks (bench.faults.send_hooks) on the plant's transmit path, one at a
time, through PlantBus onto a recording fake bus: what each one puts on the wire, decoded by
the protocol's own receiver (so "CRC must catch it" is the receiver's verdict, not the hook's)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.faults.send_hooks import BEYOND_RANGE, CathodeDown, Window, hooks_for, wrap_plant
from bench.faults.spec import make
from bench.loop.plant_node.bus import PlantBus
from bench.faults.hooks import SendChain
from protocols.codec import Codec
from protocols.receiver import Receiver

KEY = bytes(range(32))


class WireBus:
    """Keeps what is sent (in order) and never receives."""

    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)

    def recv(self, timeout=None):
        return None


def measurement(k: int) -> dict:
    return {"tam_sc_nt": [20000.0 + 10 * k, -3000.0, 15000.0],
            "tam_tet_nt": [1000.0, 2000.0 - k, -30000.0],
            "tam_sc_status": 0, "tam_tet_status": 0, "current_a": 0.25,
            "deployed_length_m": 2400.0, "cathode_status": 1}


def run_steps(*injections, steps: int = 12):
    """Emit ``steps`` plant steps through the hooks of ``injections``; decode the wire with a
    fresh Receiver. Returns (frames per step as [(name, signals)], receiver, hooks); the
    cryptographic PDUs are left out of the frames (``wire=True`` keeps them)."""
    per_step, rx, hooks = run_wire(*injections, steps=steps)
    return [[(n, s) for n, s in step if n != "PLANT_AUTH"] for step in per_step], rx, hooks


def run_wire(*injections, steps: int = 12):
    """As :func:`run_steps`, with the PLANT_AUTH frames as ``("PLANT_AUTH:<link>", signals)``."""
    codec = Codec(key=KEY)
    hooks = SendChain([h for inj in injections for h in hooks_for(inj)])
    bus = WireBus()
    io = PlantBus(bus, codec, None, hooks, lambda: 0, lambda m: None)
    rx = Receiver(Codec(key=KEY))
    per_step = []
    for k in range(steps):
        before = len(bus.sent)
        io.emit_step(k, float(k), measurement(k), True, False)
        got = []
        for msg in bus.sent[before:]:
            f = rx.feed(msg)
            if f is not None and f.name == "PLANT_AUTH":
                got.append(("PLANT_AUTH", dict(f.signals, link=rx.codec.link_of(f))))
            else:
                got.append((f.name, f.signals) if f is not None else ("rejected", None))
        per_step.append(got)
    return per_step, rx, hooks


def names(step):
    return [n for n, _ in step]


def test_no_fault_four_frames_a_step_all_accepted():
    steps, rx, _ = run_steps()
    assert all(names(s) == ["TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"] for s in steps)
    assert rx.rejected_total == 0


def test_each_frame_is_followed_by_its_crypto_pdu_of_its_step():
    steps, rx, _ = run_wire(steps=3)
    for k, step in enumerate(steps):
        assert [n if n != "PLANT_AUTH" else "+" + s["link"] for n, s in step] == \
            ["TAM_SC", "+TAM_SC", "TAM_TETHER", "+TAM_TETHER", "EDT_HK", "+EDT_HK",
             "SIM_TIME", "+SIM_TIME"]
        assert {s["STEP"] for n, s in step if n == "PLANT_AUTH"} == {k}
    assert rx.rejected_total == 0


def test_crypto_pdus_travel_with_their_frames_through_the_hooks():
    """A duplicated frame is followed by its PDU twice, a delayed or reordered one carries it
    along, a bit-flipped copy is still followed by the PDU its producer made."""
    dup, _rx, _h = run_wire(make("frame_duplicate", 2, 1, {"frame": "TAM_TETHER"}), steps=4)
    assert [n if n != "PLANT_AUTH" else "+" + s["link"] for n, s in dup[2]][2:6] == \
        ["TAM_TETHER", "+TAM_TETHER", "rejected", "+TAM_TETHER"]   # the copy: counter_repeat
    late, _rx, _h = run_wire(make("frame_delay", 2, 2, {"frame": "EDT_HK"}), steps=6)
    released, pdu = late[4][:2]          # released first in step 4 (a raw receiver: old counter)
    assert released[0] == "rejected" and (pdu[1]["link"], pdu[1]["STEP"]) == ("EDT_HK", 2)
    flip, rx, _h = run_wire(make("bit_flip", 1, None, {"frame": "TAM_SC", "count": 1, "seed": 3}), steps=3)
    assert [n for n, _s in flip[1][:2]] == ["rejected", "PLANT_AUTH"]
    assert rx.rejects["bad_crc"] == 1


@pytest.mark.parametrize("fault, frame", [("tam_sc_silent", "TAM_SC"),
                                          ("tam_tether_silent", "TAM_TETHER"),
                                          ("hk_lost", "EDT_HK")])
def test_silent_frames_are_not_produced_and_leave_no_counter_gap(fault, frame):
    steps, rx, hooks = run_steps(make(fault, 3, 4))
    for k, s in enumerate(steps):
        assert (frame in names(s)) == (not 3 <= k < 7), (k, names(s))
    assert rx.rejected_total == 0 and rx.lost_frames[frame] == 0  # never encoded: no gap
    assert hooks.reports()[0]["counts"] == {"silent": 4}


def test_tam_stuck_repeats_the_first_reading_then_moves_again():
    steps, rx, _ = run_steps(make("tam_stuck", 4, 5, {"tam": "TAM_SC"}))
    bx = [dict(s)["TAM_SC"]["BX"] for s in steps]
    assert bx[4:9] == [bx[4]] * 5 and bx[4] == pytest.approx(20040.0, abs=2)
    assert bx[9] == pytest.approx(20090.0, abs=2) and bx[3] == pytest.approx(20030.0, abs=2)
    assert rx.rejected_total == 0   # fresh counters and CRCs: only the value is wrong


def test_tam_saturated_reads_the_dbc_limit_with_status_saturated():
    steps, rx, _ = run_steps(make("tam_saturated", 2, 2, {"tam": "TAM_TETHER"}))
    codec = Codec()
    hi = codec.signal("TAM_TETHER", "BX").maximum
    lo = codec.signal("TAM_TETHER", "BZ").minimum
    sig = dict(steps[2])["TAM_TETHER"]
    assert (sig["BX"], sig["BY"], sig["BZ"]) == (hi, hi, lo)       # signs of the true field
    assert sig["STATUS"] == 1 and dict(steps[4])["TAM_TETHER"]["STATUS"] == 0
    assert BEYOND_RANGE > 1e6


def test_tam_bias_and_noise():
    steps, _, _ = run_steps(make("tam_bias_step", 2, 3, {"bias_nt": 500.0}))
    clean, _, _ = run_steps()
    d = [dict(s)["TAM_SC"]["BY"] - dict(c)["TAM_SC"]["BY"] for s, c in zip(steps, clean)]
    assert d[:2] == [0, 0] and d[2:5] == [500.0] * 3 and d[5] == 0
    steps, _, _ = run_steps(make("tam_noise_burst", 0, 12, {"sigma_nt": 1000.0}))
    d = np.array([dict(s)["TAM_SC"]["BZ"] - dict(c)["TAM_SC"]["BZ"] for s, c in zip(steps, clean)])
    # 12 samples of N(0, 1000^2), 2 nT LSB: the sample sigma is within 50 % of 1000 nT
    # (chi-square, 11 dof: P(s < 500 or s > 1500) < 1e-4)
    assert 500 < d.std(ddof=1) < 1500


def test_bit_flip_is_caught_by_the_crc_every_time():
    steps, rx, hooks = run_steps(make("bit_flip", 3, None, {"count": 4, "seed": 11}))
    assert [names(s)[0] for s in steps[3:7]] == ["rejected"] * 4
    assert names(steps[7])[0] == "TAM_SC" and names(steps[2])[0] == "TAM_SC"
    assert rx.rejects["bad_crc"] == 4 and rx.rejected_total == 4
    assert hooks.reports()[0]["counts"] == {"flipped": 4}


def test_crc8_catches_every_single_bit_flip_of_every_frame():
    """The catalogue's claim behind bit_flip: CRC-8 SAE-J1850 detects all single-bit errors in
    the 7 protected bytes (any CRC with more than one term does), checked exhaustively."""
    codec = Codec()
    msg = codec.encode("TAM_SC", BX=20000.0, BY=-3000.0, BZ=15000.0, STATUS=0)
    for bit in range(56):
        data = bytearray(msg.data)
        data[bit // 8] ^= 1 << (bit % 8)
        msg2 = msg.__class__(arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=8,
                             data=data)
        assert Receiver(codec).feed(msg2) is None, bit


def test_counter_fault_repeat_then_jump():
    steps, rx, hooks = run_steps(make("counter_fault", 3, 4))
    first = [names(s)[0] for s in steps]
    assert first[3] == "rejected" and first[7] == "rejected", first
    assert [first[k] for k in (4, 5, 6, 8, 9)] == ["TAM_SC"] * 5
    assert rx.rejects["counter_repeat"] == 1 and rx.rejects["counter_jump"] == 1
    assert rx.resyncs["TAM_SC"] == 1
    assert hooks.reports()[0]["counts"] == {"repeated": 1, "jumped": 1}


def test_frame_delay_holds_one_frame_past_its_step():
    steps, rx, hooks = run_steps(make("frame_delay", 3, 2))
    assert names(steps[3]) == ["TAM_TETHER", "EDT_HK", "SIM_TIME"]
    # released at the start of step 5, before step 5's own frames; its counter is behind
    assert names(steps[5])[0] == "rejected" and rx.rejects["counter_jump"] == 1
    assert names(steps[5])[1:] == ["TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"]
    assert hooks.reports()[0]["counts"] == {"delayed": 1, "released": 1}


def test_frame_reorder_sends_after_sim_time_and_duplicate_sends_twice():
    steps, rx, _ = run_steps(make("frame_reorder", 2, 2))
    assert names(steps[2]) == ["TAM_TETHER", "EDT_HK", "SIM_TIME", "TAM_SC"]
    assert names(steps[4]) == ["TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"]
    steps, rx, _ = run_steps(make("frame_duplicate", 2, 3))
    assert names(steps[2]) == ["TAM_SC", "rejected", "TAM_TETHER", "EDT_HK", "SIM_TIME"]
    assert rx.rejects["counter_repeat"] == 3


def test_sim_time_jump_and_hk_faults():
    steps, _, _ = run_steps(make("sim_time_jump", 5, None, {"jump_s": 100.0}))
    t = [dict(s)["SIM_TIME"]["SIM_TIME_MS"] for s in steps]
    assert t[5] == 105_000 and t[4] == 4000 and t[6] == 6000
    assert [dict(s)["SIM_TIME"]["STEP"] for s in steps][5] == 5
    steps, _, _ = run_steps(make("cathode_fault", 2, 2), make("ammeter_fail", 6, 2))
    hk = [dict(s)["EDT_HK"] for s in steps]
    assert [h["CATHODE"] for h in hk[:5]] == [1, 1, 2, 2, 1]
    assert [h["CURRENT"] for h in hk[:8]] == [250.0, 250.0, 0.0, 0.0, 250.0, 250.0, 0.0, 0.0]


class _Plant:
    def __init__(self):
        self.t_s, self.switch_closed = 0.0, True

    def set_switch(self, closed):
        self.switch_closed = closed

    def truth(self):
        return {"current_a": 0.3 if self.switch_closed else 0.0,
                "switch_closed": self.switch_closed}


def test_cathode_down_carries_no_current_whatever_the_switch():
    plant = wrap_plant(_Plant(), [make("cathode_fault", 10, 5)])
    assert isinstance(plant, CathodeDown)
    seen = []
    for k in range(20):
        plant.inner.t_s = float(k)
        plant.set_switch(True)
        tr = plant.truth()
        seen.append((tr["current_a"], tr["switch_closed"], tr["cathode_down"]))
    assert all(c == 0.0 and closed and down for c, closed, down in seen[10:15])
    assert all(c == 0.3 and not down for c, _, down in seen[:10] + seen[15:])
    assert wrap_plant(_Plant(), [make("tam_stuck", 1, 2)]).__class__ is _Plant


def test_window_edges():
    w = Window(10.0, 3.0)
    assert [w.active(t) for t in (9.0, 10.0, 12.0, 13.0)] == [False, True, True, False]
    one = Window(10.0, 0.0)
    assert not one.active(9.0) and one.active(10.5)
    one.fired = True
    assert not one.active(11.0) and math.isfinite(one.at_s)


def test_a_drain_past_the_deadline_handles_every_frame_it_reads():
    """A receive past its deadline drains what is queued, up to DRAIN_MAX frames, and hands
    each frame it read to the plant; the rest stays queued for the next step. Before, the
    frame read beyond DRAIN_MAX was dropped unhandled: in an unattacked demo run (04:44 UTC,
    load 8; a restarted edt-fsw answering its backlog, ~1500 frames in 0.1 s) the plant alone
    lost one FSW_AUTH that way, counted its FSW_HEALTH bad_mac, and the run ended
    bus_not_clean."""
    from collections import deque
    import time

    import can

    from bench.loop.plant_node.bus import DRAIN_MAX

    queue = deque(can.Message(arbitration_id=0x202, data=bytes([i % 256] * 8))
                  for i in range(DRAIN_MAX + 50))

    class Queued:
        def recv(self, timeout=None):
            return queue.popleft() if queue else None

    io = PlantBus(Queued(), Codec(key=KEY), None, SendChain([]), time.monotonic_ns,
                  lambda m: None)
    handled = []
    assert io.recv_until(0, lambda: False, lambda msg, _ns: handled.append(msg),
                         lambda: False) is False
    assert len(handled) == DRAIN_MAX and len(queue) == 50
    assert [m.data[0] for m in handled] == [i % 256 for i in range(DRAIN_MAX)]
