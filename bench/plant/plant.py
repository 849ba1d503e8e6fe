"""The plant of the closed loop: the coupled model (:mod:`bench.plant.kernels`) as an object
stepped once per control cycle, with its truth and its sensor readings."""
from __future__ import annotations

import math

import numpy as np

from bench.errors import BenchError
from bench.plant.kernels import (EL_E_M, EL_I_CATHODE, EL_I_MEAN, EL_N_E, advance,
                                 electrodynamics, sensor_field_nt, truth_core)
from bench.plant.libration import angles_from_state
from bench.plant.parameters import Environment, InitialState, SystemParams
from bench.plant.sensors import SensorConfig, Sensors


class Plant:
    """The plant of the closed loop: one call of :meth:`step` per control cycle (1 Hz).

    Parameters
    ----------
    system : design.TetherSystem, SystemParams or None
        Tether configuration (None → the paper's optimized double-strand system).
    environment : Environment or None
        Field + ionosphere (None → ``Environment.build()``: IGRF-14 order 10 at the default
        epoch, PyIRI grid at F10.7 = 150 from the cache).
    initial : InitialState or None
        Circular orbit and libration state at t = 0.
    sensors : SensorConfig or None
        Sensor error model.
    seed : int
        Seed of the sensors' ``numpy.random.Generator``.
    max_substep_s : float
        Internal RK4 step bound (s); ``step(dt)`` uses ceil(dt / max_substep_s) substeps.

    The switch starts closed (the passive configuration, current on).
    """

    def __init__(self, system=None, environment=None, initial=None, sensors=None, seed=0,
                 max_substep_s=1.0):
        self.system = SystemParams.from_system(system)
        self.env = environment if environment is not None else Environment.build()
        self.initial = initial if initial is not None else InitialState()
        self.sensors = Sensors(sensors if sensors is not None else SensorConfig(),
                               np.random.default_rng(seed))
        if not (math.isfinite(max_substep_s) and max_substep_s > 0):
            raise BenchError(f"max_substep_s must be > 0 (got {max_substep_s!r})")
        self.max_substep_s = float(max_substep_s)
        self._p = self.system.vector()
        self._k = self.env.kernel_args()
        self.t_s = 0.0
        self.y = self.initial.vector()
        self.switch_closed = True
        self._el = self._electrodynamics()

    def _electrodynamics(self):
        return electrodynamics(self.t_s, self.y, self.switch_closed, self._p, *self._k)[0]

    @property
    def electrodynamics(self) -> np.ndarray:
        """The record ``kernels.EL_*`` (E_m, n_e, the currents held over the coming step)."""
        return self._el

    def set_switch(self, closed: bool) -> None:
        """Close (current may flow) or open the tether circuit from the next step on."""
        self.switch_closed = bool(closed)
        self._el = self._electrodynamics()

    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s`` seconds (RK4 substeps of at most ``max_substep_s``)."""
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise BenchError(f"Plant.step: dt_s must be a finite value > 0 s (got {dt_s!r})")
        n = max(1, int(math.ceil(dt_s / self.max_substep_s - 1e-9)))
        self.t_s, self.y, _ = advance(self.t_s, self.y, float(dt_s), n, self.switch_closed,
                                      self._p, *self._k)
        if not math.isfinite(self.y.sum()):       # NaN or ±inf anywhere (cheap check)
            raise BenchError(f"Plant.step: the state became non-finite at t = {self.t_s} s")
        self._el = self._electrodynamics()

    # -- outputs
    def angles(self):
        """(α, β, α̇, β̇) in rad, rad/s relative to the orbital frame."""
        y = self.y
        return angles_from_state(y[0:3], y[3:6], y[6:9], y[9:12])

    def truth(self) -> dict:
        """The true plant state and its derived quantities (SI, ECI vectors as lists).

        ``b_orb_nt`` is the field at the centre of mass in orbital axes; ``current_a`` the
        cathode current I(0), ``i_mean_a`` the along-tether mean I_m (both as held over the
        coming step); ``ed_power_norm`` = 2 M_ED·ω_rel/(J ω0²) (dṼ/dt due to the ED torque).
        """
        y = self.y
        el = self._el
        x = truth_core(self.t_s, y, el, self._p, *self._k[:4])
        return {
            "t_s": self.t_s,
            "alt_m": float(x.alt_m), "alt_geodetic_m": float(x.alt_geodetic_m),
            "alpha_rad": float(x.alpha_rad), "beta_rad": float(x.beta_rad),
            "alpha_rate_rad_s": float(x.alpha_rate_rad_s),
            "beta_rate_rad_s": float(x.beta_rate_rad_s),
            "v_tilde": float(x.v_tilde), "omega0_rad_s": float(x.omega0_rad_s),
            "ed_power_norm": float(x.ed_power_norm),
            "current_a": float(el[EL_I_CATHODE]), "i_mean_a": float(el[EL_I_MEAN]),
            "e_m_v_m": float(el[EL_E_M]), "n_e_m3": float(el[EL_N_E]),
            "b_orb_nt": x.b_orb_nt.tolist(), "f_ed_n": x.f_ed_n.tolist(),
            "r_eci_m": y[0:3].tolist(), "v_eci_m_s": y[3:6].tolist(),
            "u_eci": y[6:9].tolist(), "w_eci_rad_s": y[9:12].tolist(),
            "lat_deg": float(x.lat_deg), "lon_deg": float(x.lon_deg),
            "switch_closed": self.switch_closed,
            "d_ed_m": float(x.d_ed_m),
        }

    def measure(self) -> dict:
        """Sensor readings (nT, A) at the current time, with the protocol's LSBs and status.

        Both TAMs see the field at the spacecraft (r − C_M u); the spacecraft TAM in orbital
        axes, the tether TAM in tether axes.
        """
        alpha, beta, _, _ = self.angles()
        b_orb, b_tet = sensor_field_nt(self.t_s, self.y, alpha, beta, self.system.c_m_m,
                                       *self._k[:4])
        tam_sc, st_sc = self.sensors.tam_sc(b_orb)
        tam_tet, st_tet = self.sensors.tam_tet_axes(b_tet)
        return {
            "tam_sc_nt": tam_sc.tolist(), "tam_tet_nt": tam_tet.tolist(),
            "tam_sc_status": int(st_sc), "tam_tet_status": int(st_tet),
            "current_a": self.sensors.ammeter(self._el[EL_I_CATHODE]),
            "deployed_length_m": self.system.total_length_m,
            "cathode_status": self.sensors.cathode_status(),
        }
