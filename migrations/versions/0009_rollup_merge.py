"""Rollup tables without a foreign key to ``feeders``; PostgreSQL's merge of a new batch as one
function call (``plugwatch_merge_rollups``).

A batch of readings all new adds its own aggregates into every rollup level
(``service.history.rollups.merge``). Each new bucket row fired the feeder key's referential
check, a query per row (on PostgreSQL about a third of the merge of a batch of 5,000); a rollup
row is derived from stored readings (``readings`` has kept no such key since 0001), so the rollup
tables keep none either: ``delete_feeder`` deletes a feeder's rollups with its readings.

The function takes the feeders' advisory locks and then upserts the five levels: one round trip,
and the upserts' statement starts after the locks are held, so it reads the raw horizons as
retention left them (a ``VOLATILE`` PL/pgSQL function takes a snapshot per statement).

The downgrade drops the function and puts the keys back, after deleting rollup rows of feeders
that no longer exist.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None

TABLES = ("readings_5s", "readings_10s", "readings_1m", "readings_10m", "readings_1h")
"""The rollup levels at this revision, finest first (frozen: not the service's list)"""
COLUMNS = "feeder_id, channel, bucket_us, min_value, max_value, sum_value, value_count"
ADVISORY_LOCK_CLASS = 0x504C5752
"""First key of the per-feeder rollup locks (``service.history.rollups``): 'PLWR'"""
ARRAYS = (("a_level", "smallint"), ("a_f", "integer"), ("a_c", "smallint"), ("a_b", "bigint"),
          ("a_lo", "float8"), ("a_hi", "float8"), ("a_total", "float8"), ("a_n", "integer"))


def _upsert(index: int, table: str) -> str:
    return (f"INSERT INTO {table} AS t ({COLUMNS}) SELECT f, c, b, lo, hi, total, n FROM batch "
            f"WHERE level = {index} ON CONFLICT (feeder_id, channel, bucket_us) DO UPDATE SET "
            "min_value = LEAST(t.min_value, excluded.min_value), max_value = GREATEST("
            "t.max_value, excluded.max_value), sum_value = t.sum_value + excluded.sum_value, "
            "value_count = t.value_count + excluded.value_count")


def _function_sql() -> str:
    batch = (f"batch AS (SELECT q.* FROM unnest({', '.join(name for name, _ in ARRAYS)}) AS "
             "q(level, f, c, b, lo, hi, total, n) LEFT JOIN history_horizons h ON h.feeder_id "
             "= q.f AND h.level = 'raw' WHERE q.b >= COALESCE(h.kept_from_us, q.b))")
    upserts = [_upsert(i, table) for i, table in enumerate(TABLES)]
    statement = ("WITH " + ", ".join([batch, *(f"l{i} AS ({sql})" for i, sql in
                                               enumerate(upserts[:-1]))]) + " " + upserts[-1])
    arguments = ", ".join(["feeders integer[]", *(f"{name} {kind}[]" for name, kind in ARRAYS)])
    return (f"CREATE FUNCTION plugwatch_merge_rollups({arguments}) RETURNS void LANGUAGE plpgsql "
            f"AS $fn$\nBEGIN\n  PERFORM pg_advisory_xact_lock({ADVISORY_LOCK_CLASS}, f) FROM "
            f"unnest(feeders) AS f;\n  {statement};\nEND\n$fn$")


def _rebuild_sqlite(table: str, *, with_key: bool) -> None:
    """SQLite cannot drop or add a foreign key: the table made anew, rows copied."""
    key = [sa.ForeignKey("feeders.id", ondelete="CASCADE")] if with_key else []
    op.create_table(
        f"{table}_new",
        sa.Column("feeder_id", sa.Integer, *key, nullable=False),
        sa.Column("channel", sa.SmallInteger, nullable=False),
        sa.Column("bucket_us", sa.BigInteger, nullable=False),
        sa.Column("min_value", sa.Float, nullable=False),
        sa.Column("max_value", sa.Float, nullable=False),
        sa.Column("sum_value", sa.Float, nullable=False),
        sa.Column("value_count", sa.Integer, nullable=False),
        sa.PrimaryKeyConstraint("feeder_id", "channel", "bucket_us", name=f"pk_{table}"),
        sqlite_with_rowid=False,
    )
    op.execute(f"INSERT INTO {table}_new ({COLUMNS}) SELECT {COLUMNS} FROM {table}")
    op.drop_table(table)
    op.rename_table(f"{table}_new", table)


def upgrade() -> None:
    bind = op.get_bind()
    if bind.dialect.name != "postgresql":
        for table in TABLES:
            _rebuild_sqlite(table, with_key=False)
        return
    for table in TABLES:
        for (name,) in bind.execute(sa.text(
                "SELECT conname FROM pg_constraint WHERE conrelid = CAST(:t AS regclass) AND "
                "contype = 'f'"), {"t": table}).all():
            op.execute(f'ALTER TABLE {table} DROP CONSTRAINT "{name}"')
    op.execute(_function_sql())


def downgrade() -> None:
    bind = op.get_bind()
    for table in TABLES:
        op.execute(f"DELETE FROM {table} WHERE feeder_id NOT IN (SELECT id FROM feeders)")
    if bind.dialect.name != "postgresql":
        for table in TABLES:
            _rebuild_sqlite(table, with_key=True)
        return
    op.execute("DROP FUNCTION plugwatch_merge_rollups")
    for table in TABLES:
        op.execute(f"ALTER TABLE {table} ADD CONSTRAINT {table}_feeder_id_fkey FOREIGN KEY "
                   "(feeder_id) REFERENCES feeders (id) ON DELETE CASCADE")
