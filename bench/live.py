"""Fusion on decoded frames: is there room to spare at the live rate, and is a full-rate
device recording analysed faster than real time?

Usage (from the repository root)::

    python -m bench.live                 # the synthetic walk, AT mode (40 Hz), best of 3
    python -m bench.live --repeat 1

Rows: streaming ``LiveFusion`` fed one frame at a time (what the server does per received
frame: µs per frame against the frame period), the same in chunks of 10 frames, and the full
pipeline for a RAW full-rate recording (200 Hz × 7 modules): bytes → decoder → Recording →
``analyse_recording``, as a multiple of real time.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence

from fusion import analyse_recording, synthetic, warm_up
from hardware.decoded import frames_to_recording
from hardware.device import default_config, device_stream
from hardware.frames import DataFrame, FrameType
from hardware.live import LiveFusion
from hardware.protocol import FrameDecoder, encode_frame


def _best(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.live", description=__doc__)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    warm_up()
    walk = synthetic.walk(seed=args.seed, profile="clean")
    cals = synthetic.suit_calibrations(args.seed, "clean")
    duration_s = float(walk.time_s[-1] - walk.time_s[0])
    live_cfg = default_config("at")
    live_bytes = b"".join(encode_frame(f) for f in device_stream(walk.recording, live_cfg,
                                                                   loop=False))
    live_frames = FrameDecoder().feed(live_bytes)
    n_data = sum(isinstance(f, DataFrame) for f in live_frames)

    def one_by_one() -> None:
        fusion = LiveFusion(cals)
        for f in live_frames:
            fusion.push([f])

    def chunked() -> None:
        fusion = LiveFusion(cals)
        for i in range(0, len(live_frames), 10):
            fusion.push(live_frames[i:i + 10])

    raw_cfg = default_config("at", stream_type=FrameType.RAW)
    raw_bytes = b"".join(encode_frame(f) for f in device_stream(walk.recording, raw_cfg,
                                                                  loop=False))

    def full_rate() -> None:
        frames = FrameDecoder().feed(raw_bytes)
        analyse_recording(frames_to_recording(frames), calibrations=cals)

    period_us = 1e6 / live_cfg.frame_rate_hz
    t_single = _best(one_by_one, args.repeat)
    t_chunk = _best(chunked, args.repeat)
    t_full = _best(full_rate, args.repeat)
    per_frame_us = t_single / n_data * 1e6
    print(f"synthetic walk, 7 modules, {duration_s:.1f} s; live: AT mode, "
          f"{live_cfg.frame_rate_hz:g} frames/s ({n_data} data frames); best of {args.repeat}")
    print(f"{'path':<44} {'time s':>8} {'µs/frame':>9} {'headroom':>9}")
    print("-" * 74)
    print(f"{'LiveFusion, one frame per push':<44} {t_single:8.3f} {per_frame_us:9.0f} "
          f"{period_us / per_frame_us:8.0f}×")
    print(f"{'LiveFusion, 10 frames per push':<44} {t_chunk:8.3f} "
          f"{t_chunk / n_data * 1e6:9.0f} {period_us / (t_chunk / n_data * 1e6):8.0f}×")
    print(f"{'RAW 200 Hz: decode + Recording + analysis':<44} {t_full:8.3f} {'':>9} "
          f"{duration_s / t_full:8.0f}× real time  ({len(raw_bytes) / 1e6:.1f} MB)")
    print(f"headroom = frame period ({period_us:.0f} µs) / processing time per frame")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
