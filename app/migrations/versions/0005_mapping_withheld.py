"""sensor placements, withheld results and the reference of an analysis

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18 15:00:00.000000

Issue 14: an account's last Xsens device → segment placements (the next upload's selectors
are pre-filled from them); per analysis what could not be computed and why (``withheld``,
so a session is never a plain "ready" without joint angles) and which reference its
agreement compares with (``reference``: named on the page instead of a hard-coded "DMP").
"""
import sqlalchemy as sa
from alembic import op

revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('sensor_placements',
    sa.Column('owner_id', sa.String(length=64), nullable=False),
    sa.Column('device_id', sa.String(length=32), nullable=False),
    sa.Column('segment', sa.String(length=16), nullable=True),
    sa.Column('updated_at', sa.DateTime(), nullable=False),
    sa.PrimaryKeyConstraint('owner_id', 'device_id')
    )
    with op.batch_alter_table('analyses', schema=None) as batch_op:
        batch_op.add_column(sa.Column('withheld', sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column('reference', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('analyses', schema=None) as batch_op:
        batch_op.drop_column('reference')
        batch_op.drop_column('withheld')
    op.drop_table('sensor_placements')
