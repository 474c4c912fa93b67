"""The ``gaitdash`` command. For now: ``gaitdash demo`` (also the default) analyses the built-in
synthetic walk and prints the per-segment table; the dashboard server comes with later issues.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np


def _demo(args: argparse.Namespace) -> int:
    from fusion import FilterSettings, analyse_recording, synthetic, warm_up
    from fusion.rotations import geodesic_angle

    t0 = time.perf_counter()
    warm_up()
    t_warm = time.perf_counter() - t0
    walk = synthetic.walk(seed=args.seed, profile=args.profile)
    rec = walk.recording
    calibrations = synthetic.suit_calibrations(args.seed, args.profile)
    t1 = time.perf_counter()
    result = analyse_recording(rec, FilterSettings(), calibrations=calibrations,
                               strides=walk.stride_ranges())
    t_an = time.perf_counter() - t1
    n = rec.modules["pelvis"].n_samples
    rate = rec.config.sample_rate_hz or 0.0
    print(f"gaitdash demo — synthetic walk, profile '{args.profile}', seed {args.seed}: "
          f"7 modules × {n} samples at {rate:g} Hz ({n / max(rate, 1):.1f} s)")
    print(f"each module calibrated from its figure-eight; analysed in {t_an * 1000:.0f} ms "
          f"(kernel ready in {t_warm:.2f} s)\n")
    print("Stage 1 — orientation RMSE vs ground truth; agreement with the DMP per panel axis "
          "(paper Eq. 10, Figs. 5-6):\n  RMSE, bias [95 % limits of agreement], degrees")
    hdr = (f"{'segment':<12} {'truth°':>6}  {'DMP roll x':>24}  {'DMP pitch y':>24}  "
           f"{'DMP yaw z':>24}  {'n':>3}")
    print(hdr)
    print("-" * len(hdr))
    for seg, q in result.sensor_quat.items():
        err = np.degrees(geodesic_angle(q, walk.truth.sensor_quat[seg]))
        rmse = float(np.sqrt(np.nanmean(err**2)))
        cells = []
        agr = result.reference_agreement.get(seg)
        for axis in ("x_roll", "y_pitch", "z_yaw"):
            if agr is None:
                cells.append(f"{'—':>24}")
                continue
            s = agr.per_axis[axis]
            cells.append(f"{s.rmse:4.2f} {s.bias:+5.2f} [{s.loa_low:+5.2f},{s.loa_high:+5.2f}]")
        n_units = f"{agr.per_axis['x_roll'].n_eff:3.0f}" if agr is not None else ""
        print(f"{seg:<12} {rmse:6.2f}  " + "  ".join(cells) + f"  {n_units}")
    print("  n: independent units behind each interval (strides; 200 Hz samples are not "
          "independent)")
    if result.joint_angles_deg:
        print("\nStage 2 — joint angles vs ground truth (RMSE°, JCS: flexion, adduction, "
              "internal rotation)")
        print(f"{'joint':<12} {'flex':>6} {'add':>6} {'rot':>6}")
        for joint, ang in result.joint_angles_deg.items():
            err = ang - walk.truth.joint_angles_deg[joint]
            rm = np.sqrt(np.nanmean(err**2, axis=0))
            print(f"{joint:<12} {rm[0]:6.2f} {rm[1]:6.2f} {rm[2]:6.2f}")
    for note in result.notes:
        print(f"note: {note}")
    q = result.quality["pelvis"]
    print(f"\nquality (pelvis): dropped frames {q.dropped_frames}, still period found "
          f"{q.still_period_found}, stale magnetometer share "
          f"{(q.mag_stale_or_invalid_share or 0) * 100:.0f} %")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitdash", description=__doc__)
    sub = p.add_subparsers(dest="command")
    demo = sub.add_parser("demo", help="analyse the built-in synthetic walk (default)")
    demo.add_argument("--profile", default="clean", choices=["ideal", "clean", "paper_hardware"])
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["demo", *(argv or [])])
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
