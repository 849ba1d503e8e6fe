"""The order conftest hands the bus tests to pytest-xdist's workers (``_xdist_schedule``): the
shared runs stay one unit, long units go first (EXPECTED_S), the short ones after them, the
EXCLUSIVE ones last (none waits for a long one), and the whole verify campaign never in a
worker's first unit."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from hil_tests import conftest

CAMPAIGN = "test_verify_fsw.py::test_edt_fsw_passes_the_whole_campaign"
NEVER_OPEN = ("test_verify_fsw.py::test_a_broken_flight_software_fails_the_named_requirement"
              "[never_open]")


class FakeItem:
    """What _xdist_schedule reads of a pytest item: its node ID, fixtures and markers."""

    def __init__(self, tail: str, scope: str | None = None):
        self.nodeid = f"hil_tests/{tail}"
        defs = {"run": [SimpleNamespace(scope=scope)]} if scope else {}
        self._fixtureinfo = SimpleNamespace(names_closure=list(defs), name2fixturedefs=defs)
        self.markers: list = []

    def get_closest_marker(self, name):
        return next((m for m in self.markers if m.name == name), None)

    def add_marker(self, mark):
        self.markers.append(mark.mark)


def tails(items) -> list[str]:
    return [i.nodeid.split("/", 1)[1] for i in items]


FIGURES = {CAMPAIGN: 250, "test_faults_sensors.py": 200, NEVER_OPEN: 100}


def test_long_units_first_then_the_rest_then_the_exclusive_ones(monkeypatch):
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    monkeypatch.setattr(conftest, "EXPECTED_S", FIGURES)
    short = ["test_a.py::test_short", "test_b.py::test_short"]
    exclusive = "test_hil_loop.py::test_realtime_30s_timing"
    shared = [f"test_faults_sensors.py::test_{n}" for n in ("run_is_ok", "tam_stuck")]
    items = [FakeItem(t) for t in short] + [FakeItem(exclusive), FakeItem(NEVER_OPEN)] + \
        [FakeItem(t, "module") for t in shared] + [FakeItem(CAMPAIGN)]
    conftest._xdist_schedule(items)
    # the campaign (the longest) moves to the second unit of the worker whose first unit is the
    # shortest (xdist: unit i of the first 2 x 2 to worker i mod 2): behind NEVER_OPEN; the
    # exclusive test last, where it waits for a short test only
    assert tails(items) == [*shared, NEVER_OPEN, short[0], CAMPAIGN, short[1], exclusive]
    assert all(i.get_closest_marker("xdist_group").args == ("hil_tests/test_faults_sensors.py",)
               for i in items[:2])
    assert all(i.get_closest_marker("xdist_group") is None for i in items[2:])


@pytest.mark.parametrize("workers", [1, 3])
def test_the_campaign_is_never_a_workers_first_unit(monkeypatch, workers):
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", str(workers))
    monkeypatch.setattr(conftest, "EXPECTED_S", FIGURES)
    items = [FakeItem(t) for t in ("test_a.py::test_x", "test_b.py::test_y", NEVER_OPEN,
                                   CAMPAIGN)]
    conftest._xdist_schedule(items)
    at = tails(items).index(CAMPAIGN)
    assert at >= workers and (at == 2 * workers - 1 or at == len(items) - 1), tails(items)
    # the worker it goes to (unit i of the first 2 x workers: worker i mod workers) has the
    # shortest first unit of the long ones
    assert at % workers == workers - 1 or at == len(items) - 1


def test_every_long_figure_names_a_test_or_module_that_exists():
    """An EXPECTED_S key that no longer matches anything would silently stop ordering."""
    root = conftest.Path(conftest.__file__).parent
    for key in list(conftest.EXPECTED_S) + list(conftest.AFTER_THE_FIRST):
        module, _, name = key.partition("::")
        source = (root / module).read_text()
        assert not name or f"def {name.split('[')[0]}(" in source, key
