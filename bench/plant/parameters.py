"""The plant's parameters: the tether system, the environment of a run and the initial state.

:class:`SystemParams` is what the dynamics need from a tether configuration; its
:meth:`SystemParams.vector` packs it for the compiled kernels (indices ``P_*``).
:class:`Environment` holds the field and the ionosphere at one epoch and packs them with
:meth:`Environment.kernel_args`; :class:`InitialState` is the circular orbit and the libration
angles at t = 0.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from datetime import datetime

import numpy as np

from bench.errors import BenchError
from bench.plant import constants as C
from bench.plant.design import TetherSystem
from bench.plant.frames import ut_hours
from bench.plant.igrf import IGRF
from bench.plant.ionosphere import Ionosphere
from bench.plant.libration import state_from_angles
from bench.plant.orbit import circular_state

# indices of the parameter vector of the compiled kernels (SystemParams.vector)
P_MASS, P_J, P_LCU, P_RW, P_SIGMA, P_NSTR, P_VDROP, P_CM = range(8)
N_P = 8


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
        """The parameter vector of the compiled kernels, (N_P,) indexed by ``P_*``."""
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
        """``(g, h, nmax, gmst0_rad, ut_epoch_h, ion_params)``: the field and ionosphere
        arguments every kernel of :mod:`bench.plant.kernels` takes after the parameter vector."""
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
        """The state ``y = [r, v, u, w]`` (ECI, SI; :mod:`bench.plant.kernels`) at t = 0."""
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
