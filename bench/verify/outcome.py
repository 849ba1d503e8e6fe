"""The outcome of one requirement: status, measured value, what was seen."""
from __future__ import annotations

from dataclasses import dataclass, field

from bench.verify.requirements import Requirement

STATUSES = ("passed", "failed", "not_applicable", "error")


@dataclass
class Outcome:
    """One requirement's verdict.

    ``status``: ``passed`` / ``failed`` (measured against the bound), ``not_applicable`` (the
    flight software does not send the frames it needs: never a pass), ``error`` (its session
    could not be run or measured). ``measured`` is in the requirement's unit (None when
    nothing was measured); ``detail`` says what was seen, in a sentence.
    """

    requirement: Requirement
    status: str
    measured: float | None = None
    detail: str = ""
    sessions: tuple[str, ...] = field(default_factory=tuple)
    wall_s: float = 0.0

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"unknown status {self.status!r}")

    @classmethod
    def judged(cls, req: Requirement, measured: float, detail: str = "", **kw) -> "Outcome":
        """Passed or failed by the requirement's bound."""
        ok = measured is not None and req.passes(float(measured))
        return cls(req, "passed" if ok else "failed",
                   None if measured is None else float(measured), detail, **kw)

    def to_json(self) -> dict:
        r = self.requirement
        return {"id": r.id, "title": r.title, "status": self.status,
                "measured": self.measured, "unit": r.unit, "bound": r.bound,
                "limit": r.limit, "compare": r.compare, "icd": r.icd_section,
                "detail": self.detail, "sessions": list(self.sessions),
                "wall_s": round(self.wall_s, 3)}
