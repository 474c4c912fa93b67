"""Agreement between two orientation sources: RMSE and Bland–Altman (paper Figs. 5–6).

Arrays in, dataclasses out: nothing here knows how the orientations were produced.

Why the confidence intervals need care: at 200 Hz consecutive differences between two filters
are almost the same number (drift and lag errors are slow), so the ``n`` samples are worth far
fewer independent observations. Treating them as i.i.d. gives intervals that are too narrow
by a factor ``√(n/n_eff)`` — tens for typical gait trials. Three honest alternatives:

- ``strides`` given: the strides are the independent units (Bland & Altman 2007, "multiple
  observations per individual, true value varying"). LoA from the between- plus within-stride
  variance components; bias CI from the stride means with a t quantile; LoA CI by the MOVER
  method (Zou 2013) on those components.
- otherwise: an effective sample size from the autocorrelation of the differences,
  ``n_eff = n / (1 + 2 Σ_k ρ_k)`` (positive lags until the first non-positive ``ρ_k``, capped to
  ``[2, n]``), with bias CI ``± t·sd/√n_eff`` and LoA CI ``± t·√(3 sd²/n_eff)`` (Bland & Altman
  1986's approximate SE with ``n_eff`` for ``n``).
- ``block_len``: a moving-block bootstrap of the difference series for all three intervals.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from fusion.conventions import EULER_AXES
from fusion.rotations import (
    FloatArray,
    euler_zyx,
    geodesic_angle,
    heading_rotation,
    quat_about_z,
    quat_multiply,
    quat_normalize,
    wrap_angle,
)

__all__ = [
    "AgreementStats",
    "BlandAltmanPoints",
    "OrientationAgreement",
    "TooFewPairsError",
    "align_heading",
    "bland_altman",
    "compare_angles",
    "compare_orientations",
    "effective_sample_size",
    "wrap_deg",
]

_Z = 1.959963984540054  # the 97.5 % normal quantile Bland & Altman round to 1.96
_MIN_PAIRS = 3


class TooFewPairsError(ValueError):
    """Too few valid pairs (or strides) for any statistic: the data's limit, not a misuse —
    an analysis leaves that agreement out and says so instead of failing."""


def wrap_deg(d: ArrayLike) -> FloatArray:
    """Angles (deg) wrapped to (−180, 180]."""
    return wrap_angle(d, degrees=True)


@dataclass(frozen=True)
class AgreementStats:
    """Bland–Altman summary of ``est − ref``.

    ``n``: valid pairs used; ``n_eff``: effective number of independent units behind the
    intervals (strides, or the autocorrelation-based sample size). ``sd`` is the SD of a single
    difference: with strides √(between + within variance); otherwise the sample SD with the
    variance of the mean added back (Bessel's correction generalised to correlated samples;
    equals the ddof=1 SD for white noise). LoA = ``bias ∓ 1.96·sd``; all
    ``*_ci`` are 95 % intervals computed as ``ci_method`` says.
    """

    n: int
    n_eff: float
    rmse: float
    bias: float
    sd: float
    loa_low: float
    loa_high: float
    bias_ci: tuple[float, float]
    loa_low_ci: tuple[float, float]
    loa_high_ci: tuple[float, float]
    ci_method: str
    unit: str = "deg"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (tuples become lists)."""
        return {
            "n": self.n, "n_eff": self.n_eff, "rmse": self.rmse, "bias": self.bias,
            "sd": self.sd, "loa_low": self.loa_low, "loa_high": self.loa_high,
            "bias_ci": list(self.bias_ci), "loa_low_ci": list(self.loa_low_ci),
            "loa_high_ci": list(self.loa_high_ci), "ci_method": self.ci_method,
            "unit": self.unit,
        }


@dataclass(frozen=True, eq=False)
class BlandAltmanPoints:
    """The plotted points: pairwise mean (x axis) and difference ``est − ref`` (y axis)."""

    mean: FloatArray
    diff: FloatArray


# ----------------------------------------------------------------------------------------------
# effective sample size
# ----------------------------------------------------------------------------------------------


def _autocov(x: FloatArray, valid: np.ndarray) -> FloatArray:
    """Autocovariance of a series with gaps (biased, tapered estimator; gaps are skipped)."""
    n = x.size
    xv = np.where(valid, x - x[valid].mean(), 0.0)
    vv = valid.astype(np.float64)
    nfft = 1 << (2 * n - 1).bit_length()
    fx = np.fft.rfft(xv, nfft)
    num = np.fft.irfft(fx * np.conj(fx), nfft)[:n]
    n_valid = int(valid.sum())
    lag = np.arange(n)
    if n_valid == n:  # no gaps: the pair count at lag k is simply n − k
        cnt = (n - lag).astype(np.float64)
    else:
        fv = np.fft.rfft(vv, nfft)
        cnt = np.rint(np.fft.irfft(fv * np.conj(fv), nfft)[:n])
    taper = np.clip((n_valid - lag) / n_valid, 0.0, 1.0)
    out = np.where(cnt > 0.5, num / np.maximum(cnt, 1.0), 0.0) * taper
    return np.asarray(out, dtype=np.float64)


def _integrated_time(gamma: FloatArray, n: int, *, correct: bool) -> tuple[float, float]:
    """(τ = 1 + 2 Σ ρ_k up to the first non-positive ρ_k, process variance).

    With ``correct``, undo the bias that removing the sample mean puts into every sample
    autocovariance (each is low by Var(x̄) = σ²τ/n, which truncates the sum early and makes
    ``n_eff`` optimistic exactly when it is small) by iterating that fixed point.
    """
    g0 = float(gamma[0])
    if not g0 > 0.0:
        return 1.0, max(g0, 0.0)
    v = 0.0
    tau = 1.0
    for _ in range(50 if correct else 1):
        r = (gamma[1:] + v) / (g0 + v)
        nonpos = np.flatnonzero(r <= 0.0)
        k = int(nonpos[0]) if nonpos.size else r.size
        tau = float(np.clip(1.0 + 2.0 * r[:k].sum(), 1.0, n / 2.0))
        v_new = (g0 + v) * tau / n
        if abs(v_new - v) <= 1e-10 * g0:
            v = v_new
            break
        v = v_new
    return tau, (g0 + v if correct else g0 * n / max(n - 1, 1))


def effective_sample_size(x: ArrayLike) -> float:
    """``n_eff = n / (1 + 2 Σ ρ_k)`` of a series (NaNs are gaps), capped to ``[2, n]``.

    The sum runs over positive lags until the first non-positive autocorrelation, with the
    autocorrelations corrected for the sample-mean bias (see :func:`_integrated_time`).
    """
    arr = np.asarray(x, dtype=np.float64).ravel()
    valid = np.isfinite(arr)
    n = int(valid.sum())
    if n < 2:
        raise ValueError("need at least 2 finite values")
    tau, _ = _integrated_time(_autocov(arr, valid), n, correct=True)
    return float(min(max(n / tau, 2.0), n))


# ----------------------------------------------------------------------------------------------
# Bland–Altman
# ----------------------------------------------------------------------------------------------


def _t(df: float) -> float:
    return float(stats.t.ppf(0.975, max(df, 1.0)))


def _ci_autocorr(d: FloatArray, valid: np.ndarray) -> tuple[float, float, float, float]:
    """(bias, sd, n_eff, t) for the autocorrelation method."""
    n = int(valid.sum())
    tau, var = _integrated_time(_autocov(d, valid), n, correct=True)
    n_eff = float(min(max(n / tau, 2.0), n))
    return float(d[valid].mean()), math.sqrt(var), n_eff, _t(n_eff - 1.0)


def _mover_var(parts: list[tuple[float, float, float]]) -> tuple[float, float, float]:
    """Point estimate and 95 % CI of ``Σ c·MS`` (MS ~ scaled χ²_df), by MOVER (Zou 2013)."""
    est = sum(c * ms for c, ms, _ in parts)
    lo2 = hi2 = 0.0
    for c, ms, df in parts:
        lo2 += (c * ms * (1.0 - df / stats.chi2.ppf(0.975, df))) ** 2
        hi2 += (c * ms * (df / stats.chi2.ppf(0.025, df) - 1.0)) ** 2
    return est, max(est - math.sqrt(lo2), 0.0), est + math.sqrt(hi2)


def _mover_loa(bias: float, bias_ci: tuple[float, float], sd: float, sd_lo: float,
               sd_hi: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """95 % CIs of ``bias ∓ z·sd`` combining the CIs of bias and sd (MOVER)."""
    lb, ub = bias_ci
    low, high = bias - _Z * sd, bias + _Z * sd
    low_ci = (low - math.hypot(bias - lb, _Z * (sd_hi - sd)),
              low + math.hypot(ub - bias, _Z * (sd - sd_lo)))
    high_ci = (high - math.hypot(bias - lb, _Z * (sd - sd_lo)),
               high + math.hypot(ub - bias, _Z * (sd_hi - sd)))
    return low_ci, high_ci


def _stride_stats(d: FloatArray, valid: np.ndarray, strides: Sequence[tuple[int, int]]
                  ) -> tuple[AgreementStats, np.ndarray]:
    n_all = d.size
    groups: list[FloatArray] = []
    used = np.zeros(n_all, dtype=bool)
    resid = np.full(n_all, np.nan)
    for start, stop in strides:
        start, stop = int(start), int(stop)
        if not 0 <= start < stop <= n_all:
            raise ValueError(f"stride ({start}, {stop}) outside 0…{n_all}")
        sel = np.zeros(n_all, dtype=bool)
        sel[start:stop] = valid[start:stop]
        sel &= ~used  # an overlapping sample counts once, in its first stride
        if np.any(sel):
            groups.append(d[sel])
            resid[sel] = d[sel] - d[sel].mean()
            used |= sel
    k = len(groups)
    if k < 2:
        raise TooFewPairsError(f"need at least 2 strides with valid pairs, got {k}")
    m = np.array([g.size for g in groups], dtype=np.float64)
    means = np.array([g.mean() for g in groups])
    n = float(m.sum())
    if n < _MIN_PAIRS:
        raise TooFewPairsError(f"need at least {_MIN_PAIRS} valid pairs, got {int(n)}")
    all_d = np.concatenate(groups)
    bias = float(all_d.mean())
    # Bias SE from the stride means (cluster-robust; reduces to sd(means)/√k for equal sizes).
    se_b = math.sqrt(k / (k - 1) * float(np.sum(m**2 * (means - bias) ** 2)) / n**2)
    t_b = _t(k - 1)
    bias_ci = (bias - t_b * se_b, bias + t_b * se_b)
    # One-way ANOVA variance components (Bland & Altman 2007, unequal stride lengths).
    ss_w = float(sum(np.sum((g - g.mean()) ** 2) for g in groups))
    df_w = n - k
    ms_w = ss_w / df_w if df_w > 0 else 0.0
    ms_b = float(np.sum(m * (means - bias) ** 2)) / (k - 1)
    m0 = (n**2 - float(np.sum(m**2))) / ((k - 1) * n)
    # Within-stride samples are autocorrelated too: give MS_w only its effective df.
    if df_w > 0 and ms_w > 0:
        ok = np.isfinite(resid)
        tau_w, _ = _integrated_time(_autocov(resid, ok), int(ok.sum()), correct=False)
        df_w_eff = max(df_w / tau_w, 1.0)
    else:
        df_w_eff = 1.0
    if ms_b > ms_w and m0 > 0:
        parts = [(1.0 / m0, ms_b, float(k - 1))]
        if ms_w > 0:
            parts.append((max(1.0 - 1.0 / m0, 0.0), ms_w, df_w_eff))
    else:  # no detectable between-stride variance: σ_d² = σ_w²
        parts = [(1.0, ms_w, df_w_eff)] if ms_w > 0 else [(1.0, ms_b, float(k - 1))]
    var, var_lo, var_hi = _mover_var(parts)
    sd = math.sqrt(max(var, 0.0))
    loa_low_ci, loa_high_ci = _mover_loa(bias, bias_ci, sd, math.sqrt(var_lo),
                                         math.sqrt(var_hi))
    st = AgreementStats(
        n=int(n), n_eff=float(k), rmse=float(np.sqrt(np.mean(all_d**2))), bias=bias, sd=sd,
        loa_low=bias - _Z * sd, loa_high=bias + _Z * sd, bias_ci=bias_ci,
        loa_low_ci=loa_low_ci, loa_high_ci=loa_high_ci,
        ci_method=f"strides as units (Bland-Altman 2007 repeated measures, k={k}; "
                  f"bias t-CI from stride means, LoA MOVER)",
    )
    return st, used


def _block_bootstrap(d: FloatArray, block_len: int, n_boot: int, seed: int
                     ) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """Percentile 95 % CIs of (bias, loa_low, loa_high) by the moving-block bootstrap."""
    n = d.size
    length = int(min(max(block_len, 1), n))
    c1 = np.concatenate([[0.0], np.cumsum(d - d.mean())])
    c2 = np.concatenate([[0.0], np.cumsum((d - d.mean()) ** 2)])
    s1 = c1[length:] - c1[:-length]  # every block's sum and sum of squares
    s2 = c2[length:] - c2[:-length]
    n_blocks = math.ceil(n / length)
    total = n_blocks * length
    rng = np.random.default_rng(seed)
    mean = np.empty(n_boot)
    var = np.empty(n_boot)
    for lo in range(0, n_boot, 256):  # bounded memory for long recordings
        pick = rng.integers(0, s1.size, (min(256, n_boot - lo), n_blocks))
        t1 = s1[pick].sum(axis=1)
        t2 = s2[pick].sum(axis=1)
        mu = t1 / total
        mean[lo:lo + pick.shape[0]] = mu
        var[lo:lo + pick.shape[0]] = np.maximum(t2 - total * mu**2, 0.0) / max(total - 1, 1)
    mean += d.mean()
    sd = np.sqrt(var)

    def pct(x: FloatArray) -> tuple[float, float]:
        lo_, hi_ = np.percentile(x, [2.5, 97.5])
        return float(lo_), float(hi_)

    return pct(mean), pct(mean - _Z * sd), pct(mean + _Z * sd)


def bland_altman(
    est: ArrayLike,
    ref: ArrayLike,
    *,
    wrap: bool = True,
    strides: Sequence[tuple[int, int]] | None = None,
    block_len: int | Literal["auto"] | None = None,
    rng_seed: int = 0,
    n_boot: int = 2000,
) -> tuple[AgreementStats, BlandAltmanPoints]:
    """Bland–Altman agreement of ``est`` against ``ref`` (1-D, same length, degrees).

    Differences ``est − ref`` are wrapped to (−180°, 180°] when ``wrap`` (angles), and the
    plotted mean is then the circular midpoint. Pairs with a NaN are dropped. The intervals
    (see the module docstring): ``strides`` → strides as units (index pairs into the inputs;
    points and statistics then cover the stride samples only); else ``block_len`` (samples, or
    ``"auto"`` = twice the integrated autocorrelation time) → moving-block bootstrap with
    ``n_boot`` replicates seeded by ``rng_seed``; else the autocorrelation ``n_eff``.

    Raises ValueError for fewer than 3 valid pairs (or 2 strides), mismatched shapes, or
    ``strides`` together with ``block_len``.
    """
    e = np.asarray(est, dtype=np.float64)
    r = np.asarray(ref, dtype=np.float64)
    if e.ndim != 1 or e.shape != r.shape:
        raise ValueError(f"est and ref must be 1-D of equal length, got {e.shape}, {r.shape}")
    if strides is not None and block_len is not None:
        raise ValueError("give strides or block_len, not both")
    d = e - r
    if wrap:
        d = wrap_deg(d)
        mid = wrap_deg(r + 0.5 * d)
    else:
        mid = 0.5 * (e + r)
    valid = np.isfinite(d)
    n = int(valid.sum())
    if n < _MIN_PAIRS:
        raise TooFewPairsError(f"need at least {_MIN_PAIRS} valid (non-NaN) pairs, got {n}")

    if strides is not None:
        st, used = _stride_stats(d, valid, strides)
        return st, BlandAltmanPoints(mean=mid[used], diff=d[used])

    bias, sd, n_eff, t = _ci_autocorr(d, valid)
    dv = d[valid]
    rmse = float(np.sqrt(np.mean(dv**2)))
    loa_low, loa_high = bias - _Z * sd, bias + _Z * sd
    if block_len is None:
        se_b = sd / math.sqrt(n_eff)
        se_l = math.sqrt(3.0 * sd**2 / n_eff)
        bias_ci = (bias - t * se_b, bias + t * se_b)
        low_ci = (loa_low - t * se_l, loa_low + t * se_l)
        high_ci = (loa_high - t * se_l, loa_high + t * se_l)
        method = "autocorrelation n_eff (t-CI of bias; LoA SE √(3 sd²/n_eff))"
    else:
        length = (math.ceil(2.0 * n / n_eff) if block_len == "auto" else int(block_len))
        bias_ci, low_ci, high_ci = _block_bootstrap(dv, length, n_boot, rng_seed)
        method = f"moving-block bootstrap (block {length} samples, {n_boot} replicates)"
    st = AgreementStats(
        n=n, n_eff=n_eff, rmse=rmse, bias=bias, sd=sd, loa_low=loa_low, loa_high=loa_high,
        bias_ci=bias_ci, loa_low_ci=low_ci, loa_high_ci=high_ci, ci_method=method,
    )
    return st, BlandAltmanPoints(mean=mid[valid], diff=dv)


# ----------------------------------------------------------------------------------------------
# orientations
# ----------------------------------------------------------------------------------------------


def _quats(q: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(q, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{name}: expected shape (N, 4), got {arr.shape}")
    return arr


def align_heading(
    q_est: ArrayLike, q_ref: ArrayLike, still: tuple[int, int]
) -> tuple[FloatArray, float]:
    """Rotate a 6-axis reference (arbitrary heading: the DMP has no magnetometer) onto the
    estimate's heading: ``q_ref_aligned = Rz(δ) ⊗ q_ref`` with one constant δ for the whole
    recording, taken over the ``still`` interval (circular mean of the per-sample offsets, then
    a median step to shrug off outliers). Returns ``(q_ref_aligned, δ in degrees)``.
    """
    qe = _quats(q_est, "q_est")
    qr = _quats(q_ref, "q_ref")
    if qe.shape != qr.shape:
        raise ValueError(f"q_est and q_ref differ in shape: {qe.shape} vs {qr.shape}")
    start, stop = still
    a, b = qe[start:stop], qr[start:stop]
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    if not np.any(ok):
        raise ValueError(f"no valid orientation pairs in the still interval {still}")
    delta = heading_rotation(quat_normalize(b[ok]), quat_normalize(a[ok]))
    mean = math.atan2(float(np.mean(np.sin(delta))), float(np.mean(np.cos(delta))))
    mean += float(np.median(wrap_angle(delta - mean)))
    mean = float(wrap_angle(mean))
    aligned = quat_normalize(quat_multiply(quat_about_z(mean), qr))
    return aligned, math.degrees(mean)


@dataclass(frozen=True, eq=False)
class OrientationAgreement:
    """Per-axis (paper Eq. 10 Euler angles, keys ``x_roll``, ``y_pitch``, ``z_yaw``) agreement,
    the geodesic-angle RMSE (deg) and the heading offset applied to the reference (or None)."""

    per_axis: dict[str, AgreementStats]
    points: dict[str, BlandAltmanPoints]
    geodesic_rmse_deg: float
    heading_offset_deg: float | None
    n: int
    notes: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (the plotted points are left out)."""
        return {
            "per_axis": {k: v.to_dict() for k, v in self.per_axis.items()},
            "geodesic_rmse_deg": self.geodesic_rmse_deg,
            "heading_offset_deg": self.heading_offset_deg,
            "n": self.n,
            "notes": list(self.notes),
        }


def compare_orientations(
    q_est: ArrayLike,
    q_ref: ArrayLike,
    *,
    still: tuple[int, int] | None = None,
    align: bool = False,
    strides: Sequence[tuple[int, int]] | None = None,
) -> OrientationAgreement:
    """Agreement of two sensor→earth quaternion series (N, 4), NaN rows = missing.

    With ``align`` the reference is first heading-aligned over ``still`` (:func:`align_heading`;
    use it for references without a magnetometer). Per-axis Bland–Altman on Eq. 10 Euler
    angles in degrees (differences wrapped), plus the geodesic RMSE, which does not depend on
    the Euler sequence and its pitch singularity.
    """
    qe = _quats(q_est, "q_est")
    qr = _quats(q_ref, "q_ref")
    if qe.shape != qr.shape:
        raise ValueError(f"q_est and q_ref differ in shape: {qe.shape} vs {qr.shape}")
    offset: float | None = None
    if align:
        if still is None:
            raise ValueError("align=True needs the still interval to take the heading from")
        qr, offset = align_heading(qe, qr, still)
    qe_n = quat_normalize(qe)
    qr_n = quat_normalize(qr)
    ea = np.degrees(euler_zyx(qe_n))
    er = np.degrees(euler_zyx(qr_n))
    per_axis: dict[str, AgreementStats] = {}
    points: dict[str, BlandAltmanPoints] = {}
    for i, axis in enumerate(EULER_AXES):
        per_axis[axis], points[axis] = bland_altman(ea[:, i], er[:, i], wrap=True,
                                                    strides=strides)
    ok = np.all(np.isfinite(qe), axis=1) & np.all(np.isfinite(qr), axis=1)
    ang = np.degrees(geodesic_angle(qe_n[ok], qr_n[ok]))
    notes: tuple[str, ...] = ()
    pitch = np.abs(er[ok, 1])
    if pitch.size and float(np.max(pitch)) > 80.0:
        notes = ("reference pitch exceeds 80°: roll/yaw differences near gimbal lock are "
                 "unreliable; prefer the geodesic RMSE",)
    return OrientationAgreement(
        per_axis=per_axis, points=points, geodesic_rmse_deg=float(np.sqrt(np.mean(ang**2))),
        heading_offset_deg=offset, n=int(ok.sum()), notes=notes,
    )


def compare_angles(
    est_deg: ArrayLike,
    ref_deg: ArrayLike,
    names: Sequence[str],
    *,
    strides: Sequence[tuple[int, int]] | None = None,
    wrap: bool = True,
) -> dict[str, AgreementStats]:
    """Per-component Bland–Altman of angle series (N, k), e.g. joint angles (k = 3)."""
    e = np.asarray(est_deg, dtype=np.float64)
    r = np.asarray(ref_deg, dtype=np.float64)
    if e.ndim != 2 or e.shape != r.shape or e.shape[1] != len(names):
        raise ValueError(f"expected two (N, {len(names)}) arrays, got {e.shape}, {r.shape}")
    return {name: bland_altman(e[:, i], r[:, i], wrap=wrap, strides=strides)[0]
            for i, name in enumerate(names)}
