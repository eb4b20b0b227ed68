"""Which rule chose each participant's clips: balanced or adaptive (TDBM_ASSIGNMENT).

Revision ID: 0004_assignment_mode
Revises: 0002_survey_load
Create Date: 2026-12-15

Every participant started before this revision was assigned by the balanced rule, which the
server default records.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004_assignment_mode"
down_revision = "0002_survey_load"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("participants") as batch:
        batch.add_column(
            sa.Column(
                "assignment_mode", sa.String(16), nullable=False, server_default="balanced"
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("participants") as batch:
        batch.drop_column("assignment_mode")
