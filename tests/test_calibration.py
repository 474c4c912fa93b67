"""Calibration on a synthetic figure-eight with known hard/soft iron, gyro bias and dip."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass

import numpy as np
import pytest

from fusion.calibration import (
    CalibrationError,
    CalibrationRecord,
    CalibrationWarning,
    calibrate_module,
    check_field,
    fit_ellipsoid,
)
from fusion.conventions import GRAVITY_M_S2
from fusion.rest import detect_still, gyro_offset, initial_still_period
from fusion.rotations import (
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_to_rotvec,
    rotate,
)

FS = 200.0
FIELD_UT = 48.0
DIP_DEG = 55.0
HARD_IRON = np.array([20.0, -35.0, 12.0])
GYRO_BIAS = np.radians([2.0, -2.0, 2.0])  # 2 °/s per axis


def earth_field(norm: float = FIELD_UT, dip_deg: float = DIP_DEG) -> np.ndarray:
    """ENU field pointing north and *down* by the dip: B·[0, cos I, −sin I]."""
    i = np.radians(dip_deg)
    return norm * np.array([0.0, np.cos(i), -np.sin(i)])


def soft_iron(rng: np.random.Generator, amount: float = 0.05) -> np.ndarray:
    e = rng.uniform(-amount, amount, (3, 3))
    return np.eye(3) + 0.5 * (e + e.T)


@dataclass
class Session:
    t: np.ndarray
    q: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    moving: np.ndarray  # envelope > 0


def envelope(t: np.ndarray, rests: list[tuple[float, float]], ramp: float = 0.5) -> np.ndarray:
    """0 inside the rests, 1 in motion, smooth sin² ramps of ``ramp`` s after/before each rest."""
    dist = np.full(t.shape, np.inf)
    inside = np.zeros(t.shape, dtype=bool)
    for a, b in rests:
        inside |= (t >= a) & (t < b)
        dist = np.minimum(dist, np.where(t < a, a - t, np.where(t >= b, t - b, 0.0)))
    e = np.sin(0.5 * np.pi * np.clip(dist / ramp, 0.0, 1.0)) ** 2
    e[inside] = 0.0
    return e


def simulate(
    rng: np.random.Generator,
    *,
    duration: float = 40.0,
    rests: list[tuple[float, float]] | None = None,
    amplitude: float = 4.0,
    axes: np.ndarray | None = None,
    a_soft: np.ndarray | None = None,
    field: np.ndarray | None = None,
    mag_noise: float = 0.2,
) -> Session:
    """Random smooth rotations (sum of sinusoids in rotation-vector space) with rests.

    ``axes`` restricts the rotation vector to a subspace (rows), e.g. one axis only.
    """
    rests = [(0.0, 2.0), (duration - 2.0, duration)] if rests is None else rests
    t = np.arange(0.0, duration, 1.0 / FS)
    env = envelope(t, rests)
    freqs = rng.uniform(0.05, 0.35, (3, 3))
    phases = rng.uniform(0, 2 * np.pi, (3, 3))
    rv = np.zeros((t.size, 3))
    for k in range(3):
        rv[:, k] = amplitude / 3 * np.sin(2 * np.pi * freqs[k][:, None] * t + phases[k][:, None]
                                          ).sum(axis=0)
    rv *= env[:, None]
    if axes is not None:
        rv = rv @ axes.T @ axes
    q0 = quat_from_rotvec([0.3, -0.2, 1.0])
    q = quat_multiply(q0, quat_from_rotvec(rv))
    # body rates from consecutive orientations (sensor-frame increment q_i* ⊗ q_{i+1})
    inc = quat_to_rotvec(quat_multiply(quat_conjugate(q[:-1]), q[1:])) * FS
    w = np.vstack([inc, inc[-1:]])
    w[env == 0] = 0.0
    gyr = w + GYRO_BIAS + rng.normal(0, np.radians(0.08), w.shape)
    lin = env[:, None] * 0.8 * np.sin(2 * np.pi * np.outer(t, [0.7, 1.1, 0.9]))
    acc = rotate(quat_conjugate(q), np.array([0.0, 0.0, GRAVITY_M_S2]) + lin)
    acc += rng.normal(0, 0.03, acc.shape)
    b_earth = earth_field() if field is None else field
    m_true = rotate(quat_conjugate(q), b_earth)
    a_soft = np.eye(3) if a_soft is None else a_soft
    mag = m_true @ a_soft.T + HARD_IRON + rng.normal(0, mag_noise, m_true.shape)
    return Session(t, q, gyr, acc, mag, env > 0)


def still_session(rng: np.random.Generator, field: np.ndarray, a_soft: np.ndarray,
                  seconds: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """A later recording standing still in some other orientation: (mag, acc)."""
    n = int(seconds * FS)
    q = np.broadcast_to(quat_from_rotvec([-0.4, 0.5, 2.0]), (n, 4))
    m = rotate(quat_conjugate(q), field) @ a_soft.T + HARD_IRON + rng.normal(0, 0.2, (n, 3))
    a = rotate(quat_conjugate(q), [0.0, 0.0, GRAVITY_M_S2]) + rng.normal(0, 0.03, (n, 3))
    return m, a


# --- ellipsoid fit ----------------------------------------------------------------------------


def test_fit_recovers_hard_and_soft_iron() -> None:
    rng = np.random.default_rng(1)
    a = soft_iron(rng)
    s = simulate(rng, a_soft=a)
    fit = fit_ellipsoid(s.mag)
    assert np.max(np.abs(fit.hard_iron - HARD_IRON)) < 1.0
    # W is symmetric and, for a symmetric A, W·A is a scaled identity (det W = 1).
    w = fit.soft_iron
    assert np.allclose(w, w.T)
    assert np.linalg.det(w) == pytest.approx(1.0, rel=1e-9)
    wa = w @ a
    scale = np.trace(wa) / 3
    assert np.max(np.abs(wa / scale - np.eye(3))) < 0.01
    assert fit.field_norm == pytest.approx(FIELD_UT * np.linalg.det(a) ** (1 / 3), rel=0.005)
    assert fit.residual < 0.01  # noise 0.2 µT on 48 µT ≈ 0.4 %
    assert fit.coverage == 1.0
    assert np.all(fit.hard_iron_sd < 0.2)
    cal = fit.apply(s.mag)
    assert np.std(np.linalg.norm(cal, axis=1)) / fit.field_norm < 0.01


def test_fit_beats_algebraic_only_and_resists_outliers() -> None:
    rng = np.random.default_rng(2)
    a = soft_iron(rng)
    s = simulate(rng, a_soft=a, mag_noise=1.0)
    idx = rng.choice(s.t.size, 40, replace=False)
    s.mag[idx] += rng.normal(0, 30.0, (40, 3))  # disturbance spikes
    fit = fit_ellipsoid(s.mag)
    assert fit.n_rejected >= 30
    assert np.max(np.abs(fit.hard_iron - HARD_IRON)) < 1.0
    wa = fit.soft_iron @ a
    assert np.max(np.abs(wa / (np.trace(wa) / 3) - np.eye(3))) < 0.01


def test_rotation_part_of_soft_iron_is_unobservable() -> None:
    rng = np.random.default_rng(3)
    sym = soft_iron(rng)
    r = np.linalg.svd(np.eye(3) + rng.normal(0, 0.1, (3, 3)))[0]  # some rotation
    r *= np.linalg.det(r)
    a = r @ sym
    fit = fit_ellipsoid(simulate(rng, a_soft=a).mag)
    wa = fit.soft_iron @ a
    # W·A is a scaled rotation (the sphere is recovered) but not the identity.
    c = np.trace(wa @ wa.T) / 3
    assert np.max(np.abs(wa @ wa.T / c - np.eye(3))) < 0.02
    assert np.max(np.abs(wa / np.sqrt(c) - np.eye(3))) > 0.05


def test_single_axis_rotation_is_rejected() -> None:
    rng = np.random.default_rng(4)
    s = simulate(rng, axes=np.array([[0.0, 0.0, 1.0]]), amplitude=6.0)
    with pytest.raises(CalibrationError, match="plane"):
        fit_ellipsoid(s.mag)


def test_too_few_and_nan_samples() -> None:
    rng = np.random.default_rng(5)
    s = simulate(rng)
    with pytest.raises(CalibrationError, match="too few"):
        fit_ellipsoid(s.mag[::400])  # 20 samples
    with pytest.raises(CalibrationError, match="too few"):
        fit_ellipsoid(np.full((500, 3), np.nan))
    mag = s.mag.copy()
    mag[rng.random(mag.shape[0]) < 0.3, rng.integers(0, 3)] = np.nan
    fit = fit_ellipsoid(mag)
    assert np.max(np.abs(fit.hard_iron - HARD_IRON)) < 1.0
    assert fit.n_samples < 0.75 * mag.shape[0]


def test_small_cap_is_not_silently_accepted() -> None:
    rng = np.random.default_rng(6)
    s = simulate(rng, amplitude=0.5)  # ±~15–30° wobble: a cap of the sphere
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fit = fit_ellipsoid(s.mag)
        except CalibrationError:
            return
    assert fit.warnings
    assert any(issubclass(w.category, CalibrationWarning) for w in caught)


# --- rest detection ---------------------------------------------------------------------------


PLANTED = [(0.0, 2.0), (10.0, 12.5), (20.0, 21.2), (30.0, 32.0)]


def test_detect_still_finds_planted_rests_with_gyro_bias() -> None:
    rng = np.random.default_rng(7)
    s = simulate(rng, duration=32.0, rests=PLANTED)
    found = detect_still(s.gyr, s.acc, s.t)
    assert len(found) == len(PLANTED)
    for (a, b), (i, j) in zip(PLANTED, found, strict=True):
        start, stop = s.t[i], s.t[j - 1] + 1 / FS
        assert a - 0.01 <= start < a + 0.15
        assert b - 0.15 < stop <= b + 0.25  # the sin² ramp starts very slowly
    for i, j in found:
        # never more than a few samples of genuine motion inside a detected rest
        assert np.count_nonzero(np.linalg.norm(s.gyr[i:j] - GYRO_BIAS, axis=1) > 0.05) < 10
    assert initial_still_period(s.gyr, s.acc, s.t) == found[0]


def test_detect_still_tolerates_nans_and_rejects_steady_rotation() -> None:
    rng = np.random.default_rng(8)
    s = simulate(rng, duration=32.0, rests=PLANTED)
    gyr, acc = s.gyr.copy(), s.acc.copy()
    gyr[rng.choice(gyr.shape[0], 300, replace=False)] = np.nan
    acc_valid = np.ones(acc.shape[0], dtype=bool)
    acc_valid[2100:2110] = False  # an invalid burst inside the second rest
    acc[2100:2110] = 1e3
    found = detect_still(gyr, acc, s.t, acc_valid=acc_valid)
    assert len(found) == len(PLANTED)
    # A slow steady turn about the vertical: gyro deviation and accel are quiet, only the
    # window-mean gyro reveals it.
    n = 800
    t = np.arange(n) / FS
    turn = np.tile([0.0, 0.0, np.radians(20.0)], (n, 1)) + GYRO_BIAS
    acc_flat = np.tile([0.0, 0.0, GRAVITY_M_S2], (n, 1)) + rng.normal(0, 0.03, (n, 3))
    assert detect_still(turn + rng.normal(0, 1e-3, (n, 3)), acc_flat, t) == []
    assert initial_still_period(turn, acc_flat, t) is None


def test_initial_still_none_when_starting_in_motion() -> None:
    rng = np.random.default_rng(9)
    s = simulate(rng, duration=20.0, rests=[(3.0, 6.0)])
    assert detect_still(s.gyr, s.acc, s.t) != []
    assert initial_still_period(s.gyr, s.acc, s.t) is None


def test_gyro_offset_is_the_still_mean() -> None:
    rng = np.random.default_rng(10)
    s = simulate(rng)
    still = initial_still_period(s.gyr, s.acc, s.t)
    assert still is not None
    assert np.max(np.abs(gyro_offset(s.gyr, still) - GYRO_BIAS)) < np.radians(0.02)


# --- module calibration, record, field check --------------------------------------------------


def test_calibrate_module_and_record_round_trip() -> None:
    rng = np.random.default_rng(11)
    a = soft_iron(rng)
    s = simulate(rng, a_soft=a)
    mag_valid = np.zeros(s.t.size, dtype=bool)
    mag_valid[::3] = True  # HMC5883L at ~67 Hz: the other samples are stale repeats
    mag = s.mag.copy()
    mag[~mag_valid] = np.nan
    rec = calibrate_module(s.gyr, s.acc, mag, s.t, module="M3", mag_valid=mag_valid,
                           source="figure-eight test")
    assert rec.module == "M3"
    assert rec.gyro_offset_rad_s is not None
    assert np.max(np.abs(rec.gyro_offset_rad_s - GYRO_BIAS)) < np.radians(0.05)
    assert np.max(np.abs(rec.hard_iron - HARD_IRON)) < 1.0
    assert rec.dip_deg is not None and abs(rec.dip_deg - DIP_DEG) < 1.0
    assert rec.residual is not None and rec.residual < 0.01
    assert rec.created.endswith("Z") and "T" in rec.created

    text = json.dumps(rec.to_dict())
    back = CalibrationRecord.from_dict(json.loads(text))
    assert back.to_dict() == rec.to_dict()
    np.testing.assert_array_equal(back.apply_mag(s.mag[:50]), rec.apply_mag(s.mag[:50]))
    cal = rec.apply_mag(s.mag)
    assert cal.shape == s.mag.shape
    assert rec.apply_mag(s.mag.reshape(-1, 10, 3)).shape == (s.t.size // 10, 10, 3)
    ident = CalibrationRecord.identity("M1")
    np.testing.assert_array_equal(ident.apply_mag(s.mag), s.mag)
    assert CalibrationRecord.from_dict(json.loads(json.dumps(ident.to_dict()))).to_dict() == \
        ident.to_dict()


def test_check_field_flags_stronger_field_and_changed_dip() -> None:
    rng = np.random.default_rng(12)
    a = soft_iron(rng)
    s = simulate(rng, a_soft=a)
    rec = calibrate_module(s.gyr, s.acc, s.mag, s.t, module="M1")
    m, acc = still_session(rng, earth_field(), a)
    assert check_field(rec, m, acc, still=(0, m.shape[0])) == []
    m, acc = still_session(rng, earth_field(norm=1.2 * FIELD_UT), a)
    msgs = check_field(rec, m, acc, still=(0, m.shape[0]))
    assert len(msgs) == 1 and "norm" in msgs[0] and "+20" in msgs[0]
    m, acc = still_session(rng, earth_field(dip_deg=DIP_DEG + 10.0), a)
    msgs = check_field(rec, m, acc)
    assert len(msgs) == 1 and "dip" in msgs[0]
    assert check_field(CalibrationRecord.identity("M1"), m, acc) == []


def test_record_validates_shapes() -> None:
    with pytest.raises(ValueError, match="soft_iron"):
        CalibrationRecord(module="M1", created="2024-01-01T00:00:00Z", gyro_offset_rad_s=None,
                          hard_iron=np.zeros(3), soft_iron=np.eye(2), field_norm=1.0,
                          dip_deg=None, residual=None, n_samples=0)


@pytest.mark.parametrize("amplitude", [0.8, 1.2, 1.6, 3.0])
def test_partial_coverage_is_refused_warned_or_accurate(amplitude: float) -> None:
    """Never silently wrong: a fit is either refused, flagged, or close to the truth."""
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        a = soft_iron(rng)
        s = simulate(rng, a_soft=a, amplitude=amplitude)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CalibrationWarning)
            try:
                fit = fit_ellipsoid(s.mag)
            except CalibrationError:
                continue
        wa = fit.soft_iron @ a
        w_err = np.max(np.abs(wa / (np.trace(wa) / 3) - np.eye(3)))
        b_err = np.max(np.abs(fit.hard_iron - HARD_IRON))
        if fit.warnings:
            assert b_err < 2.0 and w_err < 0.02
        else:
            assert b_err < 0.2 and w_err < 0.002
            assert fit.conditioning >= 0.05
