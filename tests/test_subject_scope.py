"""Subject codes are per account: a code resolves only among the principal's own subjects, so
another clinician's code neither answers "exists" nor lets anything be attached to their
subject.

Tried, on a real server with three clinicians: alice names P-1 (height, notes); bob creates
P-1 too — once 409 "exists" (an oracle for alice's codes), now his own subject — and creating
it again is his own duplicate (409); carol uploads with ``subject_code=P-1`` and starts a live
capture with it — once both were attached to alice's subject, after which carol could read
alice's notes at ``GET /api/subjects/<id>`` — now each lands on a P-1 of carol's, alice's
subject stays 403 to her and alice's session list is unchanged; bob grants "P-1" to dave —
bob's P-1 is shared, not alice's. And a database of the one-namespace days, migrated: a shared
subject is split so that each owner keeps their own sessions and grants, nothing of the first
owner's copied to the others; the operator's subject export then asks which account's
subject a shared code means (``--owner``).
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from _server import ServerProcess, synthetic_capture, wait_ready


@dataclass
class Clinic:
    srv: ServerProcess
    tokens: dict[str, str]
    alice_p1: str


@pytest.fixture(scope="module")
def clinic(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Clinic]:
    srv = ServerProcess(tmp_path_factory.mktemp("subjects") / "data",
                        args=["--emulator"]).start()
    try:
        tokens = {name: srv.add_user(name)[1] for name in ("alice", "bob", "carol", "dave")}
        with srv.client(tokens["alice"]) as c:
            made = c.post("/api/subjects", json={"code": "P-1", "height_m": 1.81,
                                                 "notes": "alice's patient: knee TKA"})
            assert made.status_code == 201, made.text
            up = c.post("/api/sessions", data={"subject_code": "P-1"},
                        files=[("file", ("a.cap", io.BytesIO(synthetic_capture(0))))])
            assert up.status_code == 202, up.text
            wait_ready(c, up.json()["id"])
        yield Clinic(srv, tokens, made.json()["id"])
    finally:
        srv.stop()


def test_another_accounts_code_is_no_oracle_and_creates_ones_own(clinic: Clinic) -> None:
    with clinic.srv.client(clinic.tokens["bob"]) as c:
        r = c.post("/api/subjects", json={"code": "P-1", "height_m": 1.6})
        assert r.status_code == 201, r.text
        assert r.json()["id"] != clinic.alice_p1
        assert r.json()["notes"] == ""
        again = c.post("/api/subjects", json={"code": "P-1"})
        assert again.status_code == 409 and again.json()["error"]["code"] == \
            "duplicate_subject"
        assert [s["id"] for s in c.get("/api/subjects").json()] == [r.json()["id"]]
        assert c.get(f"/api/subjects/{clinic.alice_p1}").status_code == 403


def test_an_upload_and_a_live_capture_by_code_attach_to_ones_own_subject(clinic: Clinic
                                                                         ) -> None:
    with clinic.srv.client(clinic.tokens["carol"]) as c:
        up = c.post("/api/sessions", data={"subject_code": "P-1"},
                    files=[("file", ("c.cap", io.BytesIO(synthetic_capture(1))))])
        assert up.status_code == 202, up.text
        live = c.post("/api/live/start", json={"subject_code": "P-1"})
        assert live.status_code == 201, live.text
        assert c.post("/api/live/stop").status_code == 200
        assert c.get(f"/api/subjects/{clinic.alice_p1}").status_code == 403
        mine = c.get("/api/subjects").json()
        assert [(s["code"], s["height_m"], s["notes"]) for s in mine] == [("P-1", None, "")]
        assert mine[0]["id"] != clinic.alice_p1
        sessions = c.get("/api/sessions").json()
        assert {s["id"] for s in sessions} == {up.json()["id"], live.json()["session_id"]}
        assert all(s["subject_code"] == "P-1" for s in sessions)
    with clinic.srv.client(clinic.tokens["alice"]) as c:
        assert [s["owner_name"] for s in c.get("/api/sessions?subject=P-1").json()] == \
            ["alice"]
        assert c.get(f"/api/subjects/{clinic.alice_p1}").json()["height_m"] == 1.81


def test_a_grant_by_code_shares_ones_own_subject(clinic: Clinic) -> None:
    with clinic.srv.client(clinic.tokens["bob"]) as c:
        if not any(s["code"] == "P-1" for s in c.get("/api/subjects").json()):
            assert c.post("/api/subjects", json={"code": "P-1"}).status_code == 201
        g = c.post("/api/grants", json={"subject_code": "P-1", "grantee": "dave"})
        assert g.status_code == 201, g.text
    with clinic.srv.client(clinic.tokens["dave"]) as c:
        assert c.get("/api/sessions").json() == []  # bob has no sessions of his P-1
        assert c.get(f"/api/subjects/{clinic.alice_p1}").status_code == 403
    with clinic.srv.client(clinic.tokens["carol"]) as c:  # a code carol never named
        g = c.post("/api/grants", json={"subject_code": "NOPE-9", "grantee": "dave"})
        assert g.status_code == 404


def test_the_migration_splits_a_subject_shared_by_two_owners(tmp_path: Path) -> None:
    from alembic import command
    from alembic.config import Config
    from sqlalchemy import select

    from app.backup import BackupError, export_subject
    from app.db import _MIGRATIONS, Database, migrate
    from app.models import Grant, Session, Subject, User
    from app.settings import Settings

    url = f"sqlite:///{tmp_path / 'old.db'}"
    cfg = Config()
    cfg.set_main_option("script_location", str(_MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", url)
    command.upgrade(cfg, "0006")  # the one-namespace schema: codes unique for the clinic
    db = Database(url)
    with db.session() as s:
        shared = Subject(code="OLD-1", created_by="alice", height_m=1.7, notes="alice's notes")
        legacy = Subject(code="OLD-2", created_by=None)
        s.add_all([shared, legacy])
        s.flush()
        for owner, subject in (("alice", shared), ("bob", shared), ("bob", shared),
                               ("carol", legacy)):
            s.add(Session(owner=owner, subject_id=subject.id, state="ready",
                          source_format="csv", source_filename=f"{owner}.csv"))
        s.add(Grant(owner_id="bob", subject_id=shared.id, grantee_id="dave"))
        s.add(Grant(owner_id="alice", subject_id=shared.id, grantee_id="erin"))
        shared_id, legacy_id = shared.id, legacy.id
    db.dispose()
    migrate(url)
    db = Database(url)
    with db.session() as s:
        subjects = {(x.code, x.created_by): x for x in s.scalars(select(Subject))}
        assert set(subjects) == {("OLD-1", "alice"), ("OLD-1", "bob"), ("OLD-2", "carol")}
        assert subjects["OLD-1", "alice"].id == shared_id
        assert subjects["OLD-2", "carol"].id == legacy_id  # the only owner adopts it
        bobs = subjects["OLD-1", "bob"]
        assert (bobs.height_m, bobs.notes) == (None, "")  # nothing of alice's copied
        by_owner = {(x.owner, x.subject_id) for x in s.scalars(select(Session))}
        assert by_owner == {("alice", shared_id), ("bob", bobs.id), ("carol", legacy_id)}
        grants = {(g.owner_id, g.grantee_id): g.subject_id for g in s.scalars(select(Grant))}
        assert grants == {("bob", "dave"): bobs.id, ("alice", "erin"): shared_id}
        s.add(Subject(code="OLD-1", created_by="carol"))  # codes are per owner now
        s.add_all([User(id=n, username=n, password_hash="-") for n in ("alice", "bob")])
    db.dispose()
    # the operator's subject export names the account when a code is ambiguous
    settings = Settings(data_dir=tmp_path / "data", database_url=url)
    with pytest.raises(BackupError, match=r"3 accounts have a subject 'OLD-1' .*--owner"):
        export_subject(settings, "OLD-1", tmp_path / "all.zip")
    done = export_subject(settings, "OLD-1", tmp_path / "bob.zip", owner="bob")
    assert done.tables["subjects"] == 1 and done.tables["sessions"] == 2  # bob's two
