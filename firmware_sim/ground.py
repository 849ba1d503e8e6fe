"""Ground commands in the flight software: an accepted ``GND_CMD`` frame changes the law.

``edt-fsw`` learns of a ground command only from the bus: the bench's radio node ``GND``
relays what a ground station commanded over MAVLink as a ``GND_CMD`` frame (authenticated,
:mod:`protocols.secoc`; judged by :class:`protocols.ground_cmd.CommandWindow` in the shell).
:class:`GroundCommands` applies one to :class:`firmware_sim.cycle.FlightSoftware`:

* ``GND_OVR`` -1 / 0 / 1: no override / open / closed; while set, the law answers with that
  state and reason ``GROUND`` (:func:`firmware_sim.control.law`: the override wins);
* ``MODE`` 0 / 1 / 2: passive / active / open;
* ``VT_TH``, ``P_TH``: the law's thresholds (Vtilde, -; ED power, W; paper Sec. V).

The change takes effect at the next cycle (the next ``SIM_TIME``). Every cycle edt-fsw
reports the table its law used in ``FSW_PARAMS`` (:meth:`GroundCommands.table`), so that the
ground learns what was applied, not what was relayed.
"""
from __future__ import annotations

from protocols.ground_cmd import BY_CODE, MODE_NAMES, OVERRIDE_NONE, frame_value

_TARGET = {"MODE": "mode", "VT_TH": "v_tilde_threshold", "P_TH": "power_threshold_w"}


class GroundCommands:
    """Applies accepted ``GND_CMD`` frames and counts them per parameter.

    Parameters
    ----------
    fsw : firmware_sim.cycle.FlightSoftware
    """

    def __init__(self, fsw):
        self.fsw = fsw
        self.applied = {p.label: 0 for p in BY_CODE.values()}

    def apply(self, signals: dict) -> None:
        """Apply one accepted command (its PARAM and VALUE were checked by the shell)."""
        param = BY_CODE[int(signals["PARAM"])]
        value = frame_value(param, signals["VALUE"])
        if param.label == "GND_OVR":
            self.fsw.ground_closed = None if value < 0 else bool(value)
        elif param.label == "MODE":
            self.fsw.set_law_parameter("mode", MODE_NAMES[int(value)])
        else:
            self.fsw.set_law_parameter(_TARGET[param.label], value)
        self.applied[param.label] += 1

    def table(self) -> dict:
        """The parameters in force as ``FSW_PARAMS`` signals (VT_TH -, P_TH W, MODE, GND_OVR)."""
        law = self.fsw.law_parameters()
        closed = law["ground_closed"]
        return {"VT_TH": law["v_tilde_threshold"], "P_TH": law["power_threshold_w"],
                "MODE": MODE_NAMES.index(law["mode"]),
                "GND_OVR": OVERRIDE_NONE if closed is None else int(bool(closed))}

    def report(self) -> dict:
        """The counts and the law parameters in force (for ``fsw_stats.json``)."""
        return {"applied": dict(self.applied), "law": self.fsw.law_parameters()}
