"""The flight frames as standard MAVLink messages (common dialect), for the ground link.

The ground sees what a ground station of the real mission would: the frames that passed the
recorder's checks (``bench.loop.recorder.node``), not the plant's truth. ``time_boot_ms`` is the
simulation time [ms] of the step (``SIM_TIME``).

==================  ================================  =========================================
bus frame           MAVLink message                   fields
==================  ================================  =========================================
EDT_HK              ``RELAY_STATUS``                  relay 0 = the tether switch: ``present``
                                                      bit 0 set, ``on`` bit 0 = SWITCH_STATE
                                                      (1 closed)
EDT_HK              ``NAMED_VALUE_FLOAT`` /           ``current_ma`` (cathode current, mA),
                    ``NAMED_VALUE_INT``               ``deployed_m``; ``watchdog`` (0/1)
FSW_STATE_ANG,      ``ATTITUDE`` (only while          ``pitch`` = alpha (in-plane libration),
FSW_STATE_RATE      FSW_HEALTH.CONVERGED = 1)         ``roll`` = beta (out-of-plane), rad;
                                                      ``pitchspeed``/``rollspeed`` their rates,
                                                      rad/s; ``yaw`` 0 (not estimated)
FSW_HEALTH          ``SYS_STATUS``                    sensors present/enabled/health:
                                                      ``3D_MAG`` (TAM_SC), ``3D_MAG2``
                                                      (TAM_TETHER; unhealthy when missing),
                                                      ``AHRS`` (the estimator: healthy when
                                                      converged and not diverged)
FSW_HEALTH          ``NAMED_VALUE_FLOAT`` /           ``v_tilde`` (only when converged),
                    ``NAMED_VALUE_INT``               ``nis``; ``resets``, ``converged``
EDT_SWITCH_CMD      ``NAMED_VALUE_INT``               ``switch_cmd`` (0 open, 1 closed),
                                                      ``reason`` (the REASON code)
EDT_SWITCH_CMD      ``STATUSTEXT`` (on change)        "switch CLOSED: GROUND" (the law's
                                                      decision and its reason, by name)
SIM_TIME            ``NAMED_VALUE_FLOAT``             ``sim_t_s``
==================  ================================  =========================================

``NAMED_VALUE_*`` names are at most 10 characters (the MAVLink limit).
"""
from __future__ import annotations

REASON_NAMES = {0: "MODE", 1: "LYAPUNOV_LOW", 2: "POWER_NEGATIVE", 3: "POWER_POSITIVE",
                4: "WATCHDOG", 5: "GROUND", 6: "ACQUIRING"}   # EDT_SWITCH_CMD.REASON (edt.dbc)


def _sensors(m, health: dict | None) -> tuple[int, int]:
    """(present, healthy) SYS_STATUS bit masks."""
    mag, mag2, ahrs = (m.MAV_SYS_STATUS_SENSOR_3D_MAG, m.MAV_SYS_STATUS_SENSOR_3D_MAG2,
                       m.MAV_SYS_STATUS_AHRS)
    present = mag | mag2 | ahrs
    if health is None:
        return present, 0
    healthy = 0
    if not int(health["TAM_SC_MISSING"]):
        healthy |= mag
    if not int(health["TAM_TET_MISSING"]):
        healthy |= mag2
    if int(health["CONVERGED"]) and not int(health["DIVERGED"]):
        healthy |= ahrs
    return present, healthy


def messages(mav, sim_time_s: float, latest: dict) -> list:
    """The telemetry of one step as MAVLink message objects (``mav``: a pymavlink MAVLink).

    Parameters
    ----------
    mav : pymavlink MAVLink
        The connection's encoder (``conn.mav``), whose module constants are used.
    sim_time_s : float
        The step's simulation time [s].
    latest : dict
        Frame name -> signals of the latest accepted frame of each kind.
    """
    import pymavlink.mavutil as mavutil
    m = mavutil.mavlink
    ms = int(round(sim_time_s * 1000.0)) & 0xFFFFFFFF
    out = [mav.named_value_float_encode(ms, b"sim_t_s", float(sim_time_s))]
    hk = latest.get("EDT_HK")
    if hk:
        out += [mav.relay_status_encode(ms, int(hk["SWITCH_STATE"]) & 1, 1),
                mav.named_value_float_encode(ms, b"current_ma", float(hk["CURRENT"])),
                mav.named_value_float_encode(ms, b"deployed_m", float(hk["DEPLOYED_LEN"])),
                mav.named_value_int_encode(ms, b"watchdog", int(hk["WATCHDOG"]))]
    health = latest.get("FSW_HEALTH")
    present, healthy = _sensors(m, health)
    out.append(mav.sys_status_encode(present, present, healthy, 0, 0xFFFF, -1, -1,
                                     0, 0, 0, 0, 0, 0))
    if health:
        converged = int(health["CONVERGED"])
        out += [mav.named_value_float_encode(ms, b"nis", float(health["NIS"])),
                mav.named_value_int_encode(ms, b"resets", int(health["RESETS"])),
                mav.named_value_int_encode(ms, b"converged", converged)]
        ang, rate = latest.get("FSW_STATE_ANG"), latest.get("FSW_STATE_RATE")
        if converged:
            out.append(mav.named_value_float_encode(ms, b"v_tilde", float(health["V_TILDE"])))
            if ang and rate:
                out.append(mav.attitude_encode(
                    ms, float(ang["BETA"]), float(ang["ALPHA"]), 0.0,
                    float(rate["BETA_RATE"]), float(rate["ALPHA_RATE"]), 0.0))
    cmd = latest.get("EDT_SWITCH_CMD")
    if cmd:
        out += [mav.named_value_int_encode(ms, b"switch_cmd", int(cmd["SWITCH_CMD"])),
                mav.named_value_int_encode(ms, b"reason", int(cmd["REASON"]))]
    return out


def decision_text(latest: dict) -> str | None:
    """"switch CLOSED: GROUND" for the latest EDT_SWITCH_CMD (None without one)."""
    cmd = latest.get("EDT_SWITCH_CMD")
    if not cmd:
        return None
    state = "CLOSED" if int(cmd["SWITCH_CMD"]) else "OPEN"
    return f"switch {state}: {REASON_NAMES.get(int(cmd['REASON']), cmd['REASON'])}"
