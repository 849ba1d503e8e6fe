"""The verdict as JUnit XML: one ``<testcase>`` per requirement, the figures as properties.

The layout is the one CI servers read (Jenkins, GitLab, GitHub's test reporters): a
``<testsuites>`` root with one ``<testsuite name="edt-bench verify">``; each testcase has
``classname`` = the requirement's group (TIM, EST, LAW, SEC, FLT), ``name`` = ``ID title``,
``time`` = the wall time of the sessions it was measured on, and ``<properties>`` with
``requirement``, ``icd``, ``measured``, ``bound``, ``unit``, ``status`` and ``sessions``. A
failed requirement has ``<failure>``, a not-applicable one ``<skipped>`` (never a pass), one
whose session could not be run ``<error>``. Written with the standard library
(:mod:`xml.etree.ElementTree`), so the file parses with it.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from bench.verify.outcome import Outcome

SUITE = "edt-bench verify"


def _fmt(value) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def to_xml(outcomes: list[Outcome], fsw: str, wall_s: float) -> ET.ElementTree:
    """The JUnit tree of a campaign's outcomes (in order)."""
    counts = {s: sum(o.status == s for o in outcomes) for s in
              ("passed", "failed", "not_applicable", "error")}
    root = ET.Element("testsuites", name=SUITE, tests=str(len(outcomes)),
                      failures=str(counts["failed"]), errors=str(counts["error"]),
                      skipped=str(counts["not_applicable"]), time=f"{wall_s:.3f}")
    suite = ET.SubElement(root, "testsuite", name=SUITE, tests=str(len(outcomes)),
                          failures=str(counts["failed"]), errors=str(counts["error"]),
                          skipped=str(counts["not_applicable"]), time=f"{wall_s:.3f}")
    props = ET.SubElement(suite, "properties")
    ET.SubElement(props, "property", name="fsw", value=fsw)
    for o in outcomes:
        r = o.requirement
        case = ET.SubElement(suite, "testcase", classname=f"verify.{r.id.split('-')[0]}",
                             name=f"{r.id} {r.title}", time=f"{o.wall_s:.3f}")
        cp = ET.SubElement(case, "properties")
        for name, value in (("requirement", r.id), ("icd", f"docs/icd.md {r.icd_section}"),
                            ("measured", _fmt(o.measured)),
                            ("bound", f"{r.compare} {r.limit:g}"), ("unit", r.unit),
                            ("status", o.status), ("sessions", ",".join(o.sessions))):
            ET.SubElement(cp, "property", name=name, value=value)
        message = f"{r.id}: measured {_fmt(o.measured)} {r.unit}, bound {r.bound}"
        if o.status == "failed":
            el = ET.SubElement(case, "failure", message=message, type="requirement")
            el.text = o.detail
        elif o.status == "not_applicable":
            ET.SubElement(case, "skipped", message=f"{r.id} not applicable: {o.detail}")
        elif o.status == "error":
            el = ET.SubElement(case, "error", message=f"{r.id} not measured: {o.detail}",
                               type="session")
            el.text = o.detail
        out = ET.SubElement(case, "system-out")
        out.text = f"{r.text}\nhow: {r.method}\n{o.detail}".strip()
    ET.indent(root)
    return ET.ElementTree(root)


def write(path: str | Path, outcomes: list[Outcome], fsw: str, wall_s: float) -> Path:
    """Write the JUnit file (its folder made if missing); returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    to_xml(outcomes, fsw, wall_s).write(path, encoding="utf-8", xml_declaration=True)
    return path
