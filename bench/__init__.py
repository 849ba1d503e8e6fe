"""Micro-EDOARD HIL bench: the plant simulator, orchestration and visualisation.

The flight software lives in :mod:`firmware_sim` and never imports this package; the two
meet only on the CAN bus, through the frames defined in :mod:`protocols`.
"""
import jitcache

jitcache.configure()     # before any compiled module: numba's cache keyed by the sources
