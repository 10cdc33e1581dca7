"""``rule_state.context_version``: a stamp that changes whenever what a feeder's alarm
evaluation reads besides its rule state changes.

The alarm engine evaluates each batch with the feeder's feedstock timeline, its calibrations and
its alarm rows. It keeps what it read per feeder in memory, with the stamp it read under the
rule-state lock, and reads them again only when the stamp has moved
(``service.alarms.known``). The stamp is moved by triggers, so every writer moves it, in its
own transaction, whatever its code path or process: an insert, update or delete of a feeder's
``feedstock_assignments``, ``calibrations`` or ``alarms`` rows, an update of the feeder itself,
or an update of a feedstock (every feeder that ever loaded it).

A new stamp is a random 63-bit number, never a counter: a transaction that moved it and then
rolled back must not leave a value a later writer could reach again (and a database dropped and
made again under the same URL starts from no value a process could still hold).

On PostgreSQL a trigger that moves several feeders' stamps locks their rule-state rows in feeder
order first, the order the ingest pipeline and the tick take them in, so it cannot deadlock with
them. A feedstock's update finds the feeders to move through their assignments, so an
assignment being written and an update of its feedstock must not miss each other (each seeing
the database without the other, neither moving the stamp for both): the assignment's trigger
takes its feedstock ``FOR SHARE``, which the update's row lock conflicts with, so whichever
comes second waits for the first to commit and then sees it.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None

BY_FEEDER_ID = ("feedstock_assignments", "calibrations", "alarms")
"""Tables whose rows name their feeder in ``feeder_id``"""
SQLITE_STAMP = "abs(random())"
PG_STAMP = "floor(random() * 9.2e18)::bigint"


def _sqlite_triggers() -> list[str]:
    bump = "UPDATE rule_state SET context_version = " + SQLITE_STAMP + " WHERE feeder_id = {}"
    out = []
    for table in BY_FEEDER_ID:
        out += [
            f"CREATE TRIGGER {table}_context_insert AFTER INSERT ON {table} BEGIN "
            f"{bump.format('NEW.feeder_id')}; END",
            f"CREATE TRIGGER {table}_context_update AFTER UPDATE ON {table} BEGIN "
            f"{bump.format('OLD.feeder_id')}; {bump.format('NEW.feeder_id')}; END",
            f"CREATE TRIGGER {table}_context_delete AFTER DELETE ON {table} BEGIN "
            f"{bump.format('OLD.feeder_id')}; END",
        ]
    return [
        *out,
        f"CREATE TRIGGER feeders_context_update AFTER UPDATE ON feeders BEGIN "
        f"{bump.format('NEW.id')}; END",
        "CREATE TRIGGER feedstocks_context_update AFTER UPDATE ON feedstocks BEGIN "
        f"UPDATE rule_state SET context_version = {SQLITE_STAMP} WHERE feeder_id IN (SELECT "
        "feeder_id FROM feedstock_assignments WHERE feedstock_id = NEW.id); END",
    ]


SQLITE_TRIGGERS = [f"{table}_context_{event}" for table in BY_FEEDER_ID
                   for event in ("insert", "update", "delete")] + [
    "feeders_context_update", "feedstocks_context_update"]

_PG_MOVE_OLD_AND_NEW = f"""
  IF TG_OP IN ('UPDATE', 'DELETE') THEN
    UPDATE rule_state SET context_version = {PG_STAMP} WHERE feeder_id = OLD.feeder_id;
  END IF;
  IF TG_OP = 'INSERT' OR (TG_OP = 'UPDATE' AND NEW.feeder_id <> OLD.feeder_id) THEN
    UPDATE rule_state SET context_version = {PG_STAMP} WHERE feeder_id = NEW.feeder_id;
  END IF;
  RETURN NULL;
END"""
PG_FUNCTIONS = {
    "plugwatch_context_by_feeder_id": "\nBEGIN" + _PG_MOVE_OLD_AND_NEW,
    "plugwatch_context_by_assignment": """
BEGIN
  IF TG_OP <> 'DELETE' THEN  -- a feedstock's update waits for this commit, or this for its
    PERFORM 1 FROM feedstocks WHERE id = NEW.feedstock_id FOR SHARE;
  END IF;""" + _PG_MOVE_OLD_AND_NEW,
    "plugwatch_context_by_feeder": f"""
BEGIN
  UPDATE rule_state SET context_version = {PG_STAMP} WHERE feeder_id = NEW.id;
  RETURN NULL;
END""",
    "plugwatch_context_by_feedstock": f"""
BEGIN
  PERFORM 1 FROM rule_state WHERE feeder_id IN (SELECT feeder_id FROM feedstock_assignments
    WHERE feedstock_id = NEW.id) ORDER BY feeder_id FOR UPDATE;
  UPDATE rule_state SET context_version = {PG_STAMP} WHERE feeder_id IN (SELECT feeder_id
    FROM feedstock_assignments WHERE feedstock_id = NEW.id);
  RETURN NULL;
END""",
}
PG_TRIGGERS = [(table, "INSERT OR UPDATE OR DELETE", "plugwatch_context_by_assignment"
                if table == "feedstock_assignments" else "plugwatch_context_by_feeder_id")
               for table in BY_FEEDER_ID] + [
    ("feeders", "UPDATE", "plugwatch_context_by_feeder"),
    ("feedstocks", "UPDATE", "plugwatch_context_by_feedstock")]


def upgrade() -> None:
    op.add_column("rule_state", sa.Column("context_version", sa.BigInteger, nullable=False,
                                          server_default="0"))
    if op.get_bind().dialect.name != "postgresql":
        for statement in _sqlite_triggers():
            op.execute(statement)
        return
    for name, body in PG_FUNCTIONS.items():
        op.execute(f"CREATE FUNCTION {name}() RETURNS trigger LANGUAGE plpgsql AS $fn${body}\n"
                   "$fn$")
    for table, events, function in PG_TRIGGERS:
        op.execute(f"CREATE TRIGGER {table}_context AFTER {events} ON {table} FOR EACH ROW "
                   f"EXECUTE FUNCTION {function}()")


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        for name in SQLITE_TRIGGERS:
            op.execute(f"DROP TRIGGER {name}")
        with op.batch_alter_table("rule_state") as batch:
            batch.drop_column("context_version")
        return
    for table, _, _ in PG_TRIGGERS:
        op.execute(f"DROP TRIGGER {table}_context ON {table}")
    for name in PG_FUNCTIONS:
        op.execute(f"DROP FUNCTION {name}()")
    op.drop_column("rule_state", "context_version")
