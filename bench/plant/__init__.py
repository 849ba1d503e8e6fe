"""The plant: orbit, environment, bare-tether electrodynamics, libration, deployment, sensors.

A pure core: no bus, clock, file or logger inside these modules (the ionosphere grid cache is
the one file the environment touches, at build time, never in the loop).
"""
