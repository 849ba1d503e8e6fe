"""Wire formats and bus access for the bench CAN bus (the DBC is the single source of truth).

- ``edt.dbc``   the frames: IDs, layouts, scales, ranges, enums, cycle times, transmitters
- ``dbc``       the DBC as the codec sees it: ``FrameSpec``, ``SignalSpec``, ``Frame``, ``FrameError``
- ``e2e``       CRC-8 SAE-J1850 with the CAN ID as Data ID, rolling counters, counter check
- ``secoc``     authenticated frames: truncated HMAC-SHA256 over ID, payload, freshness; key files
- ``codec``     ``Codec``: encode/decode with cantools plus the E2E layer and the MACs
- ``plausibility``  ``StepClock``: is this SIM_TIME the plant's next step?
- ``receiver``  ``Receiver``: the exception-free receive path (foreign, decode, MAC, plausibility,
  counter) counting every reject by reason
- ``bus``       python-can bus options, precedence and defaults; ``open_bus -> (bus, why)``
- ``udp_host``  the host-only bus (python-can interface ``udp_host``)
- ``listen``    ``python -m protocols.listen``: a decoding peer printing JSON lines
- ``docgen``    ``python -m protocols.docgen > docs/protocol.md``

This package imports neither ``bench`` nor ``firmware_sim``.
"""
