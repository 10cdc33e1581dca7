"""Alarm bands learned from the feeder's own variability: calibrations hold from an event time
and carry the band's history; one-shot shelving; the band learner's state beside the rule state.

Revision ID: 0004
Revises: 0002
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("calibrations") as batch:
        batch.add_column(sa.Column("kind", sa.String(20), nullable=False,
                                   server_default="calibration"))
        batch.add_column(sa.Column("effective_us", sa.BigInteger, nullable=True))
        batch.add_column(sa.Column("mode", sa.String(20), nullable=True))
        batch.add_column(sa.Column("lower_ratio", sa.Float, nullable=True))
        batch.add_column(sa.Column("upper_ratio", sa.Float, nullable=True))
        batch.add_column(sa.Column("q_low_ratio", sa.Float, nullable=True))
        batch.add_column(sa.Column("median_ratio", sa.Float, nullable=True))
        batch.add_column(sa.Column("q_high_ratio", sa.Float, nullable=True))
        batch.add_column(sa.Column("note", sa.Text, nullable=False, server_default=""))
    # a calibration made before this revision holds from the end of its window
    op.execute("UPDATE calibrations SET effective_us = end_us")
    with op.batch_alter_table("calibrations") as batch:
        batch.alter_column("effective_us", existing_type=sa.BigInteger, nullable=False)
    op.create_index("ix_calibrations_effective", "calibrations",
                    ["feeder_id", "kind", "effective_us"])
    with op.batch_alter_table("alarms") as batch:
        batch.add_column(sa.Column("shelve_one_shot", sa.Boolean, nullable=False,
                                   server_default=sa.false()))
    with op.batch_alter_table("rule_state") as batch:
        batch.add_column(sa.Column("learner", sa.JSON, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("rule_state") as batch:
        batch.drop_column("learner")
    with op.batch_alter_table("alarms") as batch:
        batch.drop_column("shelve_one_shot")
    op.drop_index("ix_calibrations_effective", table_name="calibrations")
    op.execute("DELETE FROM calibrations WHERE kind <> 'calibration'")
    with op.batch_alter_table("calibrations") as batch:
        for column in ("note", "q_high_ratio", "median_ratio", "q_low_ratio", "upper_ratio",
                       "lower_ratio", "mode", "effective_us", "kind"):
            batch.drop_column(column)
