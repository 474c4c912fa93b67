"""Settings of the stage-1 filter: one frozen dataclass, every field with unit and meaning.

The paper gives its weights (W_x, W_y, W'_x, W'_y) and gains (k_p, k_i) as per-sample numbers
tuned "by heuristics" at 200 Hz. Here they are physical, rate-independent quantities converted
from each sample's actual Δt inside the kernel:

==========================  ==========================================================
paper                       here
==========================  ==========================================================
Eq. 4  W_x, W_y = 1 − W_x   ``acc_time_constant_s`` τ:  W_x = exp(−Δt/τ)
Eq. 5  W'_x, W'_y           ``acc_weight``, ``mag_weight`` (dimensionless: a static blend,
                            not a recursion, so already rate-independent)
Eq. 6  k_p, k_i             ``kp_per_s`` K_p (1/s), ``ki_per_s2`` K_i (1/s²):
                            σ = (ω − ω_off + K_p·σ_λ + K_i·∫σ_λ dt)·Δt
==========================  ==========================================================

Defaults were chosen by measurement (see README "How the defaults were chosen").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

__all__ = ["FilterSettings"]

Integration = Literal["paper", "exact"]
MagCorrection = Literal["vector", "heading"]
GyroSamples = Literal["instantaneous", "interval_mean"]


@dataclass(frozen=True)
class FilterSettings:
    """Stage-1 (per-segment) filter settings. Frozen: derive variants with ``replace``.

    Attributes:
        acc_time_constant_s: Eq. 4 low-pass time constant τ of the accelerometer correction
            σ_λa (s). Smooths the correction through heel strikes. 0 disables the low pass
            (W_x = 0). Default 8 (long: gait accelerations average out over strides).
        acc_weight: Eq. 5 weight W'_x of the filtered accelerometer correction
            (dimensionless). 0 ignores the accelerometer. Default 1.
        mag_weight: Eq. 5 weight W'_y of the magnetometer correction σ_λh (dimensionless).
            0 ignores the magnetometer (6-axis: heading drifts with the gyro). Default 0.4.
        kp_per_s: Eq. 6 proportional gain K_p (1/s): how fast the estimate is pulled toward
            gravity and magnetic north. 0 disables correction (pure gyro integration).
            Default 0.1.
        ki_per_s2: Eq. 6 integral gain K_i (1/s²): the integral of the correction acts as a
            slowly learnt gyro offset. 0 disables it. Default 0.002.
        integral_limit_rad_s: anti-windup bound on K_i·∫σ_λ dt per axis (rad/s); it can only
            absorb gyro offsets this large. Default 0.035 (2 °/s).
        integration: Eq. 7 quaternion update. ``"paper"``: first-order update
            q + ½·q⊗[0,σ] then normalisation (Eq. 7, row 3 corrected to φq0 − θq1 + αq3).
            ``"exact"``: the exponential map q⊗exp(σ/2), exact for a constant rate over the
            step (preferable for the slow live stream's orientation increments).
        mag_correction: Eq. 3 magnetometer correction. ``"vector"``: the paper's h × ĥ with
            the reference field ĥ built from its horizontal and vertical components, so dip
            and declination do not bias roll/pitch at rest. ``"heading"``: only the heading error
            (the angle of the horizontal field from north), about the earth vertical: a
            heading error never tilts the estimate, and the gain does not fade as cos²(dip).
        max_mag_interval_s: the magnetometer correction of a fresh sample is weighted by the
            time since the previous fresh one (the HMC5883L runs at ≤ 75 Hz beside a 200 Hz
            gyro), capped at this interval (s). Default 0.1.
        gap_bridge_max_s: a sample interval longer than this is a gap; the gyro rotation over
            a gap is bridged with the mean of the rates on both sides up to this length and
            flagged (s). Longer gaps are still integrated, and flagged. Default 0.5.
        gyro_samples: what a gyro sample is. ``"instantaneous"`` (a sampled rate, as the
            MPU-6050 registers): the rotation over each interval uses the mean of the rates
            at its two ends (trapezoid; the backward rule would lag by half a sample).
            ``"interval_mean"`` (orientation increments over the interval, strapdown):
            the sample's own rate is exact for its interval. ``estimate_module`` picks it
            from the recording.
    """

    acc_time_constant_s: float = 8.0
    acc_weight: float = 1.0
    mag_weight: float = 0.4
    kp_per_s: float = 0.1
    ki_per_s2: float = 0.002
    integral_limit_rad_s: float = 0.035
    integration: Integration = "paper"
    mag_correction: MagCorrection = "heading"
    max_mag_interval_s: float = 0.1
    gap_bridge_max_s: float = 0.5
    gyro_samples: GyroSamples = "instantaneous"

    def __post_init__(self) -> None:
        for name in ("acc_time_constant_s", "acc_weight", "mag_weight", "kp_per_s",
                     "ki_per_s2", "integral_limit_rad_s", "max_mag_interval_s",
                     "gap_bridge_max_s"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be a finite number ≥ 0, got {v!r}")
        if self.integration not in ("paper", "exact"):
            raise ValueError(f"integration must be 'paper' or 'exact', got {self.integration!r}")
        if self.gyro_samples not in ("instantaneous", "interval_mean"):
            raise ValueError("gyro_samples must be 'instantaneous' or 'interval_mean', "
                             f"got {self.gyro_samples!r}")
        if self.mag_correction not in ("vector", "heading"):
            raise ValueError("mag_correction must be 'vector' or 'heading', "
                             f"got {self.mag_correction!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FilterSettings:
        return cls(**d)

    def coefficients(self, use_mag: bool) -> np.ndarray:
        """Packed float64 vector the compiled kernel reads (layout: ``kernel.C_*``)."""
        return np.array([
            self.acc_time_constant_s,
            self.acc_weight,
            self.mag_weight if use_mag else 0.0,
            self.kp_per_s,
            self.ki_per_s2,
            self.integral_limit_rad_s,
            self.max_mag_interval_s,
            self.gap_bridge_max_s,
            1.0 if self.integration == "exact" else 0.0,
            1.0 if self.mag_correction == "heading" else 0.0,
            1.0 if use_mag else 0.0,
            1.0 if self.gyro_samples == "instantaneous" else 0.0,
        ], dtype=np.float64)
