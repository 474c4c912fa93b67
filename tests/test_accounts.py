"""Accounts (``app.accounts``, ``gaitdash user …``) on SQLite and PostgreSQL: only argon2id
hashes are stored, wrong passwords, unknown and disabled users are all refused alike, and the
command line never takes a password as an argument.

Tried: add with a generated password and with one on stdin, a taken name, a malformed name,
an unknown role, a short password; sign-in right, wrong, unknown, disabled, re-enabled; a
password change (the old one stops working); what ``list`` shows.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import select

from app.accounts import (
    AccountError,
    add_user,
    authenticate,
    list_users,
    set_disabled,
    set_password,
)
from app.db import Database, migrate
from app.models import User

GAITDASH = Path(sys.executable).parent / "gaitdash"
PW = "correct horse battery"


@pytest.fixture
def db(db_url: str) -> Database:  # type: ignore[misc]
    migrate(db_url)
    database = Database(db_url)
    with database.session() as s:
        for u in s.scalars(select(User)):
            s.delete(u)
    yield database
    database.dispose()


def test_only_a_hash_is_stored_and_sign_in_checks_it(db: Database) -> None:
    info = add_user(db, "dr.rossi", PW, "clinician")
    with db.session() as s:
        stored = s.scalar(select(User).where(User.username == "dr.rossi"))
        assert stored is not None and stored.password_hash.startswith("$argon2id$")
        assert PW not in stored.password_hash
    assert authenticate(db, "dr.rossi", PW) == info
    assert authenticate(db, "dr.rossi", PW + "x") is None
    assert authenticate(db, "nobody", PW) is None
    set_disabled(db, "dr.rossi", True)
    assert authenticate(db, "dr.rossi", PW) is None
    set_disabled(db, "dr.rossi", False)
    assert authenticate(db, "dr.rossi", PW) is not None
    set_password(db, "dr.rossi", "another long passphrase")
    assert authenticate(db, "dr.rossi", PW) is None
    assert authenticate(db, "dr.rossi", "another long passphrase") is not None


@pytest.mark.parametrize("username, password, role, words", [
    ("dr.rossi", PW, "clinician", "exists"),
    ("Dr Rossi", PW, "clinician", "lower-case"),
    ("x", PW, "clinician", "2–64"),
    ("nurse", PW, "root", "role"),
    ("nurse", "short", "clinician", "at least 12"),
])
def test_bad_requests_say_why(db: Database, username: str, password: str, role: str,
                              words: str) -> None:
    add_user(db, "dr.rossi", PW)
    with pytest.raises(AccountError, match=words):
        add_user(db, username, password, role)
    assert [u.username for u in list_users(db)] == ["dr.rossi"]
    with pytest.raises(AccountError, match="no user"):
        set_password(db, "ghost", PW)


def _cli(data: Path, db_url: str, *args: str, stdin: str | None = None
         ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(GAITDASH), "user", *args, "--data-dir", str(data),
                           "--database-url", db_url], input=stdin, capture_output=True,
                          text=True, timeout=60, env={**os.environ})


def test_the_command_line(tmp_path: Path, db_url: str, db: Database) -> None:
    added = _cli(tmp_path, db_url, "add", "admin.one", "--role", "admin")
    assert added.returncode == 0, added.stderr
    generated = re.search(r"password \(shown once\): (\S+)", added.stdout)
    assert generated and authenticate(db, "admin.one", generated[1]) is not None
    assert _cli(tmp_path, db_url, "add", "dr.bianchi", "--password-stdin",
                stdin=PW + "\n").returncode == 0
    assert authenticate(db, "dr.bianchi", PW) is not None
    again = _cli(tmp_path, db_url, "add", "dr.bianchi")
    assert again.returncode == 1 and "exists" in again.stderr
    listed = _cli(tmp_path, db_url, "list").stdout
    assert "admin.one" in listed and "dr.bianchi" in listed and "argon2" not in listed
    assert _cli(tmp_path, db_url, "disable", "dr.bianchi").returncode == 0
    assert authenticate(db, "dr.bianchi", PW) is None
    assert "disabled" in _cli(tmp_path, db_url, "list").stdout
    assert _cli(tmp_path, db_url, "enable", "dr.bianchi").returncode == 0
    changed = _cli(tmp_path, db_url, "passwd", "dr.bianchi")
    new = re.search(r"password \(shown once\): (\S+)", changed.stdout)
    assert new and authenticate(db, "dr.bianchi", new[1]) is not None
    assert authenticate(db, "dr.bianchi", PW) is None
    missing = _cli(tmp_path, db_url, "passwd", "ghost")
    assert missing.returncode == 1 and "no user" in missing.stderr
