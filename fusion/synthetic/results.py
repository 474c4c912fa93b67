"""What a synthetic session returns: the recording, the ground truth and the events."""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from fusion.recording import Recording
from fusion.rotations import FloatArray
from fusion.synthetic.disturbance import MagDisturbance, MagRotation
from fusion.synthetic.fidget import Fidget
from fusion.synthetic.soft_tissue import SoftTissue

__all__ = ["GaitEvents", "SyntheticFigureEight", "SyntheticWalk", "Truth"]


@dataclass(frozen=True)
class Truth:
    """Ground truth at the recording's sample times; dicts are keyed by segment.

    ``soft_iron`` / ``hard_iron_ut`` define the magnetometer as
    ``m = soft_iron @ (R_sᵀ·earth_field_ut) + hard_iron_ut + noise`` (µT, sensor axes);
    they are identity / zero, like ``gyro_bias_rad_s``, in the ``ideal`` profile.
    ``mount_quat`` is sensor → segment, so ``sensor_quat = segment_quat ⊗ mount_quat``;
    where a module moves on its segment (the ``soft_tissue`` and ``fidget`` options)
    ``sensor_quat = segment_quat ⊗ sensor_motion_quat ⊗ mount_quat``, with
    ``sensor_motion_quat`` (segment axes) held for those modules only.
    ``joint_angles_deg`` holds (flexion, adduction, internal rotation) per joint name
    (ankle: dorsiflexion, inversion, internal rotation), clinical signs.
    The reference (DMP-like) frame is the ENU frame turned about the vertical by
    ``ref_heading_offset_rad + ref_yaw_drift_rad_s·(t − t₀)``; its output lags by
    ``ref_lag_s``.
    """

    time_s: FloatArray
    sensor_quat: dict[str, FloatArray]
    segment_quat: dict[str, FloatArray]
    mount_quat: dict[str, FloatArray]
    joint_angles_deg: dict[str, FloatArray]
    gyr_rad_s: dict[str, FloatArray]
    acc_m_s2: dict[str, FloatArray]
    mag_ut: dict[str, FloatArray]
    site_position_m: dict[str, FloatArray]
    gyro_bias_rad_s: dict[str, FloatArray]
    hard_iron_ut: dict[str, FloatArray]
    soft_iron: dict[str, FloatArray]
    ref_heading_offset_rad: dict[str, float]
    ref_yaw_drift_rad_s: dict[str, float]
    ref_lag_s: float
    earth_field_ut: FloatArray
    walking_direction: FloatArray | None
    body_quat: FloatArray | None
    heading_deg: float
    sensor_motion_quat: dict[str, FloatArray] = field(default_factory=dict)


@dataclass(frozen=True)
class GaitEvents:
    """When things happen (s). ``still_end_s``: first motion; ``walk_end_s``: last motion.

    ``heel_strikes_s`` / ``toe_offs_s`` per side exclude the alignment step's landing, which
    is in ``alignment_s`` (one per walking bout). ``phases`` are (label, start, end) spans
    covering the recording: "still", "walk", "turn", "pause", "figure_eight".
    """

    still_end_s: float
    walk_end_s: float
    heel_strikes_s: dict[str, FloatArray]
    toe_offs_s: dict[str, FloatArray]
    alignment_s: FloatArray
    phases: tuple[tuple[str, float, float], ...]

    def phase_labels(self, time_s: FloatArray) -> NDArray[np.str_]:
        """The phase label of each time."""
        t = np.asarray(time_s, dtype=np.float64)
        out = np.full(t.shape, self.phases[0][0], dtype="<U12")
        for label, start, _end in self.phases:
            out[t >= start] = label
        return out

    def stance(self, side: str, time_s: FloatArray) -> NDArray[np.bool_]:
        """True where the ``side`` foot is on the ground (outside its swings)."""
        t = np.asarray(time_s, dtype=np.float64)
        lands = np.sort(np.concatenate([self.heel_strikes_s[side], self.alignment_s]))
        swing = np.zeros(t.shape, dtype=bool)
        for off in self.toe_offs_s[side]:
            nxt = lands[lands > off]
            end = nxt[0] if nxt.size else np.inf
            swing |= (t >= off) & (t < end)
        return ~swing


@dataclass(frozen=True)
class SyntheticWalk:
    """A seeded synthetic session: what the suit recorded and what really happened.

    ``raw_counts[segment]`` holds the int16 register values of the ``paper_hardware``
    profile (empty otherwise): "gyro" and "accel" (MPU-6050, sensor x, y, z), "mag"
    (HMC5883L stored in sensor x, y, z order — the chip's registers come as X, Z, Y —
    −4096 = overflow). All three are held at the output rate.
    ``mag_disturbance``: the local field added to one module's magnetometer (resolved:
    seeded field and interval filled in), None for an undisturbed session; the truth never
    contains it (``truth.mag_ut`` is the earth field alone). ``mag_rotation``,
    ``soft_tissue`` and ``fidget``: the other failure modes asked for (see the protocols),
    ``fidget`` resolved (its seeded movements filled in); None when off.
    """

    recording: Recording
    truth: Truth
    events: GaitEvents
    raw_counts: dict[str, dict[str, NDArray[np.int16]]]
    mag_disturbance: MagDisturbance | None = None
    mag_rotation: MagRotation | None = None
    soft_tissue: SoftTissue | None = None
    fidget: Fidget | None = None

    @property
    def time_s(self) -> FloatArray:
        return self.truth.time_s

    def stride_ranges(self, side: str = "right") -> list[tuple[int, int]]:
        """Sample ranges ``[start, stop)`` from each heel strike of ``side`` to its next one
        within the same walking bout: the units for per-stride (repeated-measures) statistics.
        """
        t = self.time_s
        bout_ends = self.events.alignment_s
        hs = self.events.heel_strikes_s[side]
        out: list[tuple[int, int]] = []
        for a, b in pairwise(hs):
            if np.any((bout_ends > a) & (bout_ends < b)):
                continue  # a turn or pause lies between: not a stride
            start, stop = np.searchsorted(t, [a, b])
            if stop > start:
                out.append((int(start), int(stop)))
        return out

    @property
    def seed(self) -> int:
        return int(self.recording.metadata["seed"])

    @property
    def profile(self) -> str:
        return str(self.recording.metadata["profile"])


@dataclass(frozen=True)
class SyntheticFigureEight(SyntheticWalk):
    """One module turned through a figure-eight (no segments, joints or gait events)."""

    @property
    def module(self) -> str:
        return str(self.recording.metadata["module"])
