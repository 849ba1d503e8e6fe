"""The plant's receive path for the flight software's frames, wired as
bench.loop.plant_node.process wires it (PlantChecks, EstimateAuth, Receiver), for the tests that
feed it frames by hand (test_fsw_params, test_protocol_secured)."""
from __future__ import annotations

from bench.loop.plant_node.checks import EstimateAuth, PlantChecks
from bench.loop.plant_node.records import StepRecords
from protocols.codec import Codec
from protocols.receiver import Receiver


def plant_receive_path(key: bytes):
    """(checks, auth, rx, feed, taken) of a plant with ``key``: ``feed(msg)`` receives one
    frame as the plant does (an accepted EDT_SWITCH_CMD is a command of its step), and
    ``taken`` lists (name, step, signals) of every frame it accepted."""
    codec = Codec(key=key)
    checks = PlantChecks(codec, StepRecords(10, 100.0))
    auth = EstimateAuth(codec, checks)
    rx = Receiver(codec, check=auth.check, defer=auth.defer, freshness=checks.freshness)
    taken = []

    def feed(msg):
        frame = auth.receive(msg, rx)
        if frame is not None:
            step = checks.accepted(frame)
            if frame.name == "EDT_SWITCH_CMD":
                checks.command(step)
            taken.append((frame.name, step, frame.signals))
    return checks, auth, rx, feed, taken
