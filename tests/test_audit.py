"""The audit log end to end, on SQLite and on PostgreSQL: a real server and client view,
export, open 3D viewers, mark, calibrate, capture live and delete; ``gaitdash data audit`` (the
real command) reads the stopped server's database newest first, each event under the account
(user id) that acted — a second clinician's own upload under theirs; a deleted or erased
session's events stay; an audit write that fails refuses the request."""

from __future__ import annotations

import io
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from functools import cache
from pathlib import Path
from typing import Any

import httpx
import pytest
from _server import GAITDASH, ServerProcess, wait_ready
from fastapi import FastAPI, Request
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from app import accounts, credentials
from app.audit import event_row, record
from app.auth import CurrentPrincipal, Principal
from app.cli import main
from app.db import Database, migrate
from app.errors import ApiError, install_error_handlers
from app.settings import Settings
from fusion import synthetic

#: a principal for calls of ``record`` itself (no server: nobody signs in)
CLINICIAN = Principal(id="u-audit-test", role="clinician", username="audit-test")


@cache
def csv_bytes(seed: int) -> bytes:
    from app.importers.csv_format import recording_to_csv

    return recording_to_csv(synthetic.walk(seed=seed, profile="clean").recording).encode()


@dataclass(frozen=True)
class Line:
    at: datetime
    principal: str
    action: str
    session: str
    rest: list[str]


def audit(settings: Settings, *args: str) -> tuple[list[Line], str]:
    """``gaitdash data audit`` as an operator runs it: its lines, parsed, and its stderr."""
    done = subprocess.run([str(GAITDASH), "data", "audit", "--data-dir", str(settings.data_dir),
                           "--database-url", settings.database_url, *args],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    lines = []
    for raw in done.stdout.splitlines():
        at, principal, action, session, *rest = raw.split()
        lines.append(Line(datetime.fromisoformat(at.removesuffix("Z")), principal, action,
                          session, rest))
    return lines, done.stderr


def acts(lines: list[Line]) -> list[str]:
    """The actions, a run of views as one (a slow machine may pass the one-minute window in
    which repeated views are one)."""
    out: list[str] = []
    for ln in lines:
        if not (ln.action == "view" and out and out[-1] == "view"):
            out.append(ln.action)
    return out


# SQL that makes every audit insert fail, as a full disk or a revoked grant would
BLOCK = {"sqlite": ["CREATE TRIGGER block_audit BEFORE INSERT ON audit_events "
                    "BEGIN SELECT RAISE(ABORT, 'audit log blocked by the test'); END"],
         "postgresql": ["CREATE FUNCTION block_audit() RETURNS trigger LANGUAGE plpgsql AS "
                        "$$ BEGIN RAISE EXCEPTION 'audit log blocked by the test'; END $$",
                        "CREATE TRIGGER block_audit BEFORE INSERT ON audit_events "
                        "FOR EACH ROW EXECUTE FUNCTION block_audit()"]}
UNBLOCK = {"sqlite": ["DROP TRIGGER block_audit"],
           "postgresql": ["DROP TRIGGER block_audit ON audit_events",
                          "DROP FUNCTION block_audit()"]}


def run_sql(url: str, statements: list[str]) -> None:
    engine = create_engine(url)
    try:
        with engine.begin() as conn:
            for sql in statements:
                conn.execute(text(sql))
    finally:
        engine.dispose()


@dataclass
class Audited:
    """What the module's server was asked, and what it answered; the server is stopped."""

    settings: Settings
    deleted: str  # viewed, exported, 3D-viewed, marked, then deleted
    kept: str  # its export and deletion refused while the audit log was blocked
    live: str
    subject_kept: str
    admin_id: str  # who did all of the above (the administrator's user id)
    other_id: str  # a second clinician, who uploaded and viewed ``other``
    other: str
    refused: dict[str, httpx.Response] = field(default_factory=dict)
    after_refusal: dict[str, int] = field(default_factory=dict)


def _live(c: httpx.Client) -> str:
    r = c.post("/api/live/start", json={})
    assert r.status_code == 201, r.text
    sid = str(r.json()["session_id"])
    deadline = time.monotonic() + 20
    while c.get("/api/live/status").json().get("time_s") is None:
        assert time.monotonic() < deadline, "no live frame arrived"
        time.sleep(0.1)
    assert c.post("/api/live/marker", json={"label": "stumble"}).status_code == 201
    v = c.post("/api/live/viewer")
    assert v.status_code == 201, v.text
    assert c.delete(f"/api/viewers/{v.json()['viewer_id']}").status_code == 204
    assert c.post("/api/live/stop").status_code == 200
    return sid


@pytest.fixture(scope="module")
def audited(db_url: str, tmp_path_factory: pytest.TempPathFactory) -> Audited:
    backend = "sqlite" if db_url.startswith("sqlite") else "postgresql"
    data_dir = tmp_path_factory.mktemp("audited") / "data"
    subject_kept = f"P-{uuid.uuid4().hex[:6]}"
    with ServerProcess(data_dir, db_url, args=["--emulator"]) as srv, srv.client() as c:
        admin_id = c.get("/api/auth/me").json()["id"]
        _, token = srv.add_user(f"clin-{uuid.uuid4().hex[:6]}")
        with srv.client(token) as c2:
            other_id = c2.get("/api/auth/me").json()["id"]
            f = ("walk.csv", io.BytesIO(csv_bytes(9)))
            r = c2.post("/api/sessions", files=[("file", f)],
                        data={"subject_code": f"P-{uuid.uuid4().hex[:6]}"})
            assert r.status_code == 202, r.text
            other = r.json()["id"]
            assert wait_ready(c2, other)["state"] == "ready"
        ids = []
        for seed, code in ((7, f"P-{uuid.uuid4().hex[:6]}"), (8, subject_kept)):
            f = ("walk.csv", io.BytesIO(csv_bytes(seed)))
            r = c.post("/api/sessions", files=[("file", f)], data={"subject_code": code})
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
        gone, kept = ids
        for sid in ids:  # polls the detail many times: one view each
            assert wait_ready(c, sid)["state"] == "ready"
        assert c.get(f"/api/sessions/{gone}").status_code == 200
        assert c.get(f"/api/sessions/{gone}/series", params={"kind": "joints"}).status_code \
            == 200  # not a view of its own
        assert c.get(f"/api/sessions/{gone}/export/angles.csv").status_code == 200
        v = c.post(f"/api/sessions/{gone}/viewer")
        assert v.status_code == 201, v.text
        assert c.delete(f"/api/viewers/{v.json()['viewer_id']}").status_code == 204
        assert c.post(f"/api/sessions/{gone}/markers", json={"t_s": 1.5}).status_code == 201
        cal = synthetic.suit_calibrations(0, "clean")["M1"].to_dict()
        assert c.put("/api/modules/M1/calibration", json=cal).status_code == 200
        assert c.delete(f"/api/sessions/{gone}").status_code == 204
        assert c.get(f"/api/sessions/{gone}").status_code == 404
        live = _live(c)

        run_sql(db_url, BLOCK[backend])
        try:
            refused = {"export": c.get(f"/api/sessions/{kept}/export/angles.csv"),
                       "delete": c.delete(f"/api/sessions/{kept}"),
                       "playback": c.get(f"/api/sessions/{kept}/export/playback.html")}
        finally:
            run_sql(db_url, UNBLOCK[backend])
        after = {"detail": c.get(f"/api/sessions/{kept}").status_code,
                 "export": c.get(f"/api/sessions/{kept}/export/opensense.sto").status_code}
    return Audited(Settings(data_dir=data_dir, database_url=db_url), gone, kept, live,
                   subject_kept, admin_id, other_id, other, refused, after)


def test_the_log_lists_each_action_newest_first(audited: Audited) -> None:
    lines, _ = audit(audited.settings, "--limit", "0")
    times = [ln.at for ln in lines]
    assert times == sorted(times, reverse=True)
    assert audited.admin_id != audited.other_id
    assert {ln.principal for ln in lines} == {audited.admin_id, audited.other_id}
    # the second clinician's events are theirs, on their session only; everything else is the
    # administrator's, including creating that account
    theirs = [ln for ln in lines if ln.principal == audited.other_id]
    assert acts(theirs) == ["view", "upload", "sign_in"]  # their token's sign-in first
    assert {ln.session for ln in theirs if ln.action != "sign_in"} == {audited.other}
    assert all(ln.principal == audited.admin_id for ln in lines
               if ln.session != audited.other and ln.action != "sign_in")
    sign_ins = [ln for ln in lines if ln.action == "sign_in"]
    assert sorted(ln.principal for ln in sign_ins) == sorted([audited.admin_id,
                                                              audited.other_id])
    assert all({"via=token", "result=ok"} <= set(ln.rest) for ln in sign_ins)
    account = [ln for ln in lines if ln.action == "account"]
    assert len(account) == 1 and f"user={audited.other_id}" in account[0].rest
    assert "added=true" in account[0].rest and "role=clinician" in account[0].rest
    assert all("from=127.0.0.1" in ln.rest for ln in lines)
    live = [ln.action for ln in lines if ln.session == audited.live]
    assert live == ["live_stop", "view_3d", "marker", "live_start"]
    assert [ln.action for ln in lines if ln.action == "calibrate"] == ["calibrate"]
    cal = next(ln for ln in lines if ln.action == "calibrate")
    assert cal.session == "-" and "module=M1" in cal.rest and "source=upload" in cal.rest


def test_a_deleted_sessions_events_remain(audited: Audited) -> None:
    lines, _ = audit(audited.settings, "--session", audited.deleted)
    assert [ln.action for ln in lines] == ["delete", "marker", "view_3d", "export", "view",
                                           "upload"]
    assert {ln.session for ln in lines} == {audited.deleted}
    assert {ln.principal for ln in lines} == {audited.admin_id}
    export = lines[3]
    assert "kind=angles.csv" in export.rest
    # the polling while it was analysed, the detail and its series: one view
    assert "format=csv" in lines[-1].rest and "walk.csv" not in " ".join(lines[-1].rest)


def test_since_and_limit(audited: Audited) -> None:
    lines, _ = audit(audited.settings, "--session", audited.deleted)
    export = lines[3]
    since, _ = audit(audited.settings, "--session", audited.deleted, "--since",
                     export.at.isoformat())
    assert [ln.action for ln in since] == ["delete", "marker", "view_3d", "export"]
    assert audit(audited.settings, "--since", "2999-01-01T00:00:00+01:00")[0] == []
    one, said = audit(audited.settings, "--limit", "1")
    assert len(one) == 1 and "older events not shown" in said


def test_a_failed_audit_write_refuses_the_request(audited: Audited) -> None:
    for what, r in audited.refused.items():
        assert r.status_code == 500, (what, r.text)
        assert r.headers["content-type"].startswith("application/json")
        assert r.json()["error"]["code"] == "audit_failed", what
    # the deletion was refused before it happened, and the service works again afterwards
    assert audited.after_refusal == {"detail": 200, "export": 200}
    lines, _ = audit(audited.settings, "--session", audited.kept)
    assert acts(lines) == ["export", "view", "upload"]
    assert "kind=opensense.sto" in lines[0].rest


def _data(cmd: str, *args: str, settings: Settings) -> list[str]:
    return ["data", cmd, *args, "--data-dir", str(settings.data_dir), "--database-url",
            settings.database_url]


def test_backup_carries_the_log_and_erasure_keeps_it(audited: Audited, fresh_url: str,
                                                     tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    out = tmp_path / "b.tar"
    assert main(_data("backup", str(out), settings=audited.settings)) == 0
    copy = Settings(data_dir=tmp_path / "copy", database_url=fresh_url)
    assert main(_data("restore", str(out), settings=copy)) == 0
    assert audit(copy, "--limit", "0") == audit(audited.settings, "--limit", "0")
    capsys.readouterr()

    export = tmp_path / "subject.zip"
    assert main(_data("export-subject", audited.subject_kept, str(export), settings=copy)) == 0
    assert main(_data("erase-subject", audited.subject_kept, "--yes", settings=copy)) == 0
    assert "audit log keeps" in capsys.readouterr().out
    lines, _ = audit(copy, "--session", audited.kept)
    assert acts(lines) == ["erase", "export", "export", "view", "upload"]
    erase, export_line = lines[0], lines[1]
    assert erase.principal.startswith("os:") and erase.principal == export_line.principal
    assert "kind=subject" in export_line.rest
    assert any(r.startswith("subject_id=") for r in erase.rest)
    assert audited.subject_kept not in " ".join(erase.rest)  # ids only, never the code
    assert not any(r.startswith("from=") for r in erase.rest)
    assert len(audit(copy, "--session", audited.deleted)[0]) == 6  # other sessions untouched


# ------------------------------------------------------------------ in-process: record itself

def test_record_raises_an_api_error_that_the_app_answers_as_json(tmp_path: Path) -> None:
    @dataclass
    class NoSchema:  # an AppState whose database was never migrated: no audit table
        db: Any

    st = NoSchema(Database(f"sqlite:///{tmp_path / 'empty.db'}"))
    with pytest.raises(ApiError) as caught:
        record(st, CLINICIAN, "export", "s1", kind="raw")  # type: ignore[arg-type]
    assert caught.value.status == 500 and caught.value.code == "audit_failed"

    # the route signs its caller in for real (a bearer token of an account in a migrated
    # database); only the audit write goes to the database without the table
    auth_url = f"sqlite:///{tmp_path / 'accounts.db'}"
    migrate(auth_url)
    auth_db = Database(auth_url)
    user = accounts.add_user(auth_db, "audit-test", accounts.generate_password())
    token, _ = credentials.issue(auth_db, "api", ttl=timedelta(hours=1), created_by=user.id,
                                 user_id=user.id)

    @dataclass
    class AuthOnly:  # what the sign-in dependency reads of the app's state
        db: Any
        settings: Settings

    app = FastAPI()
    app.state.gaitdash = AuthOnly(auth_db, Settings(data_dir=tmp_path / "data",
                                                    database_url=auth_url))
    install_error_handlers(app)
    sent: list[str] = []

    @app.get("/export")
    def export(request: Request, who: CurrentPrincipal) -> dict[str, str]:
        record(st, who, "export", "s1", request, kind="raw")  # type: ignore[arg-type]
        sent.append("data")
        return {"data": "…"}

    with TestClient(app, raise_server_exceptions=False) as client:
        anonymous = client.get("/export")
        r = client.get("/export", headers={"Authorization": f"Bearer {token}"})
    assert anonymous.status_code == 401
    assert anonymous.json()["error"]["code"] == "unauthenticated"
    assert r.status_code == 500 and r.json()["error"]["code"] == "audit_failed"
    assert r.json()["error"]["detail"] == {"action": "export", "session_id": "s1"}
    assert sent == []
    st.db.dispose()
    auth_db.dispose()


def test_unknown_actions_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown audit action"):
        event_row(CLINICIAN, "rename")  # type: ignore[arg-type]
    assert event_row(CLINICIAN, "share")["action"] == "share"  # known since sharing came
