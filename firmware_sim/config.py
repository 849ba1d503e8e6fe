"""Configuration of the flight software: one dataclass, one precedence.

Precedence (the bench's one order, docs/operator.md): command-line flag > environment variable
``EDT_FSW_<FIELD>``
(upper case, e.g. ``EDT_FSW_MODE=open``) > the ``[fsw]`` table of a TOML file > defaults.

Defaults are the paper's optimized configuration (Sec. II): 1 km double-strand bare copper
(5 kg) + 1.4 km Kevlar (0.56 kg), m_s = 25 kg, m_b = 3.5 kg, circular 650 km orbit; the EKF of
Sec. V (TAMs 50 nT 1-sigma, Q = 1e-12 I, (P0-)^-1 = 1e-8 I, RK4 at 0.005 s) and the control
thresholds Vtilde_th = 0.1, P_th = 0.  The default cold start is the robust one
(``estimator = "robust"``, :mod:`firmware_sim.acquisition`); ``estimator = "paper"`` is the
paper's self-initialising filter (x0 = 0, diffuse prior), kept selectable.
"""
from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, fields

from protocols import layers

MU_EARTH_M3_S2 = 3.986004418e14
R_EARTH_M = 6378137.0


class ConfigError(ValueError):
    """A configuration value a person must fix; the message names the source and the field."""


def dumbbell_defaults(m_s_kg=25.0, m_b_kg=3.5, m_cu_kg=5.0, l_cu_m=1000.0,
                      m_kev_kg=0.56, l_kev_m=1400.0) -> tuple[float, float]:
    """J (kg m^2) about the centre of mass and d_ED = C_ED - C_M (m) of the tether system.

    Masses along the tether from the spacecraft (x = 0): the bare copper uniform on [0, L], the
    Kevlar uniform above it, the ballast at the top.  C_ED = 5/14 L (Eq. 10, short-tether
    limit).  For the paper's optimized configuration: J ~ 1.94e7 kg m^2, d_ED ~ +9 m.
    """
    l_top = l_cu_m + l_kev_m
    m_tot = m_s_kg + m_b_kg + m_cu_kg + m_kev_kg
    first = m_cu_kg * l_cu_m / 2 + m_kev_kg * (l_cu_m + l_top) / 2 + m_b_kg * l_top
    second = (m_cu_kg * l_cu_m ** 2 / 3 + m_kev_kg * (l_top ** 3 - l_cu_m ** 3) / (3 * l_kev_m)
              + m_b_kg * l_top ** 2)
    c_m = first / m_tot
    j = second - m_tot * c_m ** 2
    return j, 5.0 / 14.0 * l_cu_m - c_m


_J_DEFAULT, _DED_DEFAULT = dumbbell_defaults()


@dataclass
class FSWConfig:
    """Everything the flight software is told before launch (SI units unless the name says)."""

    # model (Eq. 31)
    orbit_alt_m: float = 650e3
    omega0_rad_s: float = 0.0              # 0 = derive from orbit_alt_m (circular orbit)
    inertia_kg_m2: float = _J_DEFAULT
    d_ed_m: float = _DED_DEFAULT
    conductive_length_m: float = 1000.0
    im_over_icathode: float = 0.6          # I_m / I(0) = 3/5 in the short-tether limit (Eqs. 4-6)
    current_ref_a: float = 0.1             # cathode current assumed for the power sign when none flows
    # EKF (Sec. V)
    sigma_tam_sc_nt: float = 50.0
    sigma_tam_tet_nt: float = 50.0
    q: float = 1e-12                       # Q = q I (rad^2, rad^2/s^2 per sample)
    p0_inv: float = 1e-8                   # (P0-)^-1 = p0_inv I
    step_s: float = 0.005                  # RK4 step of the state propagation
    phi: str = "paper"                     # "paper" (Eq. 33) or "substep"
    update_iterations: int = 1             # 1 = the paper's EKF; > 1 = iterated EKF (option)
    # cold start (firmware_sim.acquisition, firmware_sim.step)
    estimator: str = "robust"              # "robust" (branch hypotheses) or "paper" (x0 = 0)
    angle_prior_rad: float = 0.3           # prior 1-sigma of a seeded hypothesis' angles
    rate_prior_over_omega0: float = 1.7320508075688772   # ... of its rates, in w0: sqrt(3)
                                           # (Vtilde < 3: a tether that does not tumble)
    prune_gate: float = 25.0               # drop a hypothesis whose -2 log L exceeds the best's
    merge_rad: float = 1e-3                # two hypotheses closer than this are one
    # health
    nis_bound: float = 16.27               # chi-square, 3 dof, 99.9 %
    diverge_cycles: int = 5                # NIS above the bound this many updates in a row -> diverged
    reset_cycles: int = 10                 # ... this many -> reset the filter
    silent_cycles: int = 3                 # a TAM silent this many cycles -> flagged
    warmup_cycles: int = 10                # updates after (re)initialisation before the law acts
    # converged (the estimate is valid; until then the law gives ACQUIRING): the band the
    # estimate claims is the Monte Carlo's (0.3 deg, 0.01 deg/s), and CONVERGED claims it at
    # 2 sigma -- the filter's own 1-sigma of every state at most half the band (95 % per state
    # for Gaussian errors); with a 1-sigma bound equal to the band, 16 % of the closed loop's
    # declared samples were outside it (docs/estimator.md 5.3) -- and Vtilde known to a third
    # of the paper's threshold (the largest Vtilde error while converged over the Table 1
    # campaign is then below the threshold itself)
    angle_sigma_max_rad: float = 2.618e-3  # 0.15 deg: the 0.3 deg band at 2 sigma
    rate_sigma_max_rad_s: float = 8.727e-5  # 0.005 deg/s: the 0.01 deg/s band at 2 sigma
    v_tilde_sigma_max: float = 0.03        # model.v_tilde_sigma
    converged_exit_factor: float = 1.5     # once converged, until a 1-sigma exceeds this x the
                                           # bounds above (hysteresis against observability
                                           # dips; at the exit the band is still 1.33 sigma)
    rate_valid_max_rad_s: float = 0.08     # an estimate is valid only inside what the bus
    v_tilde_valid_max: float = 13.0        # carries (FSW_STATE_RATE, FSW_HEALTH.V_TILDE)
    max_gap_s: float = 600.0               # longer gaps between cycles reinitialise the filter
    # warm restart from a checkpoint (firmware_sim.nvm, firmware_sim.restart)
    nvm_file: str = ""                     # checkpoint file (edt-fsw --nvm); "" = none
    warm_max_age_s: float = 600.0          # sim time from the checkpoint to the first sample
    warm_accel_sigma_rad_s2: float = 1e-8  # unknown angular acceleration over the gap (the
                                           # ED torque's is < 2e-9 at 650 km): P inflation
    warm_nis_updates: int = 5              # NIS gate: the first N updates after the restart
    warm_nis_sum_bound: float = 0.0        # ... sum below this; 0 = chi-square 99.9 %, 3N dof
    # control (Sec. V)
    mode: str = "active"
    v_tilde_threshold: float = 0.1
    power_threshold_w: float = 0.0
    safe_closed: bool = True               # WATCHDOG state: closed = passive deorbit

    @property
    def omega0_resolved_rad_s(self) -> float:
        """Orbit rate w0 (rad/s): ``omega0_rad_s``, or sqrt(mu / a^3) at ``orbit_alt_m`` if 0."""
        if self.omega0_rad_s > 0:
            return self.omega0_rad_s
        return math.sqrt(MU_EARTH_M3_S2 / (R_EARTH_M + self.orbit_alt_m) ** 3)

    @property
    def rate_prior_resolved_rad_s(self) -> float:
        """Prior 1-sigma of a seeded hypothesis' rates (rad/s)."""
        return self.rate_prior_over_omega0 * self.omega0_resolved_rad_s

    @property
    def warm_nis_sum_bound_resolved(self) -> float:
        """The warm-start NIS gate: ``warm_nis_sum_bound``, or when 0 the chi-square 99.9 %
        quantile with 3 x ``warm_nis_updates`` degrees of freedom (Wilson-Hilferty; for 15
        dof 37.84 against the exact 37.70)."""
        if self.warm_nis_sum_bound > 0:
            return self.warm_nis_sum_bound
        k = 3 * self.warm_nis_updates
        z = 3.090232306167813                # standard normal 99.9 % quantile
        return k * (1 - 2 / (9 * k) + z * math.sqrt(2 / (9 * k))) ** 3

    def validate(self, source: str = "configuration") -> "FSWConfig":
        """Raise :class:`ConfigError` naming the field when a value cannot work."""
        def bad(name, why):
            raise ConfigError(f"{source}: {name} {why} (got {getattr(self, name)!r})")
        if self.mode not in ("passive", "active", "open"):
            bad("mode", "must be passive, active or open")
        if self.phi not in ("paper", "substep"):
            bad("phi", "must be 'paper' or 'substep'")
        if self.estimator not in ("robust", "paper"):
            bad("estimator", "must be 'robust' or 'paper'")
        for name in ("inertia_kg_m2", "conductive_length_m", "sigma_tam_sc_nt",
                     "sigma_tam_tet_nt", "q", "p0_inv", "step_s", "nis_bound", "max_gap_s",
                     "rate_sigma_max_rad_s", "angle_sigma_max_rad", "angle_prior_rad",
                     "rate_prior_over_omega0", "prune_gate", "merge_rad",
                     "rate_valid_max_rad_s", "v_tilde_valid_max", "converged_exit_factor",
                     "v_tilde_sigma_max", "warm_max_age_s", "warm_accel_sigma_rad_s2"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(name, "must be a positive number")
        if self.converged_exit_factor < 1.0:
            bad("converged_exit_factor", "must be >= 1 (the exit bound is the looser one)")
        if not 0 < self.step_s <= 1.0:
            bad("step_s", "must be in (0, 1] s")
        if not 100e3 <= self.orbit_alt_m <= 5000e3 and self.omega0_rad_s <= 0:
            bad("orbit_alt_m", "must be 100e3..5000e3 m")
        if not (math.isfinite(self.warm_nis_sum_bound) and self.warm_nis_sum_bound >= 0):
            bad("warm_nis_sum_bound", "must be >= 0 (0 = the chi-square 99.9 % quantile)")
        for name in ("diverge_cycles", "reset_cycles", "silent_cycles", "warmup_cycles",
                     "update_iterations", "warm_nis_updates"):
            if int(getattr(self, name)) < 1:
                bad(name, "must be an integer >= 1")
        return self

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["omega0_resolved_rad_s"] = self.omega0_resolved_rad_s
        return d


def _coerce(name: str, raw, source: str):
    ftype = {f.name: f.type for f in fields(FSWConfig)}[name]
    try:
        if ftype in ("bool", bool):
            if isinstance(raw, str):
                low = raw.strip().lower()
                if low in ("1", "true", "yes", "on", "closed"):
                    return True
                if low in ("0", "false", "no", "off", "open"):
                    return False
                raise ValueError(raw)
            return bool(raw)
        if ftype in ("int", int):
            return int(raw)
        if ftype in ("float", float):
            return float(raw)
        return str(raw)
    except (TypeError, ValueError):
        raise ConfigError(f"{source}: {name} must be a {ftype} (got {raw!r})") from None


def load_config(toml_path: str | None = None, env: dict | None = None,
                overrides: dict | None = None) -> FSWConfig:
    """Resolve the configuration: ``overrides`` (CLI) > ``env`` > TOML ``[fsw]`` > defaults.

    Unknown keys in the TOML table or in ``overrides`` raise :class:`ConfigError`.
    """
    names = {f.name for f in fields(FSWConfig)}
    file_values: dict = {}
    if toml_path:
        try:
            with open(toml_path, "rb") as fh:
                doc = tomllib.load(fh)
        except FileNotFoundError:
            raise ConfigError(f"config file {toml_path} does not exist") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{toml_path}: not valid TOML: {exc}") from None
        table = doc.get("fsw", {})
        if not isinstance(table, dict):
            raise ConfigError(f"{toml_path}: [fsw] must be a table")
        for k, v in table.items():
            if k not in names:
                raise ConfigError(f"{toml_path}: [fsw] has unknown key {k!r}; known: "
                                  + ", ".join(sorted(names)))
            file_values[k] = _coerce(k, v, f"{toml_path} [fsw]")
    env = os.environ if env is None else env
    # every layer is parsed (a bad value is an error even where a higher layer overrides it)
    env_values = {k: _coerce(k, env["EDT_FSW_" + k.upper()], f"environment EDT_FSW_{k.upper()}")
                  for k in sorted(names) if "EDT_FSW_" + k.upper() in env}
    option_values: dict = {}
    for k, v in (overrides or {}).items():
        if v is None:
            continue
        if k not in names:
            raise ConfigError(f"unknown configuration field {k!r}")
        option_values[k] = _coerce(k, v, f"option --{k.replace('_', '-')}")
    chosen = layers.resolve([layers.Layer("cli", option_values), layers.Layer("env", env_values),
                             layers.Layer("file", file_values)])
    return FSWConfig(**layers.values(chosen)).validate()


__all__ = ["FSWConfig", "ConfigError", "load_config", "dumbbell_defaults"]
