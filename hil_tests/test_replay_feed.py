"""edt-bench replay's feeder without a bus or a process (issue 20): a queue-backed fake bus and
a fake clock stand in for them.

Checked: the frames sent are byte for byte each step's own (its recorded frames and new
PLANT_AUTHs, one counter sequence), in order, across a restart; the replay's own log gets
every frame in the order sent and received; the handshake sends again
at once when the flight software says it listens (its ready file), not at the next 0.5 s
re-send, and keeps its re-sends for one that does not say.
"""
from __future__ import annotations

import can
import pytest

from bench.replay.feed import HANDSHAKE_EVERY_S, Feeder
from bench.replay.log import read_log
from hil_tests.replay_logs import answers, bench_log
from protocols.codec import Codec
from protocols.secoc import new_key


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class FakeFsw:
    """A flight software that answers every SIM_TIME it hears (hil_tests.replay_logs' answers)
    once it listens (``listen_at`` s of the fake clock after its start)."""

    def __init__(self, key: bytes, clock: Clock, listen_at: float = 0.0, says: bool = True):
        self.codec = Codec(key=key)
        self.clock = clock
        self.listen_at = listen_at
        self.says = says
        self.started_at = None
        self.starts = 0

    # the feeder's interface
    def start(self):
        self.started_at = self.clock()
        self.starts += 1

    def stop(self):
        self.started_at = None

    def alive(self):
        return True

    def describe(self):
        return "fake"

    def keep_checkpoint(self, k):
        pass

    def restore_checkpoint(self):
        pass

    def ready(self):
        return self.listening() if self.says else None

    def listening(self) -> bool:
        return self.started_at is not None and self.clock() - self.started_at >= self.listen_at


class FakeBus:
    """Frames sent are heard by the fake flight software (when it listens); its answers queue."""

    def __init__(self, fsw: FakeFsw, clock: Clock):
        self.fsw, self.clock = fsw, clock
        self.sent: list = []           # (fake time, id, data)
        self.queue: list = []
        self.sim_time_id = fsw.codec.frame_id("SIM_TIME")

    def send(self, msg):
        self.sent.append((self.clock(), msg.arbitration_id, bytes(msg.data)))
        if msg.arbitration_id == self.sim_time_id and self.fsw.listening():
            k = int(self.fsw.codec.decode(msg).signals["SIM_TIME_MS"]) // 1000
            self.queue += answers(self.fsw.codec, k)

    def recv(self, timeout=None):
        if self.queue:
            return self.queue.pop(0)
        self.clock.t += timeout or 0.0
        return None


class Writer(can.Listener):
    def __init__(self):
        self.frames: list = []

    def on_message_received(self, msg):
        self.frames.append((msg.arbitration_id, bytes(msg.data)))


def _feeder(tmp_path, listen_at=0.0, says=True, steps=20, silent=(8, 9)):
    key = new_key()
    log = read_log(bench_log(tmp_path / "bus.log", steps, silent=silent), Codec())
    clock = Clock()
    fsw = FakeFsw(key, clock, listen_at, says)
    bus = FakeBus(fsw, clock)
    writer = Writer()
    feeder = Feeder(bus, Codec(key=key), fsw, writer, step_timeout_s=2.0,
                    startup_timeout_s=30.0, clock=clock)
    return feeder, log, bus, writer, key


def _check_against_the_log(codec, steps, per_step) -> None:
    """What was sent, judged without the feeder's generator: each input as recorded (a
    GND_CMD with the log's signals and a MAC that verifies under the new key), each secured one
    followed by a PLANT_AUTH that verifies it at its step (ICD 7.3), nothing else."""
    for s, sent in zip(steps, per_step):
        msgs = iter(sent)
        for rec in s.inputs:
            frame_id, data = next(msgs)
            assert frame_id == rec.message().arbitration_id, s.k
            if rec.refused:
                assert data == bytes(rec.message().data), s.k
                continue
            frame = codec.decode(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                             data=data))
            if codec.authenticated(frame.name):          # GND_CMD: its MAC made again
                assert frame.signals == rec.frame.signals, s.k
                assert any(codec.verify(frame, fresh) for fresh in range(s.k - 40, s.k + 2))
                continue
            assert data == bytes(rec.frame.data), (s.k, frame.name)
            if codec.secured_by(frame.name) is not None:
                pdu_id, pdu_data = next(msgs)
                pdu = codec.decode(can.Message(arbitration_id=pdu_id, is_extended_id=False,
                                               data=pdu_data))
                assert pdu.name == "PLANT_AUTH" and codec.link_of(pdu) == frame.name
                assert codec.verify_pdu(pdu, frame, s.k), (s.k, frame.name)
        assert next(msgs, None) is None, s.k


def test_the_frames_sent_are_each_steps_own_and_logged_in_order(tmp_path):
    feeder, log, bus, writer, key = _feeder(tmp_path)
    out = feeder.run(log)
    fed = [s for s in log.steps if s.k not in (8, 9)]
    assert out.starts == [0, 10] and sorted(out.answers) == [s.k for s in fed]
    assert not out.unanswered and not out.unauthenticated and not out.incomplete
    # the reference: the same steps' frames made one at a time, by a feeder of the same key
    ref = Feeder(None, Codec(key=key), None)
    per_step = [[(m.arbitration_id, bytes(m.data)) for m in ref._frames(s)] for s in fed]
    expected = [f for sent in per_step for f in sent]
    assert [(i, d) for _, i, d in bus.sent] == expected
    assert out.frames_sent == len(expected)
    _check_against_the_log(Codec(key=key), fed, per_step)
    # the log: each step's frames sent, then its answers, then the next step's frames
    fsw_codec = Codec(key=key)
    logged, at = writer.frames, 0
    for s, sent in zip(fed, per_step):
        assert logged[at:at + len(sent)] == sent, s.k
        at += len(sent)
        got = [(m.arbitration_id, bytes(m.data)) for m in answers(fsw_codec, s.k)]
        assert logged[at:at + len(got)] == got, s.k
        at += len(got)
    assert at == len(logged)


@pytest.mark.parametrize("says", [True, False], ids=["ready_file", "no_ready_file"])
def test_the_handshake_sends_again_when_the_flight_software_listens(tmp_path, says):
    feeder, log, bus, _writer, _key = _feeder(tmp_path, listen_at=0.12, says=says, steps=3,
                                              silent=())
    out = feeder.run(log)
    assert sorted(out.answers) == [0, 1, 2] and out.handshake_sends == 2
    sim_time = bus.sim_time_id
    sends = [t for t, i, _ in bus.sent if i == sim_time]
    assert sends[0] == 0.0
    if says:   # at once (one poll of the ready file after it appeared), not at 0.5 s
        assert 0.12 <= sends[1] <= 0.12 + 0.011, sends
    else:      # the re-send schedule
        assert sends[1] == pytest.approx(HANDSHAKE_EVERY_S, abs=1e-6), sends
