"""A module turned by hand through a figure-eight: the magnetometer-calibration manoeuvre.

Starting flat on a table (sensor +z up, +x at a seeded compass heading), the clinician sweeps
the module through a lemniscate — pitch at f and roll at 2f, the classic "figure eight" in
(roll, pitch) — while slowly turning it one and a half times about the vertical, so that the
earth field visits most directions of the sensor frame. The hand also traces a figure eight in space
(±0.25 m, ±0.12 m). The motion's clock starts and stops smoothly (C³), so it begins and
ends at rest, flat; rates stay below 250 °/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.conventions import EARTH_UP_ENU
from fusion.rotations import FloatArray, dcm_to_quat, quat_about_z, quat_multiply
from fusion.synthetic.body import axis_quat, walking_direction
from fusion.synthetic.envelopes import ramp_integral

__all__ = ["FigureEightMotion"]


@dataclass(frozen=True)
class FigureEightMotion:
    """Orientation and position of a hand-held module, analytic in time."""

    t_start_s: float
    t_end_s: float
    heading_rad: float
    ramp_s: float = 1.5
    frequency_hz: float = 0.1
    pitch_deg: float = 70.0
    roll_deg: float = 150.0
    yaw_turns: float = 1.5
    height_m: float = 1.0

    def _progress(self, t: FloatArray) -> FloatArray:
        """Motion time, its rate ramping 0 → 1 → 0 (C³) at both ends; spans ``_span``."""
        r = self.ramp_s
        return r * (ramp_integral((t - self.t_start_s) / r)
                    - ramp_integral((t - self.t_end_s + r) / r))

    @property
    def _span(self) -> float:
        return self.t_end_s - self.t_start_s - self.ramp_s

    @property
    def lobe_frequency_hz(self) -> float:
        """``frequency_hz`` rounded so a whole number of half pitch cycles fit: the module
        ends flat again (only turned about the vertical)."""
        return max(1, round(2.0 * self.frequency_hz * self._span)) / (2.0 * self._span)

    def pose(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(sensor → ENU quaternion, position ENU m) at times t."""
        tau = self._progress(t)
        w = 2.0 * np.pi * self.lobe_frequency_hz * tau
        pitch = np.deg2rad(self.pitch_deg) * np.sin(w)
        roll = np.deg2rad(self.roll_deg) * np.sin(2.0 * w)
        yaw = 2.0 * np.pi * self.yaw_turns * tau / self._span
        d = walking_direction(self.heading_rad)
        flat = dcm_to_quat(np.stack([d, np.cross(EARTH_UP_ENU, d), EARTH_UP_ENU], axis=-1))
        q = quat_multiply(quat_about_z(-yaw), flat)
        q = quat_multiply(quat_multiply(q, axis_quat(pitch, 1)), axis_quat(roll, 0))
        pos = np.zeros((t.size, 3))
        pos += (0.25 * np.sin(w))[:, None] * np.cross(d, EARTH_UP_ENU)
        pos[:, 2] = self.height_m + 0.12 * np.sin(2.0 * w)
        return q, pos
