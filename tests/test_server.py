"""The real server (uvicorn on 127.0.0.1, a temporary data directory) and a real client:
upload each format, watch progress reach 100 %, read series and agreement back, restart and
find everything — on SQLite and on PostgreSQL."""

from __future__ import annotations

import io
import json
import uuid
from datetime import datetime, timedelta, timezone
from functools import cache
from pathlib import Path

import httpx
import pytest
from _server import ServerProcess, wait_ready

from fusion import synthetic
from hardware.device import default_config, device_stream
from hardware.protocol import encode_frame

SHARED = Path(__file__).resolve().parents[2] / "shared"
XSENS = sorted((SHARED / "data" / "xsens-opensim").glob("MT_012005D6_031-000_*.txt"))


@cache
def capture_bytes() -> bytes:
    rec = synthetic.walk(seed=3, profile="clean").recording
    return b"".join(encode_frame(f) for f in device_stream(rec, default_config("at"),
                                                             loop=False))


@cache
def csv_text() -> str:
    from app.importers.csv_format import recording_to_csv

    return recording_to_csv(synthetic.walk(seed=4, profile="clean").recording)


def upload(client: httpx.Client, files: list[tuple[str, bytes]], **fields: str
           ) -> httpx.Response:
    return client.post("/api/sessions", files=[("file", (n, io.BytesIO(b))) for n, b in files],
                       data=fields)


def check_analysed(client: httpx.Client, session_id: str, joints: bool = True) -> None:
    detail = wait_ready(client, session_id)
    assert detail["state"] == "ready", detail
    assert detail["job"]["progress"] == 100.0
    series = client.get(f"/api/sessions/{session_id}/series",
                        params={"kind": "joints" if joints else "euler", "max_points": 500})
    assert series.status_code == 200, series.text
    agreement = client.get(f"/api/sessions/{session_id}/agreement")
    assert agreement.status_code == 200 and agreement.json()["agreement"]["segments"]


@pytest.fixture
def server(tmp_path: Path, db_url: str) -> ServerProcess:  # type: ignore[misc]
    srv = ServerProcess(tmp_path / "data", db_url)
    srv.start()
    yield srv
    srv.stop()


def test_fresh_install_has_the_demo_session(tmp_path: Path) -> None:
    with ServerProcess(tmp_path / "data", demo=True) as srv, srv.client() as c:
        sessions = c.get("/api/sessions").json()
        assert len(sessions) == 1 and sessions[0]["source_format"] == "synthetic"
        check_analysed(c, sessions[0]["id"])
        assert c.get("/api/health").json() == {"status": "ok", "database": "sqlite"}
        with srv.client("") as anonymous:  # public, but it tells a stranger nothing more
            assert anonymous.get("/api/health").json() == {"status": "ok"}
            assert anonymous.get("/api/sessions").status_code == 401


def test_upload_each_format_then_restart_and_find_everything(server: ServerProcess) -> None:
    ids = {}
    subject = f"P-{uuid.uuid4().hex[:8]}"  # the database is shared by this module's tests
    with server.client() as c:
        r = upload(c, [("walk.cap", capture_bytes())], subject_code=subject, xbee_mode="at")
        assert r.status_code == 202, r.text
        ids["capture"] = r.json()["id"]
        r = upload(c, [("walk.csv", csv_text().encode())], subject_code=subject)
        assert r.status_code == 202, r.text
        ids["csv"] = r.json()["id"]
        for sid in ids.values():
            check_analysed(c, sid)
        exported = c.get(f"/api/sessions/{ids['capture']}/export/session")
        assert exported.status_code == 200
        r = upload(c, [("moved.gaitdash.zip", exported.content)])
        assert r.status_code == 202, r.text
        ids["session"] = r.json()["id"]
        check_analysed(c, ids["session"])
        if XSENS:
            mapping = {"00B421AF": "pelvis", "00B42263": "right_thigh"}
            r = upload(c, [(p.name, p.read_bytes()) for p in XSENS[:2]], format="xsens",
                       mapping=json.dumps(mapping))
            assert r.status_code == 202, r.text
            ids["xsens"] = r.json()["id"]
            detail = wait_ready(c, ids["xsens"])
            assert detail["state"] == "ready", detail
        agr = c.get(f"/api/sessions/{ids['capture']}/agreement", params={"points": 200}).json()
        ba = agr["bland_altman_points"]["pelvis"]["y_pitch"]
        assert 0 < len(ba["mean"]) == len(ba["diff"]) <= 200
        template = c.get("/api/sessions/csv-template")
        assert template.status_code == 200 and "M7_gyr_x_rad_s" in template.text
        by_subject = c.get("/api/sessions", params={"subject": subject}).json()
        assert {s["id"] for s in by_subject} == {ids["capture"], ids["csv"]}
        angles = c.get(f"/api/sessions/{ids['csv']}/export/angles.csv")
        assert angles.status_code == 200 and "left_knee" in angles.text
        sto = c.get(f"/api/sessions/{ids['csv']}/export/opensense.sto")
        assert sto.status_code == 200 and "endheader" in sto.text
    server.stop()
    server.start()
    with server.client() as c:
        listed = {s["id"]: s for s in c.get("/api/sessions").json()}
        assert set(ids.values()) <= set(listed)
        for sid in ids.values():
            assert listed[sid]["state"] == "ready"
        series = c.get(f"/api/sessions/{ids['capture']}/series", params={"kind": "joints"})
        assert series.status_code == 200


def test_a_killed_analysis_resumes_after_restart(server: ServerProcess) -> None:
    with server.client() as c:
        r = upload(c, [("walk.cap", capture_bytes())])
        sid = r.json()["id"]
    server.kill()  # SIGKILL while the analysis is queued or running
    server.start()
    with server.client() as c:
        detail = wait_ready(c, sid)
        assert detail["state"] == "ready", detail


def test_bad_upload_is_rejected_and_leaves_nothing(server: ServerProcess) -> None:
    with server.client() as c:
        before = c.get("/api/sessions").json()
        r = upload(c, [("walk.csv", b"time_s,M1_gyr_x_rad_s\n0.0,abc\n")])
        assert r.status_code == 422
        body = r.json()["error"]
        assert body["code"] == "bad_file" and "walk.csv" in body["message"]
        r = c.post("/api/sessions", content=b"not multipart",
                   headers={"content-type": "text/plain"})
        assert r.status_code == 415 and r.json()["error"]["code"] == "unsupported_media_type"
        assert c.get("/api/sessions").json() == before
    tmp = server.data_dir / "tmp"
    assert not any(tmp.iterdir())


def test_upload_size_limit_is_enforced_while_streaming(tmp_path: Path) -> None:
    srv = ServerProcess(tmp_path / "data", env={"GAITDASH_MAX_UPLOAD_BYTES": "100000"})
    with srv, srv.client() as c:
        def body():  # chunked: no Content-Length to trust, the count must trip
            yield b"--b\r\nContent-Disposition: form-data; name=\"file\"; filename=\"x.cap\""
            yield b"\r\n\r\n"
            for _ in range(100):
                yield b"\0" * 10_000
        r = c.post("/api/sessions", content=body(),
                   headers={"content-type": "multipart/form-data; boundary=b"})
        assert r.status_code == 413 and r.json()["error"]["code"] == "too_large"
        assert c.get("/api/sessions").json() == []
    assert not any((srv.data_dir / "tmp").iterdir())


def test_not_found_and_not_ready_have_one_error_shape(server: ServerProcess) -> None:
    with server.client() as c:
        r = c.get("/api/sessions/nope")
        assert r.status_code == 404 and set(r.json()["error"]) == {"code", "message", "detail"}
        r = c.get("/api/sessions/nope/series", params={"max_points": 5})
        assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_request"
        spec = c.get("/openapi.json").json()
        upload_body = spec["paths"]["/api/sessions"]["post"]["requestBody"]
        assert "multipart/form-data" in upload_body["content"]


def test_module_calibrations_are_used_by_later_sessions(server: ServerProcess) -> None:
    cals = synthetic.suit_calibrations(3, "clean")
    with server.client() as c:
        bad = c.put("/api/modules/M1/calibration", json={"module": "M1"})
        assert bad.status_code == 422 and bad.json()["error"]["code"] == "bad_calibration"
        wrong = c.put("/api/modules/M2/calibration", json=cals["M1"].to_dict())
        assert wrong.status_code == 422
        assert c.put("/api/modules/M9/calibration", json={}).status_code == 404
        for code, rec in cals.items():
            r = c.put(f"/api/modules/{code}/calibration", json=rec.to_dict())
            assert r.status_code == 200, r.text
        listed = {m["module_code"]: m for m in c.get("/api/modules").json()}
        assert set(listed) == set(cals) and all(m["calibrated_at"] for m in listed.values())
        sid = upload(c, [("walk.cap", capture_bytes())]).json()["id"]
        detail = wait_ready(c, sid)
        assert detail["state"] == "ready"
        assert detail["calibrated_modules"] == sorted(cals)


def test_times_are_sent_as_utc_and_read_with_their_offset(server: ServerProcess) -> None:
    """A naive time in an answer would be read as local time by the page and most clients; a
    ``since``/``until`` with an offset must mean that instant, not its clock reading."""
    with server.client() as c:
        r = upload(c, [("walk.csv", csv_text().encode())])
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        listed = {s["id"]: s for s in c.get("/api/sessions").json()}
        stamp = listed[sid]["recorded_at"]
        assert stamp.endswith("Z"), stamp
        assert c.get("/api/auth/me").json()["expires_at"].endswith("Z")
        recorded = datetime.fromisoformat(stamp)
        east, west = timezone(timedelta(hours=1)), timezone(timedelta(hours=-5))

        def ids(**params: str) -> set[str]:
            return {s["id"] for s in c.get("/api/sessions", params=params).json()}

        # the same instant in Paris and New York: the session is at or after it …
        assert sid in ids(since=recorded.astimezone(east).isoformat())
        assert sid in ids(until=(recorded + timedelta(seconds=1)).astimezone(west).isoformat())
        # … and a second later it is not
        later = (recorded + timedelta(seconds=1)).astimezone(east).isoformat()
        assert sid not in ids(since=later)
        schema = c.get("/openapi.json").json()["components"]["schemas"]["SessionOut"]
        recorded_schema = schema["properties"]["recorded_at"]
        assert (recorded_schema["type"], recorded_schema["format"]) == ("string", "date-time")
