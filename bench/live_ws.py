"""Live frame-in → WebSocket-out latency of a real server, optionally while an upload is
analysed. The emulator runs in this process (its record of when each frame's last byte left
is on this process's monotonic clock); the server reads it through the pty like hardware.
"""

from __future__ import annotations

import asyncio
import io
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import websockets

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _server import ServerProcess  # noqa: E402

from hardware.emulator import Emulator  # noqa: E402

__all__ = ["live_latency"]


async def _receive(url: str, seconds: float) -> list[tuple[float, int | None]]:
    got: list[tuple[float, int | None]] = []
    async with websockets.connect(url) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = json.loads(await ws.recv())
            got.append((time.monotonic(), msg.get("last_seq")))
            await ws.send("ack")
    return got


def live_latency(tmp: Path, *, seconds: float = 5.0, display_hz: float = 60.0,
                 upload: bytes | None = None) -> dict[str, Any]:
    """Latency (ms) from a frame's last byte leaving the emulator to the first WebSocket
    message that carries it (its ``last_seq``); display ticks at ``display_hz``."""
    emu = Emulator(mode="at", link=tmp / "bench-emulator.tty", register=False)
    emu.start()
    srv = ServerProcess(tmp / "data", args=["--serial-port", emu.path])
    srv.start()
    try:
        with srv.client() as c:
            c.post("/api/live/start", json={}).raise_for_status()
            time.sleep(1.5)  # settle
            uploader = None
            if upload is not None:
                def post() -> None:
                    with srv.client() as c2:
                        c2.post("/api/sessions", files=[("file", ("load.cap",
                                                                  io.BytesIO(upload)))])
                uploader = threading.Thread(target=post)
                uploader.start()
            got = asyncio.run(_receive(f"{srv.ws_url}/api/live/ws?display_hz={display_hz}",
                                       seconds))
            if uploader is not None:
                uploader.join(timeout=60)
            c.post("/api/live/stop")
    finally:
        srv.stop()
        emu.stop()
    sent = {s.seq: s.t_sent for s in emu.sent_frames if s.t_sent is not None}
    lat, seen = [], set()
    for t_recv, seq in got:
        if seq is None or seq in seen or seq not in sent:
            continue
        seen.add(seq)
        lat.append((t_recv - sent[seq]) * 1000.0)
    arr = np.array(lat)
    return {"n": int(arr.size), "median_ms": float(np.median(arr)) if arr.size else None,
            "p99_ms": float(np.percentile(arr, 99)) if arr.size else None,
            "display_hz": display_hz}
