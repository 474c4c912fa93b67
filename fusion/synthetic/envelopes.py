"""Smooth blending functions: every transition of the synthetic motion goes through these.

The accelerometer truth is the *second* derivative of positions built from these ramps, so the
ramps must be at least C²; the septic smoothstep used here is C³ (jerk continuous too), and its
integral is a closed-form polynomial so that position follows analytically from a ramped
velocity.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fusion.rotations import FloatArray

__all__ = ["ramp", "ramp_integral", "window"]


def ramp(u: ArrayLike) -> FloatArray:
    """Septic smoothstep: 0 for u ≤ 0, 1 for u ≥ 1, first three derivatives zero at both ends."""
    x = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return x**4 * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x)))


def ramp_integral(u: ArrayLike) -> FloatArray:
    """∫₀ᵘ ramp(s) ds, continued linearly (slope 1) beyond u = 1; equals 1/2 at u = 1."""
    u = np.asarray(u, dtype=np.float64)
    x = np.clip(u, 0.0, 1.0)
    inside = x**5 * (7.0 + x * (-14.0 + x * (10.0 - 2.5 * x)))
    return inside + np.maximum(u - 1.0, 0.0)


def window(t: ArrayLike, t_on: float, rise_s: float, t_off: float, fall_s: float) -> FloatArray:
    """0 → 1 over [t_on, t_on + rise_s], 1 → 0 over [t_off, t_off + fall_s]."""
    t = np.asarray(t, dtype=np.float64)
    return ramp((t - t_on) / rise_s) * (1.0 - ramp((t - t_off) / fall_s))
