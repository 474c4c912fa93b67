"""The stage-1 extensions beyond the paper (issue 7): rest-time gyro bias, the accelerometer in
the almost-inertial frame, magnetic disturbance rejection, recovery from gyro saturation. Each
has a case that fails without it;
the plain paper form (the defaults) is bit-identical to the filter before the extensions."""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import fusion
from fusion import kernel
from fusion.filter import DoubleStageFilter, FilterState
from fusion.rotations import (
    quat_about_z,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    rotate,
)
from fusion.settings import EXTENDED_BASE_VALUES, EXTENDED_VALUES, EXTENSION_VALUES, FilterSettings

RATE = 200.0
FIELD = np.array([0.0, 18.0, -45.0])  # ENU µT
REFERENCE = Path(__file__).parent / "data" / "plain_filter_reference.npz"

def reference_input(n: int = 3000, rate_hz: float = 200.0) -> dict[str, np.ndarray]:
    """Seeded motion with linear acceleration, a magnetic disturbance, a gap, invalid samples."""
    rng = np.random.default_rng(7)
    t = np.arange(n) / rate_hz
    gyr = 0.8 * np.sin(np.outer(t, [0.7, 1.3, 0.4]) + [0.0, 1.0, 2.0]) + rng.normal(0, 0.01, (n, 3))  # noqa: RUF005 (numpy broadcasting)
    gyr[:400] = rng.normal(0, 0.004, (400, 3)) + [0.01, -0.02, 0.005]  # noqa: RUF005 (numpy broadcasting)
    acc = np.tile([0.3, -0.2, 9.7], (n, 1)) + 2.0 * np.sin(np.outer(t, [3.0, 2.0, 5.0]))
    acc += rng.normal(0, 0.05, (n, 3))
    mag = np.tile([5.0, 18.0, -42.0], (n, 1)) + rng.normal(0, 0.3, (n, 3))
    mag[1500:1800] += [30.0, -10.0, 5.0]
    gyr_ok = np.ones(n, bool)
    gyr_ok[900:903] = False
    acc_ok = np.ones(n, bool)
    acc_ok[1200:1210] = False
    mag_ok = np.ones(n, bool)
    mag_ok[::3] = False
    dt = np.full(n, 1.0 / rate_hz)
    dt[0] = 0.0
    dt[2000] = 0.02  # a dropped frame
    return {"gyr": gyr, "acc": acc, "mag": mag, "dt": dt, "t": np.cumsum(dt),
            "gyr_ok": gyr_ok, "acc_ok": acc_ok, "mag_ok": mag_ok}


def _dt(n: int) -> np.ndarray:
    dt = np.full(n, 1.0 / RATE)
    dt[0] = 0.0
    return dt


def heading_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    e = quat_multiply(q_est, quat_conjugate(q_true))
    return np.degrees(2.0 * np.arctan(np.abs(e[..., 3] / e[..., 0])))


def tilt_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    e = quat_multiply(q_est, quat_conjugate(q_true))
    return np.degrees(2.0 * np.arccos(np.clip(np.sqrt(e[..., 0] ** 2 + e[..., 3] ** 2), 0, 1)))


# ------------------------------------------------------------------ the plain form, unchanged

def test_defaults_are_the_plain_form() -> None:
    s = FilterSettings()
    assert not s.rest_bias and not s.mag_rejection
    assert s.acc_inertial_time_constant_s == 0.0 and s.acc_gate_m_s2 == 0.0


@pytest.mark.parametrize("name,settings", [
    ("default", FilterSettings()),
    ("exact_vector", FilterSettings(integration="exact", mag_correction="vector",
                                    kp_per_s=0.5, acc_time_constant_s=0.5)),
])
@pytest.mark.parametrize("use_mag", [True, False])
def test_plain_form_bit_identical_to_before_the_extensions(name: str, settings: FilterSettings,
                                                           use_mag: bool) -> None:
    """Output of the filter before issue 7 (tests/data, made with that commit's kernel)."""
    ref = np.load(REFERENCE)
    d = reference_input()
    f = DoubleStageFilter(settings, initial_orientation=[1, 0, 0, 0], use_magnetometer=use_mag)
    q = f.update(d["gyr"], d["acc"], d["mag"] if use_mag else None, d["dt"],
                 gyr_valid=d["gyr_ok"], acc_valid=d["acc_ok"], mag_valid=d["mag_ok"])
    key = f"{name}_{'9d' if use_mag else '6d'}"
    np.testing.assert_array_equal(q[::25], ref[f"{key}_q"])
    np.testing.assert_array_equal(f.diagnostics.flags, ref[f"{key}_flags"])
    old = ref[f"{key}_state"]
    np.testing.assert_array_equal(f.state.vector[:old.size], old)
    assert not np.any(f.state.vector[old.size:])  # the extensions' entries stay untouched


def test_plain_estimate_orientation_bit_identical_to_before() -> None:
    d = reference_input()
    q = fusion.estimate_orientation(d["gyr"], d["acc"], d["mag"], None, timestamps=d["t"])
    np.testing.assert_array_equal(q[::25], np.load(REFERENCE)["estimate_q"])


def test_switched_off_extensions_ignore_their_other_parameters() -> None:
    d = reference_input()
    other = FilterSettings(rest_gyr_threshold_rad_s=1.0, rest_bias_time_constant_s=0.1,
                           mag_dip_tolerance_deg=1.0, mag_new_field_s=1.0)
    qs = [DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0]).update(
        d["gyr"], d["acc"], d["mag"], d["dt"]) for s in (FilterSettings(), other)]
    np.testing.assert_array_equal(qs[0], qs[1])


# --------------------------------------------------------------------- settings and state

def test_extended_preset_turns_everything_on() -> None:
    s = FilterSettings.extended()
    assert s.rest_bias and s.mag_rejection and s.acc_inertial_time_constant_s > 0.0
    for k, v in EXTENDED_VALUES.items():
        assert getattr(s, k) == v
    assert FilterSettings.extended(kp_per_s=0.3).kp_per_s == 0.3
    assert FilterSettings.from_dict(s.to_dict()) == s
    assert s.coefficients(True).shape == (kernel.N_COEFFS,)


def test_extended_preset_retunes_the_base_but_single_extensions_do_not() -> None:
    s = FilterSettings.extended()
    assert s.integration == "exact" and s.gyro_samples == "interval_mean"
    for k, v in EXTENDED_BASE_VALUES.items():
        assert getattr(s, k) == v
    for name, group in EXTENSION_VALUES.items():
        one = FilterSettings.with_extension(name)
        assert one.integration == "paper" and one.gyro_samples == "instantaneous"
        for k, v in group.items():
            assert getattr(one, k) == v
    assert FilterSettings().integration == "paper"  # the default (plain form) is untouched


@pytest.mark.parametrize("field", ["rest_min_duration_s", "acc_inertial_time_constant_s",
                                   "mag_norm_tolerance", "mag_dip_tolerance_deg",
                                   "mag_new_field_s", "acc_gate_m_s2",
                                   "sat_stance_min_duration_s", "sat_acc_gain"])
def test_extension_fields_are_validated(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        FilterSettings(**{field: -1.0})
    with pytest.raises(ValueError, match=field):
        FilterSettings(**{field: float("nan")})


def test_extended_chunked_run_with_state_round_trip_is_bit_identical() -> None:
    d = reference_input()
    d["acc"][:400] = [0.3, -0.2, 9.7]  # at rest at the start, so the bias learns
    s = FilterSettings.extended()
    ok = {"gyr_valid": d["gyr_ok"], "acc_valid": d["acc_ok"], "mag_valid": d["mag_ok"]}
    whole = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0])
    q_all = whole.update(d["gyr"], d["acc"], d["mag"], d["dt"], **ok)
    parts, flags = [], []
    cuts = [0, 1, 417, 1499, 1650, 2000, 3000]
    state = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0]).state
    for a, b in itertools.pairwise(cuts):
        f = DoubleStageFilter(s)
        f.restore(FilterState.from_dict(state.to_dict()))  # through JSON-able form
        parts.append(f.update(d["gyr"][a:b], d["acc"][a:b], d["mag"][a:b], d["dt"][a:b],
                              **{k: v[a:b] for k, v in ok.items()}))
        flags.append(f.diagnostics.flags)
        state = f.state
    np.testing.assert_array_equal(np.concatenate(parts), q_all)
    np.testing.assert_array_equal(np.concatenate(flags), whole.diagnostics.flags)
    np.testing.assert_array_equal(state.vector, whole.state.vector)
    assert np.any(whole.diagnostics.flags & kernel.F_REST)
    assert np.any(whole.diagnostics.flags & kernel.F_MAG_DISTURBED)


def test_version_1_state_is_still_accepted() -> None:
    v1 = {"version": 1, "vector": [1.0, 0, 0, 0] + [0.0] * 10 + [1.0, 0.0, 0.0]}
    st = FilterState.from_dict(v1)
    assert st.vector.shape == (kernel.STATE_SIZE,) and st.initialised
    assert FilterState.from_dict(st.to_dict()).vector.tolist() == st.vector.tolist()
    with pytest.raises(ValueError):
        FilterState.from_dict({"version": 2, "vector": v1["vector"]})


def test_version_2_state_is_still_accepted() -> None:
    v2 = np.zeros(kernel.S_STANCE_T)
    v2[0], v2[kernel.S_INIT], v2[kernel.S_BIAS] = 1.0, 1.0, 0.01
    st = FilterState.from_dict({"version": 2, "vector": v2.tolist()})
    assert st.vector.shape == (kernel.STATE_SIZE,) and st.initialised
    assert st.gyro_bias_rad_s[0] == 0.01 and not np.any(st.vector[kernel.S_STANCE_T:])
    with pytest.raises(ValueError):
        FilterState.from_dict({"version": 3, "vector": v2.tolist()})


# -------------------------------------------------------------- 1. rest-time gyro bias

def test_bias_appearing_mid_recording_at_rest_is_learnt() -> None:
    """6-axis, at rest: a z bias (heading: no accelerometer can see it) turns on at 10 s."""
    n = int(60 * RATE)
    rng = np.random.default_rng(1)
    q0 = quat_normalize(np.array([0.95, 0.1, -0.2, 0.2]))
    bias = np.array([0.004, -0.003, 0.02])  # rad/s (1.1 °/s about z)
    gyr = rng.normal(0.0, 0.002, (n, 3))
    gyr[int(10 * RATE):] += bias
    acc = np.tile(rotate(quat_conjugate(q0), [0.0, 0.0, 9.81]), (n, 1))
    acc += rng.normal(0.0, 0.02, (n, 3))
    q_true = np.tile(q0, (n, 1))
    out = {}
    for on in (False, True):
        s = FilterSettings(rest_min_duration_s=1.5 if on else 0.0)
        f = DoubleStageFilter(s, initial_orientation=q0, use_magnetometer=False)
        q = f.update(gyr, acc, None, _dt(n))
        out[on] = float(heading_deg(q[-1], q0))
        if on:
            np.testing.assert_allclose(f.state.gyro_bias_rad_s, bias, atol=np.radians(0.05))
            assert f.diagnostics.rest_share > 0.9
    # the bias change is below the rest threshold, so rest holds and b follows within ~2.5 s
    assert out[True] < 4.0 and out[False] > 30.0
    del q_true


def test_a_slowly_wobbling_rest_moves_the_bias_by_its_mean() -> None:
    """A hand-held 'rest': a 1.1 °/s wobble about z passes the rest test. With the window the
    bias is the rest's mean (≈ 0), not the low-passed rate of its last half second."""
    n = int(5 * RATE)
    t = np.arange(n) / RATE
    w = np.column_stack([np.zeros(n), np.zeros(n), 0.02 * np.sin(2 * np.pi * 0.4 * t)])
    q = np.empty((n, 4))
    q[0] = [1.0, 0, 0, 0]
    for i in range(1, n):
        q[i] = quat_normalize(quat_multiply(q[i - 1], quat_from_rotvec(w[i] / RATE)))
    acc = rotate(quat_conjugate(q), np.array([0.0, 0.0, 9.81]))
    bias = {}
    for window in (0.0, 10.0):
        s = FilterSettings(rest_min_duration_s=0.5, rest_bias_time_constant_s=0.5,
                           rest_bias_window_s=window)
        f = DoubleStageFilter(s, initial_orientation=q[0], use_magnetometer=False)
        f.update(w, acc, None, _dt(n))
        assert f.diagnostics.rest_share > 0.8
        bias[window] = abs(float(np.degrees(f.state.gyro_bias_rad_s[2])))
    assert bias[10.0] < 0.1 and bias[0.0] > 0.3
    assert FilterSettings.extended().rest_bias_window_s == 10.0


def test_rest_is_not_detected_while_moving() -> None:
    n = int(20 * RATE)
    t = np.arange(n) / RATE
    w = np.column_stack([0.5 * np.sin(2 * t), 0.3 * np.cos(3 * t), 0.4 * np.sin(t)])
    q = np.empty((n, 4))
    q[0] = [1.0, 0, 0, 0]
    for i in range(1, n):
        q[i] = quat_normalize(quat_multiply(q[i - 1], quat_from_rotvec(w[i] / RATE)))
    acc = rotate(quat_conjugate(q), np.array([0.0, 0.0, 9.81]))
    f = DoubleStageFilter(FilterSettings(rest_min_duration_s=1.5), initial_orientation=q[0],
                          use_magnetometer=False)
    f.update(w, acc, None, _dt(n))
    assert f.diagnostics.rest_share == 0.0
    assert not np.any(f.state.gyro_bias_rad_s)


# ---------------------------------------------- 2. accelerometer under linear acceleration

def test_correlated_linear_accelerations_do_not_tilt_the_estimate() -> None:
    """Zero-mean horizontal and vertical accelerations in phase (heel strike and push-off):
    the mean of the normalised specific force is tilted, its mean in earth axes is not."""
    n = int(90 * RATE)
    t = np.arange(n) / RATE
    q0 = quat_normalize(np.array([0.9, 0.2, 0.1, 0.3]))
    phase = 2 * np.pi * 1.0 * t
    lin = np.column_stack([6.0 * np.sin(phase), np.zeros(n), 6.0 * np.sin(phase)])
    lin += np.column_stack([np.zeros(n), np.zeros(n), 4.0 * np.sin(3 * phase) ** 5])
    acc = rotate(quat_conjugate(q0), lin + [0.0, 0.0, 9.81])  # noqa: RUF005 (numpy broadcasting)
    gyr = np.zeros((n, 3))
    mag = np.tile(rotate(quat_conjugate(q0), FIELD), (n, 1))
    err = {}
    for on in (False, True):
        s = FilterSettings(acc_inertial_time_constant_s=3.0 if on else 0.0)
        q = DoubleStageFilter(s, initial_orientation=q0).update(gyr, acc, mag, _dt(n))
        err[on] = float(np.max(tilt_deg(q[-int(30 * RATE):], q0)))
    assert err[True] < 0.5 and err[False] > 3.0 * max(err[True], 0.5)


def test_inertial_accelerometer_filter_converges_while_turning() -> None:
    """A tilt error at the start is removed while the sensor turns (the filtered force's frame
    follows the gyro), with no oscillation."""
    n = int(60 * RATE)
    w = np.array([0.0, 0.0, 1.5])
    t = np.arange(n) / RATE
    q_true = quat_multiply(np.array([1.0, 0, 0, 0]), quat_from_rotvec(np.outer(t, w)))
    acc = rotate(quat_conjugate(q_true), np.array([0.0, 0.0, 9.81]))
    mag = rotate(quat_conjugate(q_true), FIELD)
    start = quat_from_rotvec(np.radians([8.0, -5.0, 0.0]))
    s = FilterSettings(acc_inertial_time_constant_s=3.0, acc_time_constant_s=0.0,
                       acc_weight=5.0)
    q = DoubleStageFilter(s, initial_orientation=start).update(np.tile(w, (n, 1)), acc, mag,
                                                               _dt(n))
    tilt = tilt_deg(q, q_true)
    assert tilt[-1] < 0.2 and np.max(tilt[int(30 * RATE):]) < 0.3


# ---------------------------------------------------- 3. magnetic disturbance rejection

def _turning_with_magnet(seconds: float, magnet: tuple[float, float], extra: np.ndarray
                         ) -> tuple[np.ndarray, ...]:
    n = int(seconds * RATE)
    t = np.arange(n) / RATE
    w = np.array([0.0, 0.0, 0.3])
    q_true = quat_multiply(quat_normalize(np.array([0.98, 0.1, 0.1, 0.0])),
                           quat_from_rotvec(np.outer(t, w)))
    field = np.tile(FIELD, (n, 1))
    near = (t >= magnet[0]) & (t < magnet[1])
    field[near] += extra
    mag = rotate(quat_conjugate(q_true), field)
    acc = rotate(quat_conjugate(q_true), np.array([0.0, 0.0, 9.81]))
    return q_true, np.tile(w, (n, 1)), acc, mag, t


def test_magnet_near_the_sensor_is_rejected() -> None:
    q_true, gyr, acc, mag, t = _turning_with_magnet(40.0, (15.0, 25.0),
                                                    np.array([25.0, -10.0, 15.0]))
    fast = FilterSettings(kp_per_s=0.5, mag_weight=1.0)
    err, share = {}, {}
    for on in (False, True):
        s = replace(fast, mag_norm_tolerance=0.1 if on else 0.0)
        f = DoubleStageFilter(s, initial_orientation=q_true[0])
        q = f.update(gyr, acc, mag, _dt(len(t)))
        err[on] = float(np.max(heading_deg(q, q_true)))
        share[on] = f.diagnostics.magnetic_disturbance_share
        if on:
            disturbed = (f.diagnostics.flags & kernel.F_MAG_DISTURBED) != 0
            assert np.all(disturbed[(t >= 15.0) & (t < 25.0)])
            assert not np.any(disturbed[(t < 15.0) | (t > 26.0)])
    assert err[True] < 0.5 and err[False] > 10.0
    assert share[False] == 0.0 and share[True] == pytest.approx(0.25, abs=0.03)


def test_calibration_reference_is_used() -> None:
    """With a calibration record that names the field, a magnet present from the start is
    rejected from the first sample (a learnt reference would take the magnet for the room)."""
    q_true, gyr, acc, mag, t = _turning_with_magnet(20.0, (0.0, 10.0),
                                                    np.array([25.0, -10.0, 15.0]))
    dip = float(np.degrees(np.arcsin(-FIELD[2] / np.linalg.norm(FIELD))))
    cal = fusion.CalibrationRecord.identity("m")
    cal = replace(cal, field_norm=float(np.linalg.norm(FIELD)), dip_deg=dip)
    s = FilterSettings(kp_per_s=0.5, mag_weight=1.0, mag_norm_tolerance=0.1)
    f = DoubleStageFilter(s, cal, initial_orientation=q_true[0])
    q = f.update(gyr, acc, mag, _dt(len(t)))
    assert np.all(f.diagnostics.flags[: int(10 * RATE)] & kernel.F_MAG_DISTURBED)
    assert float(np.max(heading_deg(q, q_true))) < 0.5
    ref = f.state.mag_reference
    assert ref is not None and ref[0] == pytest.approx(np.linalg.norm(FIELD), rel=1e-6)


def test_a_lasting_new_field_is_eventually_accepted() -> None:
    """Another room: the field changes for good; after mag_new_field_s of turning it is the
    reference and corrects the heading again."""
    q_true, gyr, acc, mag, t = _turning_with_magnet(80.0, (10.0, 1e9),
                                                    np.array([0.0, 6.0, -6.0]))
    s = FilterSettings(kp_per_s=0.5, mag_weight=1.0, mag_norm_tolerance=0.1,
                       mag_new_field_s=20.0, mag_new_field_min_gyr_rad_s=0.2)
    f = DoubleStageFilter(s, initial_orientation=q_true[0])
    f.update(gyr, acc, mag, _dt(len(t)))
    disturbed = (f.diagnostics.flags & kernel.F_MAG_DISTURBED) != 0
    assert np.all(disturbed[(t > 10.1) & (t < 29.0)])
    assert not np.any(disturbed[t > 32.0])
    ref = f.state.mag_reference
    assert ref is not None and ref[0] == pytest.approx(
        np.linalg.norm(FIELD + np.array([0.0, 6.0, -6.0])), rel=0.02)


def test_estimate_module_reports_the_disturbed_share() -> None:
    q_true, gyr, acc, mag, t = _turning_with_magnet(40.0, (15.0, 25.0),
                                                    np.array([25.0, -10.0, 15.0]))
    gyr = gyr.copy()
    gyr[: int(3 * RATE)] = 0.0  # an initial still period
    q_true = q_true.copy()
    from fusion.estimate import estimate_arrays
    from fusion.filter import FusionParams

    est = estimate_arrays(gyr, acc, mag, t, _dt(len(t)),
                          FusionParams(settings=FilterSettings.extended()))
    assert est.diagnostics.magnetic_disturbance_share == pytest.approx(0.25, abs=0.05)
    plain = estimate_arrays(gyr, acc, mag, t, _dt(len(t)), FusionParams())
    assert plain.diagnostics.magnetic_disturbance_share == 0.0
    del q_true


def test_heading_is_unaffected_without_a_disturbance() -> None:
    q_true, gyr, acc, mag, t = _turning_with_magnet(30.0, (0.0, 0.0), np.zeros(3))
    s = FilterSettings(kp_per_s=0.5, mag_weight=1.0)
    qa = DoubleStageFilter(s, initial_orientation=q_true[0]).update(gyr, acc, mag, _dt(len(t)))
    f = DoubleStageFilter(replace(s, mag_norm_tolerance=0.1), initial_orientation=q_true[0])
    qb = f.update(gyr, acc, mag, _dt(len(t)))
    np.testing.assert_allclose(qa, qb, atol=1e-12)
    assert f.diagnostics.magnetic_disturbance_share == 0.0
    assert quat_about_z is not None


def test_a_steel_object_by_the_right_shank_leaves_the_knee_within_2_deg() -> None:
    """The issue's clinic case, in the synthetic lab: a 30 µT local field by the right shank
    (M6) during the walk. The plain form lets it turn the shank's heading, which shows as knee
    internal rotation (> 4° RMSE); with the extensions the field is judged disturbed (norm /
    dip off the calibration's) and the heading held by the gyro: every knee angle within 2°.
    Not covered: a disturbance that only turns the field (norm and dip unchanged, e.g. the
    lab's default 12 µT horizontal one, +1.5 µT, −2.4° dip) is invisible to a norm/dip test and
    still turns the knee's rotation by ≈ 3° — the hinge-constraint flexion
    (``fusion.joint_axis``) is immune to it, rotation is not."""
    from fusion import analyse_recording, synthetic
    from fusion.synthetic import MagDisturbance

    walk = synthetic.walk(0, "clean", mag_disturbance=MagDisturbance(module="M6",
                                                                      strength_ut=30.0))
    cals = synthetic.suit_calibrations(0, "clean")
    truth = walk.truth.joint_angles_deg["right_knee"]

    def knee_rmse(settings: FilterSettings) -> tuple[np.ndarray, float | None]:
        a = analyse_recording(walk.recording, settings, calibrations=cals)
        err = a.joint_angles_deg["right_knee"] - truth
        ok = np.all(np.isfinite(err), axis=1)
        return np.sqrt(np.mean(err[ok] ** 2, axis=0)), \
            a.quality["right_shank"].magnetic_disturbance_share

    plain, plain_share = knee_rmse(FilterSettings())
    extended, share = knee_rmse(FilterSettings.extended())
    assert plain[2] > 4.0, f"the disturbance should turn the plain knee: {plain}"
    assert np.all(extended < 2.0), f"extended knee RMSE {extended} (plain {plain})"
    assert plain_share is None and share is not None and share > 0.2


# --------------------------------------------------------- 4. recovery from gyro saturation

def clipped_strides(n_strides: int = 6, peak_dps: float = 400.0) -> dict[str, np.ndarray]:
    """A foot-like pitch: 2 s still, strides of a fast forward lobe (clipped at ±250 °/s, as
    the MPU-6050's, and flagged) and a slower backward one of the same area (the net rotation
    is zero), each followed by a 0.45 s stance, then 4 s still. Horizontal linear accelerations
    of ±6 m/s² in the swings."""
    h = 1.0 / RATE

    def lobe(m: int, peak: float) -> np.ndarray:
        return peak * np.sin(np.pi * (np.arange(m) + 0.5) / m)

    fwd = lobe(40, np.radians(peak_dps))
    back = lobe(90, -np.radians(peak_dps) * 40 / 90)
    stride = np.concatenate([fwd, back, np.zeros(90)])
    w_x = np.concatenate([np.zeros(int(2 * RATE)), np.tile(stride, n_strides),
                          np.zeros(int(4 * RATE))])
    n = w_x.size
    theta = np.cumsum(w_x) * h
    q_true = quat_from_rotvec(np.column_stack([theta, np.zeros(n), np.zeros(n)]))
    lin = np.zeros((n, 3))
    swing = w_x != 0.0
    lin[swing, 1] = 6.0 * np.sin(2 * np.pi * 3.0 * np.arange(n)[swing] * h)
    acc = rotate(quat_conjugate(q_true), lin + [0.0, 0.0, 9.81])  # noqa: RUF005 (numpy broadcasting)
    full_scale = np.radians(250.0)
    gyr = np.column_stack([np.clip(w_x, -full_scale, full_scale), np.zeros(n), np.zeros(n)])
    return {"gyr": gyr, "acc": acc, "mag": rotate(quat_conjugate(q_true), FIELD),
            "dt": _dt(n), "gyr_ok": np.abs(w_x) <= full_scale, "q_true": q_true,
            "rest_start": np.array(n - int(4 * RATE))}


def test_inclination_recovers_at_the_stance_after_saturation() -> None:
    """Without extension 4 the clipped forward lobes tilt the estimate stride after stride and
    the inertial low pass keeps it tilted into the final rest; with it, each stance re-learns
    the inclination: within 1° by the end of every stance and 1 s into the final rest."""
    d = clipped_strides()
    i0 = int(d["rest_start"])
    stance_ends = i0 - 1 - 220 * np.arange(6)
    err = {}
    for on in (False, True):
        s = FilterSettings.extended(sat_stance_min_duration_s=0.05 if on else 0.0)
        q = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0]).update(
            d["gyr"], d["acc"], d["mag"], d["dt"], gyr_valid=d["gyr_ok"])
        err[on] = tilt_deg(q, d["q_true"])
    assert np.max(err[True][stance_ends]) < 1.0 and np.max(err[True][i0 + 200:]) < 1.0
    assert err[False][i0 + 200] > 10.0


def test_saturation_recovery_changes_nothing_without_flagged_saturation() -> None:
    """The extension acts only after a finite gyro sample flagged invalid: unflagged data (the
    clean profile, BROAD) give bit-identical output with and without it."""
    d = clipped_strides()
    qs = [DoubleStageFilter(FilterSettings.extended(sat_stance_min_duration_s=m),
                            initial_orientation=[1, 0, 0, 0]).update(
        d["gyr"], d["acc"], d["mag"], d["dt"]) for m in (0.0, 0.05)]
    np.testing.assert_array_equal(qs[0], qs[1])


def test_saturation_recovery_chunked_run_is_bit_identical() -> None:
    d = clipped_strides(n_strides=3)
    s = FilterSettings.extended()
    assert s.sat_stance_min_duration_s > 0.0
    whole = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0])
    q_all = whole.update(d["gyr"], d["acc"], d["mag"], d["dt"], gyr_valid=d["gyr_ok"])
    # cuts inside a swing's clipped span, at a stance's start and in the middle of one
    cuts = [0, 405, 545, 560, 600, 800, d["dt"].size]
    state = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0]).state
    parts = []
    for a, b in itertools.pairwise(cuts):
        f = DoubleStageFilter(s)
        f.restore(FilterState.from_dict(state.to_dict()))
        parts.append(f.update(d["gyr"][a:b], d["acc"][a:b], d["mag"][a:b], d["dt"][a:b],
                              gyr_valid=d["gyr_ok"][a:b]))
        state = f.state
    np.testing.assert_array_equal(np.concatenate(parts), q_all)
    np.testing.assert_array_equal(state.vector, whole.state.vector)
