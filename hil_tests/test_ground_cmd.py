"""GND_CMD in the flight software, without processes: edt-fsw's own receive path (the
protocol receiver judged by the shell's guard) takes authenticated, plausible ground commands,
refuses forged, stale, repeated and out-of-range ones, and the law then answers with reason
GROUND / the new mode and thresholds."""
import pytest

from firmware_sim.control import REASON_GROUND, REASON_MODE
from firmware_sim.cycle import FlightSoftware
from firmware_sim.node import FSW_FRAMES, FswNode
from firmware_sim.shell import FswGuard, deliver
from protocols.codec import Codec
from protocols.ground_cmd import MAX_AGE_STEPS, CommandWindow
from protocols.receiver import Receiver
from protocols.secoc import new_key

B_NT = (20000.0, 1000.0, -20000.0)


class FakeBus:
    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


class Fsw:
    """edt-fsw's receive path and node on a fake bus; the plant's and the GND node's codecs."""

    def __init__(self, key, mode="active"):
        from firmware_sim.config import FSWConfig

        self.codec = Codec(key=key)
        self.guard = FswGuard(1000.0, self.codec)
        self.rx = Receiver(self.codec, produces=FSW_FRAMES, check=self.guard.check,
                           defer=self.guard.defer, freshness=self.guard.freshness)
        self.bus = FakeBus()
        self.node = FswNode(FlightSoftware(FSWConfig(mode=mode)), self.codec, self.bus)
        self.plant = Codec(key=key)
        self.gnd = Codec(key=key)
        self.step = -1

    def feed(self, msg):
        frame = self.rx.feed(msg)
        if frame is not None:
            deliver(self.node, self.guard, self.rx, frame, 0)
        return frame

    def next_step(self):
        """One plant step: the measurements, then SIM_TIME; returns edt-fsw's command."""
        self.step += 1
        k, p = self.step, self.plant
        for name in ("TAM_SC", "TAM_TETHER"):
            self.feed_secured(p.encode(name, BX=B_NT[0], BY=B_NT[1], BZ=B_NT[2], STATUS=0), k)
        self.feed_secured(p.encode("EDT_HK", CURRENT=50.0, SWITCH_STATE=1, WATCHDOG=0,
                                   CATHODE=1, DEPLOYED_LEN=100.0), k)
        self.bus.sent.clear()
        self.feed_secured(p.encode("SIM_TIME", SIM_TIME_MS=1000 * k, STEP=k), k)
        return self.codec.decode(self.bus.sent[0]).signals

    def feed_secured(self, msg, k):
        """A plant frame and its PLANT_AUTH."""
        self.feed(msg)
        self.feed(self.plant.crypto_pdu(msg, k))

    def command(self, param, value, step=None, codec=None):
        return (codec or self.gnd).encode("GND_CMD", PARAM=param, VALUE=value,
                                          STEP=self.step if step is None else step)


@pytest.fixture
def fsw():
    f = Fsw(new_key(), mode="passive")
    for _ in range(3):
        f.next_step()
    return f


def test_an_override_shows_as_reason_ground_from_the_next_cycle(fsw):
    assert fsw.next_step()["SWITCH_CMD"] == 1                      # passive: closed
    assert fsw.feed(fsw.command("GND_OVR", 0)) is not None
    cmd = fsw.next_step()
    assert (cmd["SWITCH_CMD"], cmd["REASON"]) == (0, REASON_GROUND)
    fsw.feed(fsw.command("GND_OVR", -1))                           # override cleared
    cmd = fsw.next_step()
    assert (cmd["SWITCH_CMD"], cmd["REASON"]) == (1, REASON_MODE)
    assert fsw.node.report()["ground"]["applied"]["GND_OVR"] == 2


def test_mode_and_thresholds_change_the_law(fsw):
    fsw.feed(fsw.command("MODE", 2))
    cmd = fsw.next_step()
    assert (cmd["SWITCH_CMD"], cmd["REASON"]) == (0, REASON_MODE)  # open mode
    fsw.feed(fsw.command("VT_TH", 0.25))
    fsw.next_step()
    fsw.feed(fsw.command("P_TH", -0.5))
    fsw.next_step()
    assert fsw.node.report()["ground"]["law"] == {
        "mode": "open", "v_tilde_threshold": 0.25, "power_threshold_w": -0.5,
        "ground_closed": None}


def test_forged_stale_repeated_and_bad_commands_change_nothing(fsw):
    rx = fsw.rx
    forged = Codec(key=new_key())
    assert fsw.feed(fsw.command("GND_OVR", 0, codec=forged)) is None
    assert rx.rejects["bad_mac"] == 1
    late = fsw.command("GND_OVR", 0)            # made now, delivered two steps later
    fsw.next_step()
    fsw.next_step()
    assert fsw.feed(late) is not None            # late, but within MAX_AGE_STEPS
    before = rx.rejects["implausible"]
    assert fsw.feed(late) is None                # the same frame again: its step is taken
    fsw.feed(fsw.command("GND_OVR", -1))         # clear the override (this step)
    # a second command for the same step is implausible (the node sends one per step)
    second = fsw.command("MODE", 2)
    assert fsw.feed(second) is None and rx.rejects["implausible"] == before + 2
    # the same bytes again in a later step: the step is taken
    fsw.next_step()
    assert fsw.feed(second) is None
    # an out-of-range value, encodable but not a value of the parameter
    assert fsw.feed(fsw.command("MODE", 3)) is None
    assert fsw.feed(fsw.command("VT_TH", 50.0, step=fsw.step)) is None
    law = fsw.node.report()["ground"]["law"]
    assert law["mode"] == "passive" and law["ground_closed"] is None
    cmd = fsw.next_step()
    assert (cmd["SWITCH_CMD"], cmd["REASON"]) == (1, REASON_MODE)


def test_the_window_refuses_before_a_clock_and_after_max_age():
    w = CommandWindow()
    sig = {"PARAM": 0, "VALUE": 1.0, "STEP": 10}
    assert "before the first SIM_TIME" in w.check(sig, None)
    assert w.check(sig, 10) is None
    assert w.check(sig, 10 + MAX_AGE_STEPS) is None
    assert "steps old" in w.check(sig, 11 + MAX_AGE_STEPS)
    assert w.full_step(9, 10) == 9 and w.full_step(11, 10) == 11 - 256   # ahead: 256 back
    w.commit(sig, 10)
    assert "second ground command" in w.check(sig, 12)
    assert "not an integer" in w.check({"PARAM": 1, "VALUE": 1.5, "STEP": 12}, 12)
