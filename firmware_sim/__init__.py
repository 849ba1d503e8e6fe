"""The flight software: libration EKF and tether-current switch control law.

It knows only what the bus tells it: this package must never import :mod:`bench`.
"""
import jitcache

jitcache.configure()     # before any compiled module: numba's cache keyed by the sources
