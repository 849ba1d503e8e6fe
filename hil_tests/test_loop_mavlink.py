"""MAVLink ground link: a pymavlink listener on localhost receives the bench's HEARTBEAT and
NAMED_VALUE_FLOAT telemetry with the values of the frames it was given."""
import math
import random
import time

from pymavlink import mavutil

from bench.loop.mavlink_link import MavlinkLink


def test_heartbeat_and_named_values_arrive():
    port = random.randint(20000, 30000)
    ground = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", log=lambda m: None)
    latest = {"EDT_HK": {"CURRENT": 61.25, "SWITCH_STATE": 1, "WATCHDOG": 0},
              "FSW_STATE_ANG": {"ALPHA": 0.1, "BETA": -0.05},
              "FSW_HEALTH": {"V_TILDE": 0.08}}
    got, hb = {}, 0
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and (len(got) < 7 or not hb):
        link.update(12.0, latest)
        for _ in range(20):
            msg = ground.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                break
            if msg.get_type() == "HEARTBEAT":
                hb += 1
            elif msg.get_type() == "NAMED_VALUE_FLOAT":
                name = msg.name if isinstance(msg.name, str) else msg.name.decode()
                got[name.rstrip("\x00")] = msg.value
    link.close()
    ground.close()
    assert hb >= 1 and link.errors == 0
    # float32 on the wire: compare to 1e-6 relative.
    expect = {"sim_t_s": 12.0, "current_ma": 61.25, "switch": 1.0, "watchdog": 0.0,
              "alpha_deg": math.degrees(0.1), "beta_deg": math.degrees(-0.05), "v_tilde": 0.08}
    for name, value in expect.items():
        assert math.isclose(got[name], value, rel_tol=1e-6, abs_tol=1e-6), (name, got.get(name))
