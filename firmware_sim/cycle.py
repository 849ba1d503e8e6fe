"""The flight software as a Python object: :class:`FlightSoftware` around the compiled step.

Everything a cycle computes is :func:`firmware_sim.step.fsw_step` (state keeping, predict,
update, cold-start hypotheses, health, resets, the STATUS -> missing rule and the law); this
module only holds its state record, converts the arguments (absent -> NaN) and returns a
:class:`CycleResult`.  ``edt-fsw`` (:mod:`firmware_sim.process`) drives this object; the Monte
Carlo and the offline active deorbit call the same step from their numba kernels.

No bus, clock, file or logger here: the state is the object's only state.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_sim import control, step
from firmware_sim.config import FSWConfig

NT = step.NT
_NAN3 = np.full(3, np.nan)


@dataclass(slots=True)
class CycleResult:
    """What one cycle decided and knows (angles rad, rates rad/s, power W, field nT).

    ``converged`` says whether ``x_hat``, ``v_tilde`` and ``ed_power`` are a valid estimate;
    before that (cold start, restart, re-acquisition) they are the filter's working values and
    must not be reported as an estimate.
    """

    switch_closed: bool
    reason: int
    x_hat: np.ndarray
    v_tilde: float
    ed_power: float
    nis: float
    diverged: bool
    resets: int
    tam_sc_missing: bool
    tam_tet_missing: bool
    updated: bool = False
    healthy: bool = False
    innovation_nt: np.ndarray | None = None
    converged: bool = False


def _vec3_nt(v) -> np.ndarray:
    """A float (3,) array in nT, NaN when absent or not three numbers."""
    if v is None:
        return _NAN3
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return _NAN3
    return a if a.size == 3 else _NAN3


class FlightSoftware:
    """The estimator + controller with its state; one :meth:`cycle` per 1 Hz sample."""

    def __init__(self, config: FSWConfig | None = None):
        self.config = (config or FSWConfig()).validate()
        self.cfg = step.make_config(self.config)
        self.state = step.new_state(self.cfg)
        self.ground_closed: bool | None = None

    # views of the state record (read by tests, the adapter and the process report)
    @property
    def x(self) -> np.ndarray:
        """The current estimate: a view of the selected hypothesis (writable), or the last
        output (zeros) when there is none."""
        if self._field("phase") == step.PHASE_EMPTY:
            return self.state["x"][0]
        return self.state["hx"][0, int(self._field("best"))]

    @property
    def Y(self) -> np.ndarray:
        """Information matrix of the current estimate (a view)."""
        return self.state["hY"][0, int(self.state["best"][0])]

    @property
    def p(self) -> np.ndarray:
        """The flight model's parameter vector (:func:`firmware_sim.model.make_params`)."""
        return self.cfg["p"][0]

    def _field(self, name):
        return self.state[name][0]

    resets = property(lambda self: int(self._field("resets")))
    time_faults = property(lambda self: int(self._field("time_faults")))
    cycles = property(lambda self: int(self._field("cycles")))
    diverged = property(lambda self: bool(self._field("diverged")))
    converged = property(lambda self: bool(self._field("converged")))
    branch_checks = property(lambda self: int(self._field("branch_checks")))

    @property
    def updates(self) -> int:
        """Updates of the current hypothesis since it was seeded (0 with none)."""
        if self._field("phase") == step.PHASE_EMPTY:
            return 0
        return int(self.state["hupdates"][0, int(self._field("best"))])

    def set_law_parameter(self, name: str, value) -> None:
        """Change a law parameter between cycles (a ground command, firmware_sim.ground).

        ``name`` is ``mode`` (one of :data:`firmware_sim.control.MODES`),
        ``v_tilde_threshold`` (-) or ``power_threshold_w`` (W); the compiled step reads them
        from the configuration record at its next cycle.
        """
        if name == "mode":
            self.cfg["mode_code"][0] = control.MODE_CODES[value]
        elif name in ("v_tilde_threshold", "power_threshold_w"):
            self.cfg[name][0] = float(value)
        else:
            raise ValueError(f"no law parameter {name!r}")

    def law_parameters(self) -> dict:
        """The law parameters the next cycle uses (mode, thresholds, ground override)."""
        code = int(self.cfg["mode_code"][0])
        return {"mode": next(m for m, c in control.MODE_CODES.items() if c == code),
                "v_tilde_threshold": float(self.cfg["v_tilde_threshold"][0]),
                "power_threshold_w": float(self.cfg["power_threshold_w"][0]),
                "ground_closed": self.ground_closed}

    def rate_sigma_rad_s(self) -> float:
        """Largest 1-sigma of the two rate estimates after the last cycle (rad/s)."""
        return float(self._field("rate_sigma_rad_s"))

    def cycle(self, t_s: float, tam_sc_nt=None, tam_tet_nt=None, current_ma: float | None = None,
              sc_status: int = step.STATUS_VALID, tet_status: int = step.STATUS_VALID
              ) -> CycleResult:
        """Run one cycle.

        Parameters
        ----------
        t_s : float
            Sample time (s), e.g. SIM_TIME.
        tam_sc_nt : array_like (3,) or None
            Spacecraft TAM, orbital axes (nT); None when no frame arrived.
        tam_tet_nt : array_like (3,) or None
            Tether TAM, tether axes (nT); None when no frame arrived.
        current_ma : float or None
            Cathode current I(0) from EDT_HK (mA); None keeps the last one.
        sc_status, tet_status : int
            The TAM frames' STATUS; anything but VALID counts as missing.
        """
        ground = (control.GROUND_NONE if self.ground_closed is None
                  else int(bool(self.ground_closed)))
        cur = float("nan") if current_ma is None else float(current_ma)
        step.fsw_step(self.state, self.cfg, float(t_s), _vec3_nt(tam_sc_nt), int(sc_status),
                      _vec3_nt(tam_tet_nt), int(tet_status), cur, ground)
        s = self.state[0]
        updated = bool(s["updated"])
        return CycleResult(bool(s["closed"]), int(s["reason"]), np.array(s["x"]),
                           float(s["v_tilde"]), float(s["ed_power_w"]), float(s["nis"]),
                           bool(s["diverged"]), int(s["resets"]), bool(s["sc_missing"]),
                           bool(s["tet_missing"]), updated, bool(s["healthy"]),
                           np.array(s["innov_t"]) / NT if updated else None,
                           bool(s["converged"]))
