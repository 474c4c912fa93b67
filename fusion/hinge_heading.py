"""Relative heading from the hinge, not the room: full 3D knee angles under a disturbed field.

The mathematics follows Laidig, Schauer & Seel 2017 ("Exploiting kinematic constraints to
compensate magnetometer disturbances when calculating joint angles of approximate hinge
joints", Current Directions in Biomedical Engineering 3(2)); the code is this project's own.

A hinge with axis ``j1`` in the proximal (thigh) sensor frame and ``j2`` in the distal
(shank) sensor frame (:func:`fusion.joint_axis.identify_hinge_axes`) satisfies, in the earth
frame, ``R1(t)·j1 = R2(t)·j2``. The inclinations of ``R1``/``R2`` come from gravity and are
trusted; their headings come from the magnetometer (or drift with the gyro, 6-axis), so the
distal orientation is wrong by an unknown rotation ``Rz(δ)`` about the vertical. With the
horizontal parts of ``a = R1·j1`` and ``b = R2·j2`` written as complex numbers, the
least-squares offset over a window,

    δ = argmin Σ_k |a_k − e^{iδ}·b_k|²   ⇒   δ = arg Σ_k a_k·conj(b_k),

weights every sample by ``|a_k|·|b_k|``: how horizontal the two axes are (a vertical axis
says nothing about heading). The constraint holds at every instant, moving or not, so δ is
observable whenever the axis is not vertical; motion is needed only to identify the axes.

- **Window**: a centred triangular window (``window_s``, a few seconds, several strides), so
  δ follows a slowly turning disturbed field or gyro drift while the physiological knee
  rotation of one stride (a few degrees, periodic) is averaged out of δ and survives in the
  corrected angles.
- **Outliers**: a second pass with Tukey's biweight on each sample's own offset, residuals
  beyond ``outlier_deg`` from the first pass ignored (impacts, a knee far off its hinge).
  The second pass smooths the residual of the first (each sample de-rotated by it), so a
  turning δ is not biased where the weights bunch within a stride (Tukey's "twicing").
- **Little information**: where a window's mean weight is below ``min_weight`` (axes near
  vertical, invalid data), δ is interpolated from the neighbouring confident windows.
- **Signs**: flipping either axis adds 180° to every sample's offset; the still period's
  offset, subtracted (below), takes it out again, so the signs do not matter. Without a
  still period the half-turn nearer to the input heading (δ within ±90°) is taken.
- **Zero**: δ is taken relative to its value over the upright still period, where the chain
  alignment (:func:`fusion.chain.align_chain`) already trusts the field. So the method
  corrects what changes *after* calibration, and a constant axis misfit costs nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fusion.chain import ChainAlignment, joint_angles, segment_orientations
from fusion.conventions import JOINTS, KNEE_CHAINS
from fusion.rotations import FloatArray, quat_about_z, quat_multiply, wrap_angle

__all__ = [
    "DEFAULT_WINDOW_S",
    "DEVIATION_FLAG_DEG",
    "HingeHeading",
    "HingeHeadingTracker",
    "apply_heading_offset",
    "constraint_knee_angles",
    "hinge_heading_deviation_deg",
    "hinge_heading_offset",
]

#: Window (s) of the heading-offset estimate: long enough to average the knee's rotation
#: within a stride (≈ 1 s), short enough to follow a field that turns as the leg passes an
#: object. Recommended 2–8 s.
DEFAULT_WINDOW_S: Final = 4.0
#: Per-sample offsets this far (deg) from the window's first estimate are ignored.
DEFAULT_OUTLIER_DEG: Final = 20.0
#: A window whose mean weight (product of the axes' horizontal lengths) is below this has
#: too little heading information: its δ is interpolated from its neighbours.
DEFAULT_MIN_WEIGHT: Final = 0.1

#: A knee whose :func:`hinge_heading_deviation_deg` exceeds this (deg) is flagged on the
#: page: 3.5× the undisturbed clean walk's worst (1.4°), below a 12 µT field's (6–8°). On
#: the paper-hardware profile saturated swings alone reach 4–7°, and are flagged too.
DEVIATION_FLAG_DEG: Final = 5.0



@dataclass(frozen=True)
class HingeHeading:
    """The distal segment's heading offset ``δ(t)`` (rad, about the earth vertical, to be
    applied as ``Rz(δ) ⊗ q_distal``) and the per-window mean weight it rests on (0–1)."""

    offset_rad: FloatArray
    weight: FloatArray
    #: δ over the still period before it was subtracted (rad; 0 without a still period)
    still_offset_rad: float
    #: share of samples whose δ was interpolated (too little heading information)
    interpolated_share: float


def _window_sum(x: NDArray[Any], half: int) -> NDArray[Any]:
    """Centred moving sum over ``2·half + 1`` samples (truncated at the ends), 1-D."""
    c = np.cumsum(x)
    n = x.size
    e = np.concatenate([np.zeros(half + 1, dtype=c.dtype), c, np.full(half, c[-1])])
    return np.asarray(e[2 * half + 1:2 * half + 1 + n] - e[:n])


def _triangular_sum(x: NDArray[Any], half: int) -> NDArray[Any]:
    """Two boxcars of half the length: a triangular window of ≈ ``2·half`` samples' base."""
    h = max(half // 2, 1)
    return _window_sum(_window_sum(x, h), h)


def _horizontal(q: FloatArray, j: FloatArray) -> NDArray[np.complex128]:
    """The earth-horizontal part of ``R(q)·j`` as ``x + iy`` (first two DCM rows; cheaper
    than rotating the full vector)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    ex = ((1.0 - 2.0 * (y * y + z * z)) * j[0] + 2.0 * (x * y - w * z) * j[1]
          + 2.0 * (x * z + w * y) * j[2])
    ey = (2.0 * (x * y + w * z) * j[0] + (1.0 - 2.0 * (x * x + z * z)) * j[1]
          + 2.0 * (y * z - w * x) * j[2])
    return ex + 1j * ey


def hinge_heading_offset(q_proximal: ArrayLike, q_distal: ArrayLike, j1: ArrayLike,
                         j2: ArrayLike, rate_hz: float, *,
                         still: tuple[int, int] | None = None,
                         window_s: float = DEFAULT_WINDOW_S,
                         outlier_deg: float = DEFAULT_OUTLIER_DEG,
                         min_weight: float = DEFAULT_MIN_WEIGHT,
                         axes_signed: bool = False) -> HingeHeading:
    """Heading offset of the distal orientation that lines its hinge axis up with the
    proximal one (see the module doc).

    Args:
        q_proximal, q_distal: (N,4) sensor → earth orientations (ENU; z up), NaN rows skipped.
        j1, j2: the hinge axis in the proximal / distal sensor frame, signs paired.
        rate_hz: the sample rate (for ``window_s``).
        still: the upright still period (sample range): δ is zero there on average. None:
            δ is absolute, within ±90° (the axes' misfit, ≈ 12° on the lab's knee, then
            shows as a constant rotation offset).
        window_s: triangular window base (s), see :data:`DEFAULT_WINDOW_S`.
        outlier_deg: Tukey biweight cut-off (deg) of the second pass.
        min_weight: see :data:`DEFAULT_MIN_WEIGHT`.
        axes_signed: both axes point the same way along the joint (e.g. both to the body's
            right, :func:`fusion.functional_axes.leg_axes`): without ``still``, δ is then
            absolute over the full turn, not folded into ±90°.
    """
    if window_s <= 0.0 or outlier_deg <= 0.0 or rate_hz <= 0.0:
        raise ValueError("window_s, outlier_deg and rate_hz must be positive")
    q1 = np.asarray(q_proximal, dtype=np.float64)
    q2 = np.asarray(q_distal, dtype=np.float64)
    u1 = np.asarray(j1, dtype=np.float64) / np.linalg.norm(j1)
    u2 = np.asarray(j2, dtype=np.float64) / np.linalg.norm(j2)
    z = _horizontal(q1, u1) * np.conj(_horizontal(q2, u2))  # |a_h||b_h|·e^{i(φa − φb)}
    z = np.where(np.isfinite(z), z, 0.0)
    half = max(round(0.5 * window_s * rate_hz), 1)

    delta = np.angle(_triangular_sum(z, half))
    c = np.radians(outlier_deg)
    r = np.asarray(wrap_angle(np.angle(z) - delta))
    biweight = np.where(np.abs(r) < c, (1.0 - (r / c) ** 2) ** 2, 0.0)
    zw = z * biweight
    # the second pass smooths what the first left (each sample de-rotated by the first δ),
    # so a turning offset is not flattened where the weights bunch within a stride
    delta = delta + np.angle(_triangular_sum(zw * np.exp(-1j * delta), half))
    weight = _triangular_sum(np.abs(zw), half) / _triangular_sum(np.ones(z.size), half)

    ok = weight >= min_weight
    if not np.any(ok):
        raise ValueError("the hinge axes are never horizontal enough to give a heading")
    delta = np.unwrap(delta)
    if not np.all(ok):
        idx = np.arange(z.size)
        delta = np.interp(idx, idx[ok], delta[ok])
    still_offset = 0.0
    if still is None:  # absolute: the axis signs decide δ's half-turn
        if not axes_signed and abs(float(wrap_angle(np.median(delta)))) > 0.5 * np.pi:
            delta = delta - np.pi
    elif still[1] > still[0]:
        s = zw[still[0]:still[1]].sum()
        if abs(s) > 0.0:
            still_offset = float(np.angle(s))
            mid = (still[0] + still[1]) // 2  # the unwrapped δ's turn nearest the still
            turns = np.round((delta[mid] - still_offset) / (2.0 * np.pi))
            delta = delta - (still_offset + 2.0 * np.pi * turns)
    return HingeHeading(offset_rad=np.asarray(delta, dtype=np.float64),
                        weight=np.asarray(weight, dtype=np.float64),
                        still_offset_rad=float(wrap_angle(still_offset)),
                        interpolated_share=float(1.0 - np.mean(ok)))


class HingeHeadingTracker:
    """The same offset ``δ`` for a stream (the live view), sample by sample and causal.

    :func:`hinge_heading_offset` needs the samples after ``t``; a stream has only those before.
    Here the window is an exponential one over the past (time constant ``window_s / 2``: the
    same mean age as the batch window's half, so δ lags a turning field by about that), and
    the outlier pass weighs each sample against the estimate so far instead of a first pass.
    Chunked updates equal one update of the whole stream.

    Args:
        j1, j2: the hinge axis in the proximal / distal sensor frame (signs paired or not:
            the still offset takes a flip out, as in the batch method).
        still_proximal, still_distal: the two orientations (4,) at the upright still pose of
            the chain alignment, where δ is zero by definition.
    """

    def __init__(self, j1: ArrayLike, j2: ArrayLike, still_proximal: ArrayLike,
                 still_distal: ArrayLike, *, window_s: float = DEFAULT_WINDOW_S,
                 outlier_deg: float = DEFAULT_OUTLIER_DEG,
                 min_weight: float = DEFAULT_MIN_WEIGHT) -> None:
        if window_s <= 0.0 or outlier_deg <= 0.0:
            raise ValueError("window_s and outlier_deg must be positive")
        self.j1 = np.asarray(j1, dtype=np.float64) / np.linalg.norm(j1)
        self.j2 = np.asarray(j2, dtype=np.float64) / np.linalg.norm(j2)
        z0 = self._products(np.asarray(still_proximal, dtype=np.float64).reshape(1, 4),
                            np.asarray(still_distal, dtype=np.float64).reshape(1, 4))[0]
        if not (np.isfinite(z0) and abs(z0) > 1e-6):
            raise ValueError("the hinge axes are vertical at the still pose: no heading zero")
        self.still_offset_rad = float(np.angle(z0))
        self.tau_s = 0.5 * window_s
        self.cutoff_rad = float(np.radians(outlier_deg))
        self.min_weight = min_weight
        self._sum = 0j        # Σ e^{−age/τ}·biweight·z
        self._weight = 0.0    # Σ e^{−age/τ}·|biweight·z|
        self._count = 0.0     # Σ e^{−age/τ}
        self._delta = 0.0     # the last confident estimate (rad, relative to the still pose)

    def _products(self, q1: FloatArray, q2: FloatArray) -> NDArray[np.complex128]:
        z = _horizontal(q1, self.j1) * np.conj(_horizontal(q2, self.j2))
        return np.where(np.isfinite(z), z, 0.0)

    @property
    def offset_rad(self) -> float:
        """The newest δ (rad): 0 until the window holds enough heading information."""
        return self._delta

    def update(self, q_proximal: ArrayLike, q_distal: ArrayLike, dt_s: ArrayLike) -> FloatArray:
        """δ after each of these samples (rad, (N,)); ``dt_s`` the time since the previous."""
        q1 = np.asarray(q_proximal, dtype=np.float64).reshape(-1, 4)
        q2 = np.asarray(q_distal, dtype=np.float64).reshape(-1, 4)
        z = self._products(q1, q2)
        decay = np.exp(-np.maximum(np.asarray(dt_s, dtype=np.float64).reshape(-1), 0.0)
                       / self.tau_s)
        out = np.empty(z.size)
        c = self.cutoff_rad
        for k in range(z.size):  # a live chunk is a few frames: a plain loop is cheapest
            zk = complex(z[k])
            bw = 1.0
            if self._weight > 0.0 and zk != 0j:
                r = float(wrap_angle(np.angle(zk) - np.angle(self._sum)))
                bw = (1.0 - (r / c) ** 2) ** 2 if abs(r) < c else 0.0
            a = float(decay[k])
            self._sum = a * self._sum + bw * zk
            self._weight = a * self._weight + bw * abs(zk)
            self._count = a * self._count + 1.0
            if self._count > 0.0 and self._weight / self._count >= self.min_weight:
                self._delta = float(wrap_angle(np.angle(self._sum) - self.still_offset_rad))
            out[k] = self._delta
        return out


def hinge_heading_deviation_deg(heading: HingeHeading) -> float:
    """How far the distal heading strayed from the hinge's: the 95th percentile of |δ| (deg).

    On the synthetic clean walk it stays ≤ 1.4° undisturbed (seeds 0–3; the knee's own
    rotation and the axes' misfit) and reaches 6–15° with a 12–30 µT field at the shank;
    :data:`DEVIATION_FLAG_DEG` is where the dashboard says so."""
    return float(np.percentile(np.abs(np.degrees(heading.offset_rad)), 95))


def apply_heading_offset(q: ArrayLike, offset_rad: ArrayLike) -> FloatArray:
    """``Rz(δ) ⊗ q``: the orientation turned about the earth vertical by ``δ`` per sample."""
    return quat_multiply(quat_about_z(np.asarray(offset_rad, dtype=np.float64)),
                         np.asarray(q, dtype=np.float64))


def constraint_knee_angles(sensor_quat: Mapping[str, FloatArray], alignment: ChainAlignment,
                           axes: Mapping[str, tuple[FloatArray, FloatArray]], rate_hz: float,
                           *, window_s: float = DEFAULT_WINDOW_S
                           ) -> tuple[dict[str, FloatArray], dict[str, HingeHeading]]:
    """Full 3D knee angles (N,3: flexion, adduction, internal rotation, deg; as
    :func:`fusion.chain.joint_angles`) with the shank's heading relative to the thigh taken
    from the hinge constraint instead of the magnetometer.

    Args:
        sensor_quat: module orientations (sensor → earth) by segment, e.g.
            ``Analysis.sensor_quat``; 9-axis or 6-axis (the chain alignment's still period
            must then share the 9-axis heading, see :func:`fusion.agreement.align_heading`).
        alignment: the chain alignment the 9-axis joint angles use.
        axes: per knee (``"left_knee"``, ``"right_knee"``) ``(j1, j2)`` in the thigh / shank
            sensor frames, signs paired (e.g. ``HingeFlexion.axes``).
        rate_hz: the sample rate.
        window_s: see :func:`hinge_heading_offset`.

    Returns the angles and the heading offsets, per knee that has both modules and axes.
    """
    angles: dict[str, FloatArray] = {}
    headings: dict[str, HingeHeading] = {}
    for knee, thigh, shank in KNEE_CHAINS:
        if (knee not in axes or thigh not in sensor_quat or shank not in sensor_quat
                or thigh not in alignment.segment_in_sensor
                or shank not in alignment.segment_in_sensor):
            continue
        j1, j2 = axes[knee]
        try:
            hh = hinge_heading_offset(sensor_quat[thigh], sensor_quat[shank], j1, j2, rate_hz,
                                      still=alignment.still, window_s=window_s)
        except ValueError:
            continue
        quats = {thigh: sensor_quat[thigh],
                 shank: apply_heading_offset(sensor_quat[shank], hh.offset_rad)}
        joint = tuple(j for j in JOINTS if j.name == knee)
        angles[knee] = joint_angles(segment_orientations(quats, alignment), joint)[knee]
        headings[knee] = hh
    return angles, headings
