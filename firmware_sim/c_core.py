"""The C flight algorithms (``firmware_sim/c/``, ``fsw_core.h``) driven from Python by ctypes.

The C flight software's core is a port of this package's step (:mod:`firmware_sim.step`);
this module loads it as a shared library (``.build/libedt_fsw_core.so``, built by
``make -C firmware_sim/c core`` with the system's C compiler) and gives it the face of
:class:`firmware_sim.cycle.FlightSoftware`, so that the cross-check test
(``hil_tests/test_fsw_c_core.py``) and the benchmark (``bench/perf/fsw_c_cycle.py``) feed
both the same inputs.  The configuration goes through the C side's own ``fsw_config_set``,
one ``[fsw]`` key at a time as the C flight software reads its TOML file.

Nothing here runs in ``edt-fsw``; the C flight software (``.build/edt-fsw-c``) is its own
program.
"""
from __future__ import annotations

import ctypes as C
import dataclasses
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from firmware_sim import control
from firmware_sim.config import FSWConfig
from firmware_sim.cycle import CycleResult

ROOT = Path(__file__).resolve().parents[1]
SOURCE_DIR = ROOT / "firmware_sim" / "c"
LIBRARY = ROOT / ".build" / "libedt_fsw_core.so"
NH = 4
NAN = float("nan")

_D, _I, _L = C.c_double, C.c_int, C.c_long
_D3, _D4, _D44 = _D * 3, _D * 4, (_D * 4) * 4


class CCoreUnavailable(RuntimeError):
    """No C compiler or make to build the core with; the message says which."""


class Config(C.Structure):
    """``fsw_config_t``: FSWConfig's fields in its order (string fields as codes)."""
    _fields_ = [(n, _D) for n in ("orbit_alt_m", "omega0_rad_s", "inertia_kg_m2", "d_ed_m",
                                  "conductive_length_m", "im_over_icathode", "current_ref_a",
                                  "sigma_tam_sc_nt", "sigma_tam_tet_nt", "q", "p0_inv",
                                  "step_s")] + \
        [("phi", _I), ("update_iterations", _I), ("estimator", _I)] + \
        [(n, _D) for n in ("angle_prior_rad", "rate_prior_over_omega0", "prune_gate",
                           "merge_rad", "nis_bound")] + \
        [(n, _I) for n in ("diverge_cycles", "reset_cycles", "silent_cycles",
                           "warmup_cycles")] + \
        [(n, _D) for n in ("angle_sigma_max_rad", "rate_sigma_max_rad_s", "v_tilde_sigma_max",
                           "converged_exit_factor", "rate_valid_max_rad_s",
                           "v_tilde_valid_max", "max_gap_s", "warm_max_age_s",
                           "warm_accel_sigma_rad_s2")] + \
        [("warm_nis_updates", _I), ("warm_nis_sum_bound", _D), ("mode", _I),
         ("v_tilde_threshold", _D), ("power_threshold_w", _D), ("safe_closed", _I)]


class Inputs(C.Structure):
    """``fsw_inputs_t``: one cycle's bus inputs."""
    _fields_ = [("t_s", _D), ("tam_sc_nt", _D3), ("tam_sc_status", _I), ("tam_sc_present", _I),
                ("tam_tet_nt", _D3), ("tam_tet_status", _I), ("tam_tet_present", _I),
                ("current_ma", _D), ("current_present", _I), ("ground_code", _I)]


class Outputs(C.Structure):
    """``fsw_outputs_t``: CycleResult's fields."""
    _fields_ = [("closed", _I), ("reason", _I), ("x_hat", _D4), ("v_tilde", _D),
                ("ed_power_w", _D), ("nis", _D), ("diverged", _I), ("resets", _L),
                ("tam_sc_missing", _I), ("tam_tet_missing", _I), ("updated", _I),
                ("healthy", _I), ("converged", _I), ("innovation_nt", _D3),
                ("angle_sigma_rad", _D), ("rate_sigma_rad_s", _D), ("v_tilde_sigma", _D)]


class State(C.Structure):
    """``fsw_state_t``: the hypothesis bank and the bookkeeping."""
    _fields_ = [("hx", _D4 * NH), ("hY", _D44 * NH), ("hscore", _D * NH), ("halive", _I * NH),
                ("hfresh", _I * NH), ("hupdates", _L * NH), ("best", _I), ("phase", _I),
                ("t_prev", _D), ("has_prev", _I), ("high_nis", _I), ("diverged", _I),
                ("resets", _L), ("branch_checks", _L), ("cycles", _L), ("time_faults", _L),
                ("sc_silent", _L), ("tet_silent", _L), ("b_hold_t", _D3), ("i_mean_a", _D),
                ("i_mean_power_a", _D), ("out", Outputs)]


def build(force: bool = False) -> Path:
    """Build the shared library when a source is newer (``make -C firmware_sim/c core``)."""
    if not shutil.which("make") or not (shutil.which(os.environ.get("CC", "cc"))
                                        or shutil.which("gcc")):
        raise CCoreUnavailable("no C compiler (cc/gcc) or make on PATH: "
                               "apt-get install gcc make")
    cmd = ["make", "-s", "-C", str(SOURCE_DIR), "core"] + (["-B"] if force else [])
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"building the C core failed:\n{r.stdout}{r.stderr}")
    return LIBRARY


_LIB = None


def load() -> C.CDLL:
    """The library (built first if needed), its prototypes set, its layout checked."""
    global _LIB
    if _LIB is not None:
        return _LIB
    lib = C.CDLL(str(build()))
    P = C.POINTER
    lib.fsw_struct_size.restype = C.c_ulong
    for i, s in enumerate((Config, State, Inputs, Outputs)):
        if lib.fsw_struct_size(i) != C.sizeof(s):
            raise RuntimeError(f"firmware_sim.c_core: {s.__name__} is {C.sizeof(s)} bytes, "
                               f"fsw_core.h says {lib.fsw_struct_size(i)}: update the binding")
    lib.fsw_config_default.argtypes = [P(Config)]
    lib.fsw_config_set.argtypes = [P(Config), C.c_char_p, C.c_char_p]
    lib.fsw_config_check.argtypes = [P(Config), P(C.c_char_p)]
    lib.fsw_init.argtypes = [P(State), P(Config)]
    lib.fsw_cycle.argtypes = [P(State), P(Config), P(Inputs), P(Outputs)]
    vec = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    lib.fsw_model_f.argtypes = [vec, vec, vec, vec]
    lib.fsw_model_jacobian.argtypes = [vec, vec, vec, vec]
    lib.fsw_rk4_propagate.argtypes = [vec, vec, vec, _D, _L, vec]
    for name in ("fsw_v_tilde", "fsw_omega0_rad_s", "fsw_ed_power_w", "fsw_v_tilde_sigma"):
        getattr(lib, name).restype = _D
    lib.fsw_v_tilde.argtypes = [vec, _D]
    lib.fsw_omega0_rad_s.argtypes = [P(Config)]
    lib.fsw_ed_power_w.argtypes = [vec, vec, vec]
    lib.fsw_ekf_predict.argtypes = [vec, vec, vec, vec, _D, _D, vec, _I]
    lib.fsw_ekf_update.argtypes = [vec, vec, vec, vec, vec, vec, _I, vec]
    lib.fsw_ekf_update.restype = _D
    lib.fsw_law.argtypes = [_I, _D, _D, _I, _D, _D, _I, _I, P(_I)]
    _LIB = lib
    return lib


def toml_text(value) -> str:
    """A FSWConfig value as its ``[fsw]`` TOML text (what edt-bench writes, repr for floats)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def make_config(cfg: FSWConfig) -> Config:
    """``fsw_config_t`` from a FSWConfig, every field through ``fsw_config_set``."""
    lib = load()
    c = Config()
    lib.fsw_config_default(C.byref(c))
    for f in dataclasses.fields(FSWConfig):
        rc = lib.fsw_config_set(C.byref(c), f.name.encode(),
                                toml_text(getattr(cfg, f.name)).encode())
        if rc != 0:
            raise ValueError(f"fsw_config_set({f.name!r}) = {rc}")
    bad = C.c_char_p()
    if lib.fsw_config_check(C.byref(c), C.byref(bad)) != 0:
        raise ValueError(f"fsw_config_check: {bad.value.decode()}")
    return c


def _fill3(dst, v) -> int:
    """Copy a reading into a ctypes double[3]; 0 (absent) for None or not three numbers."""
    if v is None:
        return 0
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size != 3:
        return 0
    for i in range(3):
        dst[i] = float(a[i])
    return 1


class CFlightSoftware:
    """:class:`firmware_sim.cycle.FlightSoftware`'s interface on the C core."""

    def __init__(self, config: FSWConfig | None = None):
        self.lib = load()
        self.config = (config or FSWConfig()).validate()
        self.cfg = make_config(self.config)
        self.state = State()
        self.lib.fsw_init(C.byref(self.state), C.byref(self.cfg))
        self.ground_closed: bool | None = None
        self._in = Inputs()
        self._out = Outputs()

    def set_law_parameter(self, name: str, value) -> None:
        """As FlightSoftware.set_law_parameter: the config field the next cycle reads."""
        if name == "mode":
            self.cfg.mode = control.MODE_CODES[value]
        elif name in ("v_tilde_threshold", "power_threshold_w"):
            setattr(self.cfg, name, float(value))
        else:
            raise ValueError(f"no law parameter {name!r}")

    def cycle(self, t_s: float, tam_sc_nt=None, tam_tet_nt=None, current_ma=None,
              sc_status: int = 0, tet_status: int = 0) -> CycleResult:
        """One ``fsw_cycle``; the arguments as :meth:`FlightSoftware.cycle`'s."""
        i = self._in
        i.t_s = float(t_s)
        i.tam_sc_present = _fill3(i.tam_sc_nt, tam_sc_nt)
        i.tam_tet_present = _fill3(i.tam_tet_nt, tam_tet_nt)
        i.tam_sc_status, i.tam_tet_status = int(sc_status), int(tet_status)
        i.current_present = int(current_ma is not None)
        i.current_ma = NAN if current_ma is None else float(current_ma)
        i.ground_code = (control.GROUND_NONE if self.ground_closed is None
                         else int(bool(self.ground_closed)))
        o = self._out
        self.lib.fsw_cycle(C.byref(self.state), C.byref(self.cfg), C.byref(i), C.byref(o))
        return CycleResult(bool(o.closed), int(o.reason), np.array(o.x_hat[:]),
                           float(o.v_tilde), float(o.ed_power_w), float(o.nis),
                           bool(o.diverged), int(o.resets), bool(o.tam_sc_missing),
                           bool(o.tam_tet_missing), bool(o.updated), bool(o.healthy),
                           np.array(o.innovation_nt[:]) if o.updated else None,
                           bool(o.converged))

    def sigmas(self) -> tuple[float, float, float]:
        """The last cycle's angle and rate 1-sigma and Vtilde's (inf with no hypothesis)."""
        o = self._out
        return o.angle_sigma_rad, o.rate_sigma_rad_s, o.v_tilde_sigma


def omega0_rad_s(cfg: FSWConfig) -> float:
    """The C side's omega0 for a configuration (it must equal FSWConfig's)."""
    return load().fsw_omega0_rad_s(C.byref(make_config(cfg)))


__all__ = ["CFlightSoftware", "CCoreUnavailable", "build", "load", "make_config", "toml_text",
           "omega0_rad_s", "LIBRARY"]
