"""SocketCAN interop with an independent implementation: can-utils' ``cansend`` / ``candump``.

Runs on the SocketCAN bus of ``make test-vcan`` (native vcan0 or the micro-VM). A flight frame
encoded by ``protocols.codec`` and sent by python-can must come out of ``candump`` byte for
byte, and a frame ``cansend`` puts on the bus must decode with the DBC in python-can. On any
other bus kind there is no kernel CAN interface for can-utils to use, so the tests skip.
"""
from __future__ import annotations

import shutil
import subprocess
import time

import can
import pytest

from protocols.codec import Codec

pytestmark = pytest.mark.bus


@pytest.fixture
def socketcan_config(bus_config) -> dict:
    if bus_config["interface"] != "socketcan":
        pytest.skip(f"cansend/candump need a SocketCAN interface; this run's bus is "
                    f"{bus_config['interface']} (EDT_TEST_BUS=socketcan runs it)")
    for tool in ("cansend", "candump"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} not found: install the Debian package can-utils", pytrace=False)
    return bus_config


def test_candump_sees_a_frame_python_can_sends(socketcan_config):
    channel = socketcan_config["channel"]
    msg = Codec().encode("TAM_SC", BX=-12345.0, BY=678.0, BZ=40000.0, STATUS="VALID")
    # -n 1: exit after one frame; the filter keeps frames of other processes out.
    dump = subprocess.Popen(["candump", "-L", "-n", "1", f"{channel},101:7FF"],
                            stdout=subprocess.PIPE, text=True)
    try:
        time.sleep(0.5)  # candump must have bound its socket before we send (no handshake)
        with can.Bus(**socketcan_config) as bus:
            bus.send(msg)
        out, _ = dump.communicate(timeout=30)   # 30 s: python start-up in the TCG VM
    finally:
        dump.kill()
    # candump -L line: "(sec.usec) vcan0 101#<16 hex digits>"
    assert out.split()[1:] == [channel, f"101#{bytes(msg.data).hex().upper()}"], out


def test_python_can_decodes_a_frame_cansend_sends(socketcan_config):
    codec = Codec()
    ref = codec.encode("SIM_TIME", SIM_TIME_MS=123456, STEP=123)
    with can.Bus(**socketcan_config, can_filters=[{"can_id": 0x080, "can_mask": 0x7FF}]) as bus:
        subprocess.run(["cansend", socketcan_config["channel"],
                        f"080#{bytes(ref.data).hex().upper()}"], check=True, timeout=30)
        got = bus.recv(timeout=10.0)   # 10 s: generous for the TCG VM; vcan itself is ~µs
    assert got is not None, "the frame cansend sent never arrived"
    frame = codec.decode(got)
    assert frame.name == "SIM_TIME" and frame.signals["STEP"] == 123
    assert frame.signals["SIM_TIME_MS"] == 123456
