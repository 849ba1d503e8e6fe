"""The coupled plant: orbit + libration + field + ionosphere + bare-tether current.

State (ECI, SI) ``y = [r(3), v(3), u(3), w(3)]``: centre-of-mass position and velocity, tether
unit vector u (spacecraft → ballast, the paper's τ) and its inertial angular velocity w ⊥ u::

    r̈ = a_grav(r) + F_ED/M             two-body + J2 (orbit.accel_m_s2), ED force Eq. 8
    u̇ = w × u,  J ẇ = M_G + M_ED       libration.py (Eqs. 29, 30)

Where each quantity is evaluated
--------------------------------
- B (IGRF, ``nmax`` 10 by default, ECEF → ECI by GMST) at the centre of mass, re-evaluated at
  every Runge–Kutta stage; it drives F_ED, M_ED and E_m.
- n_e (ionosphere) and the current at the centre of mass, once per step.
- E_m = ((v − ω_E × r) × B) · u (the plasma co-rotates with the Earth). The OML current is
  computed with the exact solution of ``oml.solve_current`` at the start of each step and
  HELD over the step (a zero-order hold: the current depends on n_e, which varies on the
  orbital time scale, and on E_m; the step-halving test in test_simulator.py bounds the
  error); it is zero when the switch is open, E_m ≤ 0 or n_e ≤ 0.
- The TAMs sit at the spacecraft, i.e. at r − C_M u (C_M ≈ 350 m below the CoM for the
  optimized system); :meth:`Plant.measure` evaluates the field there (a ~5 nT difference).

Integrator: fixed-step RK4, njit; after each step ``|u| = 1`` and ``w ⊥ u`` are restored
(libration.project). ``run_deorbit`` runs the whole 650 → 200 km passive deorbit in chunked
njit calls (so Python can draw a progress bar) and stops when the mean altitude over one
orbit, ``mean(|r|) − R_EARTH_M``, falls to ``alt_end_m`` (the time is interpolated between the
mid-times of the last two one-orbit blocks). Altitudes in this module are ``|r| − R_EARTH_M``
(the paper's a − R_E of Eq. 12) unless named ``*_geodetic_*``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime

import numba
import numpy as np

from bench.errors import BenchError
from bench.plant import constants as C
from bench.plant.frames import ecef_to_geodetic, eci_to_ecef, gmst_rad, ut_hours
from bench.plant.design import TetherSystem, deorbit_days_eq12, eq12_coefficient_dipole
from bench.plant.igrf import IGRF, b_eci_nt
from bench.plant.ionosphere import Ionosphere, ne_at_eci_m3
from bench.plant.libration import (angles_from_state, ed_force_n, ed_power_normalised,
                                   ed_torque_n_m, gravity_torque_n_m, mean_motion_rad_s,
                                   project, r_ts, state_from_angles, v_tilde)
from bench.plant.orbit import accel_m_s2, circular_state, orbital_frame
from bench.plant.sensors import SensorConfig, Sensors

from bench.plant.oml import solve_current

# indices of the parameter vector of the compiled kernels
P_MASS, P_J, P_LCU, P_RW, P_SIGMA, P_NSTR, P_VDROP, P_CM = range(8)
N_P = 8
# electro outputs (per step): e_m, n_e, i_cathode, i_mean, c_ed
N_EL = 5
# decimated output columns of run_deorbit
OUT_COLS = ("t_s", "alt_m", "alpha_rad", "beta_rad", "alpha_rate_rad_s", "beta_rate_rad_s",
            "v_tilde", "current_a", "i_mean_a", "e_m_v_m", "n_e_m3", "switch_closed")
N_OUT = len(OUT_COLS)


# ----------------------------------------------------------------------------- parameters
@dataclass
class SystemParams:
    """What the dynamics need from a tether configuration (SI).

    ``c_m_m`` is the CoM distance above the cathode/spacecraft end (Eqs. 11, 13);
    ``copper_length_m`` the conductive length L; ``j_kg_m2`` the dumbbell inertia about the CoM
    (normal to the tether); ``total_length_m`` L' (copper + Kevlar).
    """

    name: str
    mass_kg: float
    j_kg_m2: float
    copper_length_m: float
    total_length_m: float
    wire_radius_m: float
    n_strands: int
    c_m_m: float
    sigma_s_m: float = C.SIGMA_CU_S_M
    cathode_drop_v: float = 0.0

    @classmethod
    def from_system(cls, system=None, n_strands=None, cathode_drop_v=None):
        """From a ``design.TetherSystem`` (None → ``TetherSystem.optimized()``, the paper's
        1 km double-strand copper + 1.4 km Kevlar) or a ``SystemParams``; ``n_strands`` and
        ``cathode_drop_v`` override the configuration's (masses, C_M, J follow the strands).
        """
        if isinstance(system, SystemParams):
            p = SystemParams(**asdict(system))
            if n_strands is not None and int(n_strands) != p.n_strands:
                raise BenchError("simulator: change the strands on the design.TetherSystem, "
                                 "not on SystemParams (its masses would be inconsistent)")
        else:
            s = system if system is not None else TetherSystem.optimized()
            if not isinstance(s, TetherSystem):
                raise BenchError(f"simulator: system must be a design.TetherSystem or "
                                 f"SystemParams (got {type(s).__name__})")
            try:
                if n_strands is not None:
                    s = replace(s, n_strands=int(n_strands))
                if cathode_drop_v is not None:
                    s = replace(s, cathode_drop_v=float(cathode_drop_v))
            except ValueError as exc:
                raise BenchError(f"tether system: {exc}") from None
            name = f"{s.n_strands}-strand, L' = {s.total_length_m / 1e3:g} km"
            p = cls(name, s.total_mass_kg, s.inertia_kg_m2, s.copper_length_m,
                    s.total_length_m, s.wire_radius_m, s.n_strands, s.c_m_m, s.sigma_s_m,
                    s.cathode_drop_v)
        if cathode_drop_v is not None:
            p.cathode_drop_v = float(cathode_drop_v)
        p.validate()
        return p

    @classmethod
    def from_masses(cls, name, m_s_kg, m_b_kg, copper_length_m, kevlar_length_m, n_strands,
                    wire_radius_m=C.WIRE_RADIUS_M, cathode_drop_v=0.0):
        """Point end masses + uniform copper/Kevlar segments, via ``design.TetherSystem``."""
        try:
            s = TetherSystem(m_spacecraft_kg=float(m_s_kg), m_ballast_kg=float(m_b_kg),
                             copper_length_m=float(copper_length_m),
                             n_strands=int(n_strands), wire_radius_m=float(wire_radius_m),
                             kevlar_length_m=float(kevlar_length_m),
                             cathode_drop_v=float(cathode_drop_v))
        except ValueError as exc:
            raise BenchError(f"tether system: {exc}") from None
        p = cls.from_system(s)
        p.name = str(name)
        return p

    def validate(self):
        for k in ("mass_kg", "j_kg_m2", "copper_length_m", "total_length_m", "wire_radius_m",
                  "c_m_m", "sigma_s_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise BenchError(f"simulator: system {k} must be a finite value > 0 (got {v!r})")
        if not (math.isfinite(self.cathode_drop_v) and self.cathode_drop_v >= 0):
            raise BenchError(f"cathode drop must be >= 0 V (got {self.cathode_drop_v!r})")

    def vector(self):
        p = np.zeros(N_P)
        p[P_MASS] = self.mass_kg
        p[P_J] = self.j_kg_m2
        p[P_LCU] = self.copper_length_m
        p[P_RW] = self.wire_radius_m
        p[P_SIGMA] = self.sigma_s_m
        p[P_NSTR] = self.n_strands
        p[P_VDROP] = self.cathode_drop_v
        p[P_CM] = self.c_m_m
        return p


@dataclass
class Environment:
    """Field and ionosphere of a run, at one epoch (UTC)."""

    epoch: datetime
    field: IGRF
    ionosphere: Ionosphere

    @classmethod
    def build(cls, epoch=None, f107=C.F107_DEFAULT, ionosphere="pyiri", ne_scale=1.0,
              ne_m3=None, nmax=10, cache_dir=None, progress=True):
        """IGRF(epoch, nmax) and the ionosphere model ``pyiri`` (cached grid) or ``constant``."""
        if epoch is None:
            epoch = datetime.fromisoformat(C.EPOCH_DEFAULT_ISO)
        if ionosphere == "pyiri":
            ion = Ionosphere.pyiri(epoch.date(), f107=f107, ne_scale=ne_scale,
                                   cache_dir=cache_dir, progress=progress)
        elif ionosphere == "constant":
            ion = Ionosphere.constant(ne_m3 if ne_m3 is not None else 5e11, ne_scale=ne_scale)
        else:
            raise BenchError(f"ionosphere must be 'pyiri' or 'constant' (got {ionosphere!r})")
        return cls(epoch, IGRF(epoch, nmax=nmax), ion)

    def kernel_args(self):
        f = self.field
        return (f.g, f.h, f.nmax, f.gmst0_rad, ut_hours(self.epoch, 0.0),
                self.ionosphere.params)


@dataclass
class InitialState:
    """Circular orbit and libration angles at t = 0 (rad, rad/s, m)."""

    alt_m: float = C.ALT_START_M
    inc_rad: float = C.INCLINATION_RAD
    raan_rad: float = 0.0
    arg_lat_rad: float = 0.0
    alpha_rad: float = 0.0
    beta_rad: float = 0.0
    alpha_rate_rad_s: float = 0.0
    beta_rate_rad_s: float = 0.0

    def vector(self):
        r, v = circular_state(self.alt_m, self.inc_rad, self.raan_rad, self.arg_lat_rad)
        for k, val in asdict(self).items():
            if not math.isfinite(val):
                raise BenchError(f"initial state: {k} must be finite (got {val!r})")
        if abs(self.beta_rad) >= math.pi / 2 - 1e-6:
            raise BenchError("initial state: |beta| must be below 90 deg (the angles are "
                             f"singular there; got {math.degrees(self.beta_rad):.1f} deg)")
        u, w = state_from_angles(r, v, self.alpha_rad, self.beta_rad, self.alpha_rate_rad_s,
                                 self.beta_rate_rad_s)
        return np.concatenate([r, v, u, w])


# ----------------------------------------------------------------------------- njit core
@numba.njit(cache=True)
def _b_eci_t(r, t, g, h, nmax, gmst0):
    return b_eci_nt(r, t, gmst0, g, h, nmax) * 1e-9


@numba.njit(cache=True)
def _ne(ion, r, t, gmst0, ut0_h):
    return ne_at_eci_m3(ion[0], ion[1], ion[2], ion[3], ion[4], ion[5], ion[6], ion[7],
                        ion[8], ion[9], ion[10], ion[11], r, t, gmst0, ut0_h)


@numba.njit(cache=True)
def _electro_b(t, y, closed, p, g, h, nmax, gmst0, ut0_h, ion):
    """((e_m, n_e, i_cathode, i_mean, c_ed), B_eci_t) at the start of a step (the current is
    held over the step; B is reused by the first RK4 stage)."""
    r = y[0:3]
    v = y[3:6]
    u = y[6:9]
    b = _b_eci_t(r, t, g, h, nmax, gmst0)
    vrel = v.copy()
    vrel[0] += C.OMEGA_EARTH_RAD_S * r[1]          # v − ω_E ẑ × r
    vrel[1] -= C.OMEGA_EARTH_RAD_S * r[0]
    vb0 = vrel[1] * b[2] - vrel[2] * b[1]
    vb1 = vrel[2] * b[0] - vrel[0] * b[2]
    vb2 = vrel[0] * b[1] - vrel[1] * b[0]
    e_m = vb0 * u[0] + vb1 * u[1] + vb2 * u[2]
    n_e = _ne(ion, r, t, gmst0, ut0_h)
    out = np.zeros(N_EL)
    out[0] = e_m
    out[1] = n_e
    out[4] = 5.0 / 14.0 * p[P_LCU]
    if closed and e_m > 0.0 and n_e > 0.0:
        i_c, i_m, c_ed, _phi = solve_current(e_m, n_e, p[P_LCU], p[P_RW], p[P_SIGMA],
                                             p[P_NSTR], p[P_VDROP])
        if math.isfinite(i_m) and i_m > 0.0:
            out[2] = i_c
            out[3] = i_m
            out[4] = c_ed
    return out, b


@numba.njit(cache=True)
def _electro(t, y, closed, p, g, h, nmax, gmst0, ut0_h, ion):
    """(e_m, n_e, i_cathode, i_mean, c_ed) at the start of a step."""
    return _electro_b(t, y, closed, p, g, h, nmax, gmst0, ut0_h, ion)[0]


@numba.njit(cache=True)
def _deriv_b(y, i_m, d_ed, p, b):
    """ẏ with the field ``b`` (ECI, T) at r given."""
    r = y[0:3]
    u = y[6:9]
    w = y[9:12]
    dy = np.empty(12)
    acc = accel_m_s2(r)
    m_ext = np.zeros(3)
    if i_m != 0.0:
        f = ed_force_n(i_m, p[P_LCU], u, b)
        acc += f / p[P_MASS]
        m_ext = ed_torque_n_m(d_ed, u, f)
    mg = gravity_torque_n_m(r, u, p[P_J])
    dy[0:3] = y[3:6]
    dy[3:6] = acc
    dy[6] = w[1] * u[2] - w[2] * u[1]
    dy[7] = w[2] * u[0] - w[0] * u[2]
    dy[8] = w[0] * u[1] - w[1] * u[0]
    dy[9:12] = (mg + m_ext) / p[P_J]
    return dy


@numba.njit(cache=True)
def _deriv(t, y, i_m, d_ed, p, g, h, nmax, gmst0):
    """ẏ; the field is evaluated only when a current flows."""
    if i_m != 0.0:
        b = _b_eci_t(y[0:3], t, g, h, nmax, gmst0)
    else:
        b = np.zeros(3)
    return _deriv_b(y, i_m, d_ed, p, b)


@numba.njit(cache=True)
def _rk4(t, y, dt, i_m, d_ed, p, g, h, nmax, gmst0, b0):
    """One RK4 step with the current held; ``b0`` is the field at (t, r) for stage 1."""
    k1 = _deriv_b(y, i_m, d_ed, p, b0)
    k2 = _deriv(t + 0.5 * dt, y + 0.5 * dt * k1, i_m, d_ed, p, g, h, nmax, gmst0)
    k3 = _deriv(t + 0.5 * dt, y + 0.5 * dt * k2, i_m, d_ed, p, g, h, nmax, gmst0)
    k4 = _deriv(t + dt, y + dt * k3, i_m, d_ed, p, g, h, nmax, gmst0)
    yn = y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    u, w = project(yn[6:9], yn[9:12])
    yn[6:9] = u
    yn[9:12] = w
    return yn


@numba.njit(cache=True)
def advance(t, y, dt_total, n_sub, closed, p, g, h, nmax, gmst0, ut0_h, ion):
    """``n_sub`` RK4 steps covering ``dt_total`` s: returns (t, y, electro of the last step)."""
    dt = dt_total / n_sub
    el = np.zeros(N_EL)
    for _ in range(n_sub):
        el, b0 = _electro_b(t, y, closed, p, g, h, nmax, gmst0, ut0_h, ion)
        y = _rk4(t, y, dt, el[3], el[4] - p[P_CM], p, g, h, nmax, gmst0, b0)
        t += dt
    return t, y, el


@numba.njit(cache=True)
def _accumulate(acc, t, dt, alt, el, alt_end_m):
    """Per-step integrals of the run statistics (left-point rule, like the held current);
    the layout of ``acc`` is documented in :func:`_deorbit_chunk`."""
    acc[1] += alt * dt
    acc[7] += el[2] * dt
    acc[8] += el[3] * dt
    acc[15] += el[3] * dt
    if el[0] <= 0.0:
        acc[9] += dt
    if alt <= alt_end_m and acc[19] == 0.0:
        acc[19] = t


@numba.njit(cache=True)
def _block_end(acc, t, alt_end_m):
    """Close the one-orbit block if it is complete; True when its mean altitude ≤ the end."""
    if t - acc[0] < acc[2]:
        return False
    blen = t - acc[0]
    mean_alt = acc[1] / blen
    i_blk = acc[15] / blen
    a_blk = C.R_EARTH_M + mean_alt
    if acc[18] > 0.0:
        da = acc[18] ** 2.5 - a_blk ** 2.5
        if i_blk > 0.0 and da > 0.0:
            acc[16] += da / i_blk
            acc[17] += da
    acc[18] = a_blk
    acc[3] = acc[5]
    acc[4] = acc[6]
    acc[5] = mean_alt
    acc[6] = acc[0] + 0.5 * blen
    acc[0] = t
    acc[1] = 0.0
    acc[15] = 0.0
    acc[2] = 2.0 * math.pi * math.sqrt(a_blk ** 3 / C.MU_EARTH_M3_S2)
    if mean_alt <= alt_end_m:
        acc[13] = 1.0
        return True
    return False


@numba.njit(cache=True)
def _store_row(o, t, alt, a_, b_, ad_, bd_, vt, el, closed):
    """One row of the decimated series, in the order of OUT_COLS."""
    o[0] = t
    o[1] = alt
    o[2] = a_
    o[3] = b_
    o[4] = ad_
    o[5] = bd_
    o[6] = vt
    o[7] = el[2]
    o[8] = el[3]
    o[9] = el[0]
    o[10] = el[1]
    o[11] = 1.0 if closed else 0.0


@numba.njit(cache=True)
def _track_libration(acc, t, a_, b_, vt):
    if abs(a_) > acc[10]:
        acc[10] = abs(a_)
    if abs(b_) > acc[11]:
        acc[11] = abs(b_)
    if vt > acc[14]:
        acc[14] = vt
    if vt >= 3.0 and acc[20] < 0.0:       # Ṽ = 3: the energy at which the tether can tumble
        acc[20] = t


@numba.njit(cache=True)
def _deorbit_chunk(t, y, dt, n_steps, dec_every, closed, alt_end_m, p, g, h, nmax, gmst0,
                   ut0_h, ion, acc, out, n_out):
    """Up to ``n_steps`` passive steps; stops at the end of the first one-orbit block whose
    mean altitude ≤ ``alt_end_m``. ``acc`` carries the running statistics between chunks:

    0 block start t, 1 block ∫alt dt, 2 block length, 3 previous block mean alt,
    4 previous block mid t, 5 last block mean alt, 6 last block mid t, 7 ∫I_cathode dt,
    8 ∫I_m dt, 9 time with E_m ≤ 0, 10 max|α|, 11 max|β|, 12 step counter, 13 stopped flag,
    14 max Ṽ, 15 block ∫I_m dt, 16 Σ Δ(a^{5/2}) / Ī_block (harmonic mean), 17 Σ Δ(a^{5/2}),
    18 previous block mean radius (for Δ a^{5/2}), 19 first time the instantaneous altitude
    was ≤ ``alt_end_m`` (the first perigee pass below it; 0 if none yet), 20 first time
    Ṽ ≥ 3 (tumbling possible; −1 if never).
    Returns (t, y, n_out).
    """
    for _ in range(n_steps):
        el, b0 = _electro_b(t, y, closed, p, g, h, nmax, gmst0, ut0_h, ion)
        rn = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
        alt = rn - C.R_EARTH_M
        _accumulate(acc, t, dt, alt, el, alt_end_m)
        k = int(acc[12])
        need_angles = (k % dec_every == 0)
        a_, b_, ad_, bd_ = angles_from_state(y[0:3], y[3:6], y[6:9], y[9:12])
        vt = v_tilde(a_, b_, ad_, bd_, mean_motion_rad_s(y[0:3]))
        _track_libration(acc, t, a_, b_, vt)
        if need_angles and n_out < out.shape[0]:
            _store_row(out[n_out], t, alt, a_, b_, ad_, bd_, vt, el, closed)
            n_out += 1
        y = _rk4(t, y, dt, el[3], el[4] - p[P_CM], p, g, h, nmax, gmst0, b0)
        t += dt
        acc[12] += 1.0
        if _block_end(acc, t, alt_end_m):
            break
    return t, y, n_out


@numba.njit(cache=True)
def _truth_core(t, y, el, p, g, h, nmax, gmst0):
    """Derived truth in one compiled call: [alt, α, β, α̇, β̇, Ṽ, ω0, ED power, lat, lon,
    alt_geodetic, b_orb(3) nT at the CoM, f_ed(3) N, d_ed]."""
    r = y[0:3]
    v = y[3:6]
    u = y[6:9]
    w = y[9:12]
    out = np.empty(19)
    a, b, ad, bd = angles_from_state(r, v, u, w)
    w0 = mean_motion_rad_s(r)
    b_eci = _b_eci_t(r, t, g, h, nmax, gmst0)
    f = ed_force_n(el[3], p[P_LCU], u, b_eci)
    d_ed = el[4] - p[P_CM]
    m_ed = ed_torque_n_m(d_ed, u, f)
    lat, lon, alt_gd = ecef_to_geodetic(eci_to_ecef(r, gmst_rad(t, gmst0)))
    b_orb = orbital_frame(r, v) @ (b_eci * 1e9)
    out[0] = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) - C.R_EARTH_M
    out[1] = a
    out[2] = b
    out[3] = ad
    out[4] = bd
    out[5] = v_tilde(a, b, ad, bd, w0)
    out[6] = w0
    out[7] = ed_power_normalised(r, v, w, m_ed, p[P_J])
    out[8] = math.degrees(lat)
    out[9] = math.degrees(lon)
    out[10] = alt_gd
    out[11:14] = b_orb
    out[14:17] = f
    out[17] = d_ed
    out[18] = 0.0
    return out


@numba.njit(cache=True)
def _sensor_geometry(t, y, p, g, h, nmax, gmst0):
    """True field (nT) at the spacecraft (r − C_M u, where both TAMs sit) in orbital axes
    and in tether axes (R^TS b_orb, Eqs. 19–20)."""
    r = y[0:3]
    u = y[6:9]
    r_sc = r - p[P_CM] * u
    b_orb = orbital_frame(r, y[3:6]) @ b_eci_nt(r_sc, t, gmst0, g, h, nmax)
    a, b, _, _ = angles_from_state(r, y[3:6], u, y[9:12])
    return b_orb, r_ts(a, b) @ b_orb


# ----------------------------------------------------------------------------- Plant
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
        self._el = _electro(self.t_s, self.y, True, self._p, *self._k)

    def set_switch(self, closed: bool) -> None:
        """Close (current may flow) or open the tether circuit from the next step on."""
        self.switch_closed = bool(closed)
        self._el = _electro(self.t_s, self.y, self.switch_closed, self._p, *self._k)

    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s`` seconds (RK4 substeps of at most ``max_substep_s``)."""
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise BenchError(f"Plant.step: dt_s must be a finite value > 0 s (got {dt_s!r})")
        n = max(1, int(math.ceil(dt_s / self.max_substep_s - 1e-9)))
        self.t_s, self.y, _ = advance(self.t_s, self.y, float(dt_s), n, self.switch_closed,
                                      self._p, *self._k)
        if not math.isfinite(self.y.sum()):       # NaN or ±inf anywhere (cheap check)
            raise BenchError(f"Plant.step: the state became non-finite at t = {self.t_s} s")
        self._el = _electro(self.t_s, self.y, self.switch_closed, self._p, *self._k)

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
        x = _truth_core(self.t_s, y, self._el, self._p, *self._k[:4])
        e_m, n_e, i_c, i_m, _ = self._el
        return {
            "t_s": self.t_s,
            "alt_m": float(x[0]), "alt_geodetic_m": float(x[10]),
            "alpha_rad": float(x[1]), "beta_rad": float(x[2]),
            "alpha_rate_rad_s": float(x[3]), "beta_rate_rad_s": float(x[4]),
            "v_tilde": float(x[5]), "omega0_rad_s": float(x[6]),
            "ed_power_norm": float(x[7]),
            "current_a": float(i_c), "i_mean_a": float(i_m), "e_m_v_m": float(e_m),
            "n_e_m3": float(n_e),
            "b_orb_nt": x[11:14].tolist(), "f_ed_n": x[14:17].tolist(),
            "r_eci_m": y[0:3].tolist(), "v_eci_m_s": y[3:6].tolist(),
            "u_eci": y[6:9].tolist(), "w_eci_rad_s": y[9:12].tolist(),
            "lat_deg": float(x[8]), "lon_deg": float(x[9]),
            "switch_closed": self.switch_closed,
            "d_ed_m": float(x[17]),
        }

    def measure(self) -> dict:
        """Sensor readings (nT, A) at the current time, with the protocol's LSBs and status.

        Both TAMs see the field at the spacecraft (r − C_M u); the spacecraft TAM in orbital
        axes, the tether TAM in tether axes.
        """
        b_orb, b_tet = _sensor_geometry(self.t_s, self.y, self._p, *self._k[:4])
        tam_sc, st_sc = self.sensors.tam_sc(b_orb)
        tam_tet, st_tet = self.sensors.tam_tet_axes(b_tet)
        return {
            "tam_sc_nt": tam_sc.tolist(), "tam_tet_nt": tam_tet.tolist(),
            "tam_sc_status": int(st_sc), "tam_tet_status": int(st_tet),
            "current_a": self.sensors.ammeter(self._el[2]),
            "deployed_length_m": self.system.total_length_m,
            "cathode_status": self.sensors.cathode_status(),
        }


# ----------------------------------------------------------------------------- deorbit
@dataclass
class DeorbitResult:
    """Outcome of :func:`run_deorbit`: summary figures and the decimated series."""

    summary: dict
    series: dict = field(repr=False)


def _no_clock():
    return 0.0


def _report_progress(progress, acc, init, a_start, a_end, t_s, wall_s):
    """Call ``progress(fraction, info)``; the fraction is in a^{5/2} (Eq. 12's time scale)."""
    a_now = C.R_EARTH_M + (acc[5] if acc[5] != 0.0 else init.alt_m)
    frac = (a_start ** 2.5 - a_now ** 2.5) / (a_start ** 2.5 - a_end ** 2.5)
    progress(min(1.0, max(0.0, frac)), {"day": t_s / 86400.0, "alt_km": acc[5] / 1e3,
                                        "wall_s": wall_s})


def run_deorbit(system=None, environment=None, initial=None, dt_s=20.0, alt_end_m=C.ALT_END_M,
                decimate_s=60.0, max_days=400.0, progress=None, controller=None,
                sensors=None, seed=0, clock=None):
    """The passive deorbit with libration (not orbit-averaged) until the one-orbit mean
    altitude reaches ``alt_end_m``.

    Parameters
    ----------
    dt_s : float
        Fixed RK4 step (s). 20 s resolves the ~50 min libration and the 97 min orbit
        (step-halving test in test_simulator.py). With a ``controller`` the step is 1 s.
    decimate_s : float
        Interval of the stored series (s).
    max_days : float
        Give up (``reached = False``) after this many simulated days.
    progress : callable(fraction, info_dict) or None
        Called after each chunk (~0.25 day); fraction from the decay of a^{5/2} (Eq. 12 is
        linear in it), so it advances roughly uniformly in time.
    controller : object with ``step(t_s, tam_sc_nt, tam_tet_nt, current_a) -> bool``
        Active control hook: the plant steps at 1 s and each step asks the controller
        whether the circuit is closed, giving it the sensor readings (sensors.py).
    clock : callable() -> float seconds, or None
        Injected wall clock (e.g. ``time.perf_counter``) for ``wall_s`` and the speed
        figures; the plant core reads no clock itself (None: those figures are None).
    """
    clock = clock if clock is not None else _no_clock
    sysp = SystemParams.from_system(system)
    env = environment if environment is not None else Environment.build()
    init = initial if initial is not None else InitialState()
    for name, val in (("dt_s", dt_s), ("decimate_s", decimate_s), ("max_days", max_days)):
        if not (math.isfinite(val) and val > 0):
            raise BenchError(f"run_deorbit: {name} must be a finite value > 0 (got {val!r})")
    if not (0.0 < alt_end_m < init.alt_m):
        raise BenchError(f"run_deorbit: the end altitude must be between 0 and the start "
                         f"altitude {init.alt_m / 1e3:g} km (got {alt_end_m / 1e3:g} km)")
    if controller is not None:
        return _run_controlled(sysp, env, init, alt_end_m, decimate_s, max_days, progress,
                               controller, sensors, seed, clock)
    p = sysp.vector()
    kargs = env.kernel_args()
    y = init.vector()
    t = 0.0
    dec_every = max(1, int(round(decimate_s / dt_s)))
    n_max = int(math.ceil(max_days * 86400.0 / dt_s - 1e-9))
    out = np.zeros((n_max // dec_every + 2, N_OUT))
    acc = np.zeros(21)
    r0 = float(np.linalg.norm(y[0:3]))
    acc[2] = 2.0 * math.pi * math.sqrt(r0 ** 3 / C.MU_EARTH_M3_S2)
    acc[18] = r0                      # the first block's Δ(a^{5/2}) starts at the initial radius
    acc[20] = -1.0                    # no Ṽ ≥ 3 yet
    a_start = r0
    a_end = C.R_EARTH_M + alt_end_m
    chunk = max(1, int(round(0.25 * 86400.0 / dt_s)))
    n_out = 0
    wall0 = clock()
    steps = 0
    while steps < n_max and acc[13] == 0.0:
        n = min(chunk, n_max - steps)
        t, y, n_out = _deorbit_chunk(t, y, dt_s, n, dec_every, True, alt_end_m, p, *kargs,
                                     acc, out, n_out)
        steps = int(acc[12])
        if not np.all(np.isfinite(y)):
            raise BenchError(f"run_deorbit: the state became non-finite at day {t / 86400:.2f}")
        if progress is not None:
            _report_progress(progress, acc, init, a_start, a_end, t, clock() - wall0)
    wall = clock() - wall0
    series = {k: out[:n_out, i].copy() for i, k in enumerate(OUT_COLS)}
    return DeorbitResult(_summary(sysp, env, init, alt_end_m, t, y, acc, wall, dt_s, steps,
                                  series), series)


def _summary(sysp, env, init, alt_end_m, t, y, acc, wall, dt_s, steps, series):
    from bench.plant.orbit import elements
    reached = bool(acc[13])
    if reached and acc[4] > 0.0:
        # interpolate the time at which the one-orbit mean altitude crosses alt_end_m
        a0, t0, a1, t1 = acc[3], acc[4], acc[5], acc[6]
        t_end = t0 + (a0 - alt_end_m) / (a0 - a1) * (t1 - t0) if a0 != a1 else t1
    else:
        t_end = t
    el0 = elements(*np.split(init.vector()[0:6], 2))
    el1 = elements(y[0:3], y[3:6])
    t_sim = max(t, 1e-9)
    i_mean_time = acc[8] / t_sim
    i_harm = acc[17] / acc[16] if acc[16] > 0 else 0.0
    inc = init.inc_rad
    a1m = C.R_EARTH_M + init.alt_m
    a2m = C.R_EARTH_M + alt_end_m
    eq12 = {}
    for key, cur in (("harmonic", i_harm), ("time_mean", i_mean_time)):
        for cname, coef in (("paper", 5e-10), ("dipole", eq12_coefficient_dipole())):
            if cur > 0 and math.cos(inc) > 0:
                eq12[key, cname] = deorbit_days_eq12(sysp.mass_kg, sysp.copper_length_m, cur,
                                                     inc, a1m, a2m, coeff=coef)
    return {
        "reached": reached,
        "deorbit_days": t_end / 86400.0 if reached else None,
        "simulated_days": t / 86400.0,
        "alt_start_km": init.alt_m / 1e3, "alt_end_km": alt_end_m / 1e3,
        "stop_rule": "one-orbit mean of |r| - R_E <= alt_end (time interpolated between "
                     "block mid-times)",
        "first_below_end_days": acc[19] / 86400.0 if acc[19] > 0 else None,
        "eccentricity_end": float(el1.e),
        "tumble_day": acc[20] / 86400.0 if acc[20] >= 0 else None,
        # the fastest relative rotation, √Ṽ ω0, must be resolved by the step: beyond
        # 0.1 rad per step (≈ 60 steps per turn) RK4 and the held current are not converged
        "step_resolves_libration": bool(math.sqrt(max(acc[14], 0.0))
                                        * math.sqrt(C.MU_EARTH_M3_S2 / a2m ** 3) * dt_s < 0.1),
        "max_abs_alpha_deg": math.degrees(acc[10]),
        "max_abs_beta_deg": math.degrees(acc[11]),
        "max_v_tilde": acc[14],
        "mean_current_mA": i_mean_time * 1e3,
        "mean_cathode_current_mA": acc[7] / t_sim * 1e3,
        "harmonic_mean_current_mA": i_harm * 1e3,
        "eq12_days_with_harmonic_current": eq12.get(("harmonic", "paper")),
        "eq12_days_with_time_mean_current": eq12.get(("time_mean", "paper")),
        "eq12_days_dipole_coefficient": eq12.get(("time_mean", "dipole")),
        "fraction_em_nonpositive": acc[9] / t_sim,
        "inclination_start_deg": math.degrees(el0.inc_rad),
        "inclination_end_deg": math.degrees(el1.inc_rad),
        "inclination_drift_deg": math.degrees(el1.inc_rad - el0.inc_rad),
        "dt_s": dt_s, "steps": steps,
        "wall_s": wall if wall > 0 else None,
        "sim_real_ratio": t / wall if wall > 0 else None,
        "steps_per_s": steps / wall if wall > 0 else None,
        "system": asdict(sysp),
    }


def _run_controlled(sysp, env, init, alt_end_m, decimate_s, max_days, progress, controller,
                    sensors, seed, clock):
    """Active-control deorbit: 1 s steps, the controller decides the switch every step.

    Python-level loop (the controller is Python); the stop rule is the same one-orbit mean.
    """
    plant = Plant(sysp, env, init, sensors, seed)
    dec_every = max(1, int(round(decimate_s)))
    rows = []
    acc = np.zeros(21)
    r0 = float(np.linalg.norm(plant.y[0:3]))
    acc[2] = 2.0 * math.pi * math.sqrt(r0 ** 3 / C.MU_EARTH_M3_S2)
    acc[18] = r0                      # the first block's Δ(a^{5/2}) starts at the initial radius
    acc[20] = -1.0                    # no Ṽ ≥ 3 yet
    a_start = r0
    a_end = C.R_EARTH_M + alt_end_m
    n_max = int(math.ceil(max_days * 86400.0 - 1e-9))
    wall0 = clock()
    k = 0
    report_every = 21600
    while k < n_max:
        m = plant.measure()
        closed = bool(controller.step(plant.t_s, m["tam_sc_nt"], m["tam_tet_nt"],
                                      m["current_a"]))
        if closed != plant.switch_closed:
            plant.set_switch(closed)
        e_m, n_e, i_c, i_m, _ = plant._el
        y = plant.y
        alt = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2]) - C.R_EARTH_M
        _accumulate(acc, plant.t_s, 1.0, alt, plant._el, alt_end_m)
        if k % dec_every == 0:
            # libration statistics from the decimated samples only (the Python loop's cost;
            # a 60 s sample of a ~3000 s libration misses a peak by < 0.2 %)
            a_, b_, ad_, bd_ = plant.angles()
            vt = v_tilde(a_, b_, ad_, bd_, mean_motion_rad_s(y[0:3]))
            _track_libration(acc, plant.t_s, a_, b_, vt)
            rows.append([plant.t_s, alt, a_, b_, ad_, bd_, vt, i_c, i_m, e_m, n_e,
                         1.0 if plant.switch_closed else 0.0])
        plant.step(1.0)
        k += 1
        acc[12] = k
        if _block_end(acc, plant.t_s, alt_end_m):
            break
        if progress is not None and k % report_every == 0:
            _report_progress(progress, acc, init, a_start, a_end, plant.t_s, clock() - wall0)
    wall = clock() - wall0
    arr = np.array(rows) if rows else np.zeros((0, N_OUT))
    series = {name: arr[:, i].copy() for i, name in enumerate(OUT_COLS)}
    return DeorbitResult(_summary(sysp, env, init, alt_end_m, plant.t_s, plant.y, acc, wall,
                                  1.0, k, series), series)
