"""No Content-Type escapes the body cap: a request body is either an upload (streamed to disk
by its route, under the upload limit) or at most 1 MiB, refused before it is buffered.

Tried, against a real server process whose resident memory is read from ``/proc`` (the peak
reset before each request): 600 MiB multipart bodies sent without signing in to the sign-in
door and the review-link door, announced by Content-Length and chunked (no length) — once
they took the server from 338 to 1518 MiB, because the gate let any multipart Content-Type
through uncapped; a 2 MiB multipart body with a valid credential to a route that takes JSON;
and an upload route, which still takes a multipart body larger than the cap.
"""

from __future__ import annotations

import io
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from _server import ServerProcess, synthetic_capture

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # bench/ is not an installed package
    sys.path.insert(0, str(ROOT))

from bench.body_cap import MIB, TARGET_MIB, measure  # noqa: E402


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    server = ServerProcess(tmp_path_factory.mktemp("bodycap") / "data").start()
    yield server
    server.stop()


@pytest.mark.parametrize(("path", "chunked"), [("/api/auth/login", False),
                                               ("/api/auth/login", True),
                                               ("/api/auth/review", False)])
def test_a_600_mib_multipart_body_from_a_stranger_costs_no_memory(srv: ServerProcess,
                                                                  path: str, chunked: bool
                                                                  ) -> None:
    row = measure(srv, path, "multipart", chunked, 600 * MIB)
    assert row.grew_mib <= TARGET_MIB, row
    assert row.status == 413, row
    assert row.sent_mib < 600, row  # answered before the body was all there
    with srv.client() as c:  # and the server is fine
        assert c.get("/api/auth/me").status_code == 200


def test_a_multipart_body_to_a_json_route_is_capped_with_a_credential_too(
        srv: ServerProcess) -> None:
    with srv.client() as c:
        r = c.post("/api/subjects", files={"file": ("x.bin", io.BytesIO(b"x" * (2 * MIB)))})
        assert r.status_code == 413, r.text
        assert r.json()["error"]["code"] == "body_too_large"
        assert c.get("/api/subjects").json() == []


def test_an_upload_route_still_streams_a_body_larger_than_the_cap(srv: ServerProcess) -> None:
    """3 MiB of noise: read whole and refused for what it is (422), not for its size."""
    noise = np.random.default_rng(0).integers(0, 256, 3 * MIB, dtype=np.uint8).tobytes()
    with srv.client() as c:
        r = c.post("/api/sessions", files=[("file", ("walk.cap", io.BytesIO(noise)))])
        assert r.status_code == 422, r.text
        assert r.json()["error"]["code"] == "bad_file"
        ok = c.post("/api/sessions", files=[("file", ("walk.cap",
                                                      io.BytesIO(synthetic_capture(0))))])
        assert ok.status_code == 202, ok.text
