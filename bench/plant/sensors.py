"""The plant's sensors: the two three-axis magnetometers (TAMs) and the tether ammeter.

TAM model (paper Eqs. 21–23, extended with the usual error terms)::

    b̃ = (1 + s) ⊙ b + bias + v,   v ~ N(0, σ² I)          (σ = 50 nT 1σ default, Sec. V)

A self-test failure can be injected (``status = SELFTEST_FAIL``; the reading is still
produced so a receiver can be tested on it).

- Spacecraft TAM: body axes = orbital axes (the spacecraft is Earth-pointing), b_sat = b_orb.
- Tether TAM: on the two-axis joint at the lower tether end, tether axes,
  b_tet = R^TS(α, β) b_orb (Eqs. 19–20).
- Both sit at the spacecraft (the bottom of the tether, C_M below the system's centre of mass);
  the simulator evaluates the field there for them.
- Ammeter: cathode current I(0) + N(0, σ_I²).

Resolution and range (:class:`ReadingFormat`): the bench's instruments deliver their readings
as the bus frames carry them, quantised to the frames' LSB and clipped to their range (a
clipped TAM axis sets ``status = SATURATED``; the ammeter reads 0..range). Those numbers are
the DBC's (``protocols/edt.dbc``: TAM_SC/TAM_TETHER BX/BY/BZ, EDT_HK.CURRENT), which this pure
core does not read: the shell passes them in (``bench.wire_format.sensor_config()``). With no
format (``SensorConfig.reading = None``) the readings are the model's, unquantised and
unclipped.

Randomness comes only from the ``numpy.random.Generator`` handed in (seeded by the caller),
so a run is reproducible. The TAM noise of the two instruments is independent (Eq. 24).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from bench.errors import BenchError
from bench.plant.libration import r_ts

# EDT status enums of protocols/edt.dbc (VAL_ 257/258 STATUS, VAL_ 272 CATHODE)
STATUS_VALID = 0
STATUS_SATURATED = 1
STATUS_SELFTEST_FAIL = 2
CATHODE_OFF = 0
CATHODE_NOMINAL = 1
CATHODE_FAULT = 2


@dataclass(frozen=True)
class ReadingFormat:
    """Resolution and range of the readings: the bus frames' (handed in by the shell)."""

    tam_lsb_nt: float           # TAM field LSB (nT)
    tam_range_nt: float         # TAM field range, symmetric ±range (nT)
    current_lsb_a: float        # ammeter LSB (A)
    current_range_a: float      # ammeter range 0..range (A)

    def validate(self) -> None:
        """Raise :class:`BenchError` for a resolution or range no frame can have."""
        for name in ("tam_lsb_nt", "tam_range_nt", "current_lsb_a", "current_range_a"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise BenchError(f"sensors: {name} must be a finite value > 0 (got {val!r})")


@dataclass
class SensorConfig:
    """Sensor error model; all fields in the units their names carry.

    ``*_bias_nt`` and ``*_scale_err`` are per-axis (3,) in the instrument's own axes;
    ``reading`` the resolution and range of the readings (None: unquantised, unclipped).
    """

    tam_sigma_nt: float = 50.0             # paper Sec. V / Table 1: 50 nT 1σ, both TAMs
    tam_sc_bias_nt: tuple = (0.0, 0.0, 0.0)
    tam_tet_bias_nt: tuple = (0.0, 0.0, 0.0)
    tam_sc_scale_err: tuple = (0.0, 0.0, 0.0)
    tam_tet_scale_err: tuple = (0.0, 0.0, 0.0)
    tam_sc_selftest_fail: bool = False
    tam_tet_selftest_fail: bool = False
    current_sigma_a: float = 0.01e-3       # 10 µA 1σ: small against the bus's 0.05 mA LSB
    cathode_fault: bool = False
    reading: ReadingFormat | None = None

    def validate(self) -> None:
        """Raise :class:`BenchError` for a value no instrument can have."""
        for name in ("tam_sigma_nt", "current_sigma_a"):
            val = getattr(self, name)
            if not np.isfinite(val) or val < 0:
                raise BenchError(f"sensors: {name} must be a finite value >= 0 (got {val!r})")
        for name in ("tam_sc_bias_nt", "tam_tet_bias_nt", "tam_sc_scale_err",
                     "tam_tet_scale_err"):
            val = np.asarray(getattr(self, name), dtype=float)
            if val.shape != (3,) or not np.all(np.isfinite(val)):
                raise BenchError(f"sensors: {name} must be three finite numbers (got "
                                 f"{getattr(self, name)!r})")
        if self.reading is not None:
            self.reading.validate()


def quantise(x, lsb):
    """Round to the nearest multiple of ``lsb`` (what the int16/uint16 codec transmits)."""
    return np.round(np.asarray(x, dtype=float) / lsb) * lsb


def tam_reading(b_nt, rng, sigma_nt=50.0, bias_nt=(0.0, 0.0, 0.0),
                scale_err=(0.0, 0.0, 0.0), lsb_nt=None, range_nt=None,
                selftest_fail=False):
    """One TAM sample (Eqs. 21–23): ``(reading_nt (3,), status)``.

    Parameters
    ----------
    b_nt : array_like (3,)
        True field in the instrument axes (nT).
    rng : numpy.random.Generator
        Noise source (seeded by the caller).
    lsb_nt, range_nt : float or None
        Quantisation step and symmetric range of the reading (:class:`ReadingFormat`);
        None: not quantised, not clipped.

    The arithmetic is :func:`tam_quantise` (compiled, shared with the offline closed loop;
    ~6 us a call from Python against ~4 us for the former scalar Python loop).
    """
    try:
        b0, b1, b2 = (float(b_nt[0]), float(b_nt[1]), float(b_nt[2]))
        if len(b_nt) != 3:
            raise IndexError
    except (TypeError, IndexError, ValueError):
        raise BenchError(f"tam_reading: the true field must be three numbers in nT "
                         f"(got {b_nt!r})") from None
    if not (math.isfinite(b0) and math.isfinite(b1) and math.isfinite(b2)):
        raise BenchError(f"tam_reading: the true field must be three finite numbers in nT "
                         f"(got {b_nt!r})")
    noise = rng.normal(0.0, sigma_nt, 3)
    return tam_quantise(np.array((b0, b1, b2)), noise, np.asarray(bias_nt, dtype=float),
                        np.asarray(scale_err, dtype=float),
                        0.0 if lsb_nt is None else float(lsb_nt),
                        0.0 if range_nt is None else float(range_nt), bool(selftest_fail))


@njit(cache=True)
def tam_quantise(b_nt, noise_nt, bias_nt, scale_err, lsb_nt, range_nt, selftest_fail):
    """The TAM arithmetic of :func:`tam_reading` on a drawn noise: ``(reading_nt, status)``.

    ``(1 + s) b + bias + v`` per axis, rounded half to even to ``lsb_nt`` and clipped at
    ``range_nt`` (``SATURATED``) when they are > 0 (0: not quantised, not clipped);
    ``SELFTEST_FAIL`` when injected.  Compiled so that the offline closed loop
    (``bench.studies.active_kernels``) runs this same code.
    """
    out = np.empty(3)
    status = STATUS_VALID
    for k in range(3):
        q = (1.0 + scale_err[k]) * b_nt[k] + bias_nt[k] + noise_nt[k]
        if lsb_nt > 0.0:
            q = np.rint(q / lsb_nt) * lsb_nt + 0.0      # + 0.0: a reading of -0.0 reads 0.0
        if range_nt > 0.0:
            if q > range_nt:
                q = range_nt
                status = STATUS_SATURATED
            elif q < -range_nt:
                q = -range_nt
                status = STATUS_SATURATED
        out[k] = q
    if selftest_fail:
        status = STATUS_SELFTEST_FAIL
    return out, status


@njit(cache=True)
def ammeter_quantise(current_a, noise_a, lsb_a, range_a):
    """The ammeter arithmetic of :meth:`Sensors.ammeter` on a drawn noise (A): quantised to
    ``lsb_a`` and clipped to 0..``range_a`` when they are > 0."""
    x = current_a + noise_a
    if lsb_a > 0.0:
        x = np.rint(x / lsb_a) * lsb_a
    if range_a > 0.0:
        x = min(max(x, 0.0), range_a)
    return x + 0.0              # np.rint(-0.2) is -0.0 (Python's round gave 0): read 0.0


def b_tether_nt(b_orb_nt, alpha_rad, beta_rad):
    """Field in tether axes, b_tet = R^TS(α, β) b_orb (Eqs. 19–20)."""
    return r_ts(float(alpha_rad), float(beta_rad)) @ np.asarray(b_orb_nt, dtype=float)


class Sensors:
    """The two TAMs and the ammeter with one seeded generator.

    Examples
    --------
    >>> s = Sensors(SensorConfig(reading=fmt), np.random.default_rng(7))
    >>> b_sc, status = s.tam_sc(b_orb_nt)
    >>> b_tet, status = s.tam_tet(b_orb_nt, alpha_rad, beta_rad)
    >>> i_a = s.ammeter(i_cathode_a)
    """

    def __init__(self, config: SensorConfig | None = None,
                 rng: np.random.Generator | None = None):
        self.config = config or SensorConfig()
        self.config.validate()
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def _tam(self, b_nt, bias_nt, scale_err, selftest_fail):
        c = self.config
        fmt = c.reading
        return tam_reading(b_nt, self.rng, c.tam_sigma_nt, bias_nt, scale_err,
                           fmt.tam_lsb_nt if fmt else None, fmt.tam_range_nt if fmt else None,
                           selftest_fail)

    def tam_sc(self, b_orb_nt):
        """Spacecraft TAM: orbital (= body) axes."""
        c = self.config
        return self._tam(b_orb_nt, c.tam_sc_bias_nt, c.tam_sc_scale_err, c.tam_sc_selftest_fail)

    def tam_tet(self, b_orb_nt, alpha_rad, beta_rad):
        """Tether TAM: tether axes through R^TS(α, β)."""
        return self.tam_tet_axes(b_tether_nt(b_orb_nt, alpha_rad, beta_rad))

    def tam_tet_axes(self, b_tet_nt):
        """Tether TAM from the true field already in tether axes."""
        c = self.config
        return self._tam(b_tet_nt, c.tam_tet_bias_nt, c.tam_tet_scale_err,
                         c.tam_tet_selftest_fail)

    def ammeter(self, current_a):
        """Measured cathode current (A): noise, then the format's quantisation and 0..range."""
        c = self.config
        noise_a = float(self.rng.normal(0.0, c.current_sigma_a))
        fmt = c.reading
        return float(ammeter_quantise(float(current_a), noise_a,
                                      fmt.current_lsb_a if fmt else 0.0,
                                      fmt.current_range_a if fmt else 0.0))

    def cathode_status(self):
        """``CATHODE_FAULT`` when injected, else ``CATHODE_NOMINAL`` (the cathode stays lit)."""
        return CATHODE_FAULT if self.config.cathode_fault else CATHODE_NOMINAL
