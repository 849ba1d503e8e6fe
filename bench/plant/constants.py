"""Physical constants and the paper's system parameters (SI units).

Sources: WGS-84 / EGM-96 for the Earth; the paper (Sec. II) for the Micro-EDOARD system.
"""
import math

TWO_PI = 2.0 * math.pi            # one turn (rad); τ is the tether's unit vector here

# Earth (WGS-84 / EGM-96)
MU_EARTH_M3_S2 = 3.986004418e14
R_EARTH_M = 6378137.0            # equatorial radius, also the IGRF/J2 reference radius
R_EARTH_IGRF_M = 6371200.0       # IGRF reference radius a = 6371.2 km
J2 = 1.08262668e-3
OMEGA_EARTH_RAD_S = 7.2921150e-5
WGS84_F = 1.0 / 298.257223563

# Electron (OML collection)
E_CHARGE_C = 1.602176634e-19
M_ELECTRON_KG = 9.1093837015e-31

# Conductivities (paper, Eq. 1)
SIGMA_CU_S_M = 5.89e7
SIGMA_AL_S_M = 3.5e7
RHO_CU_KG_M3 = 8960.0
RHO_KEVLAR_KG_M3 = 1450.0

# Micro-EDOARD (paper, Sec. II)
M_SPACECRAFT_KG = 25.0
M_BALLAST_KG = 3.5
COPPER_LENGTH_M = 1000.0
WIRE_RADIUS_M = 0.3e-3
M_COPPER_STRAND_PAPER_KG = 2.5    # the paper's m_c, per strand (Eqs. 11, 14')
KEVLAR_LINEAR_DENSITY_KG_M = 0.4e-3   # lambda_k = 0.4 kg/km (paper)
KEVLAR_LENGTH_PAPER_M = 1400.0    # "1.4 km single Kevlar wire weighing 0.56 kg"

# Mission (paper, Sec. II, IV)
ALT_START_M = 650e3
ALT_END_M = 200e3
INCLINATION_RAD = math.radians(65.0)
F107_DEFAULT = 150.0

# Default epoch of a run (IGRF-14 is valid 2025-2030; the ionosphere grid is built for this day).
EPOCH_DEFAULT_ISO = "2027-03-21T00:00:00"
