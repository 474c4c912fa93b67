"""The bad-file corpus through the real server: every bad upload gets a 4xx naming the file,
in the one error shape, and nothing is stored — no session, no artifact, no temp file."""

from __future__ import annotations

import io
import json

import pytest
from _server import ServerProcess
from test_bad_files import CASES

#: Options the HTTP API exposes (format, xbee_mode, mapping); cases that need an importer
#: option the API does not offer (a lowered row limit, a forced segment) stay importer tests.
API_OPTIONS = {"xbee_mode", "mapping"}
BAD = [c for c in CASES if c.match is not None and set(c.options) <= API_OPTIONS]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> ServerProcess:  # type: ignore[misc]
    srv = ServerProcess(tmp_path_factory.mktemp("bad") / "data")
    srv.start()
    yield srv
    srv.stop()


def test_the_corpus_is_large_enough() -> None:
    assert len(BAD) >= 25


@pytest.mark.parametrize("case", BAD, ids=[c.id for c in BAD])
def test_bad_upload_is_rejected_and_nothing_is_stored(server: ServerProcess, case) -> None:  # type: ignore[no-untyped-def]
    made = case.make()
    files = made if isinstance(made, list) else [(case.filename, made)]
    fields: dict[str, str] = {}
    if case.fmt:
        fields["format"] = case.fmt
    mapping = case.options.get("mapping")
    if mapping:
        fields["mapping"] = json.dumps(mapping)
    if case.options.get("xbee_mode"):
        fields["xbee_mode"] = case.options["xbee_mode"]
    with server.client() as c:
        r = c.post("/api/sessions", files=[("file", (n, io.BytesIO(b))) for n, b in files],
                   data=fields)
        assert 400 <= r.status_code < 500, (case.id, r.status_code, r.text)
        err = r.json()["error"]
        assert set(err) == {"code", "message", "detail"}
        if r.status_code == 422 and err["code"] == "bad_file":
            assert any(name in err["message"] for name, _ in files), err
        assert c.get("/api/sessions").json() == []
    data = server.data_dir
    assert not any((data / "tmp").iterdir())
    artifacts = data / "artifacts"
    assert not artifacts.exists() or not any(artifacts.iterdir())
