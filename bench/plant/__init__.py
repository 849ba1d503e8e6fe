"""The plant: orbit, environment, bare-tether electrodynamics, libration, deployment, sensors.

A pure core: no bus, clock, file or logger inside these modules, except at build time, never
in the loop: the ionosphere grid cache and ppigrf's IGRF coefficient file (the rule and its
test: docs/architecture.md, hil_tests/test_import_rules.py). The bus format's LSBs and ranges
are handed in by the shell (bench.wire_format). ``bench.plant.simulator`` is the public face.
"""
