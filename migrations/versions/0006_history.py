"""History at plant scale: rollup tables (1 s, 10 s, 1 min, 10 min, 1 h), retention horizons,
and on PostgreSQL ``readings`` in daily range partitions.

The rollups are backfilled from the readings already stored. On PostgreSQL the existing
``readings`` table is not rewritten: it becomes the partition of everything before tomorrow
(one CHECK validation scan), see ``service.history.partitions.partition_readings``.

The partition steps and the backfill come from ``service.history`` so there is one definition
of each; the level list is this revision's own (0008 replaced its 1 s level with 5 s).

Revision ID: 0006
Revises: 0002
Create Date: 2026-12-14
"""

import sqlalchemy as sa
from alembic import op

from service.history.levels import Level
from service.history.partitions import partition_readings, unpartition_readings
from service.history.rollups import rebuild

revision = "0006"
down_revision = "0004"
branch_labels = None
depends_on = None

LEVELS = (
    Level("1s", 1_000_000, "readings_1s"),
    Level("10s", 10_000_000, "readings_10s"),
    Level("1m", 60_000_000, "readings_1m"),
    Level("10m", 600_000_000, "readings_10m"),
    Level("1h", 3_600_000_000, "readings_1h"),
)
"""The levels as this revision made them (widths [µs])"""


def upgrade() -> None:
    for level in LEVELS:
        op.create_table(
            level.table,
            sa.Column("feeder_id", sa.Integer,
                      sa.ForeignKey("feeders.id", ondelete="CASCADE"), nullable=False),
            sa.Column("channel", sa.SmallInteger, nullable=False),
            sa.Column("bucket_us", sa.BigInteger, nullable=False),
            sa.Column("min_value", sa.Float, nullable=False),
            sa.Column("max_value", sa.Float, nullable=False),
            sa.Column("sum_value", sa.Float, nullable=False),
            sa.Column("value_count", sa.Integer, nullable=False),
            sa.PrimaryKeyConstraint("feeder_id", "channel", "bucket_us",
                                    name=f"pk_{level.table}"),
            sqlite_with_rowid=False,
        )
    op.create_table(
        "history_horizons",
        sa.Column("feeder_id", sa.Integer, sa.ForeignKey("feeders.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("level", sa.String(8), nullable=False),
        sa.Column("kept_from_us", sa.BigInteger, nullable=False),
        sa.PrimaryKeyConstraint("feeder_id", "level", name="pk_history_horizons"),
    )
    bind = op.get_bind()
    if bind.dialect.name == "postgresql":
        partition_readings(bind)
    rebuild(bind, levels=LEVELS)


def downgrade() -> None:
    bind = op.get_bind()
    if bind.dialect.name == "postgresql":
        unpartition_readings(bind)
    op.drop_table("history_horizons")
    for level in reversed(LEVELS):
        op.drop_table(level.table)
