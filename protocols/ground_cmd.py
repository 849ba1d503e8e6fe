"""Ground commands on the bus: the ``GND_CMD`` frame's parameters and their plausibility.

A ground station sets a flight-software parameter, or the ground override of the tether switch,
through the bench's MAVLink ground link (``bench.loop.ground.mavlink_link``). The bench's radio node
``GND`` (the DBC's producer of ``GND_CMD``) relays each accepted command onto the bus as one
``GND_CMD`` frame: ``PARAM`` (which one), ``VALUE``, ``STEP`` (the low 8 bits of the last
``SIM_TIME`` step the node saw) and a MAC (:mod:`protocols.secoc`, the run's key, the full step
as freshness), like ``EDT_SWITCH_CMD``. Only ``edt-fsw`` acts on it.

The parameters (MAVLink PARAM protocol ids, the DBC's ``PARAM`` labels):

==============  =======  ==================  ===============================================
MAVLink id      PARAM    range               meaning
==============  =======  ==================  ===============================================
``EDT_GND_OVR``  GND_OVR  -1, 0, 1            ground override: -1 none, 0 open, 1 closed
``EDT_MODE``     MODE     0, 1, 2             switch mode: 0 passive, 1 active, 2 open
``EDT_VT_TH``    VT_TH    0 .. 13.1           Vtilde threshold of the law (Eq. 18''), -
``EDT_P_TH``     P_TH     -100 .. 100         ED power threshold of the law [W]
==============  =======  ==================  ===============================================

Plausibility on receive (:class:`CommandWindow`, the flight software's rules): a command is
refused as implausible when no ``SIM_TIME`` was adopted yet, when its step (resolved at or
before the receiver's: one ahead resolves 256 steps back) is older than :data:`MAX_AGE_STEPS`,
when a second one claims the same step (the
node sends at most one per step), or when its value is outside the table above. Pure logic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

FRAME = "GND_CMD"
#: Oldest command step still accepted, in steps behind the receiver's current one. The node
#: stamps the step it saw last; in lock-step the loop may run a few dozen steps per 0.1 s.
MAX_AGE_STEPS = 32
STEP_BITS = 8
#: Override codes of EDT_GND_OVR (firmware_sim.control.GROUND_NONE is -1 too).
OVERRIDE_NONE = -1


@dataclass(frozen=True)
class Parameter:
    """One commandable parameter (see the module table)."""

    mavlink_id: str
    label: str           # the DBC's PARAM label
    code: int            # the DBC's PARAM value
    minimum: float
    maximum: float
    integer: bool
    unit: str
    doc: str


PARAMETERS = (
    Parameter("EDT_GND_OVR", "GND_OVR", 0, -1, 1, True, "",
              "ground override of the tether switch: -1 none, 0 open, 1 closed"),
    Parameter("EDT_MODE", "MODE", 1, 0, 2, True, "", "switch mode: 0 passive, 1 active, 2 open"),
    Parameter("EDT_VT_TH", "VT_TH", 2, 0.0, 13.1, False, "",
              "Vtilde threshold of the switch law (Eq. 18'')"),
    Parameter("EDT_P_TH", "P_TH", 3, -100.0, 100.0, False, "W",
              "ED power threshold of the switch law"),
)
BY_ID = {p.mavlink_id: p for p in PARAMETERS}
BY_CODE = {p.code: p for p in PARAMETERS}
#: The MODE codes, in the order of firmware_sim.control.MODES.
MODE_NAMES = ("passive", "active", "open")


def value_problem(param: Parameter, value: float) -> str | None:
    """Why ``value`` is not a value of ``param`` (None when it is)."""
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return f"{param.mavlink_id} = {value!r} is not a finite number"
    if not param.minimum <= value <= param.maximum:
        return (f"{param.mavlink_id} = {value:g} outside {param.minimum:g} .. "
                f"{param.maximum:g}")
    if param.integer and abs(value - round(value)) > 1e-9:   # VALUE's LSB is 0.001
        return f"{param.mavlink_id} = {value:g} is not an integer"
    return None


def frame_value(param: Parameter, raw: float) -> float:
    """The value a decoded ``VALUE`` stands for (integers snapped: the LSB is 0.001)."""
    return float(round(raw)) if param.integer else float(raw)


class CommandWindow:
    """The flight software's plausibility of ``GND_CMD`` (see the module docstring).

    Parameters
    ----------
    max_age_steps : int
        Oldest accepted command, in steps behind the current one.
    """

    def __init__(self, max_age_steps: int = MAX_AGE_STEPS):
        self.max_age_steps = int(max_age_steps)
        self._taken: dict[int, int] = {}     # command step -> accepted commands

    @staticmethod
    def full_step(step_lo: int, current: int | None) -> int:
        """The full step of a command (at or before ``current``), -1 without a clock."""
        if current is None:
            return -1
        return current - ((current - int(step_lo)) % (1 << STEP_BITS))

    def check(self, signals: dict, current: int | None) -> str | None:
        """Why a decoded, authenticated ``GND_CMD`` is implausible now, or None."""
        if current is None:
            return "a ground command before the first SIM_TIME"
        k = self.full_step(signals["STEP"], current)
        if current - k > self.max_age_steps:
            return f"a ground command of step {k}, {current - k} steps old (current {current})"
        if self._taken.get(k, 0):
            return f"a second ground command for step {k}"
        param = BY_CODE.get(int(signals["PARAM"]))
        if param is None:
            return f"PARAM {signals['PARAM']} is not a parameter"
        return value_problem(param, float(signals["VALUE"]))

    def commit(self, signals: dict, current: int) -> None:
        """Count an accepted command (its step is taken)."""
        k = self.full_step(signals["STEP"], current)
        self._taken[k] = self._taken.get(k, 0) + 1
        for old in [s for s in self._taken if s < current - 2 * self.max_age_steps]:
            del self._taken[old]
