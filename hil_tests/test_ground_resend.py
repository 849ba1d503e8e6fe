"""The GND node sends the ground's values again to an edt-fsw that came back: FSW_HEALTH
resuming after a silence of SILENT_STEPS steps or more (a restart) queues every value the ground
set, one GND_CMD per step; a continuous FSW_HEALTH, or a shorter silence, does not;
values the ground never set are not sent; a newer command still queued is not overtaken.
Only values edt-fsw applied (its FSW_PARAMS showed them) are sent again.
No processes: the node on a python-can virtual bus, the test plays the plant (SIM_TIME and its
PLANT_AUTH) and edt-fsw (FSW_HEALTH, and FSW_PARAMS with its FSW_AUTH showing the commands it
received; a new codec and the configuration's table after the restart)."""
import can
import pytest

from bench.loop.ground.node import ANSWER_STEPS, SILENT_STEPS, GroundNode, initial_parameters
from protocols.codec import Codec
from protocols.ground_cmd import BY_CODE
from protocols.secoc import new_key

CFG = {"control": {"mode": "active", "v_tilde_threshold": 0.1, "power_threshold_w": 0.0},
       "run": {"step_s": 1.0}}


class Bus:
    """The node, a sender (plant + edt-fsw) and a listener on one virtual channel."""

    def __init__(self, name):
        self.key = key = new_key()
        self.node = GroundNode(can.Bus(interface="virtual", channel=name), Codec(key=key),
                               initial_parameters(CFG), log=lambda m: None)
        self.tx = can.Bus(interface="virtual", channel=name)
        self.rx = can.Bus(interface="virtual", channel=name)
        self.plant, self.reader = Codec(key=key), Codec(key=key)
        self.step = 0
        self.restart()

    def restart(self):
        """A new edt-fsw: new counters, the configuration's parameters."""
        self.fsw = Codec(key=self.key)
        self.table = {"VT_TH": 0.1, "P_TH": 0.0, "MODE": 1, "GND_OVR": -1}

    def run(self, steps, health=True):
        """``steps`` steps: SIM_TIME (and FSW_HEALTH unless silent), then the node's turn.
        Returns the GND_CMD frames sent meanwhile as (step, mavlink id, value)."""
        out = []
        for _ in range(steps):
            self.step += 1
            sim = self.plant.encode("SIM_TIME", SIM_TIME_MS=1000 * self.step, STEP=self.step)
            self.tx.send(sim)
            self.tx.send(self.plant.crypto_pdu(sim, self.step))
            if health:
                report = self.fsw.encode("FSW_PARAMS", STEP=self.step, **self.table)
                self.tx.send(report)
                self.tx.send(self.fsw.crypto_pdu(report, self.step))
                self.tx.send(self.fsw.encode("FSW_HEALTH", V_TILDE=0.2, NIS=1.0, DIVERGED=0,
                                             RESETS=0, TAM_SC_MISSING=0, TAM_TET_MISSING=0,
                                             CONVERGED=1, STEP=self.step))
            self.node.service(self.step)
            while (msg := self.rx.recv(timeout=0.01)) is not None:
                f = self.reader.decode(msg)
                if f.name == "GND_CMD":
                    p = BY_CODE[int(f.signals["PARAM"])]
                    out.append((self.step, p.mavlink_id, round(f.signals["VALUE"], 3)))
                    if health:                    # a running edt-fsw applies it
                        self.table[p.label] = round(f.signals["VALUE"], 3)
        return out

    def close(self):
        self.node.close()
        self.tx.shutdown()
        self.rx.shutdown()


@pytest.fixture
def bus(request):
    b = Bus(f"resend-{request.node.name}")
    yield b
    b.close()


def test_values_set_by_the_ground_are_sent_again_after_a_restart(bus):
    bus.node.submit("EDT_VT_TH", 0.25, lambda ok, v: None)
    bus.node.submit("EDT_GND_OVR", 0, lambda ok, v: None)
    sent = bus.run(4)
    assert [(i, v) for _, i, v in sent] == [("EDT_VT_TH", 0.25), ("EDT_GND_OVR", 0)]
    assert bus.run(20) == []                      # FSW_HEALTH every step: nothing again
    assert bus.run(SILENT_STEPS - 1, health=False) == []
    assert bus.run(3) == []                       # a shorter silence: nothing again either
    assert bus.run(10, health=False) == []        # edt-fsw killed: nothing to send to
    bus.restart()                                 # a new edt-fsw: its counters start again
    again = bus.run(4)
    assert sorted((i, v) for _, i, v in again) == [("EDT_GND_OVR", 0), ("EDT_VT_TH", 0.25)]
    steps = [s for s, _, _ in again]
    assert len(set(steps)) == len(steps)          # one per step
    assert steps[0] == bus.step - 3               # at the first step FSW_HEALTH came back
    st = bus.node.stats()
    assert st["fsw_returns"] == 1 and st["resent"] == 2 and st["queued"] == 0
    # EDT_MODE and EDT_P_TH were never set by the ground: the new edt-fsw keeps its own.
    assert st["parameters"]["EDT_MODE"] == 1.0


def test_a_newer_queued_command_is_not_overtaken_by_the_old_value(bus):
    bus.node.submit("EDT_MODE", 2, lambda ok, v: None)
    assert [(i, v) for _, i, v in bus.run(2)] == [("EDT_MODE", 2)]
    bus.run(SILENT_STEPS + 2, health=False)
    bus.node.submit("EDT_MODE", 0, lambda ok, v: None)   # commanded while edt-fsw was down
    again = bus.run(4)
    assert [(i, v) for _, i, v in again] == [("EDT_MODE", 0)]
    assert bus.node.stats()["parameters"]["EDT_MODE"] == 0


def test_nothing_is_sent_again_when_the_ground_set_nothing(bus):
    bus.run(3)
    bus.run(SILENT_STEPS + 3, health=False)
    assert bus.run(5) == []
    assert bus.node.stats()["fsw_returns"] == 1 and bus.node.stats()["resent"] == 0


def test_a_command_edt_fsw_never_applied_is_not_sent_again(bus):
    """Sent while edt-fsw was down: answered not applied (the ground station was told), so a
    new edt-fsw is not sent it either; one it applied before is."""
    answers = []
    bus.node.submit("EDT_P_TH", -0.5, lambda ok, v: answers.append((ok, v)))
    assert [(i, v) for _, i, v in bus.run(3)] == [("EDT_P_TH", -0.5)]
    assert answers == [(True, -0.5)]
    bus.run(SILENT_STEPS, health=False)              # edt-fsw killed
    bus.node.submit("EDT_VT_TH", 0.25, lambda ok, v: answers.append((ok, v)))
    assert [(i, v) for _, i, v in bus.run(ANSWER_STEPS + 1, health=False)] == \
        [("EDT_VT_TH", 0.25)]
    assert answers[1] == (False, pytest.approx(0.1))  # the last value edt-fsw reported
    bus.restart()
    again = bus.run(4)
    assert [(i, v) for _, i, v in again] == [("EDT_P_TH", -0.5)]
    st = bus.node.stats()
    assert (st["applied"], st["not_applied"], st["resent"]) == (2, 1, 1)
    assert st["parameters"]["EDT_VT_TH"] == pytest.approx(0.1)
    assert st["parameters"]["EDT_P_TH"] == pytest.approx(-0.5)
