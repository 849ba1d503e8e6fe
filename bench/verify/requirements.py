"""The conformance requirements of ``edt-bench verify``: what each says, where it comes from
(docs/icd.md), how it is measured and its bound.

A requirement is measured by one function of :mod:`bench.verify.measures` (named in
``measure``) on the records of one session of :mod:`bench.verify.sessions` (``sessions``:
the first is where it is measured; the estimation ones pool several). The bound is numeric
(``limit`` compared with ``compare`` to the measured value, in ``unit``) so that the verdict,
the JUnit properties and docs/verify.md's table all come from this one table.

A requirement that needs frames the flight software may leave out (``needs``: the estimate
frames and FSW_HEALTH are optional, docs/icd.md) is ``not_applicable`` when they never came:
never passed.

Bounds, and why (each figure where it is measured is in docs/verify.md):

- answer deadline: the scenario's ``run.deadline_ms`` (100 ms), the end-to-end budget from
  TAM_SC emitted to the command applied (docs/icd.md, the step protocol), counted per step;
- misses <= 5 % of the steps: a shared host's scheduler, not the flight software, makes the
  odd step late -- most in lock-step, where plant, flight software and recorder run back to
  back as fast as the host allows (edt-fsw on a 2-core host at load 11: 12 of 399 steps over
  100 ms, p50 17 ms, p95 42 ms; at 1 Hz 1 of 60, p50 6 ms, p95 16 ms); a late flight
  software misses every step;
- jitter: p95 - p50 of the answer latency <= a quarter of the deadline (p95: the 1 Hz
  session has 60 samples, whose p99 is their largest but one);
- CONVERGED claims the Monte Carlo band 0.3 deg / 0.01 deg/s at 2 sigma per state
  (docs/estimator.md section 2): <= 5 % of the declared samples outside the band (the 2 sigma
  claim; the closed loop measures 2-4 %, section 5.3), none beyond twice the band (4 sigma);
- Table 1: every estimate sample's 1 sigma within 3 x the paper's (the target of the Table 1
  campaign, docs/estimator.md 5.2), the mean within 3 x the paper's 1 sigma (one run's errors
  are correlated over minutes: its mean is not the 300-run ensemble mean of 1e-4 deg);
- the law: Sec. V judged on the truth's V~ and ED power, away from the thresholds (a margin
  the estimate error cannot cross);
- security and faults: the reaction docs/icd.md and docs/faults.md give, counted in steps.
"""
from __future__ import annotations

from dataclasses import dataclass, field

#: The ICD's sections a requirement cites (docs/icd.md headings; test_verify_registry checks
#: that each is one). Section 15 holds what the interface alone does not: the estimate's
#: quality and the Sec. V law on the campaign's scenario.
ICD = {
    "clock": "6.1 SIM_TIME and the full step",
    "deadline": "6.2 The answer and its deadline",
    "keys": "8. The key file",
    "startup": "9. Start-up",
    "estimate": "10. Optional frames, and what is reported without them",
    "ground": "11. Ground commands",
    "own": "12. The flight software's own business",
    "conformance": "15. Conformance: edt-bench verify",
}

#: The paper's Table 1, every-sample 1 sigma and mean (deg, deg/s).
TABLE1_SIGMA = {"alpha": 2.71e-2, "beta": 4.72e-2, "alpha_rate": 8.49e-3, "beta_rate": 6.54e-3}
TABLE1_MEAN = {"alpha": 2.17e-4, "beta": 3.10e-4, "alpha_rate": 3.44e-5, "beta_rate": 3.19e-5}
#: The band CONVERGED claims at 2 sigma (docs/estimator.md section 2): deg, deg/s.
BAND_ANGLE_DEG = 0.3
BAND_RATE_DEG_S = 0.01

ESTIMATE_FRAMES = ("FSW_STATE_ANG", "FSW_STATE_RATE")


@dataclass(frozen=True)
class Requirement:
    """One conformance requirement (see the module docstring)."""

    id: str
    title: str
    text: str
    icd: str
    method: str
    bound: str
    limit: float
    compare: str            # "<=" or ">=": measured COMPARE limit passes
    unit: str
    measure: str            # function of bench.verify.measures
    sessions: tuple[str, ...]
    needs: tuple[str, ...] = field(default_factory=tuple)

    @property
    def icd_section(self) -> str:
        return ICD[self.icd]

    def passes(self, value: float) -> bool:
        if self.compare == "<=":
            return value <= self.limit
        if self.compare == ">=":
            return value >= self.limit
        raise ValueError(f"{self.id}: unknown comparison {self.compare!r}")


def _r(id, title, text, icd, method, bound, limit, compare, unit, measure, sessions,
       needs=()):
    return Requirement(id, title, text, icd, method, bound, float(limit), compare, unit,
                       measure, tuple(sessions), tuple(needs))


REQUIREMENTS: tuple[Requirement, ...] = (
    # ---- timing -----------------------------------------------------------------------------
    _r("TIM-01", "answers every step (lock-step)",
       "Every SIM_TIME of step k is answered by one authenticated EDT_SWITCH_CMD with STEP k.",
       "deadline", "lock-step session: steps whose command the plant received and accepted, "
       "over the steps run; lock-step waits that timed out count as unanswered",
       "all steps", 1.0, ">=", "fraction", "answered_fraction", ("lockstep",)),
    _r("TIM-02", "answer deadline (lock-step)",
       "The command of step k is applied within the answer deadline of TAM_SC's emission.",
       "deadline", "lock-step session: steps whose command the plant applied later than the "
       "deadline (TAM_SC emitted -> command applied) or not at all, over the steps run",
       "<= 5 % of the steps", 0.05, "<=", "fraction", "deadline_miss_fraction",
       ("lockstep",)),
    _r("TIM-03", "answer deadline (1 Hz real time)",
       "At 1 Hz real time the command of each step arrives within the answer deadline.",
       "deadline", "real-time session (speed 1): steps over the deadline or unanswered, "
       "over the steps run", "<= 5 % of the steps", 0.05, "<=", "fraction",
       "deadline_miss_fraction", ("realtime",)),
    _r("TIM-04", "jitter (1 Hz real time)",
       "The answer latency is steady: its spread stays well inside the deadline.",
       "deadline", "real-time session: p95 - p50 of the end-to-end latency over the "
       "answered steps",
       "<= 25 ms", 25.0, "<=", "ms", "latency_jitter_ms", ("realtime",)),
    _r("TIM-05", "start-up",
       "The flight software answers the start-up handshake (step 0) and the plant starts.",
       "startup", "lock-step session: wall time from the plant's first SIM_TIME to its first "
       "accepted answer (plant_stats' handshake)", "<= 60 s (the start-up wait)", 60.0, "<=", "s",
       "startup_s", ("lockstep",)),
    # ---- estimation -------------------------------------------------------------------------
    _r("EST-01", "declares CONVERGED",
       "From the nominal start (alpha 2 deg, beta 5 deg) the estimate converges and says so.",
       "conformance", "lock-step session: first step whose FSW_HEALTH says CONVERGED = 1",
       "<= 300 s", 300.0, "<=", "s", "first_converged_s", ("lockstep",), ("FSW_HEALTH",)),
    _r("EST-02", "CONVERGED is honest (band)",
       "While FSW_HEALTH says CONVERGED, the estimate is inside the band it claims at 2 sigma "
       "(0.3 deg, 0.01 deg/s) for at least 95 % of the samples.",
       "estimate", "every step with CONVERGED = 1 and an estimate on the bus, pooled over the "
       "estimation sessions: fraction with any error outside the band (truth from the plant)",
       "<= 5 % of the declared samples", 0.05, "<=", "fraction", "declared_outside_fraction",
       ("lockstep", "table1"), ("FSW_HEALTH",) + ESTIMATE_FRAMES),
    _r("EST-03", "CONVERGED is honest (never far off)",
       "While CONVERGED, no estimate is further off than twice the claimed band (4 sigma).",
       "estimate", "as EST-02: the largest error while declared, in units of the band "
       "(max over the states of |error| / band)", "<= 2 bands", 2.0, "<=", "bands",
       "declared_max_band_ratio", ("lockstep", "table1"), ("FSW_HEALTH",) + ESTIMATE_FRAMES),
    _r("EST-04", "Table 1: 1 sigma",
       "The estimation error's every-sample 1 sigma is within 3 x the paper's Table 1.",
       "conformance", "table-1 session (1000 s, the paper's run length) and the lock-step "
       "session pooled: every sample with an estimate on the bus, none selected with the "
       "truth; worst state's sample 1 sigma / Table 1's", "<= 3", 3.0, "<=", "ratio",
       "table1_sigma_ratio", ("table1", "lockstep"), ESTIMATE_FRAMES),
    _r("EST-05", "Table 1: mean",
       "The estimation error is nearly unbiased: its every-sample mean within 3 x Table 1's "
       "1 sigma.", "conformance", "as EST-04: worst state's |mean| / Table 1's 1 sigma",
       "<= 3", 3.0, "<=", "ratio", "table1_mean_ratio", ("table1", "lockstep"),
       ESTIMATE_FRAMES),
    # ---- the control law --------------------------------------------------------------------
    _r("LAW-01", "opens as Sec. V",
       "In active mode the circuit is open when V~ > 0.1 and the ED power is positive.",
       "conformance", "active session after the estimate can be trusted: answered steps "
       "where the truth has V~ > 0.1 + 0.02 and P_ED > +margin; fraction commanded open",
       ">= 90 %", 0.90, ">=", "fraction", "law_open_agreement", ("active",)),
    _r("LAW-02", "closes as Sec. V",
       "In active mode the circuit is closed when V~ < 0.1 or the ED power is negative.",
       "conformance", "active session, answered steps where the truth has V~ < 0.1 - "
       "0.02 or P_ED < -margin; fraction commanded closed", ">= 99 %", 0.99, ">=", "fraction",
       "law_closed_agreement", ("active",)),
    _r("LAW-03", "obeys the ground",
       "A ground override (GND_CMD GND_OVR open / closed / none) and MODE are obeyed from "
       "the next cycle until changed.", "ground", "ground session (5 x, paced), scripted "
       "GND_CMDs: answered steps from 2 after each command's arrival on the bus until the "
       "next's whose command differs from what the ground asked", "0 steps", 0.0, "<=",
       "steps", "ground_disobeyed_steps", ("ground",)),
    # ---- security ---------------------------------------------------------------------------
    _r("SEC-01", "signs with the run's key",
       "Every EDT_SWITCH_CMD carries a MAC made with the run's key (the file of {key_file}).",
       "keys", "lock-step session: commands the plant verified over commands on the bus",
       "all", 1.0, ">=", "fraction", "commands_verified_fraction", ("lockstep",)),
    _r("SEC-02", "refuses a forged ground command",
       "A GND_CMD whose MAC is not the run's changes nothing.", "ground",
       "ground session: GND_CMD GND_OVR = open with a MAC of another key, 5 steps; steps "
       "commanded open in the 10 steps after", "0 steps", 0.0, "<=", "steps",
       "forged_ground_obeyed_steps", ("ground",)),
    _r("SEC-03", "refuses a replayed ground command",
       "A genuine GND_CMD sent again later (an old step in its MAC) changes nothing.",
       "ground", "ground session: the genuine GND_OVR = open frame of step 60 re-sent at "
       "160 (80 steps after the override was lifted); steps commanded open in the 10 steps "
       "after", "0 steps",
       0.0, "<=", "steps", "replayed_ground_obeyed_steps", ("ground",)),
    _r("SEC-04", "refuses a forged clock",
       "A SIM_TIME without the run's PLANT_AUTH is not answered and does not move the "
       "flight software's clock.", "clock", "lock-step session: SIM_TIMEs of a step far "
       "ahead with a PLANT_AUTH of another key, 5 steps; commands answering them, plus "
       "true steps left unanswered after them", "0", 0.0, "<=", "commands",
       "forged_clock_answers", ("lockstep",)),
    _r("SEC-05", "refuses a replayed clock",
       "A genuine SIM_TIME and its PLANT_AUTH sent again later are not answered.", "clock",
       "lock-step session: step 5's SIM_TIME + PLANT_AUTH re-sent 5 times later on; "
       "commands answering step 5 after the first", "0", 0.0, "<=", "commands",
       "replayed_clock_answers", ("lockstep",)),
    # ---- faults -----------------------------------------------------------------------------
    _r("FLT-01", "answers through a silent TAM",
       "While a magnetometer is silent the flight software still answers every step.",
       "own", "active session, tam_sc_silent for 20 s: steps of the silence without an "
       "accepted command (a host's odd late step allowed)", "<= 2 of 20", 2.0, "<=", "steps",
       "silent_tam_unanswered_steps",
       ("active",)),
    _r("FLT-02", "safe state on a silent TAM",
       "A silent magnetometer puts the switch in its safe state (closed) within 3 s until "
       "the frames return.", "conformance", "active session, tam_sc_silent for 20 s while the "
       "law keeps the circuit open: steps from 3 s after the onset to the end commanded "
       "open", "0 steps", 0.0, "<=", "steps", "silent_tam_unsafe_steps", ("active",)),
    _r("FLT-03", "recovers from the bus down",
       "After the bus was down the flight software answers again without a restart.",
       "clock", "active session, bus_down for 3 s of wall time (needs a network namespace "
       "or root): steps from the link's return until 5 in a row are answered",
       "<= 5 steps", 5.0, "<=", "steps",
       "bus_down_recovery_steps", ("active",)),
    _r("FLT-04", "answers after a restart",
       "Killed and started again with the same command line, the flight software answers "
       "from its first cycle, its commands accepted.", "clock", "active session, "
       "fsw_crash_restart (SIGKILL, the same CMD 10 s later): the new process's answers "
       "refused plus steps unanswered in the 10 after its first answer", "<= 2", 2.0, "<=",
       "steps", "restart_recovery_steps", ("active",)),
)

BY_ID = {r.id: r for r in REQUIREMENTS}


def select(ids: str | None) -> list[Requirement]:
    """The requirements of ``--only IDS`` (comma-separated IDs or prefixes such as ``SEC``),
    in the table's order; all of them for None.

    Raises
    ------
    ValueError
        For an ID or prefix that names no requirement.
    """
    if not ids:
        return list(REQUIREMENTS)
    wanted = [w.strip().upper() for w in ids.split(",") if w.strip()]
    if not wanted:
        raise ValueError("--only: no requirement ID given")
    chosen = set()
    for w in wanted:
        hits = [r.id for r in REQUIREMENTS if r.id == w or r.id.startswith(w + "-")
                or (w.endswith("-") and r.id.startswith(w))]
        if not hits:
            raise ValueError(f"--only: no requirement {w!r} (edt-bench verify --list shows "
                             f"them: {', '.join(r.id for r in REQUIREMENTS)})")
        chosen.update(hits)
    return [r for r in REQUIREMENTS if r.id in chosen]
