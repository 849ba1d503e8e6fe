"""The plant loop's per-step columns: a declared schema (bench/loop/plant_node/records.COLUMNS)."""
import numpy as np
import pytest

from bench.loop.plant_node.records import (COLUMNS, ESTIMATE_COLUMNS, TRUTH_SCALARS, TRUTH_VECTORS,
                                      Column, Columns, StepRecords)


def test_every_column_written_by_the_loop_is_declared():
    """The names the loop and the records pass to Columns.set, read from their source."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "bench" / "loop"
    names = set()
    for path in root.rglob("*.py"):
        names |= set(re.findall(r"rows\.set\(\s*\"([a-z_]+)\"", path.read_text()))
    assert names and names <= set(COLUMNS), names - set(COLUMNS)
    assert set(TRUTH_SCALARS) | set(TRUTH_VECTORS) <= set(COLUMNS)
    for frame, cols in ESTIMATE_COLUMNS.items():
        for column, _signal, kind in cols:
            assert COLUMNS[column].kind is kind, column


def test_an_undeclared_column_is_refused_and_kinds_and_shapes_come_from_the_schema():
    rows = Columns(4)
    with pytest.raises(KeyError, match="not a declared per-step column"):
        rows.set("emit_sn", 0, 5)
    rows.set("emit_ns", 2, 123)
    rows.set("alpha_rad", 1, 0.5)
    rows.set("r_eci_m", 3, np.array([1.0, 2.0, 3.0]))
    out = rows.arrays(4)
    assert out["emit_ns"].dtype == np.int64 and out["emit_ns"].tolist() == [-1, -1, 123, -1]
    assert np.isnan(out["alpha_rad"][0]) and out["alpha_rad"][1] == 0.5
    assert out["r_eci_m"].shape == (4, 3)
    assert set(out) == {"emit_ns", "alpha_rad", "r_eci_m"}     # only the columns used
    with pytest.raises(ValueError):
        rows.set("b_orb_nt", 0, np.zeros(4))                   # a 3-vector column


def test_a_schema_of_ones_own():
    rows = Columns(2, schema={"x": Column(int, (2,), "a pair")})
    rows.set("x", 1, [4, 5])
    assert rows.arrays(2)["x"].tolist() == [[-1, -1], [4, 5]]
    with pytest.raises(KeyError):
        rows.set("emit_ns", 0, 1)


def test_latency_and_deadline_misses_from_the_columns():
    rec = StepRecords(4, deadline_ms=10.0)
    for k in range(4):
        rec.rows.set("emit_ns", k, 1_000_000 * k)
    rec.command(1, 1_000_000 + 100, 1_000_000 + 2_000_000, True, 0)   # 2 ms: in time
    rec.command(2, 2_000_000 + 100, 2_000_000 + 30_000_000, True, 0)  # 30 ms: late
    rec.stalled(3)                                                   # no command, plant stalled
    for k in range(4):
        rec.latency(k)
    assert rec.rows.get("latency_ns", 1) == 2_000_000
    assert rec.deadline_misses == 1 and rec.stall_misses == 1


def test_a_late_command_is_kept_in_its_own_row_once():
    """A command of step 3 received in step 5 (after step 4 was emitted) is late: kept in row
    3's cmd_late_rx_ns (the first one); one received in its own step is not late."""
    rec = StepRecords(10, 100.0)
    rec.late_command(4, 4, 100)                  # in its own step: not late
    rec.late_command(3, 5, 200)
    rec.late_command(3, 6, 300)                  # a second one: the first is kept
    rec.late_command(9, 12, 400)
    col = rec.rows.arrays(10)["cmd_late_rx_ns"]
    assert col.tolist() == [-1, -1, -1, 200, -1, -1, -1, -1, -1, 400]
