"""The one angle wrap of the project: an angle (or an array of them) to [-pi, pi).

:func:`wrap_pi` is plain arithmetic, so it serves floats and numpy arrays alike (the summary,
the Rerun view, the studies, the fault observers), and numba compiles the same function for
the flight algorithms (``firmware_sim.acquisition.wrap_pi = njit(cache=True)(wrap_pi)``, used
by :mod:`firmware_sim.step`). This module imports no numba, so that the bench's commands that
only wrap an angle do not pay for it. The C flight software's ``fsw_wrap_pi`` (``firmware_sim/c``) is
the same formula. It lives in ``firmware_sim``, the lowest room that both the flight software
and the bench import (the flight software may not import ``bench``).

Python's ``%`` (and numba's, which follows it) takes the divisor's sign, so the result is in
[-pi, pi) for any finite input; NaN stays NaN.
"""
from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap_pi(a):
    """Angle(s) ``a`` [rad] wrapped to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi
