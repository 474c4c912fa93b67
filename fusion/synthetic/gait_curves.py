"""Normative joint-angle curves over one gait cycle, as smooth periodic Fourier series.

The phase is the fraction of the gait cycle of the leg concerned, 0 at its heel strike (toe
off at ≈ 0.6). Angles are in degrees in the clinical convention of
:data:`fusion.conventions.JOINT_ANGLE_NAMES` (positive = flexion / dorsiflexion, adduction /
inversion, internal rotation).

Sources (typical adult values at natural cadence; the knots below are read off the published
mean curves to ≈ 1°, then fitted with six harmonics so the motion is C^∞ in phase):

- sagittal hip, knee and ankle: D. A. Winter, *Biomechanics and Motor Control of Human
  Movement*, 4th ed., Wiley 2009 (normative gait data), cross-checked with the key values of
  J. Perry & J. M. Burnfield, *Gait Analysis: Normal and Pathological Function*, 2nd ed., 2010
  (hip 30° flexion at initial contact, ≈10° extension at terminal stance, ≈35° in mid swing;
  knee ≈ 15–20° loading flexion and ≈ 60° peak swing flexion; ankle ≈ 5° plantarflexion in
  loading, ≈ 10° dorsiflexion in terminal stance, ≈ 15–20° plantarflexion at toe off);
- frontal / transverse components and pelvis: first/second-harmonic approximations of the
  shapes and ranges in M. P. Kadaba, H. K. Ramakrishnan, M. E. Wootten, *J. Orthop. Res.* 8
  (1990) 383–392 and Perry & Burnfield (pelvic rotation ≈ ±4°, obliquity ≈ ±4°, tilt ≈ ±2°).
"""

from __future__ import annotations

from functools import cache
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from fusion.rotations import FloatArray

__all__ = ["HARMONICS", "joint_curves", "pelvis_curves", "sagittal_knots"]

#: Harmonics of the sagittal fits (residual at the knots ≤ 0.9°).
HARMONICS: Final = 6

# Sagittal knots every 5 % of the cycle (0 … 95 %), degrees.
_SAGITTAL_KNOTS: Final[dict[str, tuple[float, ...]]] = {
    "hip": (30, 29, 27, 24, 20, 15.5, 11, 6.5, 2, -3,
            -8, -9.5, -6, 1, 10, 18.5, 26, 31, 33, 32),
    "knee": (5, 11, 16.5, 18.5, 17, 13.5, 10, 7, 5.5, 6,
             9, 18, 33, 48, 59, 62, 56, 42, 24, 10),
    "ankle": (0, -4.5, -3, 0.5, 3.5, 5.5, 7, 8.5, 9.5, 10,
              7.5, 0, -12, -16, -11, -5, -1.5, 0.5, 1, 0.5),
}

# Frontal / transverse components: (mean, [(harmonic, amplitude °, phase of the peak)]).
_Component = tuple[float, tuple[tuple[int, float, float], ...]]
_OFF_SAGITTAL: Final[dict[str, tuple[_Component, _Component]]] = {
    # hip: ≈ 7° adduction in loading response, ≈ 5° abduction in swing; ±4° rotation
    "hip": ((1.0, ((1, 6.0, 0.18), (2, 1.0, 0.18))), (0.0, ((1, 4.0, 0.40),))),
    # knee: small varus in swing (partly flexion cross-talk); tibial internal rotation
    "knee": ((1.0, ((1, 2.5, 0.72),)), (1.0, ((1, 5.0, 0.25),))),
    # ankle/foot: eversion in early stance, inversion at push-off; foot rotation
    "ankle": ((0.0, ((1, 4.0, 0.60),)), (0.0, ((1, 3.0, 0.60),))),
}

# Pelvis (right-leg phase): anterior tilt (double frequency, max in terminal stance),
# obliquity (right side up, max in right loading response), rotation (right side forward,
# max at right heel strike).
_PELVIS: Final[tuple[_Component, _Component, _Component]] = (
    (0.0, ((2, 2.0, 0.40),)),
    (0.0, ((1, 4.0, 0.15),)),
    (0.0, ((1, 4.0, 0.00),)),
)


def _design(phase: FloatArray, n: int) -> FloatArray:
    w = 2.0 * np.pi * phase[..., None] * np.arange(1, n + 1)
    return np.concatenate([np.ones((*phase.shape, 1)), np.cos(w), np.sin(w)], axis=-1)


@cache
def _sagittal_coefficients(kind: str) -> FloatArray:
    knots = np.asarray(_SAGITTAL_KNOTS[kind], dtype=np.float64)
    phase = np.arange(knots.size) / knots.size
    coef, *_ = np.linalg.lstsq(_design(phase, HARMONICS), knots, rcond=None)
    return np.asarray(coef, dtype=np.float64)


def sagittal_knots(kind: str) -> tuple[FloatArray, FloatArray]:
    """The tabulated (phase, angle °) knots of a sagittal curve: for plots and tests."""
    knots = np.asarray(_SAGITTAL_KNOTS[kind], dtype=np.float64)
    return np.arange(knots.size) / knots.size, knots


def _series(component: _Component, phase: FloatArray) -> FloatArray:
    mean, terms = component
    out = np.full(phase.shape, mean)
    for k, amp, peak in terms:
        out += amp * np.cos(2.0 * np.pi * k * (phase - peak))
    return out


def joint_curves(kind: str, phase: ArrayLike) -> FloatArray:
    """Steady-gait (flexion, adduction, internal rotation) in degrees, shape (..., 3).

    ``kind`` is "hip", "knee" or "ankle"; ``phase`` is the leg's cycle fraction (periodic).
    """
    ph = np.asarray(phase, dtype=np.float64)
    flex = _design(ph, HARMONICS) @ _sagittal_coefficients(kind)
    add_c, rot_c = _OFF_SAGITTAL[kind]
    return np.stack([flex, _series(add_c, ph), _series(rot_c, ph)], axis=-1)


def pelvis_curves(phase_right: ArrayLike) -> FloatArray:
    """Pelvis (anterior tilt, obliquity right-up, rotation right-forward), degrees, (..., 3)."""
    ph = np.asarray(phase_right, dtype=np.float64)
    return np.stack([_series(c, ph) for c in _PELVIS], axis=-1)
