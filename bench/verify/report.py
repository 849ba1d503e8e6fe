"""The human side of the verdict: the requirement list (``--list``) and the summary table."""
from __future__ import annotations

from bench.verify.outcome import Outcome
from bench.verify.requirements import Requirement

MARK = {"passed": "PASS", "failed": "FAIL", "not_applicable": "N/A", "error": "ERROR"}


def _fmt(value) -> str:
    if value is None:
        return "-"
    if abs(value) >= 1e4 or (value and abs(value) < 1e-3):
        return f"{value:.3g}"
    return f"{value:.4g}"


def listing(reqs: list[Requirement], verbose: bool = True) -> str:
    """``--list``: each requirement's ID, title, bound, ICD section and (verbose) text and
    method."""
    lines = []
    for r in reqs:
        lines.append(f"{r.id:<7} {r.title:<38} {r.bound:<30} icd {r.icd_section}")
        if verbose:
            lines.append(f"        {r.text}")
            lines.append(f"        how: {r.method}; session {', '.join(r.sessions)}"
                         + (f"; needs {', '.join(r.needs)}" if r.needs else ""))
    return "\n".join(lines)


def table(outcomes: list[Outcome]) -> str:
    """The summary table: one line per requirement, then the counts."""
    lines = [f"{'ID':<7} {'result':<6} {'measured':>12} {'unit':<9} {'bound':<30} requirement"]
    for o in outcomes:
        r = o.requirement
        lines.append(f"{r.id:<7} {MARK[o.status]:<6} {_fmt(o.measured):>12} {r.unit:<9} "
                     f"{r.bound:<30} {r.title}")
        if o.status != "passed" and o.detail:
            lines.append(f"{'':<7} {o.detail}")
    n = {s: sum(o.status == s for o in outcomes) for s in MARK}
    lines.append(f"{len(outcomes)} requirements: {n['passed']} passed, {n['failed']} failed, "
                 f"{n['not_applicable']} not applicable, {n['error']} not measured")
    return "\n".join(lines)



def markdown(reqs: list[Requirement]) -> str:
    """The requirement table of docs/verify.md (test_verify_registry keeps it current)."""
    lines = ["| ID | requirement | ICD | how it is measured | bound |", "|---|---|---|---|---|"]
    for r in reqs:
        needs = f" Needs {', '.join(r.needs)}." if r.needs else ""
        lines.append(f"| {r.id} | **{r.title}**: {r.text} | {r.icd_section} | {r.method}."
                     f"{needs} | {r.bound} |")
    return "\n".join(lines)


if __name__ == "__main__":          # python -m bench.verify.report > the table of docs/verify.md
    from bench.verify.requirements import REQUIREMENTS

    print(markdown(list(REQUIREMENTS)))
