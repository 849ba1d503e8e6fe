"""edt-bench verify without a bus: the requirement table, --only, --list, the JUnit file, the
exit codes, and the measures on synthetic records with known answers."""
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from bench.commands.verify import EXIT_FAILED, EXIT_NOT_APPLICABLE, exit_code
from bench.verify import junit, measures, sessions, timing_law
from bench.verify.outcome import Outcome
from bench.verify.records import SessionData
from bench.verify.requirements import ICD, REQUIREMENTS, select


def test_the_table_covers_what_the_issue_asks():
    ids = [r.id for r in REQUIREMENTS]
    assert len(ids) >= 15 and len(set(ids)) == len(ids)
    groups = {i.split("-")[0] for i in ids}
    assert groups == {"TIM", "EST", "LAW", "SEC", "FLT"}
    for r in REQUIREMENTS:
        assert r.text and r.method and r.bound and r.unit, r.id
        assert r.icd in ICD, r.id
        assert r.compare in ("<=", ">="), r.id
        assert callable(getattr(measures, r.measure)), r.id
        assert all(s in sessions.ORDER for s in r.sessions), r.id
        assert r.id in sessions.REQUIRED_S, r.id


def test_passes_is_the_bound():
    r = select("TIM-04")[0]                      # p95 - p50 <= 25 ms
    assert r.passes(25.0) and not r.passes(25.001)
    r = select("TIM-01")[0]                      # all steps answered
    assert r.passes(1.0) and not r.passes(0.999)


def test_only_takes_ids_and_groups_in_table_order():
    assert [r.id for r in select("sec-02,TIM-01")] == ["TIM-01", "SEC-02"]
    assert {r.id for r in select("FLT")} == {"FLT-01", "FLT-02", "FLT-03", "FLT-04"}
    assert len(select(None)) == len(REQUIREMENTS)
    with pytest.raises(ValueError, match="no requirement 'NOPE'"):
        select("TIM-01,NOPE")
    with pytest.raises(ValueError):
        select(" , ")


def test_plan_runs_only_the_sessions_needed_and_as_short_as_they_allow():
    p = sessions.plan(select("SEC-04"))
    assert [s.name for s in p] == ["lockstep"]
    assert p[0].duration_s == sessions.REQUIRED_S["SEC-04"]
    assert [e.kind for e in p[0].events] == ["forged_clock"]
    p = sessions.plan(select("EST-04"))          # pooled: table1 and lockstep
    assert [s.name for s in p] == ["lockstep", "table1"]
    assert p[1].duration_s == sessions.TABLE1_S
    full = sessions.plan(select(None))
    assert [s.name for s in full] == list(sessions.ORDER)
    active = full[-1]
    assert {f.split("@")[0] for f in active.faults} == {"tam_sc_silent", "bus_down",
                                                        "fsw_crash_restart"}
    assert [e.param for e in active.events[:1]] == ["EDT_MODE"]   # active by ground command


def _outcomes():
    rs = REQUIREMENTS
    return [Outcome.judged(rs[0], 1.0, "all answered", sessions=("lockstep",)),
            Outcome.judged(rs[1], 250.0, "late", sessions=("lockstep",)),
            Outcome(rs[5], "not_applicable", None, "no FSW_HEALTH on the bus"),
            Outcome(rs[6], "error", None, "session could not run")]


def test_junit_parses_with_one_testcase_per_requirement(tmp_path):
    outs = _outcomes()
    path = junit.write(tmp_path / "sub" / "v.xml", outs, "the flight software (x)", 12.5)
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites"
    suite = root.find("testsuite")
    cases = suite.findall("testcase")
    assert len(cases) == len(outs)
    assert suite.get("tests") == "4" and suite.get("failures") == "1"
    assert suite.get("skipped") == "1" and suite.get("errors") == "1"
    props = [{p.get("name"): p.get("value") for p in c.find("properties")} for c in cases]
    assert [p["requirement"] for p in props] == [o.requirement.id for o in outs]
    assert props[1]["measured"] == "250" and props[1]["bound"] == "<= 0.05"
    assert props[1]["unit"] == "fraction" and props[1]["icd"].startswith("docs/icd.md ")
    assert cases[0].find("failure") is None and cases[0].find("skipped") is None
    assert "measured 250 fraction" in cases[1].find("failure").get("message")
    assert cases[2].find("skipped") is not None and cases[2].find("failure") is None
    assert cases[3].find("error") is not None


def test_exit_code_passes_only_when_every_selected_requirement_passed():
    o = _outcomes()
    assert exit_code(o[:1]) == 0
    assert exit_code(o[:2]) == EXIT_FAILED
    assert exit_code([o[0], o[2]]) == EXIT_NOT_APPLICABLE     # not applicable is no pass
    assert exit_code([o[0], o[3]]) == EXIT_FAILED


def test_list_prints_every_requirement(capsys):
    from bench.cli import main

    assert main(["verify", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(r.id in out and r.icd_section in out for r in REQUIREMENTS)
    assert main(["verify", "--list", "--json", "--only", "EST"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == [r.id for r in select("EST")]
    assert main(["verify", "--only", "BOGUS"]) == 2
    assert "error: --only" in capsys.readouterr().err


# ---- measures on synthetic records -------------------------------------------------------------
def _session(tmp_path, n=200, cfg=None, **cols):
    t = np.arange(n, dtype=float)
    truth = {"t_s": t, "cmd_rx_ns": np.full(n, 1000), "cmd_closed": np.ones(n, int)}
    truth.update(cols)
    np.savez(tmp_path / "truth.npz", **truth)
    (tmp_path / "plant_stats.json").write_text(json.dumps({"steps_done": n}))
    return SessionData("lockstep", tmp_path, {}, 1.0, None, cfg or {"run": {"step_s": 1.0}})


def test_power_per_current_is_the_flight_model_power_per_unit_current(tmp_path):
    """Independent reference: firmware_sim.model.ed_power_w with d_ED I_m L = 1."""
    from firmware_sim.model import P_DED, P_IM, P_L, ed_power_w

    rng = np.random.default_rng(4)
    n = 50
    x = rng.uniform(-0.5, 0.5, (n, 4)) * [1, 1, 1e-3, 1e-3]
    b = rng.uniform(-3e4, 3e4, (n, 3))
    d = _session(tmp_path, n, alpha_rad=x[:, 0], beta_rad=x[:, 1], alpha_rate_rad_s=x[:, 2],
                 beta_rate_rad_s=x[:, 3], b_orb_nt=b)
    p = np.zeros(max(P_DED, P_IM, P_L) + 1)
    p[P_DED] = p[P_IM] = p[P_L] = 1.0
    ref = [ed_power_w(x[i], p, b[i]) for i in range(n)]
    assert np.allclose(timing_law.power_per_current(d), ref, rtol=1e-12, atol=1e-12)


def _with_estimate(tmp_path, err_deg, conv_from):
    """A session whose estimate is the truth + err_deg on alpha, CONVERGED from conv_from."""
    from protocols.codec import Codec

    n = 200
    zero = np.zeros(n)
    d = _session(tmp_path, n, alpha_rad=zero, beta_rad=zero, alpha_rate_rad_s=zero,
                 beta_rate_rad_s=zero, est_alpha_rad=np.radians(err_deg),
                 est_beta_rad=zero, est_alpha_rate_rad_s=zero, est_beta_rate_rad_s=zero)
    c = Codec()
    with open(tmp_path / "bus.log", "w") as f:
        for k in range(n):
            m = c.encode("FSW_HEALTH", V_TILDE=0, NIS=0, DIVERGED=0, RESETS=0,
                         TAM_SC_MISSING=0, TAM_TET_MISSING=0, CONVERGED=int(k >= conv_from),
                         STEP=k)
            f.write(f"({k:.6f}) udp0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()} R\n")
    return d


def test_converged_honesty_counts_every_declared_sample(tmp_path):
    err = np.where(np.arange(200) < 50, 2.0, 0.1)         # 2 deg off for the first 50 s
    reqs = {r.id: r for r in select("EST-01,EST-02,EST-03")}
    honest = _with_estimate(tmp_path, err, conv_from=50)
    runs = {"lockstep": honest}
    o = measures.first_converged_s(reqs["EST-01"], runs)
    assert (o.status, o.measured) == ("passed", 50.0)
    o = measures.declared_outside_fraction(reqs["EST-02"], runs)
    assert (o.status, o.measured) == ("passed", 0.0)
    (tmp_path / "early").mkdir()
    early = _with_estimate(tmp_path / "early", err, conv_from=10)   # claims 40 s too early
    runs = {"lockstep": early}
    o = measures.declared_outside_fraction(reqs["EST-02"], runs)
    assert o.status == "failed" and o.measured == pytest.approx(40 / 190)
    o = measures.declared_max_band_ratio(reqs["EST-03"], runs)
    assert o.status == "failed" and o.measured == pytest.approx(2.0 / 0.3)


def test_no_health_frames_is_not_applicable_never_passed(tmp_path):
    d = _session(tmp_path)
    (tmp_path / "bus.log").write_text("")
    for r in select("EST-01,EST-02,EST-03"):
        assert getattr(measures, r.measure)(r, {"lockstep": d, "table1": d}).status == \
            "not_applicable"


def test_table1_statistics_pool_every_estimate_sample(tmp_path):
    rng = np.random.default_rng(0)
    n = 400
    zero = np.zeros(n)
    ea = rng.normal(0.01, 0.05, n)             # deg: 1.8 x Table 1's alpha sigma
    d = _session(tmp_path, n, alpha_rad=zero, beta_rad=zero, alpha_rate_rad_s=zero,
                 beta_rate_rad_s=zero, est_alpha_rad=np.radians(ea), est_beta_rad=zero,
                 est_alpha_rate_rad_s=zero, est_beta_rate_rad_s=zero)
    r = select("EST-04")[0]
    o = measures.table1_sigma_ratio(r, {"table1": d})
    assert o.measured == pytest.approx(np.std(ea, ddof=1) / 2.71e-2, rel=1e-9)
    assert o.status == "passed"
    r = select("EST-05")[0]
    o = measures.table1_mean_ratio(r, {"table1": d})
    assert o.measured == pytest.approx(abs(np.mean(ea)) / 2.71e-2, rel=1e-9)


def test_docs_tables_are_the_registry_and_cite_real_icd_sections():
    """docs/verify.md's and docs/icd.md's requirement tables are generated from the registry
    (python -m bench.verify.report --write), and every cited section is a heading of the ICD."""
    from pathlib import Path

    from bench.verify.report import stale_docs

    root = Path(__file__).resolve().parents[1]
    assert stale_docs(root) == [], "run: python -m bench.verify.report --write"
    headings = [ln.lstrip("#").strip() for ln in (root / "docs" / "icd.md").read_text()
                .splitlines() if ln.startswith("#")]
    for section in ICD.values():
        assert section in headings, section


def test_help_states_each_sessions_length_and_pace():
    import re

    from bench.commands import verify as cmd

    rows = dict(re.findall(r"^  (\w+)\s+(\d+) s ", cmd.__doc__, re.M))
    for s in sessions.plan(select(None)):
        assert float(rows[s.name]) == s.duration_s, s.name
        speed = s.overrides["run.speed"]
        line = next(ln for ln in cmd.__doc__.splitlines() if ln.startswith(f"  {s.name} "))
        assert ("lock-step" in line) == (speed == "lockstep"), line
