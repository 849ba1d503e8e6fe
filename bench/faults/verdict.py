"""The ``faults`` of ``summary.json``: each injected fault, its observed reaction, its bound.

:func:`evaluate` matches every injection of the run with what its injector reported (the plant's
send hooks in ``plant_stats.json``, the supervisor's :class:`bench.faults.process.ProcessFaults`)
and with the reaction the run shows (:func:`bench.faults.observe.reaction`), then checks the
catalogue's bound for it (:mod:`bench.faults.bounds`, one check per kind of reaction; the
numbers are the entry's ``bound``). An entry::

    {"name": "tam_sc_silent", "at_s": 200.0, "end_s": 219.0, "counts": {"silent": 20},
     "reaction": {"detected_at_s": 202.0, "watchdog_at_s": null, ...},
     "bound": "edt-fsw predicts through and flags ...", "passed": true, "failures": []}

A fault that failed its bound makes the run not ok (``edt-bench run`` exits 4).
"""
from __future__ import annotations

from bench.faults.bounds import CHECKS, Ctx
from bench.faults.catalogue import CATALOGUE
from bench.faults.observe import RunView, reaction


def _entry(inj, report: dict | None, view: RunView, next_at_s: float | None = None) -> dict:
    at = report.get("at_s") if report else None
    if report and "first_s" in report:          # a plant send hook
        at, end = report["first_s"], report["last_s"]
    else:
        end = (report or {}).get("end_s")
        end = at if end is None else end
    e = {"name": inj.name, "requested": {"at_s": inj.at_s, "duration_s": inj.duration_s},
         "params": dict(inj.params), "at_s": at, "end_s": end,
         "counts": dict((report or {}).get("counts", {})), "error": (report or {}).get("error")}
    if at is not None:
        restart = end if inj.name == "fsw_crash_restart" else None
        e["reaction"] = reaction(view, at, end, restart, next_at_s)
    return e


def evaluate(injections, plant_reports, process_reports, truth, summary, plant_stats, cfg,
             recorder) -> list[dict]:
    """The summary's ``faults`` list (see the module docstring)."""
    view = RunView(truth, cfg["run"]["step_s"], int(summary.get("steps", 0)))
    reports = list(plant_reports or []) + list(process_reports or [])
    ctx = Ctx(view, summary, plant_stats, cfg, recorder, injections)
    ctx.entries = []
    for inj in injections:
        rep = next((r for r in reports if r["name"] == inj.name and
                    r.get("requested_at_s", r.get("at_s")) == inj.at_s and
                    r.get("duration_s") == inj.duration_s), None)
        if rep is not None:
            reports.remove(rep)
        later = [o.at_s for o in injections if o.at_s > inj.at_s]
        ctx.entries.append(_entry(inj, rep, view, min(later) if later else None))
    for e in ctx.entries:
        spec = CATALOGUE[e["name"]]
        fails: list[str] = []
        if e["at_s"] is None:
            fails.append("never injected (the run ended first, or nothing matched)")
        elif e.get("error"):
            fails.append(f"injection failed: {e['error']}")
        elif e["name"] in CHECKS:
            try:
                CHECKS[e["name"]](ctx, e, spec.bound, fails)
            except Exception as exc:  # noqa: BLE001 - a broken check fails its fault, visibly
                fails.append(f"the bound check failed: {type(exc).__name__}: {exc}")
        else:
            fails.append("no bound check for this fault")
        e["bound"] = spec.reaction_text()
        e["passed"] = not fails
        e["failures"] = fails
    return ctx.entries
