"""``edt-bench verify``: a conformance campaign for any flight software on the bench bus.

The campaign is a list of requirements (:mod:`bench.verify.requirements`), each with an ID,
its text, the section of the interface control document (docs/icd.md) it comes from, how it
is measured and its bound. The requirements are measured on a few closed-loop sessions
(:mod:`bench.verify.sessions`), run in lock-step wherever the requirement allows it (paced
at 5 x where a fault or a ground command must land at a given step), by the bench's own
supervisor with the flight software under test in place of ``edt-fsw``. Every
figure comes from what the bench observes: the plant's records (``truth.npz``,
``plant_stats.json``) and the passive recorder's ``bus.log``, never from the flight
software's own reports. The verdict goes out as JUnit XML (:mod:`bench.verify.junit`), one
testcase per requirement, and a short table (:mod:`bench.verify.report`). docs/verify.md is
the user's side of it.
"""
