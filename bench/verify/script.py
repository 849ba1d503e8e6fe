"""The campaign's scripted node: ground commands, forged and replayed frames, at given steps.

A supervisor observer (:class:`bench.loop.supervisor.Supervisor`'s ``observers``): once the
recorder listens it opens two bus connections of its own, one for a
:class:`bench.loop.ground.node.GroundNode` (the bench's GND node: genuine ``GND_CMD``
frames with the run's key, stamped with the step it heard, one per step) and one for the
attacker, and runs the session's :class:`Event` list in a thread, each at the first
``SIM_TIME`` of its step or later:

``ground``
    A genuine ground command (``EDT_GND_OVR``, ``EDT_MODE``, ...) through the GND node; the
    frame it sent is kept (``replay_ground`` sends it again).
``forged_ground``
    ``GND_CMD`` with the given parameter and value, the right step, and a MAC of another key.
``replay_ground``
    The genuine frame of an earlier ``ground`` event, byte for byte.
``forged_clock``
    A ``SIM_TIME`` of a step far ahead (``ahead`` steps, with a consistent time) and its
    ``PLANT_AUTH`` made with another key, right after the genuine ``SIM_TIME``.
``replay_clock``
    The genuine ``SIM_TIME`` and ``PLANT_AUTH`` of step ``of_step``, captured from the bus,
    sent again.

``count`` repeats an attack on that many consecutive steps. What was sent, and at which
step, goes to ``verify_script.json`` in the run folder: the measures read it there.
"""
from __future__ import annotations

import json
import threading
from dataclasses import asdict, dataclass, field

from protocols.ground_cmd import BY_ID

POLL_S = 0.002
SCRIPT_FILE = "verify_script.json"


@dataclass
class Event:
    """One scripted action (see the module docstring)."""

    step: int
    kind: str
    param: str = ""
    value: float = 0.0
    count: int = 1
    ahead: int = 1000
    of_step: int = 5
    tag: str = ""
    sent_steps: list = field(default_factory=list)   # filled in: steps it went out in


class ScriptNode:
    """Runs a list of :class:`Event` against the running session (module docstring)."""

    def __init__(self, events: list[Event], log=None):
        self.events = sorted(events, key=lambda e: e.step)
        self.log = log or (lambda m: None)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.captured_clock: dict[int, list] = {}    # step -> [SIM_TIME msg, PLANT_AUTH msg]
        self.genuine: dict[str, object] = {}         # tag -> the GND_CMD frame sent
        self.errors: list[str] = []

    # ---- observer protocol ------------------------------------------------------------------
    def start(self, sup, recorder) -> None:
        from protocols.bus import open_bus
        from protocols.codec import Codec
        from protocols.secoc import new_key

        from bench.loop.ground.node import GroundNode, initial_parameters

        self.out = sup.out
        self.recorder = recorder
        self.codec = Codec(key=sup.key)
        self.forger = Codec(key=new_key())
        node_bus, _ = open_bus(dict(sup.bus_cfg))
        self.bus, _ = open_bus(dict(sup.bus_cfg))
        self.node = GroundNode(node_bus, Codec(key=sup.key), initial_parameters(sup.cfg),
                               self.log, step_s=sup.cfg["run"]["step_s"])
        send = node_bus.send
        self._last_gnd = None

        def keep(msg, *a, **kw):            # the genuine frame, for replay_ground
            self._last_gnd = msg
            return send(msg, *a, **kw)
        node_bus.send = keep
        self.sim_id = self.codec.frame_id("SIM_TIME")
        self.pdu_id = self.codec.frame_id(self.codec.secured_by("SIM_TIME"))
        self._thread = threading.Thread(target=self._loop, name="verify-script", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for closer in (self.node.close, self.bus.shutdown):
            try:
                closer()
            except Exception:  # noqa: BLE001
                pass
        (self.out / SCRIPT_FILE).write_text(json.dumps(
            {"events": [asdict(e) for e in self.events], "errors": self.errors,
             "gnd_node": self.node.stats()}, indent=2) + "\n")

    # ---- the loop ---------------------------------------------------------------------------
    def _loop(self) -> None:
        step, pending = -1, list(self.events)
        last_sim = None
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=POLL_S)
            if msg is not None and not msg.is_extended_id:
                if msg.arbitration_id == self.sim_id:
                    last_sim = msg
                    k = self._step_of(msg)
                    if k is not None and k > step:
                        step = k
                        self._on_step(step, pending)
                elif msg.arbitration_id == self.pdu_id and last_sim is not None:
                    k = self._step_of(last_sim)
                    if k is not None and k not in self.captured_clock and self._wants(k):
                        self.captured_clock[k] = [last_sim, msg]
            try:
                self.node.service(max(step, 0))
            except Exception as exc:  # noqa: BLE001 - keep scripting; the measures see it
                self.errors.append(f"ground node: {exc}")

    def _wants(self, k: int) -> bool:
        return any(e.kind == "replay_clock" and e.of_step == k for e in self.events)

    def _step_of(self, msg) -> int | None:
        try:
            return int(self.codec.decode(msg).signals["STEP"])
        except Exception:  # noqa: BLE001 - a frame that does not decode is not ours to judge
            return None

    def _on_step(self, step: int, pending: list) -> None:
        for e in list(pending):
            if e.step > step:
                break
            done = self._fire(e, step)
            if done:
                pending.remove(e)

    def _fire(self, e: Event, step: int) -> bool:
        """One step's part of event ``e``; True when the event is complete."""
        try:
            if e.kind == "ground":
                if not e.sent_steps:
                    e.sent_steps.append(-1)              # queued; the step when relayed
                    self.node.submit(e.param, e.value, done=lambda ok, v: None,
                                     relayed=lambda ev=e: self._relayed(ev))
                return True
            if e.kind == "forged_ground":
                p = BY_ID[e.param]
                self.bus.send(self.forger.encode("GND_CMD", PARAM=p.code, VALUE=e.value,
                                                 STEP=step % 256))
            elif e.kind == "replay_ground":
                frame = self.genuine.get(e.tag)
                if frame is None:
                    self.errors.append(f"replay_ground: no genuine frame {e.tag!r} to replay")
                    return True
                self.bus.send(frame)
            elif e.kind == "forged_clock":
                k = step + e.ahead
                msg = self.forger.encode("SIM_TIME", SIM_TIME_MS=k * 1000, STEP=k % 65536)
                self.bus.send(msg)
                self.bus.send(self.forger.crypto_pdu(msg, k))
            elif e.kind == "replay_clock":
                pair = self.captured_clock.get(e.of_step)
                if pair is None:
                    self.errors.append(f"replay_clock: step {e.of_step} was not captured")
                    return True
                for m in pair:
                    self.bus.send(m)
            else:
                self.errors.append(f"unknown event kind {e.kind!r}")
                return True
        except Exception as exc:  # noqa: BLE001
            self.errors.append(f"{e.kind} at step {step}: {exc}")
            return True
        e.sent_steps.append(step)
        return len(e.sent_steps) >= e.count

    def _relayed(self, e: Event) -> None:
        # called by GroundNode.service right after it sent the frame and set _last_step, the
        # step it stamped the frame with (8 bits of it are in the frame's STEP)
        e.sent_steps[:] = [self.node._last_step]
        if e.tag:
            self.genuine[e.tag] = self._last_gnd

