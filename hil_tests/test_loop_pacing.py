"""Pacer (bench.loop.plant_node.pacing) and switch unit (bench.loop.plant_node.switch_unit) with simulated time."""
import time

import pytest

from bench.errors import BenchError
from bench.loop.plant_node.pacing import DEGRADED_WAIT_S, Pacer, StepTiming, parse_speed, speed_label
from bench.loop.plant_node.switch_unit import SwitchUnit


class FakeClock:
    """A monotonic clock that advances only when slept on (plus a fixed oversleep)."""

    def __init__(self, oversleep_ns=0):
        self.now = 1_000_000_000
        self.oversleep_ns = oversleep_ns
        self.sleeps = []

    def clock(self):
        self.now += 1000  # each read costs 1 µs: the spin loop must terminate
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += int(s * 1e9) + self.oversleep_ns


def test_parse_speed():
    assert parse_speed("lockstep") is None
    assert parse_speed("1") == 1.0
    assert parse_speed("20x") == 20.0
    assert parse_speed(5) == 5.0
    for bad in ("0", "-3", "fast", "nan", "inf"):
        with pytest.raises(BenchError, match="--speed"):
            parse_speed(bad)
    assert speed_label(None) == "lockstep" and speed_label(2.0) == "2"


def test_deadlines_are_absolute_not_accumulated():
    c = FakeClock(oversleep_ns=200_000)  # every sleep wakes 200 µs late
    p = Pacer(period_s=1.0, speed=10.0, spin_ns=0, clock_ns=c.clock, sleep_s=c.sleep)
    t0 = p.start()
    for k in range(1, 50):
        p.wait(k)
    # 0.1 s period at 10x: cycle 49 due at t0 + 4.9 s exactly; the oversleep does not add up
    # (sleep(period) would be 49 x 200 µs = 9.8 ms late by now).
    assert p.deadline_ns(49) == t0 + 49 * 100_000_000
    assert max(p.lateness_ns) <= 200_000 + 2000  # one oversleep + two clock reads
    assert p.overruns == 0


def test_spin_removes_oversleep():
    c = FakeClock(oversleep_ns=150_000)
    p = Pacer(period_s=1.0, speed=1.0, spin_ns=300_000, clock_ns=c.clock, sleep_s=c.sleep)
    p.start()
    for k in range(1, 10):
        p.wait(k)
    # Sleep ends 300 - 150 = 150 µs early, then the spin reaches the deadline within one
    # clock read (1 µs in this fake).
    assert max(p.lateness_ns) <= 1000


def test_overrun_counted_and_no_catchup_sleep():
    c = FakeClock()
    p = Pacer(period_s=1.0, speed=1.0, spin_ns=0, clock_ns=c.clock, sleep_s=c.sleep)
    p.start()
    c.now += 2_500_000_000  # work of cycle 0 took 2.5 s
    late = p.wait(1)
    assert p.overruns == 1 and late >= 1_500_000_000
    n_sleeps = len(c.sleeps)
    p.wait(3)  # back on schedule: cycle 3 is due 0.5 s later
    assert p.overruns == 1 and len(c.sleeps) == n_sleeps + 1


def test_real_clock_lateness_small():
    p = Pacer(period_s=1.0, speed=100.0)  # 10 ms period
    p.start()
    for k in range(1, 41):
        p.wait(k)
    # Generous CI bound: most cycles within 2 ms. A loaded 2-core host deschedules the process
    # for up to ~100 ms now and then (measured: 95 ms during a make test beside three other
    # jobs), and the absolute deadlines then leave the next ~10 cycles late by less and less;
    # bench/perf/loop_latency.py holds the real figure.
    on_time = sum(late < 2_000_000 for late in p.lateness_ns)
    shown = [round(late / 1e6, 1) for late in p.lateness_ns]
    assert on_time >= len(p.lateness_ns) // 2, shown
    # and none late by more than a descheduling: a pacer that lost its deadlines (a drift, a
    # sleep of the wrong unit) is late by more and more, beyond this by the 40th cycle
    assert max(p.lateness_ns) < 300_000_000, shown


def test_switch_watchdog_falls_back_after_3_s_sim():
    u = SwitchUnit(watchdog_s=3.0, default_closed=True)
    u.tick(0.0)
    u.command(False, 0.01)
    for t in (1.0, 2.0, 3.0):
        assert u.tick(t).watchdog is False and u.closed is False
    s = u.tick(3.01)  # 3.0 s since the last command at 0.01 s
    assert s.watchdog is True and s.closed is True and u.watchdog_trips == 1
    s = u.command(False, 3.5)  # the next valid command applies at once and clears it
    assert s.watchdog is False and s.closed is False
    assert u.tick(6.4).watchdog is False and u.tick(6.5).watchdog is True
    assert u.watchdog_trips == 2


def test_switch_watchdog_from_start_and_default_open():
    u = SwitchUnit(watchdog_s=2.0, default_closed=False)
    assert u.closed is False
    u.tick(10.0)  # timer starts at the first tick
    u.command(True, 10.5)
    assert u.closed is True
    assert u.tick(12.5).watchdog is True and u.closed is False
    with pytest.raises(BenchError, match="watchdog_s"):
        SwitchUnit(watchdog_s=0)


def lockstep_wait(timing, clk, answer_s=None, heard=False):
    """One lock-step wait of ``timing``: answered after ``answer_s`` (None: it times out, a
    late command of an earlier step ``heard`` meanwhile or not); returns its length [s]."""
    deadline = timing.command_deadline_ns(0)
    length_s = (deadline - clk.now) / 1e9
    clk.now = deadline if answer_s is None else clk.now + int(answer_s * 1e9)
    timing.command_wait_ended(answer_s is not None, heard=heard)
    return length_s


def test_lockstep_shortened_wait_outlasts_the_fsws_answers():
    """After 3 timeouts in a row the wait shrinks, but never below 3x the slowest recent
    answer: an FSW answering in 200 ms gets 600 ms, one answering in 2 ms the 50 ms floor."""
    for answer_s, shortened_s in ((0.2, 0.6), (0.002, DEGRADED_WAIT_S), (0.9, 2.0)):
        clk = FakeClock()
        timing = StepTiming(1.0, None, 2.0, clock_ns=lambda: clk.now)
        for _ in range(5):
            assert lockstep_wait(timing, clk, answer_s) == pytest.approx(2.0)
        assert [lockstep_wait(timing, clk) for _ in range(3)] == pytest.approx([2.0] * 3)
        assert lockstep_wait(timing, clk) == pytest.approx(shortened_s)     # capped at 2 s
        assert lockstep_wait(timing, clk, answer_s) == pytest.approx(shortened_s)
        assert lockstep_wait(timing, clk) == pytest.approx(2.0)   # answered: full wait again
        assert timing.lockstep_timeouts == 5 and timing.shortened_waits == 2


def test_lockstep_late_answer_ends_the_shortened_wait():
    """A command of an earlier step heard during a timed-out wait shows the FSW is alive, only
    slower than the wait: the next step waits the full timeout (before, a wait shorter than
    the FSW's answers never saw one in time again: the rest of the run without a command)."""
    clk = FakeClock()
    timing = StepTiming(1.0, None, 2.0, clock_ns=lambda: clk.now)
    lockstep_wait(timing, clk, 0.01)
    for _ in range(4):
        lockstep_wait(timing, clk)
    assert lockstep_wait(timing, clk) == pytest.approx(DEGRADED_WAIT_S)   # still silent
    assert lockstep_wait(timing, clk, heard=True) == pytest.approx(DEGRADED_WAIT_S)
    assert lockstep_wait(timing, clk) == pytest.approx(2.0)
    c = timing.lockstep_counts()
    assert (c["timeouts"], c["shortened_waits"], c["late_recoveries"]) == (7, 3, 1), c
    # a late answer before the wait shrank only resets the count of timeouts in a row
    for _ in range(2):
        lockstep_wait(timing, clk)
    lockstep_wait(timing, clk, heard=True)
    assert [lockstep_wait(timing, clk) for _ in range(3)] == pytest.approx([2.0] * 3)
    assert lockstep_wait(timing, clk) == pytest.approx(DEGRADED_WAIT_S)


def test_paced_waits_are_not_counted_as_lockstep():
    clk = FakeClock()
    timing = StepTiming(1.0, 10.0, 2.0, clock_ns=lambda: clk.now)
    timing.start(clk.now)
    timing.command_wait_ended(False, heard=True)
    assert timing.lockstep_counts()["timeouts"] == 0 and timing.lockstep_timeouts == 0


@pytest.mark.parametrize("speed, late_ms, stall", [(10.0, 40, False), (10.0, 60, True),
                                                    (1.0, 200, False), (1.0, 300, True)])
def test_a_step_later_than_half_its_period_is_the_plants_stall(speed, late_ms, stall):
    """At 10x (100 ms a step) a step 60 ms late leaves its command too little of its period:
    it is a stall of the plant's, re-anchored, so the next step is a whole period later (no
    burst); at 1 Hz the bound stays STALL_MIN_NS (250 ms)."""
    clk = FakeClock()
    timing = StepTiming(1.0, speed, 2.0, clock_ns=clk.clock)
    timing.pacer = Pacer(period_s=1.0, speed=speed, spin_ns=0, clock_ns=clk.clock,
                         sleep_s=clk.sleep)
    timing.pacer.start(clk.now)
    assert timing.wait_step(1) < 1_000_000
    clk.now += late_ms * 1_000_000 + timing.pacer.period_ns      # step 2 starts late_ms late
    late = timing.wait_step(2)
    assert abs(late - late_ms * 1_000_000) < 1_000_000
    assert (len(timing.stalls) == 1) is stall
    before = clk.now
    timing.wait_step(3)
    gap_ms = (clk.now - before) / 1e6
    period_ms = 1000.0 / speed
    # re-anchored: a whole period to step 3; not: what is left of the period after the lateness
    expect_ms = period_ms if stall else period_ms - late_ms
    assert abs(gap_ms - expect_ms) < 2.0, (gap_ms, expect_ms)


def test_the_plants_spin_is_1_ms_at_slow_paces_and_300_us_at_fast_ones():
    """spin_ns_for: a hundredth of the period, between 300 us and 1 ms (pacing.py: measured)."""
    from bench.loop.plant_node.pacing import SPIN_NS_DEFAULT, SPIN_NS_MAX, spin_ns_for

    assert spin_ns_for(1_000_000_000) == SPIN_NS_MAX == 1_000_000       # 1 Hz: 0.1 % of a core
    assert spin_ns_for(100_000_000) == 1_000_000                         # 10x: 1 %
    assert spin_ns_for(50_000_000) == 500_000                            # 20x
    assert spin_ns_for(16_666_667) == SPIN_NS_DEFAULT == 300_000         # the demo's 60x
    assert spin_ns_for(1_000_000) == 300_000                             # 1000x
    for speed, spin in ((1.0, 1_000_000), (60.0, 300_000)):
        timing = StepTiming(1.0, speed, 2.0, clock_ns=time.monotonic_ns)
        timing.start(time.monotonic_ns())
        assert timing.pacer.spin_ns == spin
