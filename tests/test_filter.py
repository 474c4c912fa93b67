"""Stage-1 filter physics: the shared suite every orientation filter must pass, plus tests
that fail if a sign of Eq. 2/3/7 flipped, if the magnetometer, the PI integral term or the
gyro offset were ignored, or if streaming and batch disagreed."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fusion import kernel
from fusion.filter import DoubleStageFilter, FilterState
from fusion.rotations import (
    euler_zyx,
    geodesic_angle,
    quat_about_z,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    rotate,
)
from fusion.settings import FilterSettings

RATE = 200.0
FIELD = np.array([0.0, 18.0, -45.0])  # ENU µT, dip ≈ 68° as in central Europe
Q0 = quat_normalize(np.array([0.9, 0.1, -0.2, 0.3]))
#: Fast gains, so that convergence tests are short; the physics does not depend on them.
FAST = FilterSettings(kp_per_s=1.0, acc_time_constant_s=0.1, mag_weight=1.0, ki_per_s2=0.005)


def ideal(q: np.ndarray, gyr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    acc = rotate(quat_conjugate(q), [0.0, 0.0, 9.81])
    mag = rotate(quat_conjugate(q), FIELD)
    return gyr, acc, mag


def constant_rate(w: np.ndarray, seconds: float, q0: np.ndarray = Q0) -> tuple[np.ndarray, ...]:
    """Exact orientation and ideal measurements of a constant body-frame rate ``w``."""
    n = int(seconds * RATE)
    t = np.arange(n) / RATE
    q = quat_multiply(q0, quat_from_rotvec(np.outer(t, w)))
    return (q, *ideal(q, np.tile(w, (n, 1))))


def run(settings: FilterSettings, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray | None,
        q0: np.ndarray, **kw: object) -> np.ndarray:
    f = DoubleStageFilter(settings, initial_orientation=q0, use_magnetometer=mag is not None)
    dt = np.full(len(gyr), 1.0 / RATE)
    dt[0] = 0.0
    return f.update(gyr, acc, mag, dt, **kw)  # type: ignore[arg-type]


def deg(a: np.ndarray) -> np.ndarray:
    return np.degrees(a)


@pytest.mark.parametrize("integration", ["paper", "exact"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_pure_rotation_about_each_axis(integration: str, axis: int) -> None:
    w = np.zeros(3)
    w[axis] = np.radians(90.0)
    q, gyr, acc, mag = constant_rate(w, 4.0)
    est = run(FilterSettings(integration=integration), gyr, acc, mag, q[0])  # type: ignore[arg-type]
    assert est.shape == (len(q), 4)
    assert deg(geodesic_angle(est, q)).max() < 0.05


def test_still_sensor_stays_put_and_output_length() -> None:
    q, gyr, acc, mag = constant_rate(np.zeros(3), 5.0)
    est = run(FilterSettings(), gyr, acc, mag, q[0])
    assert est.shape == (1000, 4)
    assert deg(geodesic_angle(est, q)).max() < 1e-6


def test_eq7_first_order_update_matches_exponential_map_to_third_order() -> None:
    """One Eq. 7 step (row 3: φq0 − θq1 + αq3) against exact integration q⊗exp(σ/2)."""
    rng = np.random.default_rng(7)
    zero_gain = FilterSettings(kp_per_s=0.0, ki_per_s2=0.0)
    for _ in range(200):
        q0 = quat_normalize(rng.normal(size=4))
        sigma = rng.normal(size=3) * 0.02  # a 200 Hz step at up to ~4 rad/s
        exact = quat_multiply(q0, quat_from_rotvec(sigma))
        gyr = (sigma / 0.005)[None, :]
        f = DoubleStageFilter(zero_gain, initial_orientation=q0)
        step = f.update(gyr, np.array([[0.0, 0.0, 9.81]]), None, np.array([0.005]))
        err = float(geodesic_angle(step[0], exact))
        assert err < np.linalg.norm(sigma) ** 3  # first order + normalisation: O(|σ|³)
        # the paper's printed row 3 (−αq3) would be wrong to first order
        w, x, y, z = q0
        a, p, t = sigma
        printed = q0 + 0.5 * np.array([-a * x - p * y - t * z, a * w + t * y - p * z,
                                       p * w - t * x - a * z, t * w + p * x - a * y])
        if abs(a * z) > 1e-3:
            assert float(geodesic_angle(quat_normalize(printed), exact)) > 10 * err


@pytest.mark.parametrize("mag", [True, False])
def test_eq2_accelerometer_correction_removes_a_tilt_error(mag: bool) -> None:
    q, gyr, acc, m = constant_rate(np.zeros(3), 10.0)
    tilted = quat_multiply(quat_from_rotvec([np.radians(30.0), 0.0, 0.0]), q[0])
    est = run(FAST, gyr, acc, m if mag else None, tilted)
    roll_pitch_err = deg(np.abs(euler_zyx(est[-1])[:2] - euler_zyx(q[-1])[:2]))
    assert deg(geodesic_angle(est[0], q[0])) > 29
    assert roll_pitch_err.max() < 0.5


def heading_error_deg(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    e = quat_multiply(est, quat_conjugate(truth))
    return deg(2 * np.arctan(np.abs(e[..., 3] / e[..., 0])))


@pytest.mark.parametrize("mode", ["vector", "heading"])
def test_eq3_magnetometer_removes_a_heading_error_and_is_really_used(mode: str) -> None:
    q, gyr, acc, mag = constant_rate(np.zeros(3), 30.0)
    off = quat_multiply(quat_about_z(np.radians(40.0)), q[0])
    s = replace(FAST, mag_correction=mode, mag_weight=5.0)  # type: ignore[arg-type]
    est = run(s, gyr, acc, mag, off)
    assert heading_error_deg(est[0], q[0]) > 39
    assert heading_error_deg(est[-1], q[-1]) < 1.0
    no_mag = run(replace(s, mag_weight=0.0), gyr, acc, mag, off)
    assert heading_error_deg(no_mag[-1], q[-1]) > 39


def test_dip_does_not_bias_roll_or_pitch_at_rest() -> None:
    """Eq. 3's reference direction has a vertical component: no tilt from the dip."""
    q, gyr, acc, mag = constant_rate(np.zeros(3), 20.0)
    est = run(FilterSettings(acc_weight=1.0, mag_weight=5.0), gyr, acc, mag, q[0])
    assert deg(geodesic_angle(est, q)).max() < 1e-6


def test_pi_integral_term_learns_a_gyro_offset() -> None:
    level = np.array([1.0, 0.0, 0.0, 0.0])  # sensor x, y horizontal: the bias only tilts
    q, gyr, acc, _ = constant_rate(np.zeros(3), 60.0, level)
    bias = np.array([0.02, -0.015, 0.0])  # rad/s on the tilt axes
    s = replace(FAST, kp_per_s=1.0, ki_per_s2=0.05, integral_limit_rad_s=0.1)
    p_only = run(replace(s, ki_per_s2=0.0), gyr + bias, acc, None, q[0])
    with_i = DoubleStageFilter(s, initial_orientation=q[0], use_magnetometer=False)
    dt = np.full(len(q), 1 / RATE)
    est = with_i.update(gyr + bias, acc, None, dt)
    p_err = deg(geodesic_angle(p_only[-1], q[-1]))
    assert p_err == pytest.approx(deg(np.linalg.norm(bias)) / 1.0, rel=0.1)  # bias / K_p
    assert deg(geodesic_angle(est[-1], q[-1])) < 0.05 * p_err
    learnt = s.ki_per_s2 * with_i.state.integral_term_rad_s
    np.testing.assert_allclose(learnt, -bias, atol=2e-3)


def test_gaps_keep_their_rotation_in_the_gyro_integral() -> None:
    q, gyr, acc, _mag = constant_rate(np.array([0.0, 0.0, 1.0]), 3.0)
    keep = np.ones(len(q), bool)
    keep[200:210] = False  # ten dropped frames while turning at 1 rad/s (2.9° unseen)
    t = np.arange(len(q))[keep] / RATE
    dt = np.concatenate([[0.0], np.diff(t)])
    f = DoubleStageFilter(FilterSettings(kp_per_s=0.0, ki_per_s2=0.0), initial_orientation=q[0])
    est = f.update(gyr[keep], acc[keep], None, dt)
    assert deg(geodesic_angle(est[-1], q[-1])) < 0.01
    assert f.diagnostics.gyro_bridged_samples == 1


def test_non_finite_gyro_samples_are_bridged_not_fatal() -> None:
    q, gyr, acc, _mag = constant_rate(np.array([0.5, 0.0, 0.0]), 2.0)
    bad = gyr.copy()
    bad[100:105] = np.nan
    est = run(FilterSettings(kp_per_s=0.0, ki_per_s2=0.0), bad, acc, None, q[0])
    assert np.all(np.isfinite(est))
    assert deg(geodesic_angle(est[-1], q[-1])) < 1e-3  # first-order Eq. 7 error only


def test_flagged_accelerometer_samples_do_not_tilt_the_estimate() -> None:
    q, gyr, acc, mag = constant_rate(np.zeros(3), 5.0)
    corrupt = acc.copy()
    corrupt[200:600] += np.array([15.0, 0.0, 0.0])  # a large linear acceleration
    ok = np.ones(len(q), bool)
    ok[200:600] = False
    est = run(FAST, gyr, corrupt, mag, q[0], acc_valid=ok)
    assert deg(geodesic_angle(est, q)).max() < 1e-6
    leaky = run(FAST, gyr, corrupt, mag, q[0])
    assert deg(geodesic_angle(leaky, q)).max() > 5


def test_stale_magnetometer_samples_keep_the_heading_gain() -> None:
    """A 75 Hz magnetometer beside a 200 Hz gyro corrects heading as fast as a 200 Hz one."""
    q, gyr, acc, mag = constant_rate(np.zeros(3), 20.0)
    off = quat_multiply(quat_about_z(np.radians(30.0)), q[0])
    s = FilterSettings(mag_correction="heading")
    full = run(s, gyr, acc, mag, off)
    k = np.arange(len(q))
    fresh = np.floor(k * 75 / RATE) != np.floor((k - 1) * 75 / RATE)
    slow = run(s, gyr, acc, mag, off, mag_valid=fresh)
    assert 0.3 < fresh.mean() < 0.45
    e_full, e_slow = heading_error_deg(full, q), heading_error_deg(slow, q)
    i = int(3.0 * RATE)  # mid-convergence
    assert e_slow[i] == pytest.approx(e_full[i], abs=0.5)


def test_streaming_in_chunks_is_bit_identical_to_batch() -> None:
    rng = np.random.default_rng(3)
    n = 3000
    w = np.cumsum(rng.normal(size=(n, 3)), axis=0) * 0.01
    gyr = w + rng.normal(size=(n, 3)) * 0.01
    acc = np.tile([0.3, -0.2, 9.7], (n, 1)) + rng.normal(size=(n, 3)) * 0.2
    mag = np.tile([10.0, 15.0, -40.0], (n, 1)) + rng.normal(size=(n, 3))
    mag_ok = rng.random(n) < 0.4
    dt = np.full(n, 0.005)
    s = FilterSettings()
    batch = DoubleStageFilter(s).update(gyr, acc, mag, dt, mag_valid=mag_ok)
    stream = DoubleStageFilter(s)
    parts, i = [], 0
    for size in rng.integers(1, 300, size=100):
        j = min(n, i + int(size))
        if j - i == 1:
            parts.append(stream.update(gyr[i], acc[i], mag[i], dt[i], mag_valid=mag_ok[i:j])[None])
        else:
            parts.append(stream.update(gyr[i:j], acc[i:j], mag[i:j], dt[i:j],
                                       mag_valid=mag_ok[i:j]))
        i = j
        if i == n // 2:  # save, serialise and restore the state mid-way
            saved = FilterState.from_dict(stream.state.to_dict())
            stream = DoubleStageFilter(s)
            stream.restore(saved)
        if i >= n:
            break
    assert np.array_equal(np.concatenate(parts), batch, equal_nan=True)


def test_filter_starts_from_the_first_accelerometer_and_magnetometer_sample() -> None:
    q, gyr, acc, mag = constant_rate(np.zeros(3), 1.0)
    acc[:5] = np.nan
    f = DoubleStageFilter(FilterSettings())
    est = f.update(gyr, acc, mag, np.full(len(q), 1 / RATE))
    assert np.all(np.isnan(est[:5]))
    assert np.all(f.diagnostics.flags[:5] & kernel.F_NOT_INIT)
    assert deg(geodesic_angle(est[5:], q[5:])).max() < 1e-6


def test_settings_refuse_unsafe_values() -> None:
    with pytest.raises(ValueError, match="kp_per_s"):
        FilterSettings(kp_per_s=-1.0)
    with pytest.raises(ValueError, match="integration"):
        FilterSettings(integration="rk4")  # type: ignore[arg-type]
    assert FilterSettings.from_dict(FilterSettings().to_dict()) == FilterSettings()
