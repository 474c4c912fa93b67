"""Agreement with the Xsens on-board filter: ours (9D) and VQF on five real MTw recordings.

Usage (from the repository root)::

    python -m bench.xsens_agreement
    python -m bench.xsens_agreement --skip-s 5 --param kp_per_s=0.5

Data: ``xsens-opensim/MT_012005D6_031-000_*.txt`` — five sensors with acc / gyr / mag and the
vendor orientation matrix, 100 Hz, 33.7 s (not gait; placement undocumented). Both filters
get the same raw signals (Mag in a.u., i.e. normalised to the vendor's calibration field:
any consistent unit works). Agreement via :func:`fusion.compare_orientations`: geodesic RMSE
and per Euler axis (paper Eq. 10) RMSE and bias, no heading alignment (all are 9-axis).

Beside each filter as configured, the same filter with its magnetic disturbance rejection off
(``no rejection`` rows): the difference is what the rejection alone does to the agreement, and
``rej %`` is the share of field samples our extended form judged disturbed. A vendor filter is
not a truth: where the field is disturbed, agreeing with it means copying its own choice of how
far to follow the magnetometer.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from app.importers.xsens import XsensExport, read_xsens
from bench._common import filter_available, make_settings, parse_assignments, shared_dir
from bench.peers import vqf_online
from fusion.conventions import EULER_AXES

TRIAL_GLOB = "MT_012005D6_031-000_*.txt"


def trial_files(root: Path | None = None) -> list[Path]:
    root = shared_dir() / "data" / "xsens-opensim" if root is None else root
    return sorted(root.glob(TRIAL_GLOB))


def estimates(ex: XsensExport, settings: Any) -> dict[str, np.ndarray]:
    """Orientation of each filter on one export (sensor → ENU)."""
    s = ex.signals
    if s.gyr_rad_s is None or s.acc_m_s2 is None or s.mag is None:
        raise ValueError(f"{ex.path.name}: needs Acc, Gyr and Mag columns")
    out: dict[str, np.ndarray] = {}
    if filter_available():
        import fusion

        out["ours 9D"] = np.asarray(fusion.estimate_orientation(
            s.gyr_rad_s, s.acc_m_s2, s.mag, ex.rate_hz, settings, timestamps=s.time_s))
        ext = fusion.FilterSettings.extended()
        out["ours 9D extended"] = np.asarray(fusion.estimate_orientation(
            s.gyr_rad_s, s.acc_m_s2, s.mag, ex.rate_hz, ext, timestamps=s.time_s))
        out["ours 9D ext., no rejection"] = np.asarray(fusion.estimate_orientation(
            s.gyr_rad_s, s.acc_m_s2, s.mag, ex.rate_hz, replace(ext, mag_norm_tolerance=0.0),
            timestamps=s.time_s))
    out["VQF 9D"] = vqf_online(s.gyr_rad_s, s.acc_m_s2, s.mag, ex.rate_hz)
    out["VQF 9D, no rejection"] = vqf_online(s.gyr_rad_s, s.acc_m_s2, s.mag, ex.rate_hz,
                                             magDistRejectionEnabled=False)
    return out


def rejected_share(ex: XsensExport) -> float:
    """Share of the field samples the extended form judged disturbed (extension 3)."""
    import fusion

    est = fusion.estimate_module(ex.signals, fusion.FilterSettings.extended())
    return est.diagnostics.magnetic_disturbance_share


def agreement_rows(files: Sequence[Path], settings: Any, skip_s: float = 0.0,
                   align: bool = False) -> list[dict[str, Any]]:
    """One row per (sensor, filter): n, geodesic RMSE and per-axis RMSE / bias (deg)."""
    from fusion import compare_orientations

    rows = []
    for path in files:
        ex = read_xsens(path)
        sig = ex.signals
        if sig.ref_quat is None or sig.ref_valid is None:
            raise ValueError(f"{path.name}: no vendor orientation columns")
        ref = np.where(sig.ref_valid[:, None], sig.ref_quat, np.nan)
        keep = sig.time_s >= sig.time_s[0] + skip_s
        rejected = rejected_share(ex) if filter_available() else float("nan")
        for name, q in estimates(ex, settings).items():
            still = (0, min(int(ex.rate_hz), q.shape[0]))
            a = compare_orientations(q[keep], ref[keep], still=still if align else None,
                                     align=align)
            row: dict[str, Any] = {"sensor": ex.device_id, "filter": name, "n": a.n,
                                   "geodesic_rmse": a.geodesic_rmse_deg}
            for axis in EULER_AXES:
                row[f"{axis}_rmse"] = a.per_axis[axis].rmse
                row[f"{axis}_bias"] = a.per_axis[axis].bias
            row["rejected_share"] = rejected if name == "ours 9D extended" else float("nan")
            row["notes"] = "; ".join(a.notes)
            rows.append(row)
    return rows


def format_rows(rows: list[dict[str, Any]]) -> str:
    width = max([8, *(len(str(r["filter"])) for r in rows)])
    head = (f"{'sensor':9s} {'filter':{width}s} {'n':>5s} {'geod':>6s}  "
            + "  ".join(f"{a + ' rmse/bias':>17s}" for a in EULER_AXES) + f"  {'rej %':>5s}")
    lines = ["agreement with the Xsens filter (deg): geodesic RMSE; Eq. 10 Euler RMSE / bias",
             head, "-" * len(head)]

    def line(sensor: str, filt: str, n: str, r: dict[str, float]) -> str:
        cells = "  ".join(f"{r[f'{a}_rmse']:8.2f}/{r[f'{a}_bias']:+8.2f}" for a in EULER_AXES)
        rej = r.get("rejected_share", float("nan"))
        rej_cell = f"{100.0 * rej:5.1f}" if np.isfinite(rej) else f"{'':5s}"
        return f"{sensor:9s} {filt:{width}s} {n:>5s} {r['geodesic_rmse']:6.2f}  {cells}  {rej_cell}"

    for r in rows:
        lines.append(line(r["sensor"], r["filter"], str(r["n"]), r))
    for filt in dict.fromkeys(r["filter"] for r in rows):
        sel = [r for r in rows if r["filter"] == filt]
        keys = [k for k in sel[0] if k.endswith(("_rmse", "_bias", "_share"))]
        mean = {k: float(np.mean([r[k] for r in sel])) for k in keys}
        lines.append(line("mean", filt, "", mean))
    notes = sorted({r["notes"] for r in rows if r["notes"]})
    lines += [f"note: {n}" for n in notes]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.xsens_agreement", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skip-s", type=float, default=0.0,
                   help="leave out the first seconds (filter convergence)")
    p.add_argument("--align", action="store_true",
                   help="heading-align the reference over the first second")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--limit", type=int, help="only the first N sensors (smoke runs)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    files = trial_files()
    if not files:
        print(f"no {TRIAL_GLOB} under {shared_dir()} (set GAITDASH_SHARED)", file=sys.stderr)
        return 2
    files = files[: args.limit] if args.limit else files
    settings = make_settings(parse_assignments(args.param)) if filter_available() else None
    if not filter_available():
        print("note: fusion.estimate_orientation not available yet: 'ours' rows skipped")
    rows = agreement_rows(files, settings, args.skip_s, args.align)
    print(format_rows(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
