"""The finest rollup level becomes 5 s (``readings_5s``) instead of 1 s (``readings_1s``).

At 10 Hz a 1 s bucket holds ten readings, so the 1 s level cost the ingest a rollup row per ten
readings (docs/storage.md, "Rollups"). The 5 s rows are built from the 1 s rows, five to one:
exact where the 1 s level was (min, max and count exactly, the sum to rounding), and as far
back as it reached, older than the raw rows retention may already have deleted. Each feeder's
``1s`` retention horizon becomes its ``5s`` horizon (horizons are whole days, so no 5 s bucket
straddles one).

The downgrade rebuilds the 1 s level from the raw readings still stored; its horizon becomes
the later of the 5 s and the raw horizons.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

COLUMNS = "feeder_id, channel, bucket_us, min_value, max_value, sum_value, value_count"


def _create(table: str) -> None:
    op.create_table(
        table,
        sa.Column("feeder_id", sa.Integer,
                  sa.ForeignKey("feeders.id", ondelete="CASCADE"), nullable=False),
        sa.Column("channel", sa.SmallInteger, nullable=False),
        sa.Column("bucket_us", sa.BigInteger, nullable=False),
        sa.Column("min_value", sa.Float, nullable=False),
        sa.Column("max_value", sa.Float, nullable=False),
        sa.Column("sum_value", sa.Float, nullable=False),
        sa.Column("value_count", sa.Integer, nullable=False),
        sa.PrimaryKeyConstraint("feeder_id", "channel", "bucket_us", name=f"pk_{table}"),
        sqlite_with_rowid=False,
    )


def upgrade() -> None:
    _create("readings_5s")
    op.execute(f"INSERT INTO readings_5s ({COLUMNS}) SELECT feeder_id, channel, "
               "bucket_us / 5000000 * 5000000, MIN(min_value), MAX(max_value), SUM(sum_value), "
               "SUM(value_count) FROM readings_1s GROUP BY 1, 2, 3")
    op.execute("UPDATE history_horizons SET level = '5s' WHERE level = '1s'")
    op.drop_table("readings_1s")


def downgrade() -> None:
    _create("readings_1s")
    op.execute(f"INSERT INTO readings_1s ({COLUMNS}) SELECT feeder_id, channel, "
               "ts_us / 1000000 * 1000000, MIN(value), MAX(value), SUM(value), COUNT(*) "
               "FROM readings GROUP BY 1, 2, 3")
    bind = op.get_bind()
    kept = bind.execute(sa.text(
        "SELECT feeder_id, MAX(kept_from_us) FROM history_horizons WHERE level IN ('5s', 'raw') "
        "GROUP BY feeder_id")).all()
    op.execute("DELETE FROM history_horizons WHERE level = '5s'")
    for feeder_id, kept_from_us in kept:
        bind.execute(sa.text("INSERT INTO history_horizons (feeder_id, level, kept_from_us) "
                             "VALUES (:f, '1s', :k)"), {"f": feeder_id, "k": kept_from_us})
    op.drop_table("readings_5s")
