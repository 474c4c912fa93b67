"""the physiological range flags of an analysis

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-20 10:00:00.000000

Issue 14: per joint-angle method, joint and angle, how much of the series lies outside the
joint's physiological range and the worst value (``fusion.Analysis.range_flags``), so the
session page can count them in its header without loading the arrays. None for analyses
stored before it.
"""
import sqlalchemy as sa
from alembic import op

revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('analyses', schema=None) as batch_op:
        batch_op.add_column(sa.Column('range_flags', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('analyses', schema=None) as batch_op:
        batch_op.drop_column('range_flags')
