"""BROAD benchmark access and its official error metric (Laidig et al., Data 2021).

q_err = q_est ⊗ q_ref⁻¹ (earth frame); total = 2·acos(|w|), heading = 2·atan(|z/w|),
inclination = 2·acos(√(w² + z²)); per-trial RMSE over the ``movement`` samples, NaN reference
rows ignored; groups are averaged over their trials. No alignment: the data is pre-aligned.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from bench._common import shared_dir
from fusion.rotations import FloatArray, quat_conjugate, quat_multiply, quat_normalize

METRICS: tuple[str, str, str] = ("total", "heading", "inclination")

#: trials.json groups whose disturbance is magnetic (37, 38 are office, absent here).
MAGNETIC_GROUPS: frozenset[str] = frozenset(
    {"stationary_magnet", "attached_magnet", "office_environment"})
#: Trials used by ``--quick``: undisturbed odd/even, tapping, magnet odd/even.
QUICK_TRIALS: tuple[int, ...] = (1, 8, 25, 29, 32)


def broad_dir() -> Path:
    return shared_dir() / "data" / "broad"


@dataclass(frozen=True)
class TrialInfo:
    """One trial file and its trials.json groups."""

    number: int
    name: str
    path: Path
    groups: frozenset[str]

    @property
    def undisturbed(self) -> bool:
        return "undisturbed" in self.groups

    @property
    def disturbed(self) -> bool:
        return "disturbed" in self.groups

    @property
    def magnetic(self) -> bool:
        return bool(self.groups & MAGNETIC_GROUPS)

    @property
    def tuning(self) -> bool:
        """The deterministic split: odd trial numbers tune, even ones are held out."""
        return self.number % 2 == 1


@dataclass(frozen=True)
class Trial:
    """The arrays of one trial (IMU in rad/s, m/s², µT; truth sensor → ENU, NaN rows)."""

    info: TrialInfo
    rate_hz: float
    gyr: FloatArray
    acc: FloatArray
    mag: FloatArray
    opt_quat: FloatArray
    movement: np.ndarray


def list_trials(root: Path | None = None) -> list[TrialInfo]:
    """The available trials in number order, with their groups."""
    root = broad_dir() if root is None else root
    meta = json.loads((root / "trials.json").read_text())["trials"]
    out = []
    for path in sorted(root.glob("*.hdf5")):
        m = re.match(r"(\d+)_", path.name)
        if m is None:
            continue
        name = path.stem
        groups = frozenset(meta.get(name, {}).get("groups", ()))
        out.append(TrialInfo(int(m.group(1)), name, path, groups))
    return out


def select_trials(infos: list[TrialInfo], numbers: list[int] | None) -> list[TrialInfo]:
    """The trials with the given numbers (all if None); unknown numbers raise."""
    if numbers is None:
        return infos
    by_number = {t.number: t for t in infos}
    missing = sorted(set(numbers) - set(by_number))
    if missing:
        raise ValueError(f"BROAD trials not available: {missing} (have {sorted(by_number)})")
    return [by_number[n] for n in sorted(set(numbers))]


@lru_cache(maxsize=8)
def load_trial(info: TrialInfo) -> Trial:
    """Read one HDF5 trial (cached per process)."""
    import h5py

    with h5py.File(info.path, "r") as f:
        return Trial(
            info=info,
            rate_hz=float(f.attrs["sampling_rate"]),
            gyr=np.ascontiguousarray(f["imu_gyr"], dtype=np.float64),
            acc=np.ascontiguousarray(f["imu_acc"], dtype=np.float64),
            mag=np.ascontiguousarray(f["imu_mag"], dtype=np.float64),
            opt_quat=np.ascontiguousarray(f["opt_quat"], dtype=np.float64),
            movement=np.asarray(f["movement"], dtype=bool),
        )


def error_angles(q_est: FloatArray, q_ref: FloatArray) -> dict[str, FloatArray]:
    """Per-sample total / heading / inclination error (rad) of ``q_est ⊗ q_ref⁻¹``."""
    e = quat_multiply(quat_normalize(q_est), quat_conjugate(quat_normalize(q_ref)))
    w = np.abs(e[:, 0])
    z = np.abs(e[:, 3])
    with np.errstate(invalid="ignore", divide="ignore"):
        return {
            "total": 2.0 * np.arccos(np.clip(w, 0.0, 1.0)),
            "heading": 2.0 * np.arctan2(z, w),  # = 2·atan(|z/w|) for w ≥ 0, safe at w = 0
            "inclination": 2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0)),
        }


def trial_rmse(q_est: FloatArray, trial: Trial) -> dict[str, float]:
    """RMSE (deg) of each error angle over the movement samples with a valid reference."""
    if q_est.shape != trial.opt_quat.shape:
        raise ValueError(f"estimate shape {q_est.shape} != reference {trial.opt_quat.shape}")
    angles = error_angles(q_est, trial.opt_quat)
    out = {}
    for k, a in angles.items():
        sel = a[trial.movement]
        sel = sel[np.isfinite(sel)]
        out[k] = float(np.degrees(np.sqrt(np.mean(sel * sel)))) if sel.size else float("nan")
    return out
