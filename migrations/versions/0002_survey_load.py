"""Survey under load: per-clip assignment loads, hold release, researcher sessions.

Revision ID: 0002_survey_load
Revises: 0003_practice
Create Date: 2026-12-15

- ``clips.assignment_load``: each clip's load for balanced assignment, kept up to date by the
  writes that change it (app.services.loads) instead of counted from every row per start.
  Filled here from the stored rows, counting every unfinished participant's unrated clips as
  held; the app recounts with the configured hold time when it starts.
- ``participants.hold_released_at`` and the partial index ``ix_participants_holding``: which
  participants' unrated clips still count towards the loads.
- ``admin_sessions``: dashboard logins, so logging out revokes the cookie.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002_survey_load"
down_revision = "0003_practice"
branch_labels = None
depends_on = None

TZ = sa.DateTime(timezone=True)
HOLDING = "completed_at IS NULL AND hold_released_at IS NULL"


def upgrade() -> None:
    # Plain ALTER TABLE on both backends (SQLite adds and, since 3.35, drops columns in
    # place): batch mode would copy and drop `participants`, and with foreign keys on, the
    # drop would cascade to every response.
    op.add_column(
        "clips", sa.Column("assignment_load", sa.Integer(), server_default="0", nullable=False)
    )
    op.add_column("participants", sa.Column("hold_released_at", TZ, nullable=True))
    op.create_index(
        "ix_participants_holding",
        "participants",
        ["created_at"],
        sqlite_where=sa.text(HOLDING),
        postgresql_where=sa.text(HOLDING),
    )
    op.execute(
        "UPDATE clips SET assignment_load = "
        "(SELECT count(*) FROM responses r WHERE r.clip_id = clips.clip_id) + "
        "(SELECT count(*) FROM assignments a JOIN participants p ON p.id = a.participant_id "
        " WHERE a.clip_id = clips.clip_id AND p.completed_at IS NULL AND NOT EXISTS "
        " (SELECT 1 FROM responses r WHERE r.participant_id = a.participant_id "
        "  AND r.clip_id = a.clip_id))"
    )
    op.create_table(
        "admin_sessions",
        sa.Column("id_hash", sa.String(64), nullable=False),
        sa.Column("csrf_token", sa.String(64), nullable=False),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("expires_at", TZ, nullable=False),
        sa.Column("revoked_at", TZ, nullable=True),
        sa.PrimaryKeyConstraint("id_hash", name="pk_admin_sessions"),
    )


def downgrade() -> None:
    op.drop_table("admin_sessions")
    op.drop_index("ix_participants_holding", table_name="participants")
    op.drop_column("participants", "hold_released_at")
    op.drop_column("clips", "assignment_load")
