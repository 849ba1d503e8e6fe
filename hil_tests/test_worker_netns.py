"""A link fault reaches only the test that made it (hil_tests/worker_netns.py).

Before: every pytest-xdist worker of the udp_host stage shared tools/netns_run.sh's namespace,
and the verify campaign's bus_down (lo down for 3 s) made the starved-recorder run beside it
count 16 frames edt-fsw refused as implausible, in a run nobody attacked.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import can
import pytest

from hil_tests.worker_netns import netns_of

pytestmark = pytest.mark.bus

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _udp(bus_config) -> None:
    if bus_config["interface"] != "udp_host":
        pytest.skip("the namespaces are udp_host's (vcan0 lives in the guest's one)")
    if os.geteuid() != 0:
        pytest.skip("a network namespace needs root (and bus_down cannot run without it)")
    if os.environ.get("EDT_NO_NETNS") == "1":
        pytest.skip("EDT_NO_NETNS=1: no namespace of the tests' own (bus_down is refused)")


def test_each_worker_has_a_network_namespace_of_its_own(bus_config):
    _udp(bus_config)
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        pytest.skip("not a pytest-xdist worker (one process runs one test at a time)")
    # the controller started this worker: the namespace every worker shared before
    assert netns_of("self") != netns_of(os.getppid()), "this worker shares its namespace"
    assert [name for _i, name in __import__("socket").if_nameindex()] == ["lo"]
    assert "UP" in subprocess.run(["ip", "link", "show", "lo"], capture_output=True,
                                  text=True).stdout


# In a child: a namespace of its own, a bus there that sends, lo down (its sends now fail, as
# a plant's beside bus_down did), lo up again (they go again).
_CHILD = r"""
import sys, time, can
sys.path.insert(0, "hil_tests")
from worker_netns import enter_own_netns
import protocols.udp_host  # noqa: F401 (registers the interface)
why = enter_own_netns()
assert why is None, why
cfg = dict(interface="udp_host", channel=sys.argv[1], port=int(sys.argv[2]))
out = []
with can.Bus(**cfg) as bus:
    msg = can.Message(arbitration_id=0x123, data=b"\0" * 8, is_extended_id=False)
    bus.send(msg); out.append("sent")
    import subprocess
    subprocess.run(["ip", "link", "set", "lo", "down"], check=True)
    try:
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            try:
                bus.send(msg)
            except can.CanError as exc:
                out.append("failed: " + str(exc)); break
            time.sleep(0.01)
        time.sleep(1.0)               # lo down this long, while the parent's bus sends
    finally:
        subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    bus.send(msg); out.append("sent")
print(" | ".join(out))
"""


def test_a_link_fault_in_a_namespace_of_its_own_reaches_no_other_bus(bus_config):
    """lo down in a child's own namespace: its sends fail with ENETUNREACH (what a plant
    beside bus_down saw), while a bus of this namespace sends and receives every frame."""
    _udp(bus_config)
    stop, errors, got = threading.Event(), [], []
    with can.Bus(**bus_config) as tx, can.Bus(**bus_config) as rx:
        msg = can.Message(arbitration_id=0x321, data=b"\1" * 8, is_extended_id=False)

        def listen():
            while not stop.is_set():
                if rx.recv(timeout=0.05) is not None:
                    got.append(1)
        listener = threading.Thread(target=listen, daemon=True)
        listener.start()
        child = subprocess.Popen([sys.executable, "-c", _CHILD, bus_config["channel"],
                                  str(bus_config["port"])], cwd=ROOT, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        sent = 0
        while child.poll() is None:
            try:
                tx.send(msg)
                sent += 1
            except can.CanError as exc:
                errors.append(str(exc))
            time.sleep(0.01)
        out, err = child.communicate()
        time.sleep(0.2)
        stop.set()
        listener.join(timeout=5)
    assert child.returncode == 0, err[-2000:]
    parts = out.strip().split(" | ")
    assert parts[0] == "sent" and parts[-1] == "sent", out
    assert parts[1].startswith("failed:") and "unreachable" in parts[1].lower(), out
    assert sent >= 50 and errors == [], (sent, errors[:3])
    assert len(got) == sent, (len(got), sent)
