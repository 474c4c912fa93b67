"""The attack's smaller findings, each against a real server (what was tried is in each test's
docstring)."""

from __future__ import annotations

import io
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest
from _server import ServerProcess, synthetic_capture, wait_ready


@dataclass
class World:
    srv: ServerProcess
    session: str


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Iterator[World]:
    srv = ServerProcess(tmp_path_factory.mktemp("small") / "data").start()
    try:
        with srv.client() as c:
            up = c.post("/api/sessions", files=[("file", ("w.cap",
                                                          io.BytesIO(synthetic_capture(0))))])
            assert up.status_code == 202, up.text
            assert wait_ready(c, up.json()["id"])["state"] == "ready"
        yield World(srv, up.json()["id"])
    finally:
        srv.stop()


@pytest.mark.parametrize("path", ["/", "/static/js/main.js", "/vendor/plotly.min.js",
                                  "/api/health"])
def test_head_answers_like_get(world: World, path: str) -> None:
    """``HEAD /`` once answered 401 (the gate knew only GET as public, and the routes took no
    HEAD); now every HEAD is its GET without the body: same status and headers."""
    url = world.srv.url + path
    get, head = httpx.get(url), httpx.head(url)
    assert head.status_code == get.status_code == 200, (head.status_code, head.text)
    assert head.content == b""
    for name in ("content-type", "content-length", "content-security-policy"):
        assert head.headers.get(name) == get.headers.get(name), name


def test_head_of_a_private_route_is_refused_like_its_get(world: World) -> None:
    url = f"{world.srv.url}/api/sessions/{world.session}"
    assert httpx.head(url).status_code == httpx.get(url).status_code == 401
    headers = world.srv.headers
    assert httpx.head(url, headers=headers).status_code == 200
