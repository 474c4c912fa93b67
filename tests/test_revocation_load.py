"""Revocation reaches an open page within 2 s while the server is busy serving series.

A review link's page holds its 3D view's sockets (the scene through the proxy, the control
socket the page steers it with); the owner revokes the link while a hundred series requests
of a five-minute session (every sample, distinct windows) are being served for the owner.
Both sockets must be closed with 4401 within 2 s of the revoke being sent (it once took
12.9 s: the series held every request thread and the interpreter lock, and a cut closed one
socket after the other, each waiting for its peer's answer)."""

from __future__ import annotations

import asyncio
import io
import json
import time
from pathlib import Path
from typing import Any

import httpx
import websockets
from _server import ServerProcess, wait_ready
from test_viewer import VISER_PROTOCOL

REVOKED = 4401
DEADLINE_S = 2.0
LOAD_REQUESTS = 100


def _capture(minutes: float) -> bytes:
    """``minutes`` of the looped synthetic walk as the suit sends it live (AT, 40 frames/s)."""
    from fusion import synthetic
    from hardware.device import default_config, device_stream
    from hardware.frames import DataFrame
    from hardware.protocol import encode_frame

    rec = synthetic.walk(seed=0, profile="clean").recording
    out, n = io.BytesIO(), 0
    for frame in device_stream(rec, default_config("at"), loop=True):
        out.write(encode_frame(frame))
        n += isinstance(frame, DataFrame)
        if n == minutes * 60 * 40:
            break
    return out.getvalue()


async def _series_load(url: str, headers: dict[str, str], paths: list[str],
                       first: asyncio.Event) -> list[int]:
    limits = httpx.Limits(max_connections=len(paths) + 4)
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=300,
                                 limits=limits) as c:
        async def one(path: str) -> int:
            r = await c.get(path)
            first.set()
            return r.status_code

        return list(await asyncio.gather(*(one(p) for p in paths)))


async def _closed(ws: Any) -> tuple[int | None, float]:
    try:
        while True:
            await ws.recv()
    except websockets.ConnectionClosed as e:
        return (e.rcvd.code if e.rcvd else None), time.monotonic()


def test_a_revoked_link_closes_the_open_page_within_2_s_under_series_load(tmp_path: Path
                                                                         ) -> None:
    with ServerProcess(tmp_path / "data") as srv, srv.client() as c:
        r = c.post("/api/sessions", files=[("file", ("long.cap", io.BytesIO(_capture(5))))])
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        assert wait_ready(c, sid, timeout_s=600)["state"] == "ready"
        link = c.post(f"/api/sessions/{sid}/links", json={"expires_in_hours": 1}).json()
        token = link["url"].rsplit("/", 1)[1]
        with srv.client(token) as reviewer:
            viewer = reviewer.post(f"/api/sessions/{sid}/viewer")
            assert viewer.status_code == 201, viewer.text
        v = viewer.json()
        bearer = {"Authorization": f"Bearer {token}"}
        paths = [f"/api/sessions/{sid}/series?kind=orientation&max_points=200000"
                 f"&t0={i * 0.5:.1f}" for i in range(LOAD_REQUESTS)]

        async def scenario() -> dict[str, Any]:
            async with websockets.connect(srv.ws_url + v["url"].rstrip("/"), origin=srv.url,  # type: ignore[arg-type]
                                          subprotocols=[VISER_PROTOCOL],  # type: ignore[list-item]
                                          additional_headers=bearer, max_size=None) as scene, \
                    websockets.connect(srv.ws_url + v["control"], origin=srv.url,  # type: ignore[arg-type]
                                       additional_headers=bearer) as control:
                await control.send(json.dumps({"t": 1.0}))
                await control.recv()
                first = asyncio.Event()
                # the owner's requests: they go on through the revoke
                load = asyncio.create_task(_series_load(srv.url, srv.headers, paths, first))
                await asyncio.wait_for(first.wait(), 300)  # the server is serving them
                waits = [asyncio.create_task(_closed(ws)) for ws in (scene, control)]
                sent = time.monotonic()
                revoked = await asyncio.to_thread(
                    c.delete, f"/api/links/{link['id']}")
                assert revoked.status_code == 204, revoked.text
                done, _ = await asyncio.wait(waits, timeout=DEADLINE_S - (time.monotonic()
                                                                          - sent))
                closes = [w.result() for w in waits if w in done]
                codes = await load
                return {"sent": sent, "closes": closes, "n_waits": len(waits), "codes": codes}

        out = asyncio.run(asyncio.wait_for(scenario(), 600))
        assert len(out["closes"]) == out["n_waits"], \
            f"not every socket of the page was closed within {DEADLINE_S} s: {out['closes']}"
        for code, at in out["closes"]:
            assert code == REVOKED, out["closes"]
            assert at - out["sent"] <= DEADLINE_S, at - out["sent"]
        print(f"\nclosed {max(at for _, at in out['closes']) - out['sent']:.2f} s after the "
              f"revoke; series answers: {sorted(set(out['codes']))}")
        assert set(out["codes"]) <= {200, 503}, out["codes"]  # 503: beyond the series queue
