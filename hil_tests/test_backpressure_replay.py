"""The lock-step gate follows the furthest SIM_TIME the recorder read: a replayed old one
(edt-bench verify's SEC-05 sends step 5's again at step 40) must not hold the plant back."""
import os

from bench.loop.backpressure import ObserverGate, StepReporter


def test_a_replayed_old_step_does_not_set_the_gate_back():
    r, w = os.pipe()
    os.set_blocking(r, False)
    gate, rep = ObserverGate(r, wait_max_s=0.2), StepReporter(w)
    for k in (38, 39, 40, 5):                 # 5: the replay, read last
        rep.report(k)
    gate.wait_for(39)
    assert gate.has_seen(39) and not gate.open and gate.timeouts == 0
    rep.report(65535)                         # far behind on the 16-bit circle: ignored too
    gate.wait_for(40)
    assert gate.seen == 40 and gate.timeouts == 0
    for k in range(41, 70000):               # and the circle wraps on
        rep.report(k) if k % 997 == 0 or k == 69999 else None
    gate.wait_for(69999 % 65536)
    assert gate.has_seen(69999 % 65536) and gate.timeouts == 0
    os.close(w)
    os.close(r)
