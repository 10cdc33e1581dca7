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

from collections.abc import Iterator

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


DAY_US = 86_400_000_000
"""Each statement converts a day of one channel, along the primary key (as 0006's backfill
does), so none sorts or hashes a whole table of a plant's history"""


def _day_chunks(bind: sa.Connection, table: str, column: str) -> Iterator[dict[str, int]]:
    """(feeder, channel, day start) of every day of ``table`` holding rows, found by index
    probes: each feeder's channels one after the other, then each channel's first and last
    time."""
    for (feeder,) in bind.execute(sa.text("SELECT id FROM feeders ORDER BY id")).all():
        after = -1
        while (channel := bind.execute(sa.text(
                f"SELECT MIN(channel) FROM {table} WHERE feeder_id = :f AND channel > :c"),
                {"f": feeder, "c": after}).scalar()) is not None:
            after = channel
            lo, hi = bind.execute(sa.text(
                f"SELECT MIN({column}), MAX({column}) FROM {table} WHERE feeder_id = :f AND "
                f"channel = :c"), {"f": feeder, "c": channel}).one()
            for day in range(lo - lo % DAY_US, hi + 1, DAY_US):
                yield {"f": feeder, "c": channel, "d": day, "e": day + DAY_US}


def _convert(source: str, column: str, target: str, width_us: int, aggregates: str) -> None:
    bind = op.get_bind()
    insert = sa.text(
        f"INSERT INTO {target} ({COLUMNS}) SELECT feeder_id, channel, {column} / {width_us} * "
        f"{width_us}, {aggregates} FROM {source} WHERE feeder_id = :f AND channel = :c AND "
        f"{column} >= :d AND {column} < :e GROUP BY 1, 2, 3")
    for chunk in list(_day_chunks(bind, source, column)):
        bind.execute(insert, chunk)


def upgrade() -> None:
    _create("readings_5s")
    _convert("readings_1s", "bucket_us", "readings_5s", 5_000_000,
             "MIN(min_value), MAX(max_value), SUM(sum_value), SUM(value_count)")
    op.execute("UPDATE history_horizons SET level = '5s' WHERE level = '1s'")
    op.drop_table("readings_1s")


def downgrade() -> None:
    _create("readings_1s")
    _convert("readings", "ts_us", "readings_1s", 1_000_000,
             "MIN(value), MAX(value), SUM(value), COUNT(*)")
    bind = op.get_bind()
    kept = bind.execute(sa.text(
        "SELECT feeder_id, MAX(kept_from_us) FROM history_horizons WHERE level IN ('5s', 'raw') "
        "GROUP BY feeder_id")).all()
    op.execute("DELETE FROM history_horizons WHERE level = '5s'")
    for feeder_id, kept_from_us in kept:
        bind.execute(sa.text("INSERT INTO history_horizons (feeder_id, level, kept_from_us) "
                             "VALUES (:f, '1s', :k)"), {"f": feeder_id, "k": kept_from_us})
    op.drop_table("readings_5s")
