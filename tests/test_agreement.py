"""Bland–Altman statistics, their interval coverage under autocorrelation, heading alignment."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from scipy import signal

from fusion.agreement import (
    align_heading,
    bland_altman,
    compare_angles,
    compare_orientations,
    effective_sample_size,
    wrap_deg,
)
from fusion.rotations import geodesic_angle, quat_about_z, quat_from_rotvec, quat_multiply

Z = 1.96


def ar1(rng: np.random.Generator, n: int, rho: float, sd: float = 1.0) -> np.ndarray:
    """Stationary AR(1) with marginal SD ``sd``."""
    e = rng.standard_normal(n) * sd * math.sqrt(1.0 - rho**2)
    return signal.lfilter([1.0], [1.0, -rho], e, zi=[rho * sd * rng.standard_normal()])[0]


def covers(ci: tuple[float, float], truth: float) -> bool:
    return ci[0] <= truth <= ci[1]


def coverage(sim, n_rep: int = 200, **kw):  # type: ignore[no-untyped-def]
    """Share of repetitions whose bias / LoA intervals contain the truth; naive bias coverage."""
    rng = np.random.default_rng(12345)
    hit = np.zeros(4)
    n_eff = []
    for _ in range(n_rep):
        d, truth_bias, truth_sd, strides = sim(rng)
        st, _ = bland_altman(d, np.zeros_like(d), wrap=False, strides=strides, **kw)
        lo, hi = truth_bias - Z * truth_sd, truth_bias + Z * truth_sd
        naive = Z * np.nanstd(d, ddof=1) / math.sqrt(st.n)
        hit += [covers(st.bias_ci, truth_bias), covers(st.loa_low_ci, lo),
                covers(st.loa_high_ci, hi), abs(st.bias - truth_bias) <= naive]
        n_eff.append(st.n_eff)
    return hit / n_rep, float(np.median(n_eff))


# --- basic statistics -------------------------------------------------------------------------


def test_identical_inputs_give_zero() -> None:
    x = np.linspace(-50, 50, 500)
    st, pts = bland_altman(x, x)
    assert st.bias == 0 and st.rmse == 0 and st.sd == 0
    assert st.bias_ci == (0.0, 0.0) and st.loa_low_ci == (0.0, 0.0)
    assert st.n == 500 and st.unit == "deg"
    np.testing.assert_allclose(pts.mean, x)
    assert json.loads(json.dumps(st.to_dict()))["n"] == 500


def test_constant_offset_plus_white_noise() -> None:
    rng = np.random.default_rng(0)
    ref = 30 * np.sin(np.linspace(0, 20, 4000))
    est = ref + 3.0 + rng.normal(0, 2.0, ref.size)
    st, pts = bland_altman(est, ref)
    assert st.bias == pytest.approx(3.0, abs=0.1)
    assert st.sd == pytest.approx(2.0, rel=0.05)
    assert st.rmse == pytest.approx(math.sqrt(9 + 4), rel=0.05)
    assert st.loa_low == pytest.approx(st.bias - Z * st.sd, abs=1e-3)
    assert st.n_eff > 0.8 * st.n  # white noise: nearly every sample counts
    assert covers(st.bias_ci, 3.0) and covers(st.loa_high_ci, 3.0 + Z * 2.0)
    np.testing.assert_allclose(pts.diff, est - ref)


def test_white_noise_coverage() -> None:
    def sim(rng):  # type: ignore[no-untyped-def]
        return 1.5 + rng.normal(0, 2.0, 1000), 1.5, 2.0, None

    cov, n_eff = coverage(sim)
    assert np.all(cov[:3] >= 0.90), cov
    assert cov[3] >= 0.90  # the naive interval is right for i.i.d. data
    assert n_eff > 900


def test_ar1_coverage_where_naive_fails() -> None:
    """ρ = 0.99 at 200 Hz (τ ≈ 1 s): 4000 samples hold only ≈ 20 independent ones."""
    n, rho = 4000, 0.99

    def sim(rng):  # type: ignore[no-untyped-def]
        return 2.0 + ar1(rng, n, rho, 1.5), 2.0, 1.5, None

    cov, n_eff = coverage(sim)
    true_n_eff = n * (1 - rho) / (1 + rho)
    assert 0.7 * true_n_eff < n_eff < 1.4 * true_n_eff
    assert np.all(cov[:3] >= 0.90), cov
    assert cov[3] < 0.30, cov  # i.i.d. CI: badly under-covers


def test_stride_units_coverage() -> None:
    """Per-stride random offsets plus autocorrelated within-stride error, unequal strides."""
    sd_b, sd_w = 0.8, 1.0

    def sim(rng):  # type: ignore[no-untyped-def]
        lengths = rng.integers(180, 240, 25)
        parts = [rng.normal(0, sd_b) + ar1(rng, m, 0.97, sd_w) for m in lengths]
        edges = np.concatenate([[0], np.cumsum(lengths)])
        strides = [(int(a), int(b)) for a, b in itertools.pairwise(edges)]
        return 1.0 + np.concatenate(parts), 1.0, math.hypot(sd_b, sd_w), strides

    cov, n_eff = coverage(sim)
    assert n_eff == 25
    assert np.all(cov[:3] >= 0.90), cov
    assert cov[3] < 0.5, cov


def test_block_bootstrap_coverage() -> None:
    n, rho = 3000, 0.95

    def sim(rng):  # type: ignore[no-untyped-def]
        return ar1(rng, n, rho, 1.0), 0.0, 1.0, None

    cov, _ = coverage(sim, n_rep=100, block_len="auto", n_boot=500)
    assert np.all(cov[:3] >= 0.85), cov


def test_effective_sample_size() -> None:
    rng = np.random.default_rng(3)
    x = ar1(rng, 20000, 0.9)
    assert effective_sample_size(x) == pytest.approx(20000 * 0.1 / 1.9, rel=0.3)
    assert effective_sample_size(np.ones(10)) == 10
    assert 2 <= effective_sample_size(np.arange(100.0)) <= 10  # a trend: hardly independent


# --- wrapping, NaNs, errors -------------------------------------------------------------------


def test_wrapping_across_180() -> None:
    rng = np.random.default_rng(4)
    ref = wrap_deg(179.0 + rng.normal(0, 3.0, 500))
    est = wrap_deg(ref + 2.5 + rng.normal(0, 0.5, 500))
    assert np.any(ref > 170) and np.any(est < -170)
    st, pts = bland_altman(est, ref)
    assert st.bias == pytest.approx(2.5, abs=0.1)
    assert st.sd < 0.6
    assert np.all(np.abs(pts.mean) > 165)  # circular midpoints, not ~0
    raw, _ = bland_altman(est, ref, wrap=False)
    assert raw.sd > 50
    assert wrap_deg(180.0) == 180.0 and wrap_deg(-180.0) == 180.0 and wrap_deg(540.0) == 180.0


def test_nan_pairs_are_dropped() -> None:
    rng = np.random.default_rng(5)
    ref = rng.normal(0, 10, 1000)
    est = ref + 1.0 + rng.normal(0, 1.0, 1000)
    est[::7] = np.nan
    ref[3::11] = np.nan
    ok = np.isfinite(est) & np.isfinite(ref)
    st, pts = bland_altman(est, ref)
    assert st.n == ok.sum() == pts.diff.size
    assert st.bias == pytest.approx(np.mean(est[ok] - ref[ok]), abs=1e-12)
    assert np.all(np.isfinite([st.sd, st.rmse, *st.bias_ci, *st.loa_high_ci]))


def test_tiny_and_bad_inputs() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        bland_altman([1.0, 2.0], [1.0, 2.5])
    with pytest.raises(ValueError, match="at least 3"):
        bland_altman([1.0, np.nan, 2.0, np.nan], [1.0, 2.0, np.nan, 3.0])
    with pytest.raises(ValueError, match="equal length"):
        bland_altman(np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match="2 strides"):
        bland_altman(np.arange(10.0), np.zeros(10), strides=[(0, 10)])
    with pytest.raises(ValueError, match="outside"):
        bland_altman(np.arange(10.0), np.zeros(10), strides=[(0, 5), (5, 11)])
    with pytest.raises(ValueError, match="not both"):
        bland_altman(np.arange(10.0), np.zeros(10), strides=[(0, 5), (5, 10)], block_len=3)


# --- orientations -----------------------------------------------------------------------------


def smooth_orientations(rng: np.random.Generator, n: int = 3000, still: int = 400
                        ) -> np.ndarray:
    """Gait-like: a still stand, then smooth tilts of ±30° and a slowly turning heading."""
    t = np.arange(n) / 200.0
    env = np.clip((t - still / 200.0) / 0.5, 0, 1)
    f = rng.uniform(0.5, 1.5, 3)
    rv = np.stack([0.5 * np.sin(2 * np.pi * f[0] * t), 0.4 * np.sin(2 * np.pi * f[1] * t + 1),
                   np.zeros(n)], axis=1) * env[:, None]
    heading = quat_about_z(2.0 + 1.5 * env * np.sin(2 * np.pi * 0.1 * t))
    return quat_multiply(heading, quat_from_rotvec(rv))


def noisy(rng: np.random.Generator, q: np.ndarray, deg: float) -> np.ndarray:
    return quat_multiply(q, quat_from_rotvec(rng.normal(0, np.radians(deg), (q.shape[0], 3))))


def test_align_heading_recovers_planted_offset() -> None:
    rng = np.random.default_rng(6)
    q_est = smooth_orientations(rng)
    q_ref = quat_multiply(quat_about_z(np.radians(-37.0)), noisy(rng, q_est, 0.3))
    q_ref[10:20] = np.nan  # lost packets in the still period
    aligned, offset = align_heading(q_est, q_ref, (0, 400))
    assert offset == pytest.approx(37.0, abs=0.1)
    ok = np.all(np.isfinite(aligned), axis=1)
    assert np.degrees(np.max(geodesic_angle(aligned[ok], q_est[ok]))) < 2.5


def test_align_heading_circular_mean_near_180() -> None:
    rng = np.random.default_rng(7)
    q_est = smooth_orientations(rng)
    q_ref = quat_multiply(quat_about_z(np.radians(-179.0)), noisy(rng, q_est, 1.0))
    _, offset = align_heading(q_est, q_ref, (0, 400))
    assert abs(wrap_deg(offset - 179.0)) < 0.3  # offsets straddle ±180: a plain mean fails


def test_compare_orientations_with_and_without_alignment() -> None:
    rng = np.random.default_rng(8)
    q_est = smooth_orientations(rng)
    q_ref = quat_multiply(quat_about_z(np.radians(37.0)), noisy(rng, q_est, 0.5))
    raw = compare_orientations(q_est, q_ref)
    assert raw.heading_offset_deg is None
    assert raw.per_axis["z_yaw"].bias == pytest.approx(-37.0, abs=0.2)
    assert abs(raw.per_axis["x_roll"].bias) < 0.2 and abs(raw.per_axis["y_pitch"].bias) < 0.2
    assert raw.geodesic_rmse_deg == pytest.approx(37.0, abs=0.5)
    res = compare_orientations(q_est, q_ref, still=(0, 400), align=True)
    assert res.heading_offset_deg == pytest.approx(-37.0, abs=0.2)
    for axis in ("x_roll", "y_pitch", "z_yaw"):
        st = res.per_axis[axis]
        assert abs(st.bias) < 0.2 and st.rmse < 1.0
        assert st.n == q_est.shape[0] and res.points[axis].diff.size == st.n
    # three i.i.d. axes of 0.5° each: geodesic RMS ≈ 0.5·√3
    assert res.geodesic_rmse_deg == pytest.approx(0.5 * math.sqrt(3), rel=0.1)
    json.dumps(res.to_dict())
    with pytest.raises(ValueError, match="still"):
        compare_orientations(q_est, q_ref, align=True)


def test_compare_orientations_ignores_sign_and_nans() -> None:
    rng = np.random.default_rng(9)
    q = smooth_orientations(rng)
    q_ref = -q  # same rotations, other hemisphere
    q_ref[100:150] = np.nan
    res = compare_orientations(q, q_ref)
    assert res.n == q.shape[0] - 50
    assert res.geodesic_rmse_deg < 1e-6
    assert all(abs(s.bias) < 1e-6 for s in res.per_axis.values())


def test_compare_angles() -> None:
    rng = np.random.default_rng(10)
    ref = np.stack([40 * np.sin(np.linspace(0, 30, 2000)), np.zeros(2000), np.ones(2000)], 1)
    est = ref + np.array([1.0, -2.0, 0.0]) + rng.normal(0, 0.5, ref.shape)
    names = ("flexion", "adduction", "internal_rotation")
    out = compare_angles(est, ref, names, strides=[(i, i + 200) for i in range(0, 2000, 200)])
    assert list(out) == list(names)
    assert out["flexion"].bias == pytest.approx(1.0, abs=0.1)
    assert out["adduction"].bias == pytest.approx(-2.0, abs=0.1)
    assert out["flexion"].n_eff == 10
    with pytest.raises(ValueError):
        compare_angles(est, ref, names[:2])
