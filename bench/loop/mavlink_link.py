"""MAVLink ground link of the bench (stretch): HEARTBEAT + NAMED_VALUE_FLOAT over UDP.

The supervisor's recorder decodes the bus; on each SIM_TIME it calls :meth:`update` with the
latest frames, and this module sends NAMED_VALUE_FLOAT messages (names <= 10 characters, the
MAVLink limit). The ground sees what a ground station of the real mission would, the flight
frames, not the plant's truth: ``sim_t_s``, ``current_ma``, ``switch``, ``watchdog`` (EDT_HK),
``alpha_deg``, ``beta_deg`` (the FSW's estimate), ``v_tilde`` (FSW_HEALTH). A HEARTBEAT
(MAV_TYPE_GENERIC, no autopilot) goes out at most once per wall second. Sending never blocks
the recorder for long (UDP, errors counted, not raised).

Default URL ``udpout:127.0.0.1:14550`` (QGroundControl / MAVProxy listen there).
"""
from __future__ import annotations

import math
import sys
import time

DEFAULT_URL = "udpout:127.0.0.1:14550"


class MavlinkLink:
    def __init__(self, url: str = DEFAULT_URL, log=None, system_id: int = 42):
        from pymavlink import mavutil

        self.url = DEFAULT_URL if url in ("on", "default", "") else url
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.conn = mavutil.mavlink_connection(self.url, source_system=system_id,
                                               source_component=1)
        self.mavlink = mavutil.mavlink
        self.t0 = time.monotonic()
        self.last_hb = 0.0
        self.sent = 0
        self.errors = 0
        self.log(f"edt-bench run: MAVLink telemetry to {self.url}")

    def _ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000) & 0xFFFFFFFF

    def update(self, sim_time_s: float, latest: dict) -> None:
        """Send the heartbeat (<= 1 Hz wall) and the named values of this step."""
        try:
            now = time.monotonic()
            if now - self.last_hb >= 1.0:
                self.last_hb = now
                m = self.mavlink
                self.conn.mav.heartbeat_send(m.MAV_TYPE_GENERIC, m.MAV_AUTOPILOT_INVALID, 0, 0,
                                             m.MAV_STATE_ACTIVE)
            values = {"sim_t_s": sim_time_s}
            hk = latest.get("EDT_HK")
            if hk:
                values.update(current_ma=float(hk["CURRENT"]), switch=float(hk["SWITCH_STATE"]),
                              watchdog=float(hk["WATCHDOG"]))
            ang = latest.get("FSW_STATE_ANG")
            if ang:
                values.update(alpha_deg=math.degrees(float(ang["ALPHA"])),
                              beta_deg=math.degrees(float(ang["BETA"])))
            health = latest.get("FSW_HEALTH")
            if health:
                values["v_tilde"] = float(health["V_TILDE"])
            ms = self._ms()
            for name, value in values.items():
                self.conn.mav.named_value_float_send(ms, name.encode()[:10], float(value))
                self.sent += 1
        except Exception as exc:  # noqa: BLE001 - the ground link must not stop the recorder
            self.errors += 1
            if self.errors <= 3:
                self.log(f"edt-bench run: MAVLink send failed: {exc}")

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass
