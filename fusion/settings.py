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

#: The default ``FilterSettings.gap_bridge_max_s`` (s; why: its docstring).
BRIDGE_MAX_S = 0.1

__all__ = ["BRIDGE_MAX_S", "EXTENDED_BASE_VALUES", "EXTENDED_VALUES", "EXTENSION_VALUES",
           "FilterSettings"]

Integration = Literal["paper", "exact"]
MagCorrection = Literal["vector", "heading"]
GyroSamples = Literal["instantaneous", "interval_mean"]


_EXTENSION_FIELDS = (
    "rest_min_duration_s", "rest_gyr_threshold_rad_s", "rest_acc_threshold_m_s2",
    "rest_filter_time_constant_s", "rest_bias_time_constant_s", "rest_max_bias_rad_s",
    "rest_bias_window_s",
    "acc_inertial_time_constant_s", "acc_gate_m_s2", "mag_norm_tolerance",
    "mag_dip_tolerance_deg", "mag_reference_time_constant_s", "mag_min_undisturbed_s",
    "mag_max_rejection_s", "mag_new_field_s", "mag_new_field_min_gyr_rad_s",
    "sat_stance_min_duration_s", "sat_stance_gyr_threshold_rad_s",
    "sat_stance_acc_tolerance_m_s2", "sat_time_constant_s", "sat_acc_gain",
    "gyro_desaturation_smoothing")

#: The extended preset's values, per extension (chosen on BROAD's tuning half, odd trials;
#: see :meth:`FilterSettings.extended`). Each group alone is that extension on its own.
#: The acc group also sets Eq. 4/5's low pass and weight: the filtered force is nearly pure
#: gravity, so it can be trusted five times more (an effective tilt gain of 0.5/s). The full
#: preset re-tunes these with everything on (``EXTENDED_BASE_VALUES``). The rest group's
#: ``rest_bias_window_s`` (10 s) was set by reasoning, not by a sweep: longer than any short
#: rest, short against gyro-bias drift; BROAD's tuning half is unchanged by it (2.11° vs 2.10°).
#: ``rest_min_duration_s`` is 1.5 s (VQF's published default): the tuning half cannot tell
#: 0.5–2 s apart (2.113–2.114°), but a hand-held half-second "rest" still turning at 1–2 °/s
#: taught a wrong bias (Xsens MTw recordings: mean agreement 2.27° → 1.92° with 1.5 s).
#: The sat group (extension 4) was chosen on the synthetic walk's paper_hardware profile,
#: seeds 3–7 (0–2 held out): a flat optimum over hold 0.03–0.1 s, low pass 0.01–0.1 s and
#: gain 4–16; its other fields keep their defaults (0.2 rad/s, 0.5 m/s², 0.03 s, 8×). It acts
#: only after flagged gyro saturation, so BROAD and the clean profile are unchanged by it.
EXTENSION_VALUES: dict[str, dict[str, float]] = {
    "rest": {"rest_min_duration_s": 1.5, "rest_bias_time_constant_s": 0.5,
             "rest_bias_window_s": 10.0},
    "acc": {"acc_inertial_time_constant_s": 3.0, "acc_weight": 5.0, "acc_time_constant_s": 1.0},
    "mag": {"mag_norm_tolerance": 0.1},
    "sat": {"sat_stance_min_duration_s": 0.05},
    "desat": {"gyro_desaturation_smoothing": 0.03},
}
#: What the extended preset changes of the paper's own fields beside the three extensions,
#: re-tuned with all three on (BROAD tuning half; see :meth:`FilterSettings.extended`):
#: Eq. 4's low pass shortened (the inertial filter already removed the linear accelerations),
#: the accelerometer weighted 6× and K_p 0.15/s (tilt gain 0.9/s, heading gain 0.06/s),
#: K_i 0.004/s², the exponential-map update (fast rotations at BROAD's 286 Hz), and each gyro
#: sample taken as the rate over the interval it ends (the backward rule, as VQF: on BROAD the
#: trapezoid's half-sample lag costs 0.2° at several hundred °/s).
EXTENDED_BASE_VALUES: dict[str, float | str] = {
    "acc_weight": 6.0, "acc_time_constant_s": 0.3, "kp_per_s": 0.15, "ki_per_s2": 0.004,
    "integration": "exact", "gyro_samples": "interval_mean",
}
EXTENDED_VALUES: dict[str, float | str] = {
    **{k: v for g in EXTENSION_VALUES.values() for k, v in g.items()}, **EXTENDED_BASE_VALUES}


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
        gap_bridge_max_s: the longest gap in time (s without gyro data: timestamps that
            jump or rows of missing samples, less one regular interval) that is bridged,
            the rotation over it from the gyro rates at its ends (flagged). After a longer
            gap the orientation is unknown and the filter re-initialises from the
            accelerometer and magnetometer (:mod:`fusion.gaps`). Default 0.1: the bridge's
            error grows as the gap cubed (gait's rates change within a tenth of a second)
            while a re-initialisation costs a fixed 2–3°, and they cross near 0.12 s
            (synthetic clean walk, seed 0, rows dropped mid-walk, extended preset, worst
            joint angle against the gap-free run: bridged 0.2° at 20 ms, 1.6° at 100 ms,
            2.5° at 120 ms, 17° at 200 ms, 57° at 0.5 s; re-initialised 1.7–3.2°
            throughout). The complementary filter's own time constants do not rescue a bad
            bridge: the tilt error decays in ≈ 1 s, the heading's in ≈ 17 s.
        gyro_samples: what a gyro sample is. ``"instantaneous"`` (a sampled rate, as the
            MPU-6050 registers): the rotation over each interval uses the mean of the rates
            at its two ends (trapezoid; the backward rule would lag by half a sample).
            ``"interval_mean"`` (orientation increments over the interval, strapdown):
            the sample's own rate is exact for its interval. ``estimate_module`` picks it
            from the recording.

    Extensions beyond the paper (issue 7; each off by default, the plain paper form; the
    first field of each group switches it, 0 = off; :meth:`extended` turns all five on):

    1. Rest detection and gyro-bias estimation during the whole recording:
        rest_min_duration_s: the rest conditions must hold this long (s) before the bias
            learns. 0 disables the extension (default). Recommended 1–2 s.
        rest_gyr_threshold_rad_s: largest deviation |ω − ω̄| of a gyro sample from the
            low-passed gyro ω̄ at rest (rad/s). Default 0.035 (2 °/s).
        rest_acc_threshold_m_s2: largest deviation |a − ā| of an accelerometer sample from
            the low-passed one at rest (m/s²). Default 0.5.
        rest_filter_time_constant_s: first-order low pass τ of ω̄ and ā (s). Default 0.5.
        rest_bias_time_constant_s: at rest the bias b follows ω̄ with this time constant (s),
            and the PI integral hands its share over at the same pace; b is subtracted from
            every rate. 0 = b jumps to ω̄. Default 2.
        rest_max_bias_rad_s: a low-passed rate above this is a slow turn, not rest (rad/s).
            Default 0.1 (5.7 °/s).
        rest_bias_window_s: when longer than ``rest_bias_time_constant_s``, b is the running
            mean of ω̄ over the current rest (its start weighted as
            ``rest_bias_time_constant_s`` of evidence) up to this window (s), which then
            acts as the time constant: a short or slowly wobbling rest (a hand-held sensor)
            moves b by its mean, not by its last half second. 0 = b follows ω̄ with
            ``rest_bias_time_constant_s`` (default). Extended preset: 10.
    2. Accelerometer under linear acceleration:
        acc_inertial_time_constant_s: low-pass time constant (s) of the specific force in the
            almost-inertial frame (earth axes of the gyro-propagated estimate, the filter's own
            corrections undone), where linear accelerations average out and gravity stays put;
            the inclination correction is then the tilt of that filtered force (Eq. 4's
            correction low pass ``acc_time_constant_s`` follows it). 0 = off: the paper's
            correction of each raw sample. Recommended 1–5 s.
        acc_gate_m_s2: skip the accelerometer correction of a sample whose specific-force
            norm differs from 1 g by more than this (m/s²). 0 = no gate (default).
    3. Magnetic disturbance rejection (heading from the gyro while the field is implausible):
        mag_norm_tolerance: largest relative deviation of the field norm from the reference
            (dimensionless). 0 disables the extension (default). Recommended 0.1.
            The reference is the calibration record's ``field_norm``/``dip_deg`` when it
            has them, else the initial still period's (``estimate_orientation``), else
            the first sample; it follows undisturbed samples slowly.
        mag_dip_tolerance_deg: largest deviation of the dip from the reference (deg).
            Default 10.
        mag_reference_time_constant_s: the reference follows plausible samples with this
            time constant (s). 0 = frozen. Default 20.
        mag_min_undisturbed_s: after a disturbance the field must be plausible this long
            (s) before it corrects the heading again. Default 0.5.
        mag_max_rejection_s: after this long (s) rejected, the field corrects the heading
            again even though judged disturbed (bounds the gyro-only stretch); 0 = never.
            Default 60.
        mag_new_field_s: a disturbed but stable field, seen this long (s) while turning, is
            accepted as the new reference (another room). 0 = never. Default 20.
        mag_new_field_min_gyr_rad_s: ... only time spent turning faster than this counts
            (rad/s), so a field is judged over several directions. Default 0.35 (20 °/s).
    4. Recovery from gyro saturation (samples flagged invalid but finite, e.g. the MPU-6050
       clipping at ±250 °/s in a swing): the clipped rates under-report the rotation, so the
       estimate leaves the span tilted, and extension 2's low pass still holds gravity in the
       corrupted frame (it reports "level" for seconds). At the next stance after saturation
       — rate and specific force still, where the accelerometer measures gravity alone — the
       inclination is re-learnt fast, until the stance ends:
        sat_stance_min_duration_s: the stance conditions must hold this long (s) first.
            0 disables the extension (default). Extended preset: 0.05.
        sat_stance_gyr_threshold_rad_s: largest bias-corrected rate |ω| at stance (rad/s).
            Default 0.2 (11 °/s).
        sat_stance_acc_tolerance_m_s2: largest deviation of |a| from 1 g at stance (m/s²).
            Default 0.5.
        sat_time_constant_s: during such a stance Eq. 4's low pass and extension 2's
            inertial low pass run with at most this time constant (s), so the old,
            corrupted memory gives way to the still accelerometer. Default 0.03.
        sat_acc_gain: ... and the accelerometer's proportional weight is multiplied by this
            (the PI integral does not see the extra part: it is no gyro bias). Default 8.
    5. Gyro desaturation (pre-processing before the kernel, :mod:`fusion.desaturation`): the
       MPU-6050 clips at ±full scale *before* its DLPF, so a flagged (``gyr_valid`` False)
       span under-reports the swing; the clipped pre-filter rate is re-estimated and the
       filtered excess added back. Needs the chip's DLPF bandwidth and gyro range, which
       only a device recording states (``SensorConfig.dlpf_hz`` / ``gyro_range_dps``, given
       as ``FusionParams.sensor``); without them, or with no flagged sample, nothing changes:
        gyro_desaturation_smoothing: the penalty weight λ on the re-estimated rate's 4th
            difference (dimensionless, per window). 0 disables the step (default). Extended
            preset: 0.03, chosen on the synthetic paper-hardware walk's seeds 3–7 (0–2 held
            out) — a sharp optimum (0.01 and 0.1 wreck the feet): validated on synthetic
            data only.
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
    gap_bridge_max_s: float = BRIDGE_MAX_S
    gyro_samples: GyroSamples = "instantaneous"
    rest_min_duration_s: float = 0.0
    rest_gyr_threshold_rad_s: float = 0.035
    rest_acc_threshold_m_s2: float = 0.5
    rest_filter_time_constant_s: float = 0.5
    rest_bias_time_constant_s: float = 2.0
    rest_max_bias_rad_s: float = 0.1
    rest_bias_window_s: float = 0.0
    acc_inertial_time_constant_s: float = 0.0
    acc_gate_m_s2: float = 0.0
    mag_norm_tolerance: float = 0.0
    mag_dip_tolerance_deg: float = 10.0
    mag_reference_time_constant_s: float = 20.0
    mag_min_undisturbed_s: float = 0.5
    mag_max_rejection_s: float = 60.0
    mag_new_field_s: float = 20.0
    mag_new_field_min_gyr_rad_s: float = 0.35
    sat_stance_min_duration_s: float = 0.0
    sat_stance_gyr_threshold_rad_s: float = 0.2
    sat_stance_acc_tolerance_m_s2: float = 0.5
    sat_time_constant_s: float = 0.03
    sat_acc_gain: float = 8.0
    gyro_desaturation_smoothing: float = 0.0

    def __post_init__(self) -> None:
        for name in ("acc_time_constant_s", "acc_weight", "mag_weight", "kp_per_s",
                     "ki_per_s2", "integral_limit_rad_s", "max_mag_interval_s",
                     "gap_bridge_max_s", *_EXTENSION_FIELDS):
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

    @classmethod
    def extended(cls, **overrides: Any) -> FilterSettings:
        """All five extensions on (the first three at the values chosen on BROAD's tuning
        half, the last two on the synthetic paper-hardware walk's seeds 3–7), with the
        paper's gains, Eq. 7 update and gyro-sample rule re-tuned beside them
        (``EXTENDED_VALUES`` = the groups of ``EXTENSION_VALUES`` + ``EXTENDED_BASE_VALUES``);
        ``overrides`` replace any field."""
        return cls(**{**EXTENDED_VALUES, **overrides})

    @classmethod
    def with_extension(cls, name: str, **overrides: Any) -> FilterSettings:
        """The plain form with one extension on (``"rest"``, ``"acc"``, ``"mag"``, ``"sat"``
        or ``"desat"``) at the extended preset's values."""
        if name not in EXTENSION_VALUES:
            raise ValueError(f"extension must be one of {sorted(EXTENSION_VALUES)}, got {name!r}")
        return cls(**{**EXTENSION_VALUES[name], **overrides})

    @property
    def rest_bias(self) -> bool:
        return self.rest_min_duration_s > 0.0

    @property
    def mag_rejection(self) -> bool:
        return self.mag_norm_tolerance > 0.0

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
            self.rest_min_duration_s,
            self.rest_gyr_threshold_rad_s,
            self.rest_acc_threshold_m_s2,
            self.rest_filter_time_constant_s,
            self.rest_bias_time_constant_s,
            self.rest_max_bias_rad_s,
            self.acc_inertial_time_constant_s,
            self.acc_gate_m_s2,
            self.mag_norm_tolerance if use_mag else 0.0,
            np.radians(self.mag_dip_tolerance_deg),
            self.mag_reference_time_constant_s,
            self.mag_min_undisturbed_s,
            self.mag_max_rejection_s,
            self.mag_new_field_s,
            self.mag_new_field_min_gyr_rad_s,
            self.rest_bias_window_s,
            self.sat_stance_min_duration_s,
            self.sat_stance_gyr_threshold_rad_s,
            self.sat_stance_acc_tolerance_m_s2,
            self.sat_time_constant_s,
            self.sat_acc_gain,
        ], dtype=np.float64)
