"""Why a received frame was rejected: the reasons, in the order the receiver checks, and their
text (the receive path, :mod:`protocols.receiver`, counts every reject under one of them;
``docs/protocol.md``'s reject table is generated from :data:`REASON_TEXT`).

Importable from :mod:`protocols.codec` too, where the decode reasons are raised.
"""
from __future__ import annotations

__all__ = ["DECODE_REASONS", "COUNTER_REASONS", "REJECT_REASONS", "REASON_TEXT", "UNJUDGED"]

#: Why a received frame was rejected, in the order the receiver checks (protocols.receiver).
DECODE_REASONS = ("remote_or_error_frame", "extended_id", "unknown_id", "bad_dlc", "bad_crc",
                  "out_of_range")
COUNTER_REASONS = ("counter_repeat", "counter_jump")
#: ``decode_error`` counts an unexpected exception inside decoding (a bug; should stay 0).
#: Not a verdict on the frame: this node lost frames around it (protocols.secured).
UNJUDGED = "unjudged_after_loss"
REJECT_REASONS = ("foreign",) + DECODE_REASONS + ("bad_mac", "implausible") + \
    COUNTER_REASONS + ("decode_error", UNJUDGED)

REASON_TEXT = {
    "foreign": "under an ID this node produces, but not sent by it (another node sent it)",
    "remote_or_error_frame": "a remote (RTR) or error frame; the bench bus carries data frames only",
    "extended_id": "a 29-bit extended ID; the bench bus uses 11-bit standard IDs",
    "unknown_id": "an ID that is not in edt.dbc",
    "bad_dlc": "a DLC or payload length other than 8, or a CAN FD frame",
    "bad_crc": "the CRC in byte 7 does not match ID + bytes 0..6",
    "out_of_range": "a signal outside its DBC range or an enum value without a label",
    "bad_mac": "an authenticated frame whose MAC does not match (forged, altered, replayed "
               "under another step, or no key to check it); a secured frame that no "
               "cryptographic PDU verified, or a PDU that verifies no frame held",
    "implausible": "not what the receiver can expect now: a SIM_TIME that is not the next "
                   "step, an answer to a step not emitted or answered already, a frame more "
                   "often than once per cycle",
    "counter_repeat": "the same counter as the last accepted frame of that ID (a repeat)",
    "counter_jump": "a counter more than the tolerated gap ahead (stale or out of order)",
    "decode_error": "an unexpected exception while decoding (a bug: please report)",
    UNJUDGED: "not judged: this node's receive queue overflowed around it, so the PDU that "
              "would verify it, or the frames its plausibility rests on, may be among the "
              "lost (not used, and not counted as forged or implausible)",
}
