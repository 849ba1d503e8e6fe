"""protocols.secured.HoldingPen, the holding pen edt-fsw, the plant and the recorder share: its
edge cases, with a real protocols.receiver.Receiver counting the verdicts.

Each case is one a receiver meets on the bus and one a plausible slip in the pen would get
wrong: a PDU before its frame (loss, not a forgery, and the frame still judged later), a frame
whose PDU never comes (judged after a whole step, not at the first one), a forged candidate
next to the genuine one (the MAC, not the arrival order, picks), the 8-bit STEP wrapping
(the full step resolved, not its low bits), and a receive-queue overflow (loss, not forgery,
judged since the candidate arrived; a drop count compared for a change, so a wrapped
counter still reads as loss)."""
from __future__ import annotations

import pytest

from protocols.codec import Codec
from protocols.receiver import Receiver
from protocols.secoc import new_key
from protocols.secured import HoldingPen

B = dict(BX=20000.0, BY=1000.0, BZ=-20000.0, STATUS=0)


class Node:
    """One receiver with its pen; the plant's and edt-fsw's codecs share its key."""

    def __init__(self, drops=lambda: None, **pen_kw):
        key = new_key()
        self.plant, self.fsw, self.forger = Codec(key=key), Codec(key=key), Codec(key=new_key())
        self.codec = Codec(key=key)
        self.rx = Receiver(self.codec)
        self.dropped: list = []
        self.pen = HoldingPen(self.codec, drops, dropped=lambda _f, tag: self.dropped.append(tag),
                              **pen_kw)

    def tam(self, codec=None, bx: float = 20000.0, counter: int | None = None):
        extra = {} if counter is None else {"COUNTER": counter}
        return (codec or self.plant).encode("TAM_SC", **dict(B, BX=bx), **extra)

    def health(self, step: int):
        return self.fsw.encode("FSW_HEALTH", V_TILDE=0.1, NIS=1.0, DIVERGED=0, RESETS=0,
                               TAM_SC_MISSING=0, TAM_TET_MISSING=0, CONVERGED=1, STEP=step)

    def hold(self, msg, tag=None) -> None:
        self.pen.hold(self.codec.decode(msg), self.rx, tag)

    def pair(self, msg, step: int, reference: int | None = None, codec=None, admit=True):
        """Pair ``msg``'s PDU; a verified frame is admitted (``admit``: as the nodes do when
        it is plausible, which settles the candidates held before it) or left to the test."""
        pdu = (codec or self.plant).crypto_pdu(msg, step)
        ref = step if reference is None else reference
        match = self.pen.pair(self.codec.decode(pdu), lambda _f: ref, self.rx)
        if admit and match.frame is not None:
            self.pen.settle_earlier(match, self.rx)
        return match

    def verdicts(self) -> dict:
        """Rejects per frame and reason, and the frames counted lost (zeros left out)."""
        return {"rejected": self.rx.rejects_by_frame,
                "lost": {n: c for n, c in self.rx.lost_frames.items() if c}}


def test_a_pdu_before_its_frame_is_loss_and_the_frame_is_judged_later():
    """The PDU finds nothing held: unlinked, its frame counted lost (not bad_mac); it is not
    kept to verify a frame arriving after it, which is held and, never verified, is bad_mac
    once a whole step has passed."""
    node = Node(drops=lambda: 0)
    msg = node.tam()
    assert node.pair(msg, 5).frame is None
    assert node.pen.pairing.unlinked == {"TAM_SC": 1}
    assert node.verdicts() == {"rejected": {}, "lost": {"PLANT_AUTH": 1}}
    node.hold(msg, "late frame")
    node.pen.new_step(node.rx)
    assert node.pen.pairing.holding("TAM_SC") == 1          # not yet: a PDU may still come
    node.pen.new_step(node.rx)
    assert node.pen.pairing.holding("TAM_SC") == 0
    assert node.verdicts() == {"rejected": {"TAM_SC": {"bad_mac": 1}},
                               "lost": {"PLANT_AUTH": 1}}
    assert node.dropped == ["late frame"]
    assert node.pen.counts() == {"after_loss": {}, "timed_out": {},
                                 "verified": {}, "unlinked": {"TAM_SC": 1}}


def test_a_frame_without_its_pdu_for_a_whole_step():
    """The plant's frame is then bad_mac (the plant went on); edt-fsw's is lost (timed_out:
    it may have stopped between the two); neither before a whole step has passed; grace 0
    settles everything held at once (the end of a run, edt-fsw's own step)."""
    node = Node(drops=lambda: 0, names=("FSW_HEALTH",))
    health = node.health(3)
    node.pen.new_step(node.rx)
    node.hold(node.tam(), "tam")
    node.hold(health, "health")
    node.pen.new_step(node.rx)
    assert node.verdicts() == {"rejected": {}, "lost": {}}
    node.pen.new_step(node.rx)
    assert node.verdicts() == {"rejected": {"TAM_SC": {"bad_mac": 1}},
                               "lost": {"FSW_AUTH": 1}}
    assert node.pen.timed_out == {"FSW_HEALTH": 1} and node.pen.after_loss == {"FSW_HEALTH": 0}
    assert sorted(node.dropped) == ["health", "tam"]
    node.hold(node.tam(), "now")
    node.pen.new_step(node.rx, grace=0, names=("TAM_SC",))
    assert node.pen.pairing.holding("TAM_SC") == 0
    assert node.rx.rejects_by_frame["TAM_SC"] == {"bad_mac": 2}


def test_of_two_candidates_the_one_whose_mac_verifies_is_used():
    """A forged TAM_SC (valid CRC, the live counter) before and after the plant's own, and a
    forged PDU: the genuine one is verified wherever it stands; the one before it is bad_mac
    at once, the forged PDU (something held, none verified) is bad_mac, the one after it at
    the end of its step."""
    node = Node(drops=lambda: 0)
    genuine = node.tam(bx=21000.0)
    node.hold(node.tam(node.forger, bx=-40000.0, counter=1), "forged before")
    node.hold(genuine, "genuine")
    node.hold(node.tam(node.forger, bx=-42000.0, counter=2), "forged after")
    assert node.pair(genuine, 9, codec=node.forger).frame is None
    assert node.rx.rejects_by_frame == {"PLANT_AUTH": {"bad_mac": 1}}
    match = node.pair(genuine, 9)
    assert match.tag == "genuine" and match.step == 9
    assert match.frame.signals["BX"] == pytest.approx(21000.0)
    assert [t for _f, t in match.earlier] == ["forged before"]
    assert node.rx.rejects_by_frame == {"PLANT_AUTH": {"bad_mac": 1}, "TAM_SC": {"bad_mac": 1}}
    assert node.pen.pairing.holding("TAM_SC") == 1
    node.pen.new_step(node.rx)
    node.pen.new_step(node.rx)
    assert node.rx.rejects_by_frame == {"PLANT_AUTH": {"bad_mac": 1}, "TAM_SC": {"bad_mac": 2}}
    assert node.dropped == ["forged before", "forged after"]
    assert node.pen.counts()["verified"] == {"TAM_SC": 1}
    assert node.rx.lost_frames["PLANT_AUTH"] == 0


@pytest.mark.parametrize("step", [0, 127, 255, 256, 257, 511, 512, 70000])
def test_the_8_bit_step_is_resolved_to_the_full_step_across_its_wrap(step):
    """The PDU carries the step's low 8 bits; the MAC is over the full step, resolved as the
    nearest at or before the reference: verified from the step itself up to 255 steps ahead
    of it, and never from a reference 256 steps ahead (another step, whose MAC differs) or
    before it."""
    for ahead in (0, 1, 128, 255):
        node = Node()
        msg = node.tam()
        node.hold(msg)
        match = node.pair(msg, step, reference=step + ahead)
        assert match.frame is not None and match.step == step
    for ref in (step + 256, step - 1):
        node = Node()
        msg = node.tam()
        node.hold(msg)
        assert node.pair(msg, step, reference=ref).frame is None
        assert node.rx.rejects_by_frame == {"PLANT_AUTH": {"bad_mac": 1}}


def test_after_a_receive_queue_overflow_an_unverified_frame_is_loss_not_forgery():
    """A TAM_SC whose PDU the kernel dropped: left behind by the next verified one after an
    overflow it counts in after_loss, as unjudged_after_loss, and its PDU as lost; a PDU that
    then verifies nothing held is unjudged_after_loss, not bad_mac (its frame may be among the
    lost); once a step marks the drop count, forgery is forgery again."""
    drops = [0]
    node = Node(drops=lambda: drops[0])
    node.hold(node.tam(bx=1.0))                   # its PLANT_AUTH dropped by the kernel
    drops[0] = 4
    genuine = node.tam(bx=2.0)
    node.hold(genuine)
    assert node.pair(genuine, 3).frame is not None
    assert node.pen.after_loss == {"TAM_SC": 1}
    assert node.verdicts() == {"rejected": {"TAM_SC": {"unjudged_after_loss": 1}},
                               "lost": {"PLANT_AUTH": 1}}
    node.hold(node.tam(node.forger))
    assert node.pair(genuine, 3, codec=node.forger).frame is None     # verifies none held
    assert node.verdicts() == {"rejected": {"TAM_SC": {"unjudged_after_loss": 1},
                                            "PLANT_AUTH": {"unjudged_after_loss": 1}},
                               "lost": {"PLANT_AUTH": 1}}
    node.pen.new_step(node.rx)                     # the drop count marked at 4
    assert not node.pen.lossy()
    node.hold(node.tam(node.forger, counter=5))
    node.pen.new_step(node.rx)
    node.pen.new_step(node.rx)                     # both forged ones: a whole step unverified
    assert node.rx.rejects_by_frame["TAM_SC"] == {"unjudged_after_loss": 1, "bad_mac": 2}
    assert node.pen.after_loss == {"TAM_SC": 1} and node.rx.lost_frames["PLANT_AUTH"] == 1


def test_a_candidate_keeps_the_loss_since_its_arrival_across_a_step():
    """A candidate that arrived before an overflow and outlived the step that marked it is
    still judged lost (since_arrival, the plant's and the recorder's); edt-fsw's pen judges
    since the step only."""
    for since_arrival, verdict in ((True, {"rejected": {"FSW_HEALTH": {"unjudged_after_loss": 1}},
                                           "lost": {"FSW_AUTH": 1}}),
                                   (False, {"rejected": {"FSW_HEALTH": {"bad_mac": 1}},
                                            "lost": {}})):
        drops = [0]
        node = Node(drops=lambda: drops[0], since_arrival=since_arrival)
        node.pen.mark()
        node.hold(node.health(1))
        drops[0] = 1
        node.pen.mark()                             # a step after the overflow
        genuine = node.health(2)
        node.hold(genuine)
        assert node.pair(genuine, 2, codec=node.fsw).frame is not None
        assert node.verdicts() == verdict, since_arrival


def test_the_drop_count_is_compared_for_a_change_and_none_is_unknown():
    """A wrapped 32-bit drop counter (larger, then small) still reads as loss; an unknown
    count (None) never does; edt-fsw's pen before its first step reads a known count as loss
    (it cannot tell yet)."""
    drops = [2 ** 32 - 1]
    node = Node(drops=lambda: drops[0])
    drops[0] = 3
    assert node.pen.lossy() and node.pen.lost(2 ** 32 - 1)
    node.hold(node.tam())
    node.pen.new_step(node.rx, grace=0)
    assert node.pen.after_loss == {"TAM_SC": 1}
    assert node.rx.rejects_by_frame == {"TAM_SC": {"unjudged_after_loss": 1}}

    unknown = Node()
    unknown.hold(unknown.tam())
    unknown.pen.new_step(unknown.rx, grace=0)
    assert not unknown.pen.lossy()
    assert unknown.rx.rejects_by_frame == {"TAM_SC": {"bad_mac": 1}}

    fresh = Node(drops=lambda: 0, since_arrival=False)
    assert fresh.pen.lossy()
    fresh.pen.mark()
    assert not fresh.pen.lossy()


def test_a_flood_of_candidates_is_bounded_and_the_pushed_out_are_refused():
    node = Node(drops=lambda: 0, max_held=2)
    for i in range(5):
        node.hold(node.tam(node.forger, bx=float(i), counter=i), i)
    assert node.pen.pairing.holding("TAM_SC") == 2
    assert node.dropped == [0, 1, 2]
    assert node.rx.rejects_by_frame == {"TAM_SC": {"bad_mac": 3}}


def test_an_implausible_pair_is_refused_together():
    node = Node()
    msg = node.tam()
    node.hold(msg)
    match = node.pair(msg, 4, admit=False)
    pdu = node.codec.decode(node.plant.crypto_pdu(msg, 4))
    node.pen.refuse_pair(match.frame, pdu, node.rx, "a TAM_SC of step 4 at step 6")
    assert node.rx.rejects_by_frame == {"TAM_SC": {"implausible": 1},
                                        "PLANT_AUTH": {"implausible": 1}}
    assert node.rx.recent[-1] == \
        "rejected PLANT_AUTH: implausible (the PLANT_AUTH of a refused TAM_SC; STEP 4)"


def test_the_receive_paths_injected_parts_are_declared_protocols():
    """The Receiver is a HoldingPen's Verdicts, method for method, and the node's
    collaborators of the receive path are typing.Protocols the Receiver is annotated with."""
    import inspect
    import typing

    from protocols import receiver as rx
    from protocols import secured

    for name in ("refuse", "unjudged", "lose", "tick"):
        want = list(inspect.signature(getattr(secured.Verdicts, name)).parameters)
        got = list(inspect.signature(getattr(rx.Receiver, name)).parameters)
        assert got == want, name
    hints = typing.get_type_hints(rx.Receiver.__init__)
    for param, proto in (("freshness", rx.Freshness), ("check", rx.PlausibilityCheck),
                         ("defer", rx.Deferral), ("drops", rx.DropCount)):
        assert proto in typing.get_args(hints[param]), param
        assert typing.Protocol in proto.__mro__


def test_held_candidates_are_named_tuples():
    from protocols.codec import Codec
    from protocols.secoc import new_key
    from protocols.secured import Held, Pairing

    codec = Codec(key=new_key())
    frame = codec.decode(codec.encode("TAM_SC", BX=1.0, BY=2.0, BZ=3.0, STATUS=0))
    pairing = Pairing(codec, max_held=1)
    assert pairing.hold(frame, "a") == []
    (out,) = pairing.hold(frame, "b")
    assert isinstance(out, Held) and out.frame is frame and out.tag == "a"
    assert pairing.first_tag("TAM_SC") == "b"
