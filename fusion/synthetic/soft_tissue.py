"""Soft-tissue artefact: a module that rolls on its segment while the bone beneath swings.

A module strapped over muscle does not move rigidly with the bone (Leardini et al., "Human
movement analysis using stereophotogrammetry. Part 3: soft tissue artifact assessment and
compensation", Gait & Posture 21 (2005) 212–225: the thigh's artefact is the largest, and its
rotation about the thigh's long axis the largest component). Here the module turns about its
segment's long axis (ISB Y, through the proximal joint centre) by

- a gait-locked roll: ``axial_deg·(cos 2π(ψ − φ₁) + ½·cos 4π(ψ − φ₂))`` over the leg's
  cycle phase ψ, scaled by the walking activity (0 at rest, 1 in steady gait, C³ ramps);
- a wobble after each heel strike of its leg: a damped ``wobble_hz`` oscillation of
  ``wobble_deg`` about an axis within 30° of the long axis (the wobbling mass rings),

with the roll's phases given (or seeded) and the wobble axis seeded per module. The bone (the
truth's segment orientations and joint angles) is unchanged; the truth's sensor orientations
carry the artefact (``truth.sensor_motion_quat``).

Why it matters: a hinge's gyro constraint (Seel et al. 2014) assumes both modules move
rigidly with their bones. The real neura-walk thighs (both) turn about their own long axis at
1.10–1.15 rad/s RMS in straight walking (the lab's anatomical thigh: 0.27 rad/s; the Vicon
femur's, pelvis rotation included, ≈ 0.7 rad/s on the right), 0.5–0.7 rad/s of it in 4–7 Hz,
and their identified hinge axis tilts 35–48° out of the horizontal at standing, where a
knee's lies; the defaults give the lab's thigh that rate and that tilt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.conventions import MODULE_SEGMENTS
from fusion.rotations import FloatArray, quat_from_rotvec, quat_multiply
from fusion.synthetic.body import BodyModel, axis_quat
from fusion.synthetic.envelopes import ramp
from fusion.synthetic.seeding import Stream, rng_for

__all__ = ["SoftTissue"]

#: Rise (s) of the wobble's envelope after a heel strike: smooth (C³), so the accelerometer
#: truth (a second difference of the site's path) stays finite.
WOBBLE_ONSET_S = 0.02


@dataclass(frozen=True)
class SoftTissue:
    """Soft-tissue artefact of one or more limb modules (off: the protocols' default).

    Attributes:
        modules: the moving modules (default ``("M2",)``, the left thigh); limb modules only.
        axial_deg: amplitude (deg) of the gait-locked roll about the segment's long axis.
            Default 11°, calibrated on the real data, not on bone-pin studies (it is at the
            high end of what those report): with it the lab's thigh module turns about its
            long axis at ≈ 1.16 rad/s RMS in steady walking and its principal rotation axis
            lies ≈ 53° from the long axis (real neura-walk thighs: 1.10–1.15 rad/s, 47–53°;
            the lab's bare thigh: 0.27 rad/s, 88°).
        wobble_deg: amplitude scale (deg) of the ringing after each heel strike (0: none).
            Default 3°.
        wobble_hz: its frequency (Hz). Default 6 Hz (the real thighs' excess lies in 4–7 Hz).
        wobble_decay_s: its exponential decay time (s). Default 0.08 s.
        phases: (φ₁, φ₂) of the roll's harmonics (cycle fractions, 0 = heel strike).
            Default (0.5, 0.0): the identified thigh axis then tilts ≈ 40° towards the long
            axis on every seed, as the real ones do (35–48°); other phases tilt it 1–42°.
            ``None``: seeded per module.
    """

    modules: tuple[str, ...] = ("M2",)
    axial_deg: float = 11.0
    wobble_deg: float = 3.0
    wobble_hz: float = 6.0
    wobble_decay_s: float = 0.08
    phases: tuple[float, float] | None = (0.5, 0.0)

    def __post_init__(self) -> None:
        for m in self.modules:
            if m not in MODULE_SEGMENTS or MODULE_SEGMENTS[m] == "pelvis":
                raise ValueError(f"soft-tissue modules must be limb modules, got {m!r}")
        if self.axial_deg < 0.0 or self.wobble_deg < 0.0:
            raise ValueError("axial_deg and wobble_deg must be non-negative")
        if self.wobble_hz <= 0.0 or self.wobble_decay_s <= 0.0:
            raise ValueError("wobble_hz and wobble_decay_s must be positive")

    def _seeded(self, seed: int, module: str) -> tuple[float, float, FloatArray]:
        """Harmonic phases (cycle fractions) and the wobble axis (segment axes); all drawn
        always, so giving the phases never shifts the axis."""
        rng = rng_for(seed, Stream.SOFT_TISSUE, module)
        phi1, phi2 = (float(p) for p in rng.uniform(0.0, 1.0, 2))
        if self.phases is not None:
            phi1, phi2 = self.phases
        tilt = np.deg2rad(rng.uniform(0.0, 30.0))
        azimuth = rng.uniform(0.0, 2.0 * np.pi)
        axis = np.array([np.sin(tilt) * np.cos(azimuth), np.cos(tilt),
                         np.sin(tilt) * np.sin(azimuth)])
        return phi1, phi2, axis

    def rotation(self, seed: int, module: str, model: BodyModel, t: FloatArray) -> FloatArray:
        """The module's rotation on its segment (segment axes), quaternions (N, 4)."""
        side = MODULE_SEGMENTS[module].split("_")[0]
        phi1, phi2, axis = self._seeded(seed, module)
        roll = np.zeros(t.shape)
        wobble = np.zeros(t.shape)
        w = 2.0 * np.pi * self.wobble_hz
        for bout in model.bouts:
            r = bout.rate_ramp_s
            activity = ramp((t - bout.t_start_s) / r) - ramp((t - bout.t_end_s + r) / r)
            psi = bout.leg_phase(side, t)
            roll += activity * (np.cos(2.0 * np.pi * (psi - phi1))
                                + 0.5 * np.cos(4.0 * np.pi * (psi - phi2)))
            for t_hs in bout.events()["heel_strike"][side]:
                dt = np.maximum(t - t_hs, 0.0)
                wobble += (ramp(dt / WOBBLE_ONSET_S) * np.exp(-dt / self.wobble_decay_s)
                           * np.sin(w * dt))
        q_roll = axis_quat(np.deg2rad(self.axial_deg) * roll, 1)
        q_wob = quat_from_rotvec(np.deg2rad(self.wobble_deg) * wobble[:, None] * axis)
        return quat_multiply(q_roll, q_wob)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description (for the recording's metadata)."""
        return {"modules": list(self.modules), "axial_deg": self.axial_deg,
                "wobble_deg": self.wobble_deg, "wobble_hz": self.wobble_hz,
                "wobble_decay_s": self.wobble_decay_s,
                "phases": None if self.phases is None else list(self.phases)}
