"""The data model: subjects, the suit's modules, sessions, their artifacts, jobs, analyses,
and the audit log of who did what to which session.

One SQLAlchemy ORM schema for SQLite and PostgreSQL; migrations in ``app/migrations``.
Sessions move ``recording → finalising → analysing → ready | interrupted | failed``; the id
exists from the start so a live session can be referred to before it stops.
"""

from __future__ import annotations

import re
import uuid
from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import JSON, Float, ForeignKey, Index, Integer, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

__all__ = ["CREDENTIAL_KINDS", "SESSION_STATES", "Analysis", "Artifact", "AuditEvent", "Base",
           "Credential", "Grant", "Job", "Module", "SensorPlacement", "Session", "Subject",
           "User", "new_id", "utcnow"]

SESSION_STATES = ("recording", "finalising", "analysing", "ready", "interrupted", "failed")
JOB_STATES = ("queued", "running", "done", "failed")
#: browser: a signed-in page (cookie); api: a bearer token; review: a read-only link to one session
CREDENTIAL_KINDS = ("browser", "api", "review")


#: a subject's pseudonymous code (never a name): every door that creates a subject checks it
SUBJECT_CODE_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"


def check_subject_code(code: str) -> str:
    """``code`` if it is a valid subject code, else ``ValueError`` saying what is allowed."""
    if not re.fullmatch(SUBJECT_CODE_PATTERN, code):
        raise ValueError(f"subject code {code[:80]!r} is not allowed: 1–64 letters, digits, "
                         "'.', '_' or '-' (a pseudonymous code, never a name)")
    return code


def new_id() -> str:
    return uuid.uuid4().hex


def utcnow() -> datetime:
    return datetime.now(UTC).replace(tzinfo=None)


class Base(DeclarativeBase):
    type_annotation_map: ClassVar[dict[Any, Any]] = {dict[str, Any]: JSON, list[Any]: JSON}


class Subject(Base):
    """A patient or participant, by pseudonymous code only."""

    __tablename__ = "subjects"
    #: codes are per account: the same code of two clinicians is two subjects
    __table_args__ = (Index("ix_subjects_owner_code", "created_by", "code", unique=True),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    code: Mapped[str] = mapped_column(String(64), index=True)
    height_m: Mapped[float | None] = mapped_column(Float)
    leg_length_m: Mapped[float | None] = mapped_column(Float)
    affected_side: Mapped[str | None] = mapped_column(String(8))
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: the account that first named this code (None: before accounts); it sees the subject
    created_by: Mapped[str | None] = mapped_column(String(64))
    sessions: Mapped[list[Session]] = relationship(back_populates="subject")


class Module(Base):
    """One sensor of the suit with its latest calibration record."""

    __tablename__ = "modules"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    device_id: Mapped[int] = mapped_column(Integer, default=0)
    module_code: Mapped[str] = mapped_column(String(4))  # "M1" … "M7"
    calibration: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    calibrated_at: Mapped[datetime | None] = mapped_column()


class Session(Base):
    __tablename__ = "sessions"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    owner: Mapped[str] = mapped_column(String(64))
    subject_id: Mapped[str | None] = mapped_column(ForeignKey("subjects.id"), index=True)
    recorded_at: Mapped[datetime] = mapped_column(default=utcnow)
    protocol: Mapped[str] = mapped_column(String(64), default="walk")
    state: Mapped[str] = mapped_column(String(16), default="recording", index=True)
    source_format: Mapped[str] = mapped_column(String(16), default="")
    source_filename: Mapped[str] = mapped_column(String(255), default="")
    device_config: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    calibration_used: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    import_report: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    notes: Mapped[str] = mapped_column(Text, default="")
    events: Mapped[list[Any]] = mapped_column(JSON, default=list)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    subject: Mapped[Subject | None] = relationship(back_populates="sessions")
    artifacts: Mapped[list[Artifact]] = relationship(cascade="all, delete-orphan",
                                                     back_populates="session")
    jobs: Mapped[list[Job]] = relationship(cascade="all, delete-orphan",
                                           back_populates="session")
    analysis: Mapped[Analysis | None] = relationship(cascade="all, delete-orphan",
                                                     back_populates="session")


class Artifact(Base):
    """An immutable file of a session (imported recording, analysis arrays, raw upload)."""

    __tablename__ = "artifacts"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    session_id: Mapped[str] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"),
                                            index=True)
    kind: Mapped[str] = mapped_column(String(16))  # "upload" | "recording" | "analysis"
    relpath: Mapped[str] = mapped_column(String(512))
    sha256: Mapped[str] = mapped_column(String(64))
    size_bytes: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    session: Mapped[Session] = relationship(back_populates="artifacts")


class Job(Base):
    """A background analysis; its progress survives a restart because it lives here."""

    __tablename__ = "jobs"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    session_id: Mapped[str] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"),
                                            index=True)
    state: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    stage: Mapped[str] = mapped_column(String(32), default="queued")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column()
    finished_at: Mapped[datetime | None] = mapped_column()
    session: Mapped[Session] = relationship(back_populates="jobs")


class Analysis(Base):
    """The stored result: numbers beside their quality flags; arrays in an artifact."""

    __tablename__ = "analyses"
    session_id: Mapped[str] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"),
                                            primary_key=True)
    settings: Mapped[dict[str, Any]] = mapped_column(JSON)
    quality: Mapped[dict[str, Any]] = mapped_column(JSON)
    agreement: Mapped[dict[str, Any]] = mapped_column(JSON)
    notes: Mapped[list[Any]] = mapped_column(JSON, default=list)
    #: what could not be computed and why (``fusion.Analysis.withheld``: ``{"joint_angles":
    #: reason}``); empty or None (analyses stored before it) when nothing was withheld
    withheld: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    #: the recording's reference the agreement compares with: ``{"name": "Xsens",
    #: "has_magnetometer": true}``, None when the recording has none
    reference: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    #: per joint-angle method, joint and angle: the share outside the joint's physiological
    #: range and the worst value (``fusion.Analysis.range_flags``, ``RangeFlag.to_dict``);
    #: None for analyses stored before it
    range_flags: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    session: Mapped[Session] = relationship(back_populates="analysis")


class SensorPlacement(Base):
    """Where an account last put one Xsens device: device id → segment (None: left out).

    Written on every Xsens upload and re-mapping of the account, read to pre-fill the next
    upload's selectors. Device ids and segments only, nothing of the patient, so the rows
    outlive sessions and erasures; no foreign key to the account (like ``Session.owner``).
    """

    __tablename__ = "sensor_placements"
    owner_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    device_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    segment: Mapped[str | None] = mapped_column(String(16))
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)


class AuditEvent(Base):
    """One thing a principal did to a session (or to the suit), written by ``app.audit``.

    ``session_id`` is deliberately no foreign key: the record of a deletion or erasure must
    outlive the session it names. Rows hold ids, never patient data (``detail`` is small and
    free of names and notes), so erasing a subject keeps them. ``at`` is naive UTC like every
    time of this schema.
    """

    __tablename__ = "audit_events"
    __table_args__ = (Index("ix_audit_events_session_id_at", "session_id", "at"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    principal_id: Mapped[str] = mapped_column(String(64))
    action: Mapped[str] = mapped_column(String(16))
    session_id: Mapped[str | None] = mapped_column(String(32))
    detail: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    remote_addr: Mapped[str | None] = mapped_column(String(64))


class User(Base):
    """A clinician or administrator who signs in (``app.accounts``). Only an argon2id hash of
    the password is kept; a disabled account keeps its row (the audit log names it)."""

    __tablename__ = "users"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    username: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    password_hash: Mapped[str] = mapped_column(String(256))
    role: Mapped[str] = mapped_column(String(16), default="clinician")
    disabled: Mapped[bool] = mapped_column(default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    password_changed_at: Mapped[datetime] = mapped_column(default=utcnow)



class Credential(Base):
    """Something that proves who is asking: a browser's sign-in, an API token or a review link.

    Only the SHA-256 of the token is kept (the token has 256 random bits, so a plain hash is
    enough; a stolen database yields no usable token). A review link has no user: it names
    one session. Revoked or expired rows stay (the audit log names them) until purged.
    """

    __tablename__ = "credentials"
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    kind: Mapped[str] = mapped_column(String(16))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    user_id: Mapped[str | None] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"),
                                                index=True)
    session_id: Mapped[str | None] = mapped_column(String(32), index=True)
    created_by: Mapped[str] = mapped_column(String(64))
    label: Mapped[str] = mapped_column(String(80), default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime] = mapped_column()
    revoked_at: Mapped[datetime | None] = mapped_column()
    last_used_at: Mapped[datetime | None] = mapped_column()


class Grant(Base):
    """A clinician lets a colleague read the sessions of one subject that the clinician owns
    (those recorded later too), until the grant is withdrawn (the row deleted)."""

    __tablename__ = "grants"
    __table_args__ = (Index("ix_grants_unique", "owner_id", "subject_id", "grantee_id",
                            unique=True),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    owner_id: Mapped[str] = mapped_column(String(64), index=True)
    subject_id: Mapped[str] = mapped_column(ForeignKey("subjects.id", ondelete="CASCADE"))
    grantee_id: Mapped[str] = mapped_column(String(64), index=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
