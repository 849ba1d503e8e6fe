"""Tether system design of the paper's Sec. II: mass layout, C_M, C_ED, Eq. 12, Eq. 14'.

Geometry (paper Sec. II, physics notes sec. 5): the hollow cathode and the spacecraft are at
x = 0; the bare copper strands run up to x = L; the insulating Kevlar segment continues to
x = L' (the total length); the ballast (the deployer spool) is at x = L'. Positions along the
tether are measured from the cathode. SI units throughout (m, kg, A, s).
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace

from bench.plant import oml
from bench.plant.constants import (
    COPPER_LENGTH_M,
    KEVLAR_LENGTH_PAPER_M,
    KEVLAR_LINEAR_DENSITY_KG_M,
    M_BALLAST_KG,
    M_COPPER_STRAND_PAPER_KG,
    M_SPACECRAFT_KG,
    MU_EARTH_M3_S2,
    R_EARTH_M,
    RHO_CU_KG_M3,
    SIGMA_CU_S_M,
    WIRE_RADIUS_M,
)

#: The paper's Eq. 12 coefficient (s m^-3/2 ... in SI with a in m, M in kg, L in m, I in A).
EQ12_COEFF_PAPER = 5e-10
#: Axial dipole of IGRF (|g10| ~ 29.4 uT) used by the notes for the Eq. 12 coefficient.
B0_DIPOLE_T = 29.4e-6
SECONDS_PER_DAY = 86400.0


@dataclass(frozen=True)
class TetherSystem:
    """Micro-EDOARD tether system: spacecraft, copper strands, Kevlar segment, ballast.

    Parameters
    ----------
    m_spacecraft_kg : float
        Carrier spacecraft mass (at the cathode end, x = 0).
    m_ballast_kg : float
        Ballast (deployer spool) mass at the top end x = L'.
    copper_length_m : float
        Bare conductive length L.
    n_strands : int
        Number of identical parallel copper strands.
    wire_radius_m : float
        Copper wire radius r_w.
    copper_density_kg_m3 : float
        Copper density (8960 kg/m^3).
    kevlar_length_m : float
        Insulating Kevlar length L' - L (0 for the basic configuration).
    kevlar_linear_density_kg_m : float
        Kevlar linear density lambda_k (0.4 kg/km in the paper).
    cathode_drop_v : float
        Hollow-cathode voltage drop (0: ideal cathode as in the paper).
    sigma_s_m : float
        Copper conductivity (paper: 5.89e7 S/m).
    strand_mass_kg : float or None
        Mass of one copper strand; None computes it from the geometry (2.53 kg for 1 km of
        0.3 mm radius); the paper rounds it to m_c = 2.5 kg.
    """

    m_spacecraft_kg: float = M_SPACECRAFT_KG
    m_ballast_kg: float = M_BALLAST_KG
    copper_length_m: float = COPPER_LENGTH_M
    n_strands: int = 1
    wire_radius_m: float = WIRE_RADIUS_M
    copper_density_kg_m3: float = RHO_CU_KG_M3
    kevlar_length_m: float = 0.0
    kevlar_linear_density_kg_m: float = KEVLAR_LINEAR_DENSITY_KG_M
    cathode_drop_v: float = 0.0
    sigma_s_m: float = SIGMA_CU_S_M
    strand_mass_kg: float | None = None

    def __post_init__(self):
        for name in ("m_spacecraft_kg", "m_ballast_kg", "copper_length_m", "wire_radius_m",
                     "copper_density_kg_m3", "sigma_s_m"):
            v = getattr(self, name)
            if not (isinstance(v, numbers.Real) and math.isfinite(v) and v > 0):
                raise ValueError(f"TetherSystem.{name} must be a finite number > 0 (got {v!r})")
        for name in ("kevlar_length_m", "kevlar_linear_density_kg_m", "cathode_drop_v"):
            v = getattr(self, name)
            if not (isinstance(v, numbers.Real) and math.isfinite(v) and v >= 0):
                raise ValueError(f"TetherSystem.{name} must be a finite number >= 0 (got {v!r})")
        if not (isinstance(self.n_strands, numbers.Integral) and self.n_strands >= 1):
            raise ValueError(f"TetherSystem.n_strands must be an integer >= 1 "
                             f"(got {self.n_strands!r})")

    # --- configurations ---------------------------------------------------------------
    @classmethod
    def basic(cls) -> "TetherSystem":
        """Basic configuration (Sec. II): 25 kg + 3.5 kg, one 1 km bare copper strand."""
        return cls()

    @classmethod
    def optimized(cls, kevlar: str = "paper") -> "TetherSystem":
        """Optimized configuration: 1 km double-strand copper plus a Kevlar segment on top.

        Parameters
        ----------
        kevlar : {"paper", "eq14p"}
            ``"paper"``: the simulated system of Sec. II (1.4 km Kevlar, 0.56 kg, L' = 2.4 km);
            ``"eq14p"``: the positive root of Eq. 14' for this system's masses (C_M = 5/14 L).
        """
        base = cls(n_strands=2, kevlar_length_m=KEVLAR_LENGTH_PAPER_M)
        if kevlar == "paper":
            return base
        if kevlar == "eq14p":
            lp = base.balanced_total_length_m()
            return replace(base, kevlar_length_m=lp - base.copper_length_m)
        raise ValueError(f"kevlar must be 'paper' or 'eq14p' (got {kevlar!r})")

    # --- masses and lengths -----------------------------------------------------------
    @property
    def total_length_m(self) -> float:
        """L' = copper + Kevlar length."""
        return self.copper_length_m + self.kevlar_length_m

    @property
    def strand_mass(self) -> float:
        """Mass of one copper strand m_c, kg (geometric unless given)."""
        if self.strand_mass_kg is not None:
            return float(self.strand_mass_kg)
        return (self.copper_length_m * math.pi * self.wire_radius_m ** 2
                * self.copper_density_kg_m3)

    @property
    def copper_mass_kg(self) -> float:
        """All copper strands, kg (paper: 2 x 2.5 = 5 kg; geometric 5.07 kg)."""
        return self.n_strands * self.strand_mass

    @property
    def kevlar_mass_kg(self) -> float:
        """m_k = lambda_k (L' - L), kg."""
        return self.kevlar_linear_density_kg_m * self.kevlar_length_m

    @property
    def total_mass_kg(self) -> float:
        """M = m_s + n m_c + m_k + m_b, kg."""
        return (self.m_spacecraft_kg + self.copper_mass_kg + self.kevlar_mass_kg
                + self.m_ballast_kg)

    # --- centre of mass, inertia, C_ED ------------------------------------------------
    @property
    def c_m_m(self) -> float:
        """Centre of mass from the cathode, m (Eq. 13; Eq. 11 when there is no Kevlar).

        C_M = [m_b L' + n m_c L/2 + (lambda_k/2)(L'^2 - L^2)] / M. With n = 2 the copper term
        is the paper's m_c L (Eq. 13); with no Kevlar and n = 1 it is Eq. 11.
        """
        L = self.copper_length_m
        lp = self.total_length_m
        lam = self.kevlar_linear_density_kg_m
        first = (self.m_ballast_kg * lp + self.copper_mass_kg * L / 2.0
                 + 0.5 * lam * (lp * lp - L * L))
        return first / self.total_mass_kg

    @property
    def inertia_kg_m2(self) -> float:
        """Dumbbell moment of inertia J about C_M (perpendicular axis), kg m^2.

        Point masses at 0 and L', uniform copper on [0, L], uniform Kevlar on [L, L'];
        J = sum m x^2 (integrals exact) - M C_M^2 (parallel-axis theorem).
        """
        L = self.copper_length_m
        lp = self.total_length_m
        lam = self.kevlar_linear_density_kg_m
        second = (self.m_ballast_kg * lp * lp + self.copper_mass_kg * L * L / 3.0
                  + lam * (lp ** 3 - L ** 3) / 3.0)
        return second - self.total_mass_kg * self.c_m_m ** 2

    @property
    def c_ed_short_m(self) -> float:
        """C_ED in the short-tether limit, 5/14 L from the cathode (Eq. 10)."""
        return oml.C_ED_SHORT_OVER_L * self.copper_length_m

    @property
    def d_ed_short_m(self) -> float:
        """Arm of the ED force about C_M in the short-tether limit, C_ED - C_M (m)."""
        return self.c_ed_short_m - self.c_m_m

    def balanced_total_length_m(self, c_ed_m: float | None = None) -> float:
        """L' (Eq. 14' generalised) that puts this system's C_M on ``c_ed_m`` (default 5/14 L)."""
        return kevlar_length_eq14p(self.m_spacecraft_kg, self.m_ballast_kg,
                                   self.kevlar_linear_density_kg_m, self.strand_mass,
                                   self.copper_length_m, c_ed_m, self.n_strands)

    def current(self, e_m_v_m: float, n_e_m3: float):
        """Exact OML current of this tether: (i_cathode_a, i_mean_a, c_ed_m, phi_a)."""
        return oml.solve_current(float(e_m_v_m), float(n_e_m3), self.copper_length_m,
                                 self.wire_radius_m, self.sigma_s_m, float(self.n_strands),
                                 self.cathode_drop_v)

    def summary(self) -> dict:
        """Derived design quantities as a flat dict (SI and km/day conveniences)."""
        L = self.copper_length_m
        return {
            "n_strands": self.n_strands,
            "copper_length_km": L / 1e3,
            "kevlar_length_km": self.kevlar_length_m / 1e3,
            "total_length_km": self.total_length_m / 1e3,
            "copper_mass_kg": self.copper_mass_kg,
            "kevlar_mass_kg": self.kevlar_mass_kg,
            "total_mass_kg": self.total_mass_kg,
            "c_m_over_L": self.c_m_m / L,
            "c_ed_over_L": self.c_ed_short_m / L,
            "d_ed_over_L": self.d_ed_short_m / L,
            "inertia_kg_m2": self.inertia_kg_m2,
        }


def kevlar_length_eq14p(m_s_kg, m_b_kg, lambda_k_kg_m, m_c_kg, length_m, c_ed_m=None,
                        n_strands=2):
    """Total tether length L' that puts C_M on C_ED: the positive root of Eq. 14'.

    (lambda_k/2) L'^2 + [m_b - k lambda_k L] L' + L[-k M' + n m_c/2 - (1/2 - k) lambda_k L]
    = 0 with k = C_ED / L (5/14 in the paper, where (1/2 - 5/14) lambda_k = lambda_k/7) and
    M' = m_s + n m_c + m_b. With n = 2 (the paper's double strand) n m_c/2 = m_c as printed.

    Parameters
    ----------
    m_s_kg, m_b_kg : float
        Spacecraft and ballast masses.
    lambda_k_kg_m : float
        Kevlar linear density, kg/m.
    m_c_kg : float
        Mass of one copper strand.
    length_m : float
        Copper length L.
    c_ed_m : float, optional
        Target C_ED; default the short-tether 5/14 L (Eq. 14).
    n_strands : int
        Number of copper strands (2 in Eq. 14').

    Returns
    -------
    float
        L' in m (the paper prints 2.4 km; the root is 2.47 km).
    """
    L = float(length_m)
    k = oml.C_ED_SHORT_OVER_L if c_ed_m is None else float(c_ed_m) / L
    m_prime = m_s_kg + n_strands * m_c_kg + m_b_kg
    qa = 0.5 * lambda_k_kg_m
    qb = m_b_kg - k * lambda_k_kg_m * L
    qc = L * (-k * m_prime + 0.5 * n_strands * m_c_kg - (0.5 - k) * lambda_k_kg_m * L)
    if qa == 0.0:
        if qb <= 0.0:
            raise ValueError("no positive Eq. 14' root: with no Kevlar mass the ballast must "
                             "be heavier than C_ED/L * lambda_k * L")
        return -qc / qb
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0:
        raise ValueError("Eq. 14' has no real root for these masses")
    root = (-qb + math.sqrt(disc)) / (2.0 * qa)
    if root < L:
        raise ValueError(f"Eq. 14' root L' = {root:.1f} m is shorter than the copper "
                         f"({L:.1f} m): C_M is already above C_ED without Kevlar")
    return root


def eq12_coefficient_dipole(b0_t=B0_DIPOLE_T):
    """Eq. 12's coefficient from an aligned dipole: sqrt(mu) / (5 B0 R_E^3) (SI).

    For a circular orbit of inclination i in an axial dipole the field normal to the orbit
    plane is B0 (R_E/a)^3 cos i everywhere on it; drag power I L B_h v then gives
    da/dt = -2 I L B0 R_E^3 cos i / (M sqrt(mu) a^{3/2}), whose integral is Eq. 12.
    """
    return math.sqrt(MU_EARTH_M3_S2) / (5.0 * b0_t * R_EARTH_M ** 3)


def deorbit_days_eq12(mass_kg, length_m, current_a, inclination_rad, a1_m, a2_m,
                      coeff=EQ12_COEFF_PAPER):
    """Eq. 12: deorbit time from a1 to a2 (< a1) at constant current, in days.

    delta_t = (coeff / cos i) (M / (L I)) (a1^{5/2} - a2^{5/2}).

    Raises
    ------
    ValueError
        If the current, length or cos(i) is not positive (the tether would not deorbit).
    """
    cos_i = math.cos(inclination_rad)
    if not (current_a > 0 and length_m > 0 and cos_i > 1e-9 and mass_kg > 0):
        raise ValueError("Eq. 12 needs M > 0, L > 0, I > 0 and |i| < 90 deg "
                         f"(got M={mass_kg}, L={length_m}, I={current_a}, "
                         f"i={math.degrees(inclination_rad):.1f} deg)")
    dt_s = (coeff / cos_i) * (mass_kg / (length_m * current_a)) * (a1_m ** 2.5 - a2_m ** 2.5)
    return dt_s / SECONDS_PER_DAY


def paper_strand_mass_kg() -> float:
    """The paper's m_c = 2.5 kg per strand (Eqs. 11, 14')."""
    return M_COPPER_STRAND_PAPER_KG
