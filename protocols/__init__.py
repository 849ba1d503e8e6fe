"""Wire formats and bus access for the bench CAN bus (the DBC is the single source of truth).

- ``edt.dbc``   the frames: IDs, layouts, scales, ranges, enums, cycle times
- ``e2e``       CRC-8 SAE-J1850 with the CAN ID as Data ID, rolling counters, counter check
- ``codec``     ``Codec``: encode/decode with cantools plus the E2E layer; ``Frame``, ``FrameError``
- ``receiver``  ``Receiver``: the exception-free receive path counting every reject by reason
- ``bus``       python-can bus options, precedence and defaults; ``open_bus -> (bus, why)``
- ``listen``    ``python -m protocols.listen``: a decoding peer printing JSON lines
- ``docgen``    ``python -m protocols.docgen > docs/protocol.md``

This package imports neither ``bench`` nor ``firmware_sim``.
"""
