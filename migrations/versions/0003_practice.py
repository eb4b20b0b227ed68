"""The practice clip per participant: played to the end or not, seconds watched, and when.

Revision ID: 0003_practice
Revises: 0001_initial
Create Date: 2026-12-15

Mirrors ``app.models.PracticeView`` (tests/app/test_migrations.py compares the two).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003_practice"
down_revision = "0001_initial"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "practice_views",
        sa.Column("participant_id", sa.String(32), nullable=False),
        sa.Column("clip_id", sa.String(200), nullable=True),
        sa.Column("played_to_end", sa.Boolean(), nullable=False),
        sa.Column("watched_s", sa.Float(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["participant_id"], ["participants.id"],
            name="fk_practice_views_participant_id_participants", ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["clip_id"], ["clips.clip_id"], name="fk_practice_views_clip_id_clips"
        ),
        sa.PrimaryKeyConstraint("participant_id", name="pk_practice_views"),
        sa.CheckConstraint("watched_s >= 0", name="ck_practice_views_watched_s_nonnegative"),
    )


def downgrade() -> None:
    op.drop_table("practice_views")
