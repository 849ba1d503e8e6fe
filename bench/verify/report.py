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



def _md_table(columns: list[str], rows) -> str:
    """A Markdown table: the header of ``columns``, then one line per row of cells."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cells) + " |" for cells in rows]
    return "\n".join(lines)


def markdown(reqs: list[Requirement]) -> str:
    """The requirement table of docs/verify.md (test_verify_registry keeps it current)."""
    def needs(r):
        return f" Needs {', '.join(r.needs)}." if r.needs else ""
    return _md_table(["ID", "requirement", "ICD", "how it is measured", "bound"],
                     ([r.id, f"**{r.title}**: {r.text}", r.icd_section, f"{r.method}.{needs(r)}",
                       r.bound] for r in reqs))


def icd_table(reqs: list[Requirement]) -> str:
    """The short table of docs/icd.md section 15: ID, requirement, bound."""
    return _md_table(["ID", "the flight software ...", "bound", "ICD"],
                     ([r.id, r.text, r.bound, r.icd_section.split()[0].rstrip(".")]
                      for r in reqs))


#: The generated blocks: file -> (block name, renderer). Between
#: ``<!-- verify:NAME (python -m bench.verify.report --write) -->`` and ``<!-- /verify:NAME -->``.
BLOCKS = {"docs/verify.md": ("requirements", markdown), "docs/icd.md": ("verify", icd_table)}


def _marker(name: str) -> tuple[str, str]:
    # not "generated:": that prefix is bench.icdgen's, which refuses blocks it does not know
    return (f"<!-- verify:{name} (python -m bench.verify.report --write) -->",
            f"<!-- /verify:{name} -->")


def rendered(text: str, name: str, body: str) -> str:
    """``text`` with block ``name`` replaced by ``body`` (ValueError: no such block)."""
    start, end = _marker(name)
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"no block {start} ... {end}")
    return text[:i + len(start)] + "\n" + body + "\n" + text[j:]


def stale_docs(root, write: bool = False) -> list[str]:
    """The docs whose generated blocks differ from the table (rewritten with ``write``)."""
    from pathlib import Path

    from bench.verify.requirements import REQUIREMENTS

    stale = []
    for rel, (name, render) in BLOCKS.items():
        path = Path(root) / rel
        text = path.read_text()
        new = rendered(text, name, render(list(REQUIREMENTS)))
        if new != text:
            stale.append(rel)
            if write:
                path.write_text(new)
    return stale


if __name__ == "__main__":          # python -m bench.verify.report --write | --check
    import sys
    from pathlib import Path

    out = stale_docs(Path(__file__).resolve().parents[2], write="--write" in sys.argv)
    print("\n".join(out) or "docs current")
    sys.exit(1 if out and "--check" in sys.argv else 0)
