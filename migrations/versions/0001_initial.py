"""Initial schema: feedstocks, feeders, feedstock history, readings, API keys.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "feedstocks",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False, unique=True),
        sa.Column("wall_friction_angle_deg", sa.Float, nullable=False),
        sa.Column("internal_friction_angle_deg", sa.Float, nullable=False),
        sa.Column("walker_case", sa.Float, nullable=False),
        sa.Column("walker_shaft", sa.Float, nullable=False),
        sa.Column("source", sa.Text, nullable=False),
        sa.Column("created_us", sa.BigInteger, nullable=False),
    )
    op.create_table(
        "feeders",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False, unique=True),
        sa.Column("geometry", sa.JSON, nullable=False),
        sa.Column("motor_rated_torque_nm", sa.Float, nullable=False),
        sa.Column("gear_ratio", sa.Float, nullable=False),
        sa.Column("drive_efficiency", sa.Float, nullable=False),
        sa.Column("rated_screw_speed_rad_s", sa.Float, nullable=False),
        sa.Column("trailing_flight", sa.Boolean, nullable=False),
        sa.Column("max_plug_pressure_pa", sa.Float, nullable=True),
        sa.Column("bands", sa.JSON, nullable=True),
        sa.Column("created_us", sa.BigInteger, nullable=False),
    )
    op.create_table(
        "feedstock_assignments",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("feeder_id", sa.Integer, sa.ForeignKey("feeders.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("feedstock_id", sa.Integer,
                  sa.ForeignKey("feedstocks.id", ondelete="RESTRICT"), nullable=False),
        sa.Column("start_us", sa.BigInteger, nullable=False),
        sa.Column("note", sa.Text, nullable=False),
    )
    op.create_index("ix_assignments_feeder_start", "feedstock_assignments",
                    ["feeder_id", "start_us"])
    op.create_table(
        "readings",
        # no foreign key: the ingest pipeline checks feeders per batch, and a per-row key check
        # halves COPY's rate on PostgreSQL (docs/storage.md); delete_feeder removes readings
        sa.Column("feeder_id", sa.Integer, nullable=False),
        sa.Column("channel", sa.SmallInteger, nullable=False),
        sa.Column("ts_us", sa.BigInteger, nullable=False),
        sa.Column("value", sa.Float, nullable=False),
        sa.Column("source", sa.SmallInteger, nullable=False),
        sa.PrimaryKeyConstraint("feeder_id", "channel", "ts_us", name="pk_readings"),
        sqlite_with_rowid=False,
    )
    op.create_table(
        "api_keys",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("prefix", sa.String(16), nullable=False, unique=True),
        sa.Column("key_hash", sa.String(64), nullable=False),
        sa.Column("scopes", sa.String(100), nullable=False),
        sa.Column("created_us", sa.BigInteger, nullable=False),
        sa.Column("revoked_us", sa.BigInteger, nullable=True),
    )


def downgrade() -> None:
    op.drop_table("api_keys")
    op.drop_table("readings")
    op.drop_index("ix_assignments_feeder_start", table_name="feedstock_assignments")
    op.drop_table("feedstock_assignments")
    op.drop_table("feeders")
    op.drop_table("feedstocks")
