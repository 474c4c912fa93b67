"""Which sessions a principal may see, and what it may do with them.

- its **owner** (the clinician who recorded or uploaded it): everything;
- a **grantee** (a colleague the owner granted the session's subject to): view, export, mark;
- a **reviewer** (a review link): view that one session — detail, series, agreement, 3D —
  and nothing else: no exports, no markers, no other id answers anything but 403.

An unknown id is 404 for a clinician and 403 for a reviewer (who learns nothing about ids
other than its own); a known session one may not use is 403.

Subject codes are per account: a code names one of the principal's **own** subjects
(:func:`own_subject`), never another clinician's — whose codes this principal may not even
learn exist (a 409 "exists" for a code another account used was such an oracle, and an upload
naming it was attached to their subject). Colleagues' subjects are reached by grant, by id.
"""

from __future__ import annotations

from typing import Any, Literal

from sqlalchemy import and_, exists, or_, select

from app.auth import Principal
from app.errors import ApiError
from app.models import Grant, Session, Subject

__all__ = ["Need", "check_session", "granted", "own_subject", "own_subject_or_new",
           "visible_sessions", "visible_subjects"]

#: view: a reviewer may; use: owner and grantees (exports, markers); own: the owner only
Need = Literal["view", "use", "own"]

REVIEW_SCOPE = "a review link shows its one session and nothing else"


def granted(who: Principal) -> Any:
    """SQL: the session's owner granted its subject to ``who``."""
    return exists().where(Grant.owner_id == Session.owner,
                          Grant.subject_id == Session.subject_id,
                          Grant.grantee_id == who.id)


def visible_sessions(who: Principal) -> Any:
    """SQL condition on ``Session``: the sessions ``who`` may view."""
    if who.session_scope is not None:
        return Session.id == who.session_scope
    if not who.clinical:
        return Session.id.is_(None)
    return or_(Session.owner == who.id, granted(who))


def visible_subjects(who: Principal) -> Any:
    """SQL condition on ``Subject``: subjects ``who`` named or has a visible session of."""
    if not who.clinical:
        return Subject.id.is_(None)
    has_session = exists().where(Session.subject_id == Subject.id,
                                 or_(Session.owner == who.id, granted(who)))
    return or_(Subject.created_by == who.id, has_session)


def own_subject(s: Any, owner_id: str, code: str) -> Subject | None:
    """The subject ``owner_id`` named ``code``, if any (codes are per account)."""
    return s.scalar(select(Subject).where(Subject.created_by == owner_id,
                                          Subject.code == code))


def own_subject_or_new(s: Any, owner_id: str, code: str) -> Subject:
    """:func:`own_subject`, created (flushed) if ``owner_id`` has none of that code yet —
    whoever else uses the code."""
    subj = own_subject(s, owner_id, code)
    if subj is None:
        subj = Subject(code=code, created_by=owner_id)
        s.add(subj)
        s.flush()
    return subj


def check_session(s: Any, who: Principal, session_id: str, need: Need = "view") -> Session:
    """The session if ``who`` may do ``need`` with it; else ApiError 403/404."""
    if who.session_scope is not None:
        if session_id != who.session_scope or need != "view":
            raise ApiError(403, "review_only", REVIEW_SCOPE)
    elif not who.clinical:
        raise ApiError(403, "forbidden", "this principal has no access to sessions")
    sess = s.get(Session, session_id)
    if sess is None:
        raise ApiError(404, "not_found", f"no session {session_id}")
    if who.session_scope is not None or sess.owner == who.id:
        return sess
    if need != "own" and s.scalar(select(
            exists().where(and_(Grant.owner_id == sess.owner,
                                Grant.subject_id == sess.subject_id,
                                Grant.grantee_id == who.id)))):
        return sess
    what = "only its owner may do this" if need == "own" else "not yours and not shared " \
        "with you"
    raise ApiError(403, "forbidden", f"session {session_id}: {what}")
