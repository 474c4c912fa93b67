"""subject codes per owner

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-22 10:00:00.000000

Issue 15: a subject code was one namespace for the clinic, so creating a code another
clinician used answered 409 "exists" (an oracle for their codes) and an upload naming it was
attached to *their* subject. Codes are now per account: unique per (created_by, code).

Data: a subject that sessions of several owners were attached to is split — the account that
named it (else the owner of its first session) keeps it; every other owner gets a subject of
the same code of their own (no height, notes or other field copied: those were the first
owner's), and their sessions and the grants they gave move to it. A subject nobody named
(before accounts) is adopted by its sessions' first owner.
"""
import uuid

import sqlalchemy as sa
from alembic import op

revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None

_subjects = sa.table('subjects', sa.column('id', sa.String), sa.column('code', sa.String),
                     sa.column('created_by', sa.String), sa.column('created_at', sa.DateTime),
                     sa.column('notes', sa.Text))
_sessions = sa.table('sessions', sa.column('id', sa.String), sa.column('owner', sa.String),
                     sa.column('subject_id', sa.String), sa.column('created_at', sa.DateTime))
_grants = sa.table('grants', sa.column('owner_id', sa.String),
                   sa.column('subject_id', sa.String))


def _split_shared_subjects(conn: sa.Connection) -> None:
    for sid, code, named_by, created_at in conn.execute(sa.select(
            _subjects.c.id, _subjects.c.code, _subjects.c.created_by, _subjects.c.created_at)
            ).all():
        owners = [o for (o,) in conn.execute(
            sa.select(_sessions.c.owner).where(_sessions.c.subject_id == sid)
            .group_by(_sessions.c.owner)
            .order_by(sa.func.min(_sessions.c.created_at), _sessions.c.owner))]
        keeper = named_by or (owners[0] if owners else None)
        if named_by is None and keeper is not None:
            conn.execute(_subjects.update().where(_subjects.c.id == sid)
                         .values(created_by=keeper))
        for owner in owners:
            if owner == keeper:
                continue
            new = uuid.uuid4().hex
            conn.execute(_subjects.insert().values(id=new, code=code, created_by=owner,
                                                   created_at=created_at, notes=""))
            conn.execute(_sessions.update().where(_sessions.c.subject_id == sid,
                                                  _sessions.c.owner == owner)
                         .values(subject_id=new))
            conn.execute(_grants.update().where(_grants.c.subject_id == sid,
                                                _grants.c.owner_id == owner)
                         .values(subject_id=new))


def upgrade() -> None:
    with op.batch_alter_table('subjects', schema=None) as batch_op:
        batch_op.drop_index('ix_subjects_code')  # the one namespace: before the split
    _split_shared_subjects(op.get_bind())
    with op.batch_alter_table('subjects', schema=None) as batch_op:
        batch_op.create_index('ix_subjects_code', ['code'], unique=False)
        batch_op.create_index('ix_subjects_owner_code', ['created_by', 'code'], unique=True)


def downgrade() -> None:
    """Fails while two accounts share a code (one namespace cannot hold both)."""
    with op.batch_alter_table('subjects', schema=None) as batch_op:
        batch_op.drop_index('ix_subjects_owner_code')
        batch_op.drop_index('ix_subjects_code')
        batch_op.create_index('ix_subjects_code', ['code'], unique=True)
