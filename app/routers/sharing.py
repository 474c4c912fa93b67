"""Sharing: review links to one session, and grants of a subject's sessions to a colleague.

A review link is ``<origin>/#/review/<token>``: 256 random bits, stored as a SHA-256, read-only,
expiring; revoking it cuts its open WebSockets and 3D views at once. A grant lets a colleague
view, export and mark the grantor's sessions of one subject (later ones too); withdrawing it
closes the colleague's open 3D views of them. Every share and its withdrawal is audited.
"""

from __future__ import annotations

import asyncio
from datetime import timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from pydantic import BaseModel, Field
from sqlalchemy import select

from app import accounts, credentials
from app.access import check_session, own_subject
from app.audit import record
from app.auth import Clinician, Principal
from app.errors import ApiError, ErrorBody
from app.inputs import ApiIn
from app.main import AppState, state_of
from app.models import Credential, Grant, Session, Subject, User, utcnow
from app.revocation import cut, cut_viewers
from app.times import UtcTime

router = APIRouter(tags=["sharing"])
State = Annotated[AppState, Depends(state_of)]
ERRORS: dict[int | str, dict[str, Any]] = {
    c: {"model": ErrorBody} for c in (401, 403, 404, 409, 422)}

MAX_LINK_HOURS = 30 * 24


class LinkIn(ApiIn):
    expires_in_hours: float = Field(default=72, gt=0, le=MAX_LINK_HOURS,
                                    description="at most 30 days")
    label: str = Field(default="", max_length=80, description="for whom (no patient names)")


class LinkOut(BaseModel):
    id: str
    session_id: str
    label: str
    created_at: UtcTime
    expires_at: UtcTime
    state: str = Field(description="active, expired or revoked")
    url: str | None = Field(default=None, description="only in the answer that creates it")


def _link_out(info: credentials.CredentialInfo, url: str | None = None) -> LinkOut:
    assert info.session_id is not None and info.created_at is not None
    state = "revoked" if info.revoked_at else "expired" if info.expires_at <= utcnow() \
        else "active"
    return LinkOut(id=info.id, session_id=info.session_id, label=info.label,
                   created_at=info.created_at, expires_at=info.expires_at, state=state, url=url)


def _origin(request: Request, st: AppState) -> str:
    """The origin a review link names: the one the owner's page uses if it is one of this
    server's (``localhost`` or ``127.0.0.1``), else the canonical one — never a ``Host``
    header's word alone (a forged one would send the reviewer elsewhere)."""
    asked = f"{request.url.scheme}://{request.headers.get('host', '')}".lower()
    return asked if asked in st.settings.origins else st.settings.origins[0]


@router.post("/api/sessions/{session_id}/links", status_code=201, responses=ERRORS)
def create_link(session_id: str, body: LinkIn, request: Request, st: State, who: Clinician
                ) -> LinkOut:
    """A read-only review link to this session (recorded or live); its URL is shown only
    now (only a hash is kept)."""
    with st.db.session() as s:
        check_session(s, who, session_id, "own")
    token, info = credentials.issue(st.db, "review", ttl=timedelta(hours=body.expires_in_hours),
                                    created_by=who.id, session_id=session_id, label=body.label)
    record(st, who, "share", session_id, request, link=info.id,
           expires_at=info.expires_at.isoformat(timespec="seconds"))
    return _link_out(info, f"{_origin(request, st)}/#/review/{token}")


@router.get("/api/sessions/{session_id}/links", responses=ERRORS)
def list_links(session_id: str, st: State, who: Clinician) -> list[LinkOut]:
    with st.db.session() as s:
        check_session(s, who, session_id, "own")
    return [_link_out(i) for i in credentials.list_links(st.db, session_id)]


@router.delete("/api/links/{link_id}", status_code=204, responses=ERRORS)
async def revoke_link(link_id: str, request: Request, st: State, who: Clinician) -> Response:
    """Revoke a review link now: its open pages lose their WebSockets and 3D views at once
    and every further request is refused."""
    # the database work off the event loop: a write waiting for the database must not stall
    # every open socket of the server (the page being cut among them)
    session_id = await asyncio.to_thread(_revoke_link, st, who, link_id)
    await cut(st, [link_id], "review link revoked")
    await asyncio.to_thread(record, st, who, "share", session_id, request, link=link_id,
                            revoked=True)
    return Response(status_code=204)


def _revoke_link(st: AppState, who: Principal, link_id: str) -> str:
    """Revoke ``link_id`` if ``who`` may (the link's maker or the session's owner): its
    session."""
    with st.db.session() as s:
        row = s.get(Credential, link_id)
        if row is None or row.kind != "review":
            raise ApiError(404, "not_found", f"no review link {link_id}")
        assert row.session_id is not None
        session_id = str(row.session_id)
        sess = s.get(Session, session_id)
        if row.created_by != who.id and (sess is None or sess.owner != who.id):
            raise ApiError(403, "forbidden", "only the session's owner revokes its links")
    credentials.revoke(st.db, link_id)
    return session_id


class GrantIn(ApiIn):
    subject_code: str = Field(min_length=1, max_length=64)
    grantee: str = Field(min_length=1, max_length=64, description="the colleague's user name")


class GrantOut(BaseModel):
    id: str
    subject_code: str
    owner: str
    grantee: str
    created_at: UtcTime


def _grant_out(g: Grant, subject: Subject | None, names: dict[str, str]) -> GrantOut:
    return GrantOut(id=g.id, subject_code=subject.code if subject else "?",
                    owner=names.get(g.owner_id, g.owner_id),
                    grantee=names.get(g.grantee_id, g.grantee_id), created_at=g.created_at)


def _names(s: Any) -> dict[str, str]:
    return {u.id: u.username for u in s.scalars(select(User))}


@router.post("/api/grants", status_code=201, responses=ERRORS)
def create_grant(body: GrantIn, request: Request, st: State, who: Clinician) -> GrantOut:
    """Let a colleague view your sessions of one subject (and those you record later)."""
    grantee = accounts.find_user(st.db, body.grantee)
    if grantee is None or grantee.disabled:
        raise ApiError(404, "no_user", f"no active account {body.grantee!r}")
    if grantee.id == who.id:
        raise ApiError(422, "self_grant", "your own sessions are yours already")
    with st.db.session() as s:
        subject = own_subject(s, who.id, body.subject_code)
        if subject is None:
            raise ApiError(404, "no_subject", f"you have no subject {body.subject_code!r}")
        if s.scalar(select(Grant).where(Grant.owner_id == who.id,
                                        Grant.subject_id == subject.id,
                                        Grant.grantee_id == grantee.id)) is not None:
            raise ApiError(409, "granted", f"{body.subject_code} is already shared with "
                           f"{grantee.username}")
        grant = Grant(owner_id=who.id, subject_id=subject.id, grantee_id=grantee.id)
        s.add(grant)
        s.flush()
        out = _grant_out(grant, subject, _names(s))
    record(st, who, "share", None, request, grant=out.id, subject_id=grant.subject_id,
           grantee=grantee.id)
    return out


@router.get("/api/grants", responses=ERRORS)
def list_grants(st: State, who: Clinician) -> dict[str, list[GrantOut]]:
    """Grants you gave and grants you received."""
    with st.db.session() as s:
        names = _names(s)
        subjects = {x.id: x for x in s.scalars(select(Subject).join(
            Grant, Grant.subject_id == Subject.id).where(
            (Grant.owner_id == who.id) | (Grant.grantee_id == who.id)))}

        def rows(cond: Any) -> list[GrantOut]:
            return [_grant_out(g, subjects.get(g.subject_id), names)
                    for g in s.scalars(select(Grant).where(cond).order_by(Grant.created_at))]

        return {"given": rows(Grant.owner_id == who.id),
                "received": rows(Grant.grantee_id == who.id)}


@router.delete("/api/grants/{grant_id}", status_code=204, responses=ERRORS)
async def withdraw_grant(grant_id: str, request: Request, st: State, who: Clinician
                         ) -> Response:
    """Withdraw a grant (its giver, or its receiver declining it); the colleague's open 3D
    views of those sessions close, their pages' sockets with 4403 and the reason (the page
    then says so and returns to the list; the sign-in holds)."""
    with st.db.session() as s:
        grant = s.get(Grant, grant_id)
        if grant is None:
            raise ApiError(404, "not_found", f"no grant {grant_id}")
        if who.id not in (grant.owner_id, grant.grantee_id):
            raise ApiError(403, "forbidden", "a grant is withdrawn by its giver or receiver")
        owner, subject_id, grantee = grant.owner_id, grant.subject_id, grant.grantee_id
        affected = set(s.scalars(select(Session.id).where(Session.owner == owner,
                                                          Session.subject_id == subject_id)))
        subject = s.get(Subject, subject_id)
        code = subject.code if subject is not None else "this subject"
        s.delete(grant)
    await cut_viewers(st, lambda v: v.principal_id == grantee and v.session_id in affected,
                      f"access withdrawn: {code} is no longer shared with you")
    record(st, who, "share", None, request, grant=grant_id, subject_id=subject_id,
           grantee=grantee, withdrawn=True)
    return Response(status_code=204)
