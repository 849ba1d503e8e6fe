"""What the plant heard from the flight software while it waited for the answer to step 0.

A start-up that fails must say why (docs/icd.md, "Start-up"): the flight software's answers
were refused for their MAC (the wrong key, or a MAC computed over the wrong bytes), they
answered the wrong step, they were not decodable (CRC, length), only its optional frames came,
or nothing came at all (another bus or channel, or the flight software is not running).
:class:`StartupHearing` looks at every frame under a flight-software ID that reaches the plant
during the handshake, before the receiver judges it, and :meth:`StartupHearing.failure` turns
what it saw into the start-up error of ``plant_stats.json`` (the summary's
``startup_error``).
"""
from __future__ import annotations

from protocols.dbc import FrameError

#: The frames a flight software sends (edt.dbc's transmitter FSW).
FSW_FRAMES = ("EDT_SWITCH_CMD", "FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_PARAMS", "FSW_HEALTH",
              "FSW_AUTH")


class StartupHearing:
    """Counts of what came from the flight software before its first accepted answer.

    Parameters
    ----------
    codec : protocols.codec.Codec
        With the run's key (it tells a wrong key from a wrong step).
    """

    def __init__(self, codec):
        self.codec = codec
        self.cmd_id = codec.frame_id("EDT_SWITCH_CMD")
        self.fsw_ids = {codec.frame_id(n): n for n in FSW_FRAMES}
        self.answers = 0          # EDT_SWITCH_CMD frames that decoded
        self.undecodable = 0      # EDT_SWITCH_CMD frames with a bad CRC or length
        self.bad_mac = 0          # answers to step 0 whose MAC fails with the run's key
        self.wrong_step: dict[int, int] = {}   # STEP -> answers signed for a step not emitted
        self.other: dict[str, int] = {}        # the optional frames heard

    def heard(self, msg) -> None:
        """One frame received during the handshake (any ID; only the flight software's count)."""
        name = self.fsw_ids.get(msg.arbitration_id)
        if name is None or msg.is_extended_id:
            return
        if msg.arbitration_id != self.cmd_id:
            self.other[name] = self.other.get(name, 0) + 1
            return
        try:
            frame = self.codec.decode(msg)
        except FrameError:
            self.undecodable += 1
            return
        self.answers += 1
        step = int(frame.signals.get("STEP", 0))
        if step == 0 and self.codec.verify(frame, 0):
            return                                   # an authentic answer to step 0
        if step != 0 and (self.codec.verify(frame, step) or self.codec.verify(frame, 0)):
            self.wrong_step[step] = self.wrong_step.get(step, 0) + 1
        else:
            self.bad_mac += 1

    def failure(self, timeout_s: float) -> str:
        """The start-up error: no authenticated answer to step 0 within ``timeout_s``, and
        what was heard instead."""
        head = f"the flight software did not answer step 0 within {timeout_s:g} s: "
        parts = []
        if self.bad_mac:
            parts.append(f"{self.bad_mac} EDT_SWITCH_CMD refused for a bad MAC (check the key: "
                         f"the flight software must sign with the run's key file, EDT_KEY_FILE; "
                         f"docs/icd.md, SecOC MAC)")
        if self.wrong_step:
            steps = ", ".join(f"{s}" for s in sorted(self.wrong_step)[:5])
            parts.append(f"{sum(self.wrong_step.values())} EDT_SWITCH_CMD refused for the wrong "
                         f"step (STEP {steps}; an answer must carry the STEP of the SIM_TIME it "
                         f"answers, here 0)")
        if self.undecodable:
            parts.append(f"{self.undecodable} EDT_SWITCH_CMD refused as undecodable (CRC or "
                         f"length; docs/icd.md, E2E)")
        if not parts and self.other:
            heard = ", ".join(f"{n} x{c}" for n, c in self.other.items())
            parts.append(f"heard {heard} but no EDT_SWITCH_CMD (the switch command is "
                         f"mandatory)")
        elif not parts and self.answers:
            parts.append(f"{self.answers} EDT_SWITCH_CMD heard but refused (see the plant's "
                         f"receiver rejects)")
        if not parts:
            parts.append("nothing heard from it at all (is it running, on the same bus and "
                         "channel? A flight software holding another key refuses every "
                         "SIM_TIME, as it must, and never answers: check the key too)")
        return head + "; ".join(parts)

    def counts(self) -> dict:
        """For ``plant_stats.json``."""
        return {"answers": self.answers, "bad_mac": self.bad_mac,
                "wrong_step": {str(k): v for k, v in self.wrong_step.items()},
                "undecodable": self.undecodable, "other_frames": dict(self.other)}
