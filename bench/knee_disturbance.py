"""Knee angles under a local magnetic disturbance: the 9-axis JCS vs the hinge-constraint heading.

Usage (from the repository root)::

    python -m bench.knee_disturbance                           # seeds 0,1,2; clean, paper_hardware
    python -m bench.knee_disturbance --seeds 0 --profiles clean --strengths 0,12,30
    python -m bench.knee_disturbance --window 2 --knee left_knee
    python -m bench.knee_disturbance --timing                  # + cost on a 10-minute recording
    python -m bench.knee_disturbance --live                    # + the live view's two knees

Per profile, seed and disturbance strength (µT; 0 = undisturbed; the field is the default
:class:`fusion.synthetic.MagDisturbance`: horizontal, 60–120° off north, at M6 = right shank,
during the walking phase), the knee's flexion / adduction / internal-rotation RMSE (deg,
whole recording, as :func:`bench.synthetic.angle_rmse`) vs truth for

- ``9-axis``: ``Analysis.joint_angles_deg`` of ``analyse_recording`` with
  ``FilterSettings.extended()`` (norm/dip disturbance rejection) and each module's
  figure-eight calibration;
- ``hinge 9ax``: ``Analysis.constraint_knee_angles_deg`` — the same orientations with the
  shank's heading relative to the thigh from the hinge constraint (:mod:`fusion.hinge_heading`);
- ``hinge 6ax``: the same method on 6-axis orientations of thigh and shank (the same filter
  without magnetometer), turned once onto the 9-axis heading over the still period.

``--live`` adds the live view's knees: each walk as the suit streams it (40 Hz LIVE frames
through the wire encoding and :class:`hardware.live.LiveFusion`, extended form), ``live
9-axis`` and ``live hinge`` (axes from the first seconds of walking, the causal tracker),
over the frames that have a hinge knee.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from bench.synthetic import angle_rmse, parse_list
from fusion import (
    CalibrationRecord,
    FilterSettings,
    FusionParams,
    analyse_recording,
    estimate_module,
    synthetic,
)
from fusion.agreement import align_heading
from fusion.conventions import KNEE_CHAINS
from fusion.hinge_heading import DEFAULT_WINDOW_S, constraint_knee_angles
from fusion.joint_axis import constraint_knee_flexion
from fusion.rotations import FloatArray

PROFILES: tuple[str, ...] = ("clean", "paper_hardware")
STRENGTHS_UT: tuple[float, ...] = (0.0, 12.0, 30.0)
METHODS: tuple[str, ...] = ("9-axis", "hinge 9ax", "hinge 6ax")
LIVE_METHODS: tuple[str, ...] = ("live 9-axis", "live hinge")
_KNEE_SEGMENTS = {knee: (thigh, shank) for knee, thigh, shank in KNEE_CHAINS}


@dataclass(frozen=True)
class Case:
    """One walk's knee RMSE (deg; flex, add, rot) per method."""

    profile: str
    seed: int
    strength_ut: float
    rmse: dict[str, FloatArray]


def six_axis_quats(walk: synthetic.SyntheticWalk, sensor_quat: dict[str, FloatArray],
                   still: tuple[int, int], segments: Sequence[str],
                   settings: FilterSettings, cals: Mapping[str, CalibrationRecord]
                   ) -> dict[str, FloatArray]:
    """``sensor_quat`` with ``segments`` replaced by the 6-axis filter's orientations, each
    turned onto its 9-axis heading by one constant over the still period."""
    out = dict(sensor_quat)
    for seg in segments:
        sig = replace(walk.recording.modules[seg], mag=None, mag_valid=None)
        est = estimate_module(sig, FusionParams(settings=settings,
                                                calibration=cals.get(sig.module)))
        out[seg], _ = align_heading(sensor_quat[seg], est.quat, still)
    return out


def evaluate(profile: str, seed: int, strength_ut: float, knee: str, window_s: float,
             settings: FilterSettings) -> Case:
    dist = synthetic.MagDisturbance(strength_ut=strength_ut) if strength_ut > 0 else None
    walk = synthetic.walk(seed=seed, profile=profile, mag_disturbance=dist)
    cals = synthetic.suit_calibrations(seed, profile)
    an = analyse_recording(walk.recording, settings, calibrations=cals)
    if an.alignment is None or knee not in an.joint_angles_deg:
        raise RuntimeError(f"{profile} seed {seed}: no chain alignment / {knee}")
    truth = walk.truth.joint_angles_deg[knee]
    rate = float(1.0 / np.median(np.diff(walk.time_s)))
    # the axes analyse_recording identified (the same call, so the same axes)
    knees = constraint_knee_flexion(walk.recording, still=an.alignment.still)
    axes = {knee: (knees[knee].axes.j1, knees[knee].axes.j2)}
    if window_s == DEFAULT_WINDOW_S:
        hinge9 = an.constraint_knee_angles_deg[knee]
    else:
        hinge9 = constraint_knee_angles(an.sensor_quat, an.alignment, axes, rate,
                                        window_s=window_s)[0][knee]
    q6 = six_axis_quats(walk, an.sensor_quat, an.alignment.still, _KNEE_SEGMENTS[knee],
                        settings, cals)
    hinge6 = constraint_knee_angles(q6, an.alignment, axes, rate, window_s=window_s)[0][knee]
    rmse = {"9-axis": angle_rmse(an.joint_angles_deg[knee], truth),
            "hinge 9ax": angle_rmse(hinge9, truth),
            "hinge 6ax": angle_rmse(hinge6, truth)}
    return Case(profile, seed, strength_ut, rmse)


def evaluate_live(profile: str, seed: int, strength_ut: float, knee: str,
                  settings: FilterSettings) -> Case:
    """The walk streamed as the suit sends it, through the live fusion."""
    from hardware.device import default_config, device_stream
    from hardware.frames import DataFrame
    from hardware.live import LiveFusion
    from hardware.protocol import FrameDecoder, encode_frame

    dist = synthetic.MagDisturbance(strength_ut=strength_ut) if strength_ut > 0 else None
    walk = synthetic.walk(seed=seed, profile=profile, mag_disturbance=dist)
    wire = b"".join(encode_frame(f) for f in device_stream(walk.recording,
                                                           default_config("at"), loop=False))
    fusion = LiveFusion(synthetic.suit_calibrations(seed, profile), settings)
    times, nine, hinge = [], [], []
    for frame in FrameDecoder().feed(wire):
        state = fusion.push([frame])
        if isinstance(frame, DataFrame) and knee in state.hinge_knee_angles_deg:
            times.append(state.time_s)
            nine.append(state.joint_angles_deg[knee])
            hinge.append(state.hinge_knee_angles_deg[knee])
    if not times:
        raise RuntimeError(f"{profile} seed {seed}: the live view never had a hinge {knee}")
    idx = np.searchsorted(np.round(walk.time_s, 6), np.round(np.array(times), 6))
    truth = walk.truth.joint_angles_deg[knee][idx]
    return Case(profile, seed, strength_ut, {"live 9-axis": angle_rmse(np.array(nine), truth),
                                             "live hinge": angle_rmse(np.array(hinge), truth)})


def format_table(cases: Sequence[Case], knee: str,
                 methods: Sequence[str] = METHODS) -> str:
    cells = "  ".join(f"{m:^17}" for m in methods)
    sub = "  ".join(f"{'flex':>5} {'add':>5} {'rot':>5}" for _ in methods)
    head = f"{'profile':<15} {'seed':>4} {'µT':>4}   {cells}"
    lines = [f"{knee} RMSE vs truth (deg): flexion, adduction, internal rotation", head,
             f"{'':<15} {'':>4} {'':>4}   {sub}", "-" * len(head)]

    def row(label: str, seed: str, strength: str, vals: dict[str, FloatArray]) -> str:
        body = "  ".join(" ".join(f"{x:5.2f}" for x in vals[m]) for m in methods)
        return f"{label:<15} {seed:>4} {strength:>4}   {body}"

    for c in cases:
        lines.append(row(c.profile, str(c.seed), f"{c.strength_ut:g}", c.rmse))
    groups = sorted({(c.profile, c.strength_ut) for c in cases})
    lines.append("-" * len(head))
    for profile, strength in groups:
        sel = [c for c in cases if (c.profile, c.strength_ut) == (profile, strength)]
        mean = {m: np.mean([c.rmse[m] for c in sel], axis=0) for m in methods}
        lines.append(row(profile, "mean", f"{strength:g}", mean))
    return "\n".join(lines)


def timing(seconds: float, settings: FilterSettings) -> str:
    """The analysis of a long recording with and without the constraint knees, and the 3D
    part alone (best of 3)."""
    from bench.throughput import synthetic_recording

    rec = synthetic_recording(seconds)
    analyse_recording(synthetic_recording(10.0), settings)  # warm up

    def best(fn: Callable[[], object]) -> float:
        out = []
        for _ in range(3):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
        return min(out)

    t_on = best(lambda: analyse_recording(rec, settings))
    t_off = best(lambda: analyse_recording(rec, settings, constraint_knees=False))
    an = analyse_recording(rec, settings)
    if an.alignment is None:
        return f"timing: {seconds:g} s recording has no chain alignment"
    knees = constraint_knee_flexion(rec, still=an.alignment.still)
    axes = {k: (v.axes.j1, v.axes.j2) for k, v in knees.items()}
    rate = float(1.0 / np.median(np.diff(an.time_s)))
    alignment = an.alignment
    t_3d = best(lambda: constraint_knee_angles(an.sensor_quat, alignment, axes, rate))
    return (f"timing, {seconds:g} s at {rate:g} Hz, 7 modules: analyse_recording "
            f"{t_on:.2f} s with constraint knees, {t_off:.2f} s without; the 3D constraint "
            f"knee angles alone {t_3d * 1e3:.0f} ms (both knees)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.knee_disturbance", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    p.add_argument("--profiles", default=",".join(PROFILES),
                   help=f"comma-separated profiles (default {','.join(PROFILES)})")
    p.add_argument("--strengths", default=",".join(f"{s:g}" for s in STRENGTHS_UT),
                   help="disturbance strengths in µT, 0 = none (default 0,12,30)")
    p.add_argument("--knee", default="right_knee", choices=sorted(_KNEE_SEGMENTS))
    p.add_argument("--window", type=float, default=DEFAULT_WINDOW_S,
                   help=f"heading-offset window in s (default {DEFAULT_WINDOW_S:g})")
    p.add_argument("--live", action="store_true",
                   help="also stream each walk through the live fusion (live 9-axis / hinge)")
    p.add_argument("--timing", action="store_true",
                   help="also time the analysis of a 10-minute recording with / without")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    seeds = [int(s) for s in parse_list(args.seeds)]
    profiles = parse_list(args.profiles)
    strengths = [float(s) for s in parse_list(args.strengths)]
    unknown = sorted(set(profiles) - set(synthetic.PROFILES))
    if unknown or not seeds or not profiles or not strengths:
        print(f"need seeds, strengths and known profiles {sorted(synthetic.PROFILES)}; got "
              f"seeds {seeds}, strengths {strengths}, unknown profiles {unknown}",
              file=sys.stderr)
        return 2
    settings = FilterSettings.extended()
    print(f"synthetic walk, disturbance at M6 (right shank) during walking; 9-axis = extended "
          f"filter; hinge window {args.window:g} s")
    t0 = time.perf_counter()
    cases = [evaluate(p, s, f, args.knee, args.window, settings)
             for p in profiles for s in seeds for f in strengths]
    print()
    print(format_table(cases, args.knee))
    print(f"\n{len(cases)} walks, {time.perf_counter() - t0:.1f} s wall")
    if args.live:
        live = [evaluate_live(p, s, f, args.knee, settings)
                for p in profiles for s in seeds for f in strengths]
        print("\nthe live view (40 Hz LIVE stream), over the frames that have a hinge knee")
        print(format_table(live, args.knee, LIVE_METHODS))
    if args.timing:
        print(timing(600.0, settings))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
