"""Counts ↔ SI against the MPU-6050 and HMC5883L datasheet figures, and round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware import units
from hardware.protocol import (
    ConfigFrame,
    DataFrame,
    DeviceConfig,
    FrameType,
    ModuleBlock,
    Status,
    decode_all,
    encode_frame,
)

PROPERTY = settings(derandomize=True, deadline=None, max_examples=100)
G = 9.80665


def block(motion=(0, 0, 0), accel=(0, 0, 0), mag=(0, 0, 0), quat=(16384, 0, 0, 0),
          status=int(Status.DMP_VALID | Status.MAG_FRESH)) -> ModuleBlock:
    return ModuleBlock(tuple(motion), tuple(accel), tuple(mag), tuple(quat), status)


def raw(b: ModuleBlock, module: int = 0, seq: int = 0) -> DataFrame:
    return DataFrame(FrameType.RAW, seq, 5000 * seq, {module: b})


# ------------------------------------------------------------------ datasheet figures

def test_mpu6050_sensitivities() -> None:
    assert units.gyro_lsb_per_dps(250) == pytest.approx(131.072)
    for rng, datasheet in zip((250, 500, 1000, 2000), (131, 65.5, 32.8, 16.4), strict=True):
        assert round(units.gyro_lsb_per_dps(rng), 1) == pytest.approx(datasheet, abs=0.1)
    assert [units.accel_lsb_per_g(r) for r in (2, 4, 8, 16)] == [16384, 8192, 4096, 2048]
    with pytest.raises(ValueError, match="gyro full scale"):
        units.gyro_lsb_per_dps(300)
    with pytest.raises(ValueError, match="accel full scale"):
        units.accel_lsb_per_g(3)


def test_dlpf_and_hmc5883l_tables() -> None:
    assert [units.dlpf_bandwidth_hz(c) for c in range(7)] == [260, 184, 94, 44, 21, 10, 5]
    assert [units.dlpf_bandwidth_hz(c, "gyro") for c in range(7)] == [256, 188, 98, 42, 20, 10, 5]
    assert units.mag_lsb_per_gauss(1) == 1090 and units.mag_range_gauss(1) == 1.3
    assert units.mag_lsb_per_gauss(0) == 1370 and units.mag_lsb_per_gauss(7) == 230
    assert units.mag_range_gauss(7) == 8.1
    assert [units.mag_rate_hz(c) for c in range(7)] == [0.75, 1.5, 3, 7.5, 15, 30, 75]
    for bad in (lambda: units.mag_lsb_per_gauss(8), lambda: units.mag_rate_hz(7),
                lambda: units.dlpf_bandwidth_hz(7)):
        with pytest.raises(ValueError, match="code"):
            bad()


def test_raw_counts_to_si_at_datasheet_points() -> None:
    cfg = DeviceConfig(gyro_range_dps=250, accel_range_g=2, mag_gain_code=1)
    b = block(motion=(131, -262, 0), accel=(0, 0, 16384), mag=(1090, -545, 218))
    s = units.module_arrays([raw(b)], 0, cfg)
    assert s.frame_type is FrameType.RAW and s.delta_angle_rad is None
    assert s.gyr_rad_s is not None and s.acc_m_s2 is not None
    np.testing.assert_allclose(np.degrees(s.gyr_rad_s[0]), [131 / 131.072, -262 / 131.072, 0])
    np.testing.assert_allclose(s.acc_m_s2[0], [0, 0, G])
    # registers X, Z, Y = 1090, -545, 218 → x 1 Ga, y 0.2 Ga, z -0.5 Ga
    np.testing.assert_allclose(s.mag_ut[0], [100.0, 20.0, -50.0])
    assert s.mag_valid[0] and s.mag_fresh[0] and s.quat_valid[0]


def test_full_scale_at_2000_dps_and_16_g() -> None:
    cfg = DeviceConfig(gyro_range_dps=2000, accel_range_g=16)
    assert units.gyro_rad_s([16384], cfg)[0] == pytest.approx(math.radians(1000.0))
    assert units.accel_m_s2([2048], cfg)[0] == pytest.approx(G)


def test_live_increments() -> None:
    b = block(motion=(16384, -32768, 1), accel=(4096, 0, -8))
    f = DataFrame(FrameType.LIVE, 3, 75_000, {2: b})
    s = units.module_arrays([f], 2, DeviceConfig())
    assert s.gyr_rad_s is None and s.delta_angle_rad is not None
    assert s.delta_velocity_m_s is not None
    np.testing.assert_allclose(s.delta_angle_rad[0], [0.5, -1.0, 2.0**-15])
    np.testing.assert_allclose(s.delta_velocity_m_s[0], [1.0, 0.0, -8 / 4096])
    assert s.gyro_saturated[0] and not s.accel_saturated[0]  # -32768 is the format's limit


def test_axis_map() -> None:
    """Map [+2, -1, +3]: IMU x = mag y, IMU y = -mag x, IMU z = mag z."""
    cfg = DeviceConfig(mag_gain_code=1, mag_axis_map=(2, -1, 3))
    field, valid = units.mag_ut_from_counts([[109, 327, 218]], cfg)  # X, Z, Y registers
    assert valid[0]
    np.testing.assert_allclose(field[0], [20.0, -10.0, 30.0])
    np.testing.assert_array_equal(units.mag_axis_matrix((1, 2, 3)), np.eye(3))
    for bad in ((1, 1, 3), (1, 2), (0, 1, 2), (1, 2, -4)):
        with pytest.raises(ValueError, match="signed permutation"):
            units.mag_axis_matrix(bad)


def test_magnetometer_overflow_is_invalid() -> None:
    cfg = DeviceConfig()
    field, valid = units.mag_ut_from_counts([[-4096, 0, 0], [0, 0, -4096], [2047, -2048, 0],
                                             [2048, 0, 0]], cfg)
    assert valid.tolist() == [False, False, True, False]
    assert np.isnan(field[0]).all() and np.isfinite(field[2]).all()
    flagged = block(mag=(10, 10, 10), status=int(Status.MAG_OVERFLOW))
    s = units.module_arrays([raw(flagged)], 0, cfg)
    assert not s.mag_valid[0] and np.isnan(s.mag_ut[0]).all()


def test_quaternion_q14() -> None:
    q, ok = units.quat_from_q14([[16384, 0, 0, 0], [0, 0, 0, 0], [11585, 11585, 0, 0],
                                 [-8000, 0, 0, 0]])
    assert ok.tolist() == [True, False, True, True]
    np.testing.assert_allclose(q[0], [1, 0, 0, 0])
    np.testing.assert_allclose(q[2], [math.sqrt(0.5), math.sqrt(0.5), 0, 0])
    np.testing.assert_allclose(q[3], [-1, 0, 0, 0])
    assert np.isnan(q[1]).all()
    s = units.module_arrays([raw(block(status=0))], 0, DeviceConfig())  # DMP not valid
    assert not s.quat_valid[0] and np.isnan(s.quat[0]).all()


def test_scales_refuse_unknown_quaternion_format() -> None:
    with pytest.raises(ValueError, match="q14"):
        units.scales(DeviceConfig(quat_format=1))


# ---------------------------------------------------------------------- round trips

configs = st.builds(
    DeviceConfig,
    gyro_range_dps=st.sampled_from(units.GYRO_RANGES_DPS),
    accel_range_g=st.sampled_from(units.ACCEL_RANGES_G),
    mag_gain_code=st.integers(0, 7),
    mag_axis_map=st.permutations([1, 2, 3]).flatmap(
        lambda p: st.tuples(*[st.sampled_from([a, -a]) for a in p])),
)
unit = st.floats(-1.0, 1.0)
vec = st.tuples(unit, unit, unit).map(np.array)


@PROPERTY
@given(configs, vec, vec)
def test_imu_round_trip_within_one_lsb(cfg: DeviceConfig, g: np.ndarray, a: np.ndarray) -> None:
    gyr = g * math.radians(cfg.gyro_range_dps)
    acc = a * cfg.accel_range_g * G
    gc, gsat = units.gyro_counts(gyr, cfg)
    ac, asat = units.accel_counts(acc, cfg)
    s = units.scales(cfg)
    # |value| ≤ full scale: only +full scale (32 768 counts) is out of int16 and saturates
    assert gsat == bool(gyr.max() > 32767.5 * s.gyro_rad_s)
    assert asat == bool(acc.max() > 32767.5 * s.accel_m_s2)
    ok_g = np.abs(gyr) < 32767 * s.gyro_rad_s
    np.testing.assert_array_less(np.abs(units.gyro_rad_s(gc, cfg) - gyr)[ok_g],
                                 s.gyro_rad_s * 0.5 + 1e-12)
    ok_a = np.abs(acc) < 32767 * s.accel_m_s2
    np.testing.assert_array_less(np.abs(units.accel_m_s2(ac, cfg) - acc)[ok_a],
                                 s.accel_m_s2 * 0.5 + 1e-12)


@PROPERTY
@given(configs, vec)
def test_magnetometer_round_trip_within_one_lsb(cfg: DeviceConfig, v: np.ndarray) -> None:
    s = units.scales(cfg)
    field = v * 2040 * s.mag_ut  # within the 12-bit range on every axis
    counts, overflow = units.mag_counts_xzy(field, cfg)
    assert not overflow
    back, valid = units.mag_ut_from_counts(counts, cfg)
    assert valid
    np.testing.assert_array_less(np.abs(back - field), s.mag_ut * 0.5 + 1e-9)


@PROPERTY
@given(configs, st.integers(0, 2), st.floats(1.01, 10.0), st.booleans())
def test_magnetometer_overflow_round_trip(cfg: DeviceConfig, axis: int, factor: float,
                                          negative: bool) -> None:
    s = units.scales(cfg)
    field = np.array([10.0, -20.0, 30.0])
    field[axis] = (-1 if negative else 1) * 2048 * factor * s.mag_ut
    counts, overflow = units.mag_counts_xzy(field, cfg)
    assert overflow and (counts == units.MAG_OVERFLOW).sum() == 1
    assert np.all((counts == units.MAG_OVERFLOW) | (np.abs(counts) <= 2048))
    _, valid = units.mag_ut_from_counts(counts, cfg)
    assert not valid


def test_mag_counts_register_order_and_inverse_map() -> None:
    cfg = DeviceConfig(mag_gain_code=1, mag_axis_map=(2, -1, 3))
    counts, _ = units.mag_counts_xzy([20.0, -10.0, 30.0], cfg)  # µT on the IMU axes
    assert counts.tolist() == [109, 327, 218]  # registers X, Z, Y


@PROPERTY
@given(vec, vec)
def test_increments_round_trip(theta: np.ndarray, dv: np.ndarray) -> None:
    tc, tsat = units.delta_angle_counts(theta * 0.999)
    vc, vsat = units.delta_velocity_counts(dv * 7.99)
    assert not tsat and not vsat
    assert np.abs(units.delta_angle_rad(tc) - theta * 0.999).max() <= 2.0**-16 + 1e-15
    assert np.abs(units.delta_velocity_m_s(vc) - dv * 7.99).max() <= 2.0**-13 + 1e-15


@PROPERTY
@given(st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_round_trip(q: tuple[float, float, float, float]) -> None:
    qn = np.array(q) / np.linalg.norm(q)
    back, ok = units.quat_from_q14(units.quat_q14_counts(qn))
    assert ok
    assert np.abs(back - qn).max() < 2.0 / 16384


def test_saturation_clips_and_flags() -> None:
    cfg = DeviceConfig(gyro_range_dps=250, accel_range_g=2)
    counts, sat = units.gyro_counts([[math.radians(300), 0, 0], [0, 0, 0]], cfg)
    assert counts[0, 0] == 32767 and sat.tolist() == [True, False]
    counts, sat = units.accel_counts([0, -3 * G, 0], cfg)
    assert counts[1] == -32768 and sat
    with pytest.raises(ValueError, match="finite"):
        units.counts_from_si([np.nan], 1.0)


# ---------------------------------------------------------------- frames → arrays

def test_module_arrays_over_a_decoded_stream() -> None:
    cfg = DeviceConfig(gyro_range_dps=500, accel_range_g=4, mag_gain_code=2)
    present = block(motion=(655, 0, 0), accel=(0, 8192, 0), mag=(820, 0, 0))
    broken = block(status=int(Status.READ_ERROR))
    frames = [
        ConfigFrame(0, 0, cfg),
        DataFrame(FrameType.RAW, 1, 5_000, {3: present, 4: present}),
        DataFrame(FrameType.RAW, 2, 10_000, {4: present}),  # module 3 absent
        DataFrame(FrameType.RAW, 3, 15_000, {3: broken}),
        DataFrame(FrameType.RAW, 4, 20_000, {3: present}),
    ]
    wire = b"".join(map(encode_frame, frames))
    decoded = decode_all(wire)
    s = units.module_arrays(decoded, 3, cfg)
    assert len(s) == 4
    np.testing.assert_allclose(s.time_s, [0.005, 0.010, 0.015, 0.020])
    assert s.seq.tolist() == [1, 2, 3, 4]
    assert s.present.tolist() == [True, False, True, True]
    assert s.ok.tolist() == [True, False, False, True]
    assert s.gyr_rad_s is not None and s.acc_m_s2 is not None
    assert np.isnan(s.gyr_rad_s[1]).all() and np.isnan(s.gyr_rad_s[2]).all()
    np.testing.assert_allclose(np.degrees(s.gyr_rad_s[0, 0]), 655 / 65.536)
    np.testing.assert_allclose(s.acc_m_s2[3], [0, G, 0])
    np.testing.assert_allclose(s.mag_ut[0], [100.0, 0, 0])
    assert s.mag_valid.tolist() == [True, False, False, True]
    assert s.quat_valid.tolist() == [True, False, False, True]
    every = units.all_module_arrays(decoded, DeviceConfig(module_mask=0))
    assert sorted(every) == [3, 4] and every[4].present.tolist() == [True, True, False, False]


def test_module_arrays_prefers_unwrapped_time() -> None:
    t0 = (1 << 32) - 5_000
    frames = [DataFrame(FrameType.LIVE, 65535, t0, {0: block()}),
              DataFrame(FrameType.LIVE, 0, (t0 + 25_000) % (1 << 32), {0: block()})]
    s = units.module_arrays(decode_all(b"".join(map(encode_frame, frames))), 0, DeviceConfig())
    assert s.seq.tolist() == [65535, 65536]
    np.testing.assert_allclose(np.diff(s.time_s), 0.025)


def test_module_arrays_refuses_mixed_streams_and_bad_modules() -> None:
    frames = [DataFrame(FrameType.RAW, 0, 0, {0: block()}),
              DataFrame(FrameType.LIVE, 1, 1, {0: block()})]
    with pytest.raises(ValueError, match="mix"):
        units.module_arrays(frames, 0, DeviceConfig())
    with pytest.raises(ValueError, match="module index"):
        units.module_arrays(frames[:1], 7, DeviceConfig())
    empty = units.module_arrays([], 0, DeviceConfig(stream_type=FrameType.RAW))
    assert len(empty) == 0 and empty.frame_type is FrameType.RAW and empty.mag_ut.shape == (0, 3)
