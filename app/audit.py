"""The audit log: who viewed, exported, deleted … which session, who signed in, when
(``audit_events``).

Routes call :func:`record` with the principal they were given (``who: CurrentPrincipal``), so
real accounts will change who is recorded, not this module. Each event is one row written in
its own transaction, and **a failed write fails the request** (HTTP 500, code
``audit_failed``): a disclosure nobody can trace later is worse than a refused one. Hence the
order in the routes: disclosures (views, exports, 3D viewers) and deletions are recorded after
their checks but *before* the data leaves or the rows go, so an event whose action then failed
is possible, an action without its event is not. Creations and changes (upload, marker, live
start and stop, calibration) are recorded after the fact: the new id exists only then, and no
data leaves the server with them. A sign-in is recorded before its credential is issued, a
refused one before the 401 goes out; attempts the throttle turns away (429) are not written,
so a guesser cannot fill the log faster than the throttle lets them try.

``detail`` holds small, non-identifying facts (the export kind, a generated file name, a
module code), never free text such as upload file names, notes or marker labels: erasing a
subject keeps these rows, which must then say nothing about the person.
"""

from __future__ import annotations

import getpass
import json
import logging
import os
import threading
import time
from datetime import datetime
from typing import TYPE_CHECKING, Any, Literal, get_args

from fastapi import Request

from app.auth import Principal
from app.errors import ApiError
from app.forwarded import client_address
from app.models import AuditEvent, new_id, utcnow

if TYPE_CHECKING:
    from app.main import AppState
    from app.settings import Settings

__all__ = ["ACTIONS", "Action", "event_row", "format_event", "operator", "read_events",
           "record"]

log = logging.getLogger("gaitdash.audit")

#: ``share``: a review link created or revoked, a grant given or withdrawn (``detail`` names
#: the link, or the subject and grantee ids); ``account``: a change of one account (by an
#: administrator, or ``change=password`` by its owner); ``sign_in``: a password sign-in
#: (``via=cookie`` or ``token``) or a review link opened (``via=review_link``), with
#: ``result=ok`` or ``refused`` — a refused one names the account if the name exists, else
#: the principal is ``unknown`` (a typed name may be a password in the wrong field);
#: ``sign_out``: a credential signed out; ``remap``: an Xsens session re-imported with a new
#: sensor → segment mapping (``detail``: how many sensors placed and left out);
#: ``live_connect`` / ``live_disconnect``: a serial port opened for a capture and closed
#: (``port``; nothing is recorded until ``live_start``, but a port is a door to the machine).
Action = Literal["view", "view_3d", "export", "delete", "upload", "marker", "live_start",
                 "live_stop", "calibrate", "erase", "share", "account", "sign_in", "sign_out",
                 "remap", "live_connect", "live_disconnect"]
ACTIONS: tuple[str, ...] = get_args(Action)

#: repeated views of one session by one principal within this many seconds are one viewing:
#: the page polls a session's detail every 0.3–1 s while its analysis runs
VIEW_COALESCE_S = 60.0

_recent_lock = threading.Lock()
_recent: dict[tuple[str, str, str | None], float] = {}


def event_row(who: Principal, action: Action, session_id: str | None = None,
              remote_addr: str | None = None, **detail: Any) -> dict[str, Any]:
    """The column values of one event, for writers that already hold a transaction (the
    ``gaitdash data`` commands log in the same transaction as the change they make)."""
    if action not in ACTIONS:
        raise ValueError(f"unknown audit action {action!r}")
    return {"id": new_id(), "at": utcnow(), "principal_id": who.id, "action": action,
            "session_id": session_id, "detail": detail, "remote_addr": remote_addr}


def _coalesced(key: tuple[str, str, str | None], window_s: float) -> bool:
    if window_s <= 0:
        return False
    with _recent_lock:
        last = _recent.get(key)
        return last is not None and time.monotonic() - last < window_s


def record(st: AppState, who: Principal, action: Action, session_id: str | None = None,
           request: Request | None = None, *, coalesce_s: float = 0.0, **detail: Any) -> None:
    """Write one audit event now, in its own transaction; raise :class:`ApiError` 500 if it
    cannot be written (the caller's request then fails: never catch this).

    ``request`` gives the client address (``app.forwarded``: the peer, or the client a
    configured proxy forwarded). With ``coalesce_s`` a repeat of the same (principal,
    action, session) within that many seconds of the last written one is not written again.
    """
    key = (who.id, action, session_id)
    if _coalesced(key, coalesce_s):
        return
    proxies = getattr(getattr(st, "settings", None), "proxies", ())
    remote = client_address(request, proxies) if request is not None else None
    try:
        with st.db.session() as s:
            s.add(AuditEvent(**event_row(who, action, session_id, remote, **detail)))
    except Exception as e:
        log.exception("audit write failed: %s %s %s", who.id, action, session_id)
        raise ApiError(500, "audit_failed", "the audit log could not be written, so this "
                       f"{action} was refused; try again or ask the administrator",
                       {"action": action, "session_id": session_id}) from e
    if coalesce_s > 0:
        now = time.monotonic()
        with _recent_lock:
            if len(_recent) > 4096:  # forget viewings long over
                for k in [k for k, t in _recent.items() if now - t > coalesce_s]:
                    del _recent[k]
            _recent[key] = now


def operator() -> Principal:
    """Who runs a ``gaitdash data`` command: the operating-system account (the command line
    has no login; whoever can run it can read the database anyway)."""
    try:
        name = getpass.getuser()
    except (KeyError, OSError):  # no passwd entry (containers)
        name = f"uid{os.getuid()}"
    return Principal(id=f"os:{name}"[:64], role="operator")


# -- reading it (``gaitdash data audit``) --------------------------------------------------------

def read_events(settings: Settings, *, session_id: str | None = None,
                since: datetime | None = None, limit: int | None = None) -> list[AuditEvent]:
    """Events newest first, optionally of one session and at or after ``since`` (naive UTC).
    Reading takes no lock: unlike the other ``data`` commands it may run beside the server."""
    from sqlalchemy import inspect, select

    from app.backup import BackupError, _existing

    db = _existing(settings)
    try:
        if not inspect(db.engine).has_table(AuditEvent.__tablename__):
            raise BackupError("this database has no audit log yet: start this gaitdash's "
                              "server once (it migrates the schema)")
        stmt = select(AuditEvent).order_by(AuditEvent.at.desc(), AuditEvent.id.desc())
        if session_id is not None:
            stmt = stmt.where(AuditEvent.session_id == session_id)
        if since is not None:
            stmt = stmt.where(AuditEvent.at >= since)
        if limit is not None:
            stmt = stmt.limit(limit)
        with db.session() as s:
            return list(s.scalars(stmt))
    finally:
        db.dispose()


def format_event(e: AuditEvent) -> str:
    """One line: time (UTC), principal, action, session (``-``: none), detail, address."""
    detail = " ".join(f"{k}={v if isinstance(v, str) else json.dumps(v)}"
                      for k, v in sorted((e.detail or {}).items()))
    parts = [f"{e.at.isoformat(timespec='milliseconds')}Z", f"{e.principal_id:<18}",
             f"{e.action:<10}", f"{e.session_id or '-':<32}", detail,
             f"from={e.remote_addr}" if e.remote_addr else ""]
    return "  ".join(p for p in parts if p)
