"""stream-demo without a bus: its synthetic field and its refusals (fast, no second process)."""
from __future__ import annotations

import math

import pytest

from bench.cli import main
from bench.commands.stream_demo import FIELD_NT, PERIOD_CYCLES, synthetic_field_nt


def test_synthetic_field_turns_and_keeps_its_magnitude_in_the_plane():
    sc0, tet0 = synthetic_field_nt(0)
    sc_q, _ = synthetic_field_nt(int(PERIOD_CYCLES / 4))
    assert sc0[:2] == pytest.approx((FIELD_NT, 0.0))
    assert sc_q[:2] == pytest.approx((0.0, FIELD_NT), abs=1e-6)
    # The tether TAM sees the same field rotated about z: same magnitude, 20 deg apart.
    assert math.hypot(*tet0[:2]) == pytest.approx(math.hypot(*sc0[:2]))
    assert math.degrees(math.atan2(tet0[1], tet0[0])) == pytest.approx(20.0)
    for cycle in range(int(PERIOD_CYCLES) * 3):  # always inside the TAM range of the DBC
        assert all(abs(v) <= 65534 for v in synthetic_field_nt(cycle)[0])


@pytest.mark.parametrize("argv, text", [
    (["stream-demo", "-i", "virtual"], "virtual interface cannot reach a second process"),
    (["stream-demo", "--rate", "0"], "--rate must be a positive"),
    (["stream-demo", "--count", "0"], "--count must be at least 1"),
    (["stream-demo", "-i", "socketcan", "-c", "vcan-none"], "ip link add dev vcan-none"),
])
def test_bad_input_is_a_clear_error(argv, text, capsys):
    assert main(argv) == 2
    assert text in capsys.readouterr().err


def test_help_teaches(capsys):
    with pytest.raises(SystemExit):
        main(["stream-demo", "--help"])
    text = capsys.readouterr().out
    assert "SYNTHETIC" in text and "--rate" in text and "examples:" in text and "vcan0" in text


def test_in_flight_matching_survives_a_lag_beyond_the_counter_wrap():
    from bench.commands.stream_demo import InFlight

    fl = InFlight(["TAM_SC"])
    for i in range(40):                     # 40 sends, counters 0..15, 0..15, 0..7
        fl.sent("TAM_SC", i % 16, float(i), (i,))
    # The decoder, 2.5 wraps behind, sees the first frame (counter 0): it is send 0, not 16/32.
    assert fl.match("TAM_SC", 0) == (0.0, (0,))
    # Frames 1 and 2 were lost; counter 3 is send 3.
    assert fl.match("TAM_SC", 3) == (3.0, (3,))
    assert fl.match("TAM_SC", 4) == (4.0, (4,))
    fl.sent("TAM_SC", 8, 40.0, (40,))
    fl.unsend("TAM_SC")                      # a failed send is not in flight
    for i in range(5, 40):
        assert fl.match("TAM_SC", i % 16) == (float(i), (i,))
    assert fl.match("TAM_SC", 8) == (None, None)
