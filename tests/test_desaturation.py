"""Gyro desaturation before the DLPF (fusion.desaturation): the lost rotation comes back."""

from __future__ import annotations

import numpy as np

from fusion import FilterSettings
from fusion.desaturation import desaturate_gyro
from fusion.estimate import estimate_arrays
from fusion.filter import FusionParams
from fusion.recording import SensorConfig
from fusion.synthetic import hardware as hw

FS = np.radians(250.0)


def _chip(peak_dps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A Gaussian swing burst (σ 40 ms) through the simulator's chip: 1 kHz clip → 5 Hz
    DLPF → 200 Hz (the method models the DLPF at 200 Hz: similar, not identical)."""
    t = np.arange(0.0, 2.0, 1e-3)
    burst = np.exp(-0.5 * ((t - 1.0) / 0.04) ** 2)
    w = np.zeros((t.size, 3))
    w[:, 1] = np.radians(peak_dps) * burst
    true = hw.lowpass2(w, 1000.0, 5.0)[4::5]
    meas = hw.lowpass2(np.clip(w, -FS, FS), 1000.0, 5.0)[4::5]
    valid = np.all(np.abs(meas - true) <= 0.01 * FS, axis=1)
    return true, meas, valid


def test_clipped_rotation_is_recovered() -> None:
    true, meas, valid = _chip(380.0)
    assert not valid.all()
    rec = desaturate_gyro(meas, valid, 200.0, 5.0, FS)
    angle = true[:, 1].sum() / 200.0
    lost = abs(meas[:, 1].sum() / 200.0 - angle) / angle
    left = abs(rec[:, 1].sum() / 200.0 - angle) / angle
    assert lost > 0.10  # the clip loses > 10 % of the swing ...
    assert left < 0.04  # ... and less than 4 % is left after desaturation
    np.testing.assert_array_equal(rec[:, [0, 2]], meas[:, [0, 2]])  # unclipped axes untouched


def test_no_flags_no_change() -> None:
    true, _, _ = _chip(200.0)
    valid = np.ones(true.shape[0], dtype=bool)
    np.testing.assert_array_equal(desaturate_gyro(true, valid, 200.0, 5.0, FS), true)
    acc = np.tile([0.0, 0.0, 9.81], (true.shape[0], 1))
    t = np.arange(true.shape[0]) / 200.0
    dt = np.full(t.size, 1 / 200.0)
    dt[0] = 0.0
    chip = SensorConfig(gyro_range_dps=250.0, dlpf_hz=5.0)
    off = FusionParams(settings=FilterSettings.extended(gyro_desaturation_smoothing=0.0),
                       gyro_offset_rad_s=None, sensor=chip)
    on = FusionParams(settings=FilterSettings.extended(), gyro_offset_rad_s=None, sensor=chip)
    q_off = estimate_arrays(true, acc, None, t, dt, off, gyr_valid=valid).quat
    q_on = estimate_arrays(true, acc, None, t, dt, on, gyr_valid=valid).quat
    np.testing.assert_array_equal(q_on, q_off)


def test_the_analysis_desaturates_from_the_recordings_own_chip_settings() -> None:
    """End to end: the paper-hardware walk (±250 °/s, 5 Hz DLPF in its configuration) with
    the extended preset recovers the shanks (measured 6.1° / 5.7° vs 18.7° / 17.2° without,
    seed 0); the same recording without the DLPF in its configuration is left as it was
    (nothing to invert against)."""
    from dataclasses import replace

    from bench.synthetic import orientation_rmse
    from fusion import analyse_recording, synthetic

    walk = synthetic.walk(seed=0, profile="paper_hardware")
    cals = synthetic.suit_calibrations(0, "paper_hardware")
    assert walk.recording.config.dlpf_hz == 5.0 and walk.recording.config.gyro_range_dps == 250

    def shanks(rec: object, settings: FilterSettings) -> list[float]:
        an = analyse_recording(rec, settings, calibrations=cals)  # type: ignore[arg-type]
        return [orientation_rmse(an.sensor_quat[s], walk.truth.sensor_quat[s])["total"]
                for s in ("left_shank", "right_shank")]

    on = shanks(walk.recording, FilterSettings.extended())
    off = shanks(walk.recording, FilterSettings.extended(gyro_desaturation_smoothing=0.0))
    assert max(on) < 8.0 and min(off) > 12.0, (on, off)
    unknown_chip = replace(walk.recording, config=replace(walk.recording.config, dlpf_hz=None))
    assert shanks(unknown_chip, FilterSettings.extended()) == off


def test_clipping_that_never_lets_go_is_left_as_measured() -> None:
    """Ten seconds of swings past full scale twice a second (say, running with a ±250 °/s
    gyro): the flagged spans merge into one window; no dense solve over it (it would grow
    with its length cubed, and extrapolate for seconds), the rates stay as measured — while
    one such swing alone is desaturated."""
    t = np.arange(0.0, 10.0, 1e-3)
    w = np.zeros((t.size, 3))
    w[:, 1] = np.radians(400.0) * np.sin(2.0 * np.pi * 1.0 * t)
    true = hw.lowpass2(w, 1000.0, 5.0)[4::5]
    meas = hw.lowpass2(np.clip(w, -FS, FS), 1000.0, 5.0)[4::5]
    valid = np.all(np.abs(meas - true) <= 0.01 * FS, axis=1)
    assert (~valid).mean() > 0.3
    np.testing.assert_array_equal(desaturate_gyro(meas, valid, 200.0, 5.0, FS), meas)
    one = slice(0, 200)  # the first second alone: its window is short, so it is worked on
    assert not np.array_equal(desaturate_gyro(meas[one], valid[one], 200.0, 5.0, FS),
                              meas[one])
