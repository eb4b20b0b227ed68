"""The whole schema: clips, participants, assignments, responses, playback events, fits.

Revision ID: 0001_initial
Revises:
Create Date: 2026-12-12

Mirrors app/models.py (tests/app/test_migrations.py compares the two). Responses are
append-only: a trigger rejects UPDATE on ``responses`` on both backends. DELETE stays possible
so a participant who withdraws can be removed (their responses cascade).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001_initial"
down_revision = None
branch_labels = None
depends_on = None

BEHAVIOR_KEYS = ("aggressive", "reckless", "threatening", "careful", "cautious", "timid")
ATTENTION_KEYS = ("following", "preceding", "adjacent", "far")
TZ = sa.DateTime(timezone=True)

APPEND_ONLY_MESSAGE = "responses are append-only: UPDATE is not allowed"


def upgrade() -> None:
    op.create_table(
        "clips",
        sa.Column("clip_id", sa.String(200), nullable=False),
        sa.Column("vehicle_id", sa.BigInteger(), nullable=False),
        sa.Column("source", sa.String(500), nullable=False),
        sa.Column("source_sha256", sa.String(64), nullable=True),
        sa.Column("location", sa.String(200), nullable=True),
        sa.Column("start_frame", sa.BigInteger(), nullable=False),
        sa.Column("end_frame", sa.BigInteger(), nullable=False),
        sa.Column("fps", sa.Float(), nullable=False),
        sa.Column("width", sa.Integer(), nullable=False),
        sa.Column("height", sa.Integer(), nullable=False),
        sa.Column("duration_s", sa.Float(), nullable=False),
        sa.Column("video_path", sa.Text(), nullable=False),
        sa.Column("poster_path", sa.Text(), nullable=True),
        sa.Column("features", sa.JSON(), nullable=False),
        sa.Column("manifest_path", sa.Text(), nullable=False),
        sa.Column("renderer", sa.JSON(), nullable=True),
        sa.Column("imported_at", TZ, nullable=False),
        sa.Column("active", sa.Boolean(), nullable=False),
        sa.PrimaryKeyConstraint("clip_id", name="pk_clips"),
    )
    op.create_table(
        "participants",
        sa.Column("id", sa.String(32), nullable=False),
        sa.Column("token_hash", sa.String(64), nullable=False),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("consented_at", TZ, nullable=True),
        sa.Column("completed_at", TZ, nullable=True),
        sa.Column("completion_code", sa.String(64), nullable=False),
        sa.Column("platform", sa.String(16), nullable=False),
        sa.Column("external_id", sa.String(200), nullable=True),
        sa.Column("study_id", sa.String(200), nullable=True),
        sa.Column("session_id", sa.String(200), nullable=True),
        sa.Column("worker_id", sa.String(200), nullable=True),
        sa.Column("assignment_id", sa.String(200), nullable=True),
        sa.Column("hit_id", sa.String(200), nullable=True),
        sa.Column("seed", sa.BigInteger(), nullable=False),
        sa.Column("user_agent", sa.String(500), nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_participants"),
    )
    op.create_index("ix_participants_external_id", "participants", ["external_id"])
    op.create_index("ix_participants_worker_id", "participants", ["worker_id"])
    op.create_table(
        "assignments",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("participant_id", sa.String(32), nullable=False),
        sa.Column("clip_id", sa.String(200), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("check_value", sa.SmallInteger(), nullable=True),
        sa.Column("created_at", TZ, nullable=False),
        sa.ForeignKeyConstraint(
            ["participant_id"], ["participants.id"],
            name="fk_assignments_participant_id_participants", ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["clip_id"], ["clips.clip_id"], name="fk_assignments_clip_id_clips"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_assignments"),
        sa.UniqueConstraint(
            "participant_id", "clip_id", name="uq_assignments_participant_id_clip_id"
        ),
        sa.UniqueConstraint(
            "participant_id", "position", name="uq_assignments_participant_id_position"
        ),
    )
    op.create_index("ix_assignments_participant_id", "assignments", ["participant_id"])
    op.create_index("ix_assignments_clip_id", "assignments", ["clip_id"])

    checks = [
        sa.CheckConstraint(f"{k} BETWEEN -3 AND 3", name=f"ck_responses_{k}_range")
        for k in BEHAVIOR_KEYS
    ] + [
        sa.CheckConstraint(f"{k} BETWEEN -2 AND 2", name=f"ck_responses_{k}_range")
        for k in ATTENTION_KEYS
    ]
    op.create_table(
        "responses",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("participant_id", sa.String(32), nullable=False),
        sa.Column("clip_id", sa.String(200), nullable=False),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("watched_s", sa.Float(), nullable=False),
        *(sa.Column(k, sa.SmallInteger(), nullable=False) for k in BEHAVIOR_KEYS),
        *(sa.Column(k, sa.SmallInteger(), nullable=False) for k in ATTENTION_KEYS),
        sa.Column("check_value", sa.SmallInteger(), nullable=True),
        sa.Column("check_answer", sa.SmallInteger(), nullable=True),
        sa.ForeignKeyConstraint(
            ["participant_id"], ["participants.id"],
            name="fk_responses_participant_id_participants", ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(["clip_id"], ["clips.clip_id"], name="fk_responses_clip_id_clips"),
        sa.PrimaryKeyConstraint("id", name="pk_responses"),
        sa.UniqueConstraint(
            "participant_id", "clip_id", name="uq_responses_participant_id_clip_id"
        ),
        *checks,
        sa.CheckConstraint("watched_s >= 0", name="ck_responses_watched_s_nonnegative"),
    )
    op.create_index("ix_responses_participant_id", "responses", ["participant_id"])
    op.create_index("ix_responses_clip_id", "responses", ["clip_id"])

    op.create_table(
        "playback_events",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("participant_id", sa.String(32), nullable=False),
        sa.Column("clip_id", sa.String(200), nullable=True),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("detail", sa.Text(), nullable=True),
        sa.ForeignKeyConstraint(
            ["participant_id"], ["participants.id"],
            name="fk_playback_events_participant_id_participants", ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["clip_id"], ["clips.clip_id"], name="fk_playback_events_clip_id_clips"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_playback_events"),
    )
    op.create_index("ix_playback_events_participant_id", "playback_events", ["participant_id"])

    op.create_table(
        "fits",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("n_responses", sa.Integer(), nullable=False),
        sa.Column("n_participants", sa.Integer(), nullable=False),
        sa.Column("n_clips", sa.Integer(), nullable=False),
        sa.Column("response_id_min", sa.Integer(), nullable=True),
        sa.Column("response_id_max", sa.Integer(), nullable=True),
        sa.Column("params", sa.JSON(), nullable=False),
        sa.Column("result", sa.JSON(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_fits"),
    )
    op.create_table(
        "fit_figures",
        sa.Column("fit_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("png", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["fit_id"], ["fits.id"], name="fk_fit_figures_fit_id_fits", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("fit_id", "name", name="pk_fit_figures"),
    )

    if op.get_bind().dialect.name == "postgresql":
        op.execute(
            "CREATE FUNCTION responses_append_only() RETURNS trigger LANGUAGE plpgsql AS $$ "
            f"BEGIN RAISE EXCEPTION '{APPEND_ONLY_MESSAGE}'; END $$"
        )
        op.execute(
            "CREATE TRIGGER responses_append_only BEFORE UPDATE ON responses "
            "FOR EACH ROW EXECUTE FUNCTION responses_append_only()"
        )
    else:
        op.execute(
            "CREATE TRIGGER responses_append_only BEFORE UPDATE ON responses "
            f"BEGIN SELECT RAISE(ABORT, '{APPEND_ONLY_MESSAGE}'); END"
        )


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute("DROP TRIGGER IF EXISTS responses_append_only ON responses")
        op.execute("DROP FUNCTION IF EXISTS responses_append_only()")
    else:
        op.execute("DROP TRIGGER IF EXISTS responses_append_only")
    op.drop_table("fit_figures")
    op.drop_table("fits")
    op.drop_table("playback_events")
    op.drop_table("responses")
    op.drop_table("assignments")
    op.drop_table("participants")
    op.drop_table("clips")
